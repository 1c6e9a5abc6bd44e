"""The PyBullet world (envs/world.py): the same robot as taskstack's model, torque control, markers, headless rendering."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack.collision import Obstacle

pybullet = pytest.importorskip("pybullet")
from taskstack.envs.world import PyBulletWorld  # noqa: E402

LINKS = {"panda": ["panda_link2", "panda_link5", "panda_hand_tcp"], "ur5": ["upper_arm_link", "wrist_2_link", "tool0"],
         "kinova": ["j2s6s200_link_2", "j2s6s200_link_5", "j2s6s200_end_effector"]}


@pytest.fixture(scope="module")
def kinova():
    """The Kinova j2s6s200: joints 1, 4 and 6 continuous (nq = 9, nv = 6)."""
    return ts.load_robot("kinova")


def _kinova_angles(robot, rng) -> np.ndarray:
    """Random joint angles (rad, shape (nv,)): continuous joints in [−3π, 3π] (beyond ±π, where the (cos, sin)
    pair wraps), the others in the middle 60 % of their URDF range."""
    angles = robot.angles(robot.random_configuration(rng, margin=0.2))
    continuous = robot.bounded_q_index() < 0
    angles[continuous] = rng.uniform(-3.0 * np.pi, 3.0 * np.pi, int(continuous.sum()))
    return angles


def _pybullet_angles(world) -> np.ndarray:
    """PyBullet's joint positions of the controlled joints (rad), read directly."""
    states = pybullet.getJointStates(world.body, world.joint_indices, physicsClientId=world.client)
    return np.array([s[0] for s in states])


@pytest.fixture
def world(robot):
    w = PyBulletWorld(robot)
    yield w
    w.close()


def test_link_poses_match_pinocchio_forward_kinematics(robot, world, rng):
    """The PyBullet body is the same kinematic chain, joint for joint: link poses agree to 1e-5 m / rad."""
    for _ in range(5):
        q = robot.random_configuration(rng, margin=0.1)
        world.reset(q)
        kin = robot.update(q)
        for link in LINKS[robot.name]:
            pb, pn = world.link_pose(link), kin.spatial_frame(robot.frame_id(link)).placement
            assert np.abs(pb.translation - pn.translation).max() < 1e-5
            assert np.linalg.norm(pin.log3(pb.rotation.T @ pn.rotation)) < 1e-5


def test_reset_and_measured_state_round_trip(robot, world, rng):
    q = robot.random_configuration(rng, margin=0.1)
    v = rng.uniform(-0.5, 0.5, robot.nv)
    world.reset(q, v)
    q_m, v_m = world.measured_state()
    np.testing.assert_allclose(q_m, q, atol=1e-12)
    np.testing.assert_allclose(v_m, v, atol=1e-12)


def test_continuous_joints_round_trip_through_pybullet_angles(kinova, rng):
    """Reset to (cos θ, sin θ) of angles beyond ±π: PyBullet holds θ wrapped into (−π, π], the 1-DoF joints as
    given; the measured state is the same pinocchio configuration (pin.difference < 1e-9 rad) and velocity, and
    PyBullet's link poses are pinocchio's forward kinematics of it (the angle's sign and origin are pinocchio's)."""
    model = kinova.model
    continuous = np.array([j.nq == 2 for j in model.joints[1:]])
    assert continuous.tolist() == [True, False, False, True, False, True]
    world = PyBulletWorld(kinova, floor=False)
    try:
        for _ in range(10):
            angles = _kinova_angles(kinova, rng)
            q, v = kinova.configuration(angles), rng.uniform(-0.5, 0.5, kinova.nv)
            world.reset(q, v)
            wrapped = np.where(continuous, np.pi - np.mod(np.pi - angles, 2.0 * np.pi), angles)  # into (−π, π]
            np.testing.assert_allclose(_pybullet_angles(world), wrapped, atol=1e-12)
            q_m, v_m = world.measured_state()
            assert q_m.shape == (kinova.nq,) and v_m.shape == (kinova.nv,)
            assert np.abs(pin.difference(model, q, q_m)).max() < 1e-9
            np.testing.assert_allclose(v_m, v, atol=1e-12)
            kin = kinova.update(q)
            for link in LINKS["kinova"]:
                pb, pn = world.link_pose(link), kin.spatial_frame(kinova.frame_id(link)).placement
                assert np.abs(pb.translation - pn.translation).max() < 1e-5
                assert np.linalg.norm(pin.log3(pb.rotation.T @ pn.rotation)) < 1e-5
        with pytest.raises(ts.InvalidParameterError, match="norm 1"):
            world.reset(np.where(kinova.bounded_coordinates(), q, 0.0))  # (0, 0) pairs name no angle
    finally:
        world.close()


def test_position_targets_turn_a_continuous_joint_the_short_way(kinova):
    """PyBullet's position motor drives θ* − θ unwrapped: a target 0.28 rad across ±π is reached by turning 0.28 rad
    (PyBullet's angle goes from 3.0 to 3.28), not 6 rad the other way round."""
    angles = np.array([3.0, 3.4, 2.0, -3.0, 4.0, 3.1])
    target = angles.copy()
    target[[0, 3, 5]] = [-3.0, 3.0, -3.0]
    world = PyBulletWorld(kinova, floor=False, time_step=0.005)
    try:
        world.reset(kinova.configuration(angles))
        q_target = kinova.configuration(target)
        for _ in range(200):
            world.apply_position_targets(q_target)
            world.step()
        q_m, _ = world.measured_state()
        turned = _pybullet_angles(world) - angles
    finally:
        world.close()
    assert np.abs(pin.difference(kinova.model, q_target, q_m)).max() < 1e-3
    np.testing.assert_allclose(turned[[0, 3, 5]], [2 * np.pi - 6.0, 6.0 - 2 * np.pi, 2 * np.pi - 6.1], atol=1e-3)


def test_gravity_compensation_torques_hold_the_arm(robot, world):
    """Default motors are off and the inertias are the URDF's: τ = RNEA(q, 0, 0) holds the arm still for 0.5 s,
    while zero torque lets it fall."""
    q0 = {"panda": np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8]),
          "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])}[robot.name]
    data = robot.model.createData()
    world.reset(q0)
    for _ in range(500):
        q, v = world.measured_state()
        world.apply_torques(pin.rnea(robot.model, data, q, np.zeros(robot.nv), np.zeros(robot.nv)))
        world.step()
    held = np.abs(world.measured_state()[0] - q0).max()
    world.reset(q0)
    for _ in range(500):
        world.apply_torques(np.zeros(robot.nv))
        world.step()
    fallen = np.abs(world.measured_state()[0] - q0).max()
    assert held < 1e-2
    assert fallen > 10 * held


def test_obstacle_markers_follow_the_taskstack_obstacles(panda):
    world = PyBulletWorld(panda)
    try:
        ball = Obstacle.sphere(0.05, [0.4, 0.0, 0.5])
        others = [Obstacle.box([0.1, 0.2, 0.1]), Obstacle.capsule(0.03, 0.2), Obstacle.cylinder(0.03, 0.2)]
        world.sync_obstacles([ball, *others])
        np.testing.assert_allclose(world.marker_position(ball), [0.4, 0.0, 0.5], atol=1e-9)
        ball.set_pose(position=[0.2, 0.3, 0.6])
        world.sync_obstacles([ball, *others])
        np.testing.assert_allclose(world.marker_position(ball), [0.2, 0.3, 0.6], atol=1e-9)
    finally:
        world.close()


def test_rgb_array_renders_headless(panda):
    world = PyBulletWorld(panda, render_mode="rgb_array")
    try:
        img = world.render(width=160, height=120)
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        assert img.std() > 5.0, "the image must show something, not a flat colour"
    finally:
        world.close()


def test_close_is_idempotent_and_frees_the_client(panda):
    clients = []
    for _ in range(30):
        w = PyBulletWorld(panda)
        clients.append(w.client)
        w.close()
        w.close()
        assert w.closed
    assert not any(pybullet.isConnected(c) for c in clients)


def test_bad_input_is_rejected(panda):
    with pytest.raises(ts.InvalidParameterError, match="render_mode"):
        PyBulletWorld(panda, render_mode="window")
    with pytest.raises(ts.InvalidParameterError, match="no PyBullet joint state"):
        PyBulletWorld(_free_flyer(panda))
    world = PyBulletWorld(panda)
    try:
        with pytest.raises(ts.InvalidParameterError, match="torques"):
            world.apply_torques([np.nan] * panda.nv)
        with pytest.raises(ts.InvalidParameterError, match="torques"):
            world.apply_torques([0.0] * (panda.nv + 1))
        with pytest.raises(ts.InvalidParameterError, match="q"):
            world.reset(np.zeros(panda.nv + 2))
        with pytest.raises(ts.InvalidParameterError, match="rgb_array"):
            world.render()  # made without a render mode: no visual shapes were loaded
    finally:
        world.close()


def _free_flyer(robot) -> ts.RobotModel:
    """``robot`` with a free-flyer root joint (nq = 7, nv = 6): a joint kind the world cannot map."""
    model = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer())
    return ts.RobotModel(robot.name, robot.urdf_path, model, model, {}, robot.package_dirs)


def test_importing_envs_does_not_start_pybullet():
    """`from taskstack import envs` stays cheap: no simulator module, no connection, no URDF parsing."""
    code = "import sys, envs; assert 'pybullet' not in sys.modules, 'pybullet imported'; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
