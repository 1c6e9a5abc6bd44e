"""The TaskStack Gymnasium environments: conventions, determinism, rewards, stepping, and the scenario semantics.

Every registered id is checked by Gymnasium's and Stable-Baselines3's env checkers, for determinism
under seeding, 1000 random steps, bad actions and the goal-conditioned reward. The avoid scenes must
trap a reference sent straight to the goal, and the scripted route around the panel must get there.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

pybullet = pytest.importorskip("pybullet")
from taskstack import envs  # noqa: E402  (registers the ids)
from taskstack.envs.core import COLLISION_PENALTY, GAZE_WEIGHT, SAFETY_DISTANCE  # noqa: E402
from taskstack.envs.scenes import ENV_ROBOTS  # noqa: E402

IDS = list(envs.ENV_IDS)
AVOID_IDS = ["TaskStack/ReachGazeAvoid-v0", "TaskStack/ReachGazeAvoidMoving-v0"]
#: Largest joint tracking error (rad) of the computed-torque loop under the scripted policy: how far one
#: control period ends from where its q̈ should have taken the arm (references restart at the measured
#: state). Measured: 0.7–1.3 mrad (QP at 20 Hz, PD and inverse dynamics at 200 Hz; 10–25 mrad while the
#: references drifted from the measured state); the bound leaves about 5× margin.
TRACKING_BOUND_RAD = 0.005


def _make(env_id, **kwargs):
    return gym.make(env_id, **kwargs)


def _goal_action(env, point) -> np.ndarray:
    """The references action that puts the reach reference at ``point`` (other entries: no offset, first phase)."""
    u = env.unwrapped
    action = -np.ones(u.action_space.shape[0])
    action[:3] = np.clip(2.0 * (np.asarray(point) - u.low) / (u.high - u.low) - 1.0, -1.0, 1.0)
    if u.gaze is not None:
        action[3:6] = 0.0
        action[6] = 1.0
    return action.astype(np.float32)


# ---------------------------------------------------------------- conventions
@pytest.mark.parametrize("action_mode", ["references", "joint"])
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_env_checkers_pass(env_id, action_mode):
    """Both checkers (spaces, seeding, determinism of reset, GoalEnv reward consistency) and the render check
    in rgb_array mode. Gymnasium's own render check would also make a ``human`` env (a GUI), so its rgb_array
    part (the passive render checker) is called directly."""
    from gymnasium.utils.env_checker import check_env
    from gymnasium.utils.passive_env_checker import env_render_passive_checker
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)  # the checkers' complaints fail the test
        for check in ("gymnasium", "render", "sb3"):  # one env each: the checkers close what they check
            env = _make(env_id, action_mode=action_mode, render_mode="rgb_array")
            try:
                if check == "gymnasium":
                    check_env(env.unwrapped, skip_render_check=True)
                elif check == "render":
                    env.unwrapped.reset(seed=0)
                    env_render_passive_checker(env.unwrapped)
                else:
                    # SB3 2.x's render check calls env.close() and then keeps using the env (its NaN check);
                    # its render part, env.render() in the current mode, is the "render" round above.
                    sb3_check_env(env.unwrapped, warn=True, skip_render_check=True)
            finally:
                env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_and_actions_give_identical_observations(env_id):
    """reset(seed) then unseeded resets: two envs with the same seed and actions agree bit for bit."""
    runs = []
    for _ in range(2):
        env = _make(env_id)
        try:
            obs, _ = env.reset(seed=123)
            trace = [obs["desired_goal"].copy(), obs["observation"].copy()]
            rng = np.random.default_rng(0)
            for _ in range(3):
                obs, reward, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
                trace += [obs["observation"].copy(), np.array([reward])]
            for _ in range(2):
                obs, _ = env.reset()
                trace += [obs["desired_goal"].copy(), obs["observation"].copy()]
            runs.append(trace)
        finally:
            env.close()
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("env_id", IDS)
def test_different_seeds_give_different_scenes(env_id):
    env = _make(env_id)
    try:
        goals = [env.reset(seed=s)[0]["desired_goal"] for s in (0, 1)]
    finally:
        env.close()
    assert not np.allclose(*goals)


def _reach(model, frame: str, rng, n: int = 2000) -> float:
    """The farthest the tool frame gets from the second joint's origin (the shoulder, m) over ``n`` random
    configurations: an estimate of the arm's reach from below, independent of its setup record."""
    fid, far = model.frame_id(frame), 0.0
    for _ in range(n):
        kin = model.update(model.random_configuration(rng))
        shoulder = model.kinematics.data.oMi[2].translation
        far = max(far, float(np.linalg.norm(kin.frame(fid).position - shoulder)))
    return far


@pytest.mark.parametrize("robot", ENV_ROBOTS)
def test_avoid_goals_are_reachable_and_the_panel_stands_between(robot):
    """Avoid scenes on 200 seeds: goals inside the workspace box and within the arm's reach (at most 95 % of the
    farthest its tool gets from the shoulder in 2000 random postures), on each side ``avoid_sides`` allows (the UR5's −y side
    only, the Panda's both), the panel's centre at the setup's fraction of the way along ``lateral``."""
    import taskstack as ts
    from taskstack.envs.scenes import LATERAL, SCENARIOS, avoid_sides, sample_scene

    from taskstack.robots import KNOWN_ROBOTS, robot_setup

    setup, frame = robot_setup(robot), KNOWN_ROBOTS[robot].end_frame
    model = ts.load_robot(robot)
    rng = np.random.default_rng(0)
    reach = _reach(model, frame, rng)
    kin = model.update(model.configuration(setup.home))
    start, shoulder = kin.frame(model.frame_id(frame)).position.copy(), kin.data.oMi[2].translation.copy()
    lateral = np.asarray(LATERAL)
    sides = set()
    for _ in range(200):
        scene = sample_scene(SCENARIOS["reach_gaze_avoid"], setup, start, rng)
        assert np.all(scene.goal >= setup.workspace.low) and np.all(scene.goal <= setup.workspace.high)
        assert np.linalg.norm(scene.goal - shoulder) < 0.95 * reach
        along = (scene.goal - start).dot(lateral)
        sides.add(np.sign(along))
        panel = (scene.panel_centre - start).dot(lateral) / along  # the panel's spread is across lateral
        assert panel == pytest.approx(setup.panel_fraction, abs=1e-9)
    assert sides == set(avoid_sides(setup, start))
    assert sides == {"panda": {-1.0, 1.0}, "ur5": {-1.0}}.get(robot, sides)


@pytest.mark.parametrize("robot", ENV_ROBOTS)
@pytest.mark.parametrize("env_id", IDS)
def test_every_id_makes_resets_and_steps_for_every_robot(env_id, robot):
    """Each robot with a setup record joins each id: the hand starts at the setup's home posture, the
    observations of a reset and of three steps (references at the goal) lie in the observation space and are
    finite, the info is finite, the start keeps the panel the start clearance away, nothing collides."""
    from taskstack.envs.core import START_CLEARANCE
    from taskstack.robots import robot_setup

    env = _make(env_id, robot=robot)
    try:
        u = env.unwrapped
        assert u.robot.name == robot and env.action_space.shape == (sum(
            s.stop - s.start for s in u.action_layout.values()),)
        obs, info = env.reset(seed=5)
        np.testing.assert_allclose(u.world.measured_state()[0], u.robot.configuration(robot_setup(robot).home),
                                   atol=1e-9)
        assert env.observation_space.contains(obs)
        if u.panel is not None:
            assert info["min_distance_m"] >= START_CLEARANCE
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(_goal_action(env, obs["desired_goal"]))
            assert env.observation_space.contains(obs) and np.isfinite(reward)
            assert all(np.all(np.isfinite(v)) for v in obs.values())
            assert np.isfinite(info["reach_error_m"]) and np.isfinite(info["gaze_error_deg"])
            assert not info["collision"]
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_random_steps_stay_finite_inside_the_spaces(env_id):
    """300 random actions (reset on termination/truncation, so several episodes and a phase switch at most
    steps): no error, no NaN, observations inside their space, and the top priority level (avoidance or reach)
    solved at every step. Longer random and adversarial runs of every id: the stress run (scripts/stress.py)."""
    env = _make(env_id)
    try:
        env.reset(seed=3)
        env.action_space.seed(3)
        space = env.observation_space
        for _ in range(300):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert space.contains(obs)
            assert np.isfinite(reward) and np.isfinite(info["tracking_error_rad"])
            top = env.unwrapped.stacks[info["phase"]].levels[0].name
            assert info["qp_status"][top] == "optimal", info["qp_status"]
            assert info["qp_slack"].keys() == info["qp_status"].keys()
            assert all(np.isfinite(s) and s >= 0.0 for s in info["qp_slack"].values()), info["qp_slack"]
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_and_out_of_range_actions_are_clipped(env_id):
    env = _make(env_id)
    try:
        env.reset(seed=0)
        n = env.action_space.shape[0]
        bad = np.zeros(n, dtype=np.float32)
        bad[0] = np.nan
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
        bad[0] = np.inf
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(n + 1, dtype=np.float32))
        big = np.full(n, 5.0, dtype=np.float32)
        big[1] = -5.0
        env.step(big)
        u = env.unwrapped
        np.testing.assert_allclose(u.reach.reference[0][0], [u.high[0], u.low[1], u.high[2]])
    finally:
        env.close()


@pytest.mark.parametrize("kwargs, match", [
    ({"robot": "kuka"}, "panda"),
    ({"mode": "lexicographic"}, "strict"),
    ({"reward_type": "shaped"}, "dense"),
    ({"action_mode": "torque"}, "references"),
    ({"control": "velocity"}, "torque"),
    ({"render_mode": "ansi"}, "rgb_array"),
    ({"control_dt": 0.0123}, "multiple"),
    ({"control_steps": 0}, "control_steps"),
    ({"reference": "relative"}, "goal_offset"),
])
def test_bad_keyword_arguments_name_the_valid_choices(kwargs, match):
    import taskstack as ts

    with pytest.raises((ValueError, ts.InvalidParameterError, ts.UnknownRobotError), match=match):
        _make("TaskStack/ReachGazeAvoid-v0", **kwargs)


def test_human_mode_without_a_display_fails_clearly(monkeypatch):
    """PyBullet's GUI would exit() the process without a display: the world raises a clear error first."""
    import taskstack as ts

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ts.InvalidParameterError, match="display"):
        _make("TaskStack/Reach-v0", render_mode="human")


def test_dt_is_the_simulated_time_of_one_env_step_and_rates_are_kwargs():
    env = _make("TaskStack/Reach-v0", control_dt=0.02, control_steps=4, physics_dt=0.004)
    try:
        assert env.unwrapped.dt == pytest.approx(0.08)
        assert env.unwrapped.execution.substeps == 5
        env.reset(seed=0)
        t0 = env.unwrapped.world._p.getPhysicsEngineParameters(physicsClientId=env.unwrapped.world.client)
        assert t0["fixedTimeStep"] == pytest.approx(0.004)
    finally:
        env.close()
    assert gym.spec("TaskStack/ReachGazeAvoid-v0").max_episode_steps == envs.MAX_EPISODE_STEPS


def test_episodes_truncate_at_the_time_limit():
    env = _make("TaskStack/ReachGazeAvoid-v0", max_episode_steps=3)
    try:
        obs, _ = env.reset(seed=0)
        hold = _goal_action(env, obs["achieved_goal"])
        flags = [env.step(hold)[3] for _ in range(3)]
    finally:
        env.close()
    assert flags == [False, False, True]


def test_make_with_the_module_prefix_imports_envs_itself():
    """gym.make("taskstack.envs:TaskStack/ReachGazeAvoid-v0") works in a fresh interpreter that never imported envs,
    and `from taskstack import envs` alone loads neither PyBullet nor a robot model."""
    import subprocess
    import sys

    code = ("import sys, gymnasium as gym; from taskstack import envs; assert 'pybullet' not in sys.modules; "
            "e = gym.make('taskstack.envs:TaskStack/ReachGazeAvoid-v0'); assert e.spec.max_episode_steps == 50; "
            "e.close(); print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


# --------------------------------------------------------------------- reward
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
@pytest.mark.parametrize("env_id", ["TaskStack/Reach-v0", "TaskStack/ReachGazeAvoid-v0"])
def test_compute_reward_is_vectorized_and_matches_step(env_id, reward_type):
    """HER relabels goals: compute_reward on (batches of) goals with the step's info reproduces step's reward."""
    env = _make(env_id, reward_type=reward_type)
    try:
        obs, _ = env.reset(seed=1)
        obs, reward, *_, info = env.step(_goal_action(env, obs["desired_goal"]))
        u = env.unwrapped
        assert u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == reward
        batch_a = np.stack([obs["achieved_goal"], obs["desired_goal"], obs["achieved_goal"]])
        batch_d = np.stack([obs["desired_goal"], obs["desired_goal"], obs["achieved_goal"]])
        infos = np.array([info, info, info], dtype=object)
        batch = u.compute_reward(batch_a, batch_d, infos)
        assert batch.shape == (3,) and batch[0] == reward
        gaze_term = GAZE_WEIGHT * np.radians(info["gaze_error_deg"])
        if reward_type == "dense":
            assert batch[1] == pytest.approx(-gaze_term)  # a goal achieved exactly costs only the gaze error
            assert reward == pytest.approx(-info["reach_error_m"] - gaze_term)
        else:
            assert reward == -1.0  # one step does not reach the goal
            # A relabelled goal at the hand counts as reached only if the hand is also slow and the gaze on target.
            settled = info["gaze_error_deg"] < u.gaze_threshold_deg and info["hand_speed_m_s"] < u.success_speed
            assert batch[1] == (0.0 if settled else -1.0)
            slow = dict(info, hand_speed_m_s=0.0, gaze_error_deg=0.0)
            assert u.compute_reward(obs["desired_goal"], obs["desired_goal"], slow) == 0.0
    finally:
        env.close()


def test_a_collision_in_info_costs_the_penalty_in_compute_reward():
    env = _make("TaskStack/ReachGazeAvoid-v0")
    try:
        obs, info = env.reset(seed=0)
        u = env.unwrapped
        clean = u.compute_reward(obs["achieved_goal"], obs["desired_goal"], dict(info, collision=False))
        hit = u.compute_reward(obs["achieved_goal"], obs["desired_goal"], dict(info, collision=True))
        assert clean - hit == pytest.approx(COLLISION_PENALTY)
    finally:
        env.close()


# ------------------------------------------------------------------- stepping
def test_sending_the_goal_as_reference_reaches_it_with_good_tracking():
    """Reach-v0: the action that maps to the goal ends the episode with success; torque tracking stays tight."""
    env = _make("TaskStack/Reach-v0")
    try:
        obs, info = env.reset(seed=7)
        worst = 0.0
        for _ in range(40):
            obs, reward, terminated, truncated, info = env.step(_goal_action(env, obs["desired_goal"]))
            worst = max(worst, info["tracking_error_rad"])
            if terminated:
                break
        assert terminated and info["is_success"] and not info["collision"]
        assert info["reach_error_m"] < env.unwrapped.distance_threshold
        assert info["hand_speed_m_s"] < env.unwrapped.success_speed  # reached, not passing through
        assert worst < TRACKING_BOUND_RAD
        assert set(info["qp_status"].values()) == {"optimal"}
    finally:
        env.close()


def test_position_control_option_also_reaches():
    env = _make("TaskStack/Reach-v0", control="position")
    try:
        obs, _ = env.reset(seed=7)
        for _ in range(50):
            obs, reward, terminated, truncated, info = env.step(_goal_action(env, obs["desired_goal"]))
            if terminated:
                break
        assert terminated and info["is_success"]
    finally:
        env.close()


def test_joint_action_mode_bypasses_the_qp_with_bounded_joint_targets():
    """The joint baseline: Δq target per step bounded by JOINT_STEP, targets inside the URDF limits, no QP."""
    from taskstack.envs.core import JOINT_STEP

    env = _make("TaskStack/ReachGazeAvoid-v0", action_mode="joint")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        assert env.action_space.shape == (u.robot.nv,)
        before = u._controller.target.copy()
        obs, reward, terminated, truncated, info = env.step(np.ones(u.robot.nv, dtype=np.float32))
        after = u._controller.target
        assert np.all(after - before <= JOINT_STEP + 1e-12)
        assert np.all(after <= u.robot.upper_position_limit) and np.all(after >= u.robot.lower_position_limit)
        assert info["phase"] == "joint" and info["qp_status"] == {"joint": "optimal"}
        for _ in range(30):
            obs, *_ = env.step(np.ones(u.robot.nv, dtype=np.float32))
        assert np.all(u._controller.target <= u.robot.upper_position_limit - 0.05 + 1e-12)
    finally:
        env.close()


def test_joint_mode_has_no_avoidance_and_a_collision_ends_the_episode_with_the_penalty():
    """Turning the base towards the panel with joint actions drives the arm through it (no QP, no avoidance rows);
    the measured distance goes ≤ 0, the step reports the collision, terminates, and pays the penalty."""
    env = _make("TaskStack/ReachGazeAvoid-v0", action_mode="joint")
    try:
        for seed in range(2):
            obs, info = env.reset(seed=seed)
            u = env.unwrapped
            action = np.zeros(u.robot.nv, dtype=np.float32)
            action[0] = np.sign(u.scene.goal[1] - u.start[1])
            for _ in range(30):
                obs, reward, terminated, truncated, info = env.step(action)
                if terminated:
                    break
            assert terminated and info["collision"] and not info["is_success"]
            assert info["min_distance_m"] <= 0.0
            assert reward == pytest.approx(u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
            assert reward < -COLLISION_PENALTY
    finally:
        env.close()


def test_switch_scores_select_the_phase_and_the_switch_is_logged():
    env = _make("TaskStack/ReachGazeAvoid-v0")
    try:
        obs, info = env.reset(seed=0)
        u = env.unwrapped
        assert info["phase"] == u.phases[0]
        action = _goal_action(env, obs["achieved_goal"])
        action[6:] = [-1.0, -1.0, 1.0]
        obs, reward, terminated, truncated, info = env.step(action)
        assert info["phase"] == u.phases[2]
        assert [(e.source, e.target) for e in u.switching.events] == [(u.phases[0], u.phases[2])]
        layout = u.observation_layout["phase"]
        np.testing.assert_array_equal(obs["observation"][layout], [0.0, 0.0, 1.0])
    finally:
        env.close()


def test_goal_offset_references_aim_at_the_goal_with_the_zero_action_and_stay_in_the_box():
    from taskstack.envs.core import REFERENCE_OFFSET

    env = _make("TaskStack/ReachGazeAvoid-v0", reference="goal_offset")
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        action[6] = 1.0
        env.step(action)
        np.testing.assert_allclose(u.reach.reference[0][0], obs["desired_goal"])
        action[:3] = [0.5, -0.25, 0.0]
        env.step(action)
        np.testing.assert_allclose(u.reach.reference[0][0], obs["desired_goal"] + REFERENCE_OFFSET * action[:3],
                                   atol=1e-6)
        action[:3] = [1.0, 1.0, 1.0]
        env.step(action)
        np.testing.assert_allclose(u.reach.reference[0][0], np.minimum(obs["desired_goal"] + REFERENCE_OFFSET, u.high))
    finally:
        env.close()


def test_the_scripted_policy_drives_the_goal_offset_references_too():
    from taskstack.policies.scripted import ScriptedPolicy

    env = _make("TaskStack/ReachGazeAvoid-v0", reference="goal_offset")
    policy = ScriptedPolicy(env)
    try:
        for seed in range(2):
            obs, _ = env.reset(seed=seed)
            policy.reset()
            for _ in range(50):
                obs, reward, terminated, truncated, info = env.step(policy(obs))
                if terminated or truncated:
                    break
            assert info["is_success"] and policy.switches >= 2
    finally:
        env.close()


def test_gaze_offset_moves_the_gaze_target():
    from taskstack.envs.core import GAZE_OFFSET

    env = _make("TaskStack/ReachGaze-v0")
    try:
        obs, _ = env.reset(seed=0)
        action = _goal_action(env, obs["achieved_goal"])
        action[3:6] = [1.0, -0.5, 0.0]
        env.step(action)
        u = env.unwrapped
        np.testing.assert_allclose(u.gaze.target, u.scene.inspect + GAZE_OFFSET * np.array([1.0, -0.5, 0.0]))
    finally:
        env.close()


def test_the_moving_panel_moves_and_its_velocity_is_observed():
    env = _make("TaskStack/ReachGazeAvoidMoving-v0")
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        lay = u.observation_layout
        p0 = obs["observation"][lay["panel_centre"]].copy()
        v0 = obs["observation"][lay["panel_velocity"]].copy()
        obs, *_ = env.step(_goal_action(env, obs["achieved_goal"]))
        p1 = obs["observation"][lay["panel_centre"]]
        assert np.linalg.norm(p1 - p0) > 1e-3
        # Over one 0.1 s step the displacement matches the observed velocity to first order.
        np.testing.assert_allclose(p1 - p0, u.dt * v0, atol=0.01)
        np.testing.assert_allclose(u.world.marker_position(u.panel), p1, atol=1e-9)  # PyBullet marker in sync
    finally:
        env.close()


# ---------------------------------------------------- the scenario needs a policy
@pytest.mark.parametrize("robot", ["panda", "ur5"])
@pytest.mark.parametrize("env_id", AVOID_IDS)
def test_a_reference_sent_straight_to_the_goal_gets_stuck_behind_the_panel(env_id, robot):
    """The local minimum of reactive avoidance: the hand is held at d_s in front of the panel, far from the goal.

    The moving panel opens the gap beside it as it slides: there the hand is held at d_s too and does not get
    to the goal, but on the UR5 it can slip part of the way round the panel's end (straight to the goal, 8 of
    the 60 moving scenes of seeds 0-59 end within 15 cm of the goal, 10 of 60 from its former home), so the
    distance it ends at is asserted for the static panel."""
    env = _make(env_id, robot=robot)
    try:
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            closest = np.inf
            for _ in range(50):
                obs, reward, terminated, truncated, info = env.step(_goal_action(env, obs["desired_goal"]))
                assert info["min_distance_m"] > SAFETY_DISTANCE - 0.015
                closest = min(closest, info["min_distance_m"])
                if terminated or truncated:
                    break
            assert truncated and not info["is_success"]
            assert closest < SAFETY_DISTANCE + 0.005  # the panel held the arm at d_s
            if not env.unwrapped.scene.moving:
                assert info["reach_error_m"] > 0.15
    finally:
        env.close()


@pytest.mark.parametrize("robot", ["panda", "ur5"])
@pytest.mark.parametrize("env_id", AVOID_IDS)
def test_the_scripted_route_over_the_panel_succeeds_without_collision(env_id, robot):
    """ScriptedPolicy (via points above the panel, then the goal) succeeds on fixed seeds, keeps d_s within
    15 mm (the moving panel pushes into the arm), never collides, and tracking stays within the bound."""
    from taskstack.policies.scripted import ScriptedPolicy

    env = _make(env_id, robot=robot)
    policy = ScriptedPolicy(env)
    try:
        for seed in range(5):
            obs, info = env.reset(seed=seed)
            policy.reset()
            worst_d, worst_track = info["min_distance_m"], 0.0
            for _ in range(50):
                obs, reward, terminated, truncated, info = env.step(policy(obs))
                worst_d = min(worst_d, info["min_distance_m"])
                worst_track = max(worst_track, info["tracking_error_rad"])
                if terminated or truncated:
                    break
            assert info["is_success"], (seed, info)
            assert not info["collision"] and worst_d > SAFETY_DISTANCE - 0.015
            assert worst_track < TRACKING_BOUND_RAD
            assert policy.switches >= 2  # it went over the panel
    finally:
        env.close()


# -------------------------------------------------------- rendering and vectors
@pytest.mark.parametrize("env_id", ["TaskStack/Reach-v0", "TaskStack/ReachGazeAvoid-v0"])
def test_rgb_array_render_is_headless_and_shows_the_scene(env_id):
    env = _make(env_id, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
        assert frame.std() > 5.0  # not a blank image
        env.close()
    finally:
        env.close()


def test_record_video_wrapper_writes_a_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(_make("TaskStack/ReachGazeAvoid-v0", render_mode="rgb_array", max_episode_steps=5),
                                   str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    try:
        env.reset(seed=0)
        for _ in range(5):
            *_, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                break
    finally:
        env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_make_close_cycles_leave_no_pybullet_connection_open():
    """50 make/close cycles leave no client connected (the stress run does 200 per id)."""
    clients = []
    for _ in range(50):
        env = _make("TaskStack/Reach-v0")
        clients.append(env.unwrapped.world.client)
        env.close()
    assert not any(pybullet.isConnected(c) for c in set(clients))


def test_sync_vector_env_with_two_envs():
    vec = gym.vector.SyncVectorEnv([lambda: _make("TaskStack/ReachGazeAvoid-v0") for _ in range(2)])
    try:
        obs, _ = vec.reset(seed=[0, 1])
        assert obs["desired_goal"].shape == (2, 3)
        assert not np.allclose(obs["desired_goal"][0], obs["desired_goal"][1])
        obs, reward, *_ = vec.step(np.zeros((2,) + vec.single_action_space.shape, dtype=np.float32))
        assert reward.shape == (2,) and np.all(np.isfinite(reward))
    finally:
        vec.close()


def _make_avoid():
    from taskstack import envs  # noqa: F401  (registers the ids in the worker process)

    return gym.make("TaskStack/ReachGazeAvoid-v0")


def test_async_vector_env_with_two_envs():
    vec = gym.vector.AsyncVectorEnv([_make_avoid, _make_avoid])
    try:
        obs, _ = vec.reset(seed=[0, 1])
        obs, reward, terminated, truncated, info = vec.step(
            np.zeros((2,) + vec.single_action_space.shape, dtype=np.float32))
        assert obs["observation"].shape[0] == 2 and np.all(np.isfinite(reward))
    finally:
        vec.close()


# ------------------------------------------------------------------ packaging
def test_assets_load_from_an_installed_non_editable_package(tmp_path):
    """`pip install --no-deps --target DIR .` (a regular, non-editable install) and make every id from
    outside the checkout: URDFs and meshes come from the installed example-robot-data, not the repo."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    target = tmp_path / "site"
    build = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
                            "--target", str(target), "--quiet", str(repo)],
                           capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    code = ("import taskstack, gymnasium as gym, numpy as np\nfrom taskstack import envs\n"
            f"assert envs.__file__.startswith({str(target)!r}), envs.__file__\n"
            "for env_id in envs.ENV_IDS:\n"
            "    e = gym.make(env_id, render_mode='rgb_array'); obs, _ = e.reset(seed=0)\n"
            "    obs, r, *_ = e.step(e.action_space.sample()); assert np.isfinite(r)\n"
            "    assert e.render().std() > 5.0; e.close()\n"
            "print('ok')\n")
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env=env)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_a_safety_distance_the_arm_cannot_keep_shows_in_the_avoidance_slack():
    """Random references fling the hand at up to 2 m/s; where it enters the panel's influence zone too fast to
    brake within the joint bounds, the avoidance level's rows cannot hold. Whenever the measured distance ends
    an env step below d_s − 5 mm with avoidance on top, that step or the one before reports the avoidance
    level's slack (> 0): the arm never crosses d_s while the info says every row held. Seven episodes of the
    random policy (seeds 1000–1006, one of which ends in the panel)."""
    from taskstack.envs.core import SAFETY_DISTANCE
    from taskstack.policies.evaluation import RandomPolicy, run_episode

    env = gym.make("TaskStack/ReachGazeAvoid-v0")
    below = 0
    try:
        policy = RandomPolicy(env, seed=0)
        for seed in range(1000, 1007):
            previous = 0.0
            for _, info in run_episode(policy, env, seed):
                slack = info["qp_slack"].get("avoid", 0.0)
                if info["phase"].startswith("avoid") and info["min_distance_m"] < SAFETY_DISTANCE - 0.005:
                    below += 1
                    assert max(slack, previous) > 0.0, info
                previous = slack
    finally:
        env.close()
    assert below > 0  # the case is met: the property is not vacuous on these seeds
