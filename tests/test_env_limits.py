"""The simulated arm stays within its URDF limits, measured after every PyBullet physics substep.

Under random and adversarial action sequences (all +1, all −1, alternating extremes, random
extremes with a new phase every step) on every id and action mode, for the Panda, the UR5 and the
Kinova (continuous joints: no position limit, their speed limits as any joint's), the joint speeds stay
within 1.1× their URDF velocity limits and the positions within the URDF limits + 2 mrad. The
states are read here straight from PyBullet (``getJointStates`` after each ``stepSimulation``),
independently of the environment's own monitor, and the env's ``info`` keys
``joint_speed_ratio_max`` / ``joint_position_excess_rad`` must report exactly what that reading
finds; no torque the execution asks for exceeds the URDF efforts (the world would clip it, and the
unrealized q̈ would couple into the other joints). The floor is a measured obstacle: touching it
ends the episode as a collision, and no contact force ever acts on the arm.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pybullet = pytest.importorskip("pybullet")
from taskstack import envs  # noqa: E402  (registers the ids)
from taskstack.envs.scenes import ENV_ROBOTS  # noqa: E402

IDS = list(envs.ENV_IDS)
SPEED_RATIO_BOUND = 1.1
POSITION_EXCESS_BOUND = 2e-3  # rad
#: Steps per pattern: 0.8 s of simulated time (from rest at 10 rad/s² the speed limits are 0.2–0.3 s away).
STEPS = 8
PATTERNS = ("random", "plus", "minus", "alternate", "switch")


class SubstepReader:
    """Reads the robot's joint states from PyBullet after every physics substep (wraps ``world.step``)."""

    def __init__(self, env):
        world = env.unwrapped.world
        robot = env.unwrapped.robot
        self.world, self._step = world, world.step
        self.v_max = robot.velocity_limit
        # Position limits bound the 1-DoF joints; PyBullet's state of a continuous joint is an unlimited angle.
        index = robot.bounded_q_index()
        self.bounded = np.flatnonzero(index >= 0)  # their entries in PyBullet's joint states (v order)
        limits = index[self.bounded]
        self.lower, self.upper = robot.lower_position_limit[limits], robot.upper_position_limit[limits]
        self.ratio = self.excess = 0.0
        self.contacts = 0
        self.effort, self.torque_ratio = robot.effort_limit, 0.0
        self._apply = world.apply_torques
        world.step, world.apply_torques = self.step, self.apply_torques

    def apply_torques(self, tau) -> None:
        """Records the largest |τ_i| / τ_max,i asked of the motors (before the world clips to the efforts)."""
        self.torque_ratio = max(self.torque_ratio, float(np.max(np.abs(tau) / self.effort)))
        self._apply(tau)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._step(1)
            states = pybullet.getJointStates(self.world.body, self.world.joint_indices,
                                             physicsClientId=self.world.client)
            q = np.array([s[0] for s in states])[self.bounded]
            v = np.array([s[1] for s in states])
            self.ratio = max(self.ratio, float(np.max(np.abs(v) / self.v_max)))
            self.excess = max(self.excess, float(np.max(np.maximum(q - self.upper, self.lower - q))), 0.0)
            self.contacts += len(pybullet.getContactPoints(bodyA=self.world.body, physicsClientId=self.world.client))

    def start_step(self) -> None:
        self.ratio = self.excess = 0.0


def actions(pattern: str, env, rng, n: int):
    """An adversarial action sequence (module docstring); the switch scores are the last entries."""
    u = env.unwrapped
    dim = env.action_space.shape[0]
    phases = len(u.phases) if u.action_mode == "references" and u.gaze is not None else 0
    for k in range(n):
        if pattern == "random":
            a = rng.uniform(-1.0, 1.0, dim)
        elif pattern == "plus":
            a = np.ones(dim)
        elif pattern == "minus":
            a = -np.ones(dim)
        elif pattern == "alternate":
            a = np.full(dim, 1.0 if k % 2 == 0 else -1.0)
        else:  # random extremes, and a new phase every step
            a = rng.choice([-1.0, 1.0], dim)
            if phases:
                a[dim - phases:] = -1.0
                a[dim - phases + k % phases] = 1.0
        yield a.astype(np.float32)


def check_adversarial_episode(env) -> None:
    """Every pattern in turn (STEPS each) on one long episode; bounds and info keys checked at every step."""
    u = env.unwrapped
    reader = SubstepReader(env)
    rng = np.random.default_rng(7)
    env.reset(seed=100)
    for pattern in PATTERNS:  # one long episode (the unwrapped env does not truncate): every pattern
        for a in actions(pattern, env, rng, STEPS):  # starts where the previous one left the arm
            reader.start_step()
            _, _, terminated, _, info = u.step(a)
            assert reader.ratio <= SPEED_RATIO_BOUND, (pattern, reader.ratio)
            assert reader.excess <= POSITION_EXCESS_BOUND, (pattern, reader.excess)
            # The info keys are this step's largest excess over its substeps, as read here.
            assert info["joint_speed_ratio_max"] == pytest.approx(reader.ratio, rel=1e-12, abs=1e-12)
            assert info["joint_position_excess_rad"] == pytest.approx(reader.excess, rel=1e-12, abs=1e-12)
            if terminated:  # a collision (or a success): a new scene, from rest
                env.reset(seed=int(rng.integers(1 << 30)))
    assert reader.contacts == 0  # markers and the floor never push the arm
    if u.execution.control == "torque":
        assert reader.torque_ratio <= 1.0  # the motors deliver every torque asked (none is clipped)


@pytest.mark.parametrize("action_mode", ["references", "joint"])
@pytest.mark.parametrize("robot", ["panda", "ur5", "kinova"])  # the Kinova: continuous joints (nq = 9, nv = 6)
@pytest.mark.parametrize("env_id", IDS)
def test_measured_joint_states_stay_within_the_limits_under_adversarial_actions(env_id, robot, action_mode):
    env = gym.make(env_id, robot=robot, action_mode=action_mode)
    try:
        check_adversarial_episode(env)
    finally:
        env.close()


@pytest.mark.parametrize("robot", ["panda", "ur5", "kinova"])
def test_position_control_and_the_soft_stack_stay_within_the_limits_too(robot):
    """PyBullet's position motors on the references (``control="position"``), and the soft-weighted stack."""
    for kwargs in ({"control": "position"}, {"mode": "soft"}):
        env = gym.make("TaskStack/ReachGaze-v0", robot=robot, **kwargs)
        try:
            check_adversarial_episode(env)
        finally:
            env.close()


@pytest.mark.parametrize("robot", ENV_ROBOTS)
def test_the_info_keys_report_a_state_pushed_past_the_limits(robot):
    """The keys are not a formality: a joint put 5 cm past its upper limit, moving at twice its speed limit,
    shows up in the next step's info as what PyBullet reads after its first substep."""
    env = gym.make("TaskStack/Reach-v0", robot=robot)
    try:
        u = env.unwrapped
        env.reset(seed=0)
        q, v = u.world.measured_state()
        second = u.robot.model.joints[2].idx_q  # the second joint's coordinate (a 1-DoF joint on every robot)
        q[second], v[1] = u.robot.upper_position_limit[second] + 0.05, 2.0 * u.robot.velocity_limit[1]
        u.world.reset(q, v)
        reader = SubstepReader(env)
        _, _, _, _, info = u.step(np.zeros(env.action_space.shape, dtype=np.float32))
    finally:
        env.close()
    assert info["joint_speed_ratio_max"] == pytest.approx(reader.ratio, rel=1e-12)
    assert info["joint_position_excess_rad"] == pytest.approx(reader.excess, rel=1e-12)
    assert reader.ratio > 1.5 and reader.excess > 0.04


def test_reset_info_reports_the_reset_state():
    env = gym.make("TaskStack/ReachGaze-v0")
    try:
        _, info = env.reset(seed=3)
    finally:
        env.close()
    assert info["joint_speed_ratio_max"] == 0.0 and info["joint_position_excess_rad"] == 0.0


def test_a_joint_target_driven_into_the_floor_ends_the_episode_as_a_collision():
    """UR5, joint action mode, every target step +1: the forearm goes down to the floor. The floor does not
    push back (no contact point, speeds within the limits); touching it terminates the episode with the
    collision penalty, and the world measures a non-positive floor distance there."""
    env = gym.make("TaskStack/Reach-v0", robot="ur5", action_mode="joint")
    try:
        u = env.unwrapped
        reader = SubstepReader(env)
        env.reset(seed=0)
        for _ in range(40):
            _, reward, terminated, truncated, info = env.step(np.ones(env.action_space.shape, dtype=np.float32))
            if terminated or truncated:
                break
        floor = u.world.floor_distance(0.05)
    finally:
        env.close()
    assert terminated and info["floor_collision"] and info["collision"]
    assert reward <= -envs.core.COLLISION_PENALTY
    assert floor <= 0.0
    assert reader.contacts == 0 and reader.ratio <= SPEED_RATIO_BOUND


@pytest.mark.parametrize("robot", ENV_ROBOTS)
def test_floor_distance_counts_only_the_moving_links_and_is_bounded_by_their_boxes(robot, rng):
    """PyBullet's axis-aligned boxes of the moving links bound the floor distance from below (an AABB encloses
    its link, with a collision margin of a few mm); a link entirely below the floor makes it negative; links
    welded to the base never count (the UR5's base sits 4 mm into the floor); nothing within the search radius
    gives the radius back."""
    import taskstack as ts
    from taskstack.envs.world import PyBulletWorld
    from taskstack.robots import robot_setup

    model = ts.load_robot(robot)
    world = PyBulletWorld(model)
    try:
        cid = world.client
        fixed = [j for j in range(-1, pybullet.getNumJoints(world.body, physicsClientId=cid))
                 if j not in world.moving_links]
        assert fixed and world.moving_links
        world.reset(model.configuration(robot_setup(robot).home))
        assert 0.0 < world.floor_distance(1.0) < 1.0
        assert world.floor_distance(1e-3) == 1e-3
        for _ in range(20):
            world.reset(model.random_configuration(rng, margin=0.1))
            boxes = [pybullet.getAABB(world.body, link, physicsClientId=cid) for link in world.moving_links]
            d = world.floor_distance(3.0)
            assert d >= min(b[0][2] for b in boxes) - 0.005
            if min(b[1][2] for b in boxes) < 0.0:  # a whole link below the floor
                assert d < 0.0
    finally:
        world.close()
