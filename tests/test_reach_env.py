"""TaskStack/Reach-v0: Gymnasium conventions, determinism, goal-conditioned rewards, and that the QP reaches."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pybullet = pytest.importorskip("pybullet")
import envs  # noqa: E402,F401  (registers the ids)


@pytest.fixture
def env():
    e = gym.make("TaskStack/Reach-v0")
    yield e
    e.close()


def test_env_checker_passes():
    """Gymnasium's checker (spaces, seeding, determinism); the render check would open the human GUI, and
    rgb_array rendering has its own test."""
    from gymnasium.utils.env_checker import check_env

    e = gym.make("TaskStack/Reach-v0")
    try:
        check_env(e.unwrapped, skip_render_check=True)
    finally:
        e.close()


def test_human_mode_without_a_display_fails_clearly(monkeypatch):
    """PyBullet's GUI would exit() the process without a display: the world raises a clear error first."""
    import taskstack as ts

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ts.InvalidParameterError, match="display"):
        gym.make("TaskStack/Reach-v0", render_mode="human")


def test_same_seed_and_actions_give_identical_observations():
    """reset(seed) then unseeded resets: two envs with the same seed and actions agree exactly."""
    runs = []
    for _ in range(2):
        e = gym.make("TaskStack/Reach-v0")
        try:
            obs, _ = e.reset(seed=123)
            trace = [obs["desired_goal"].copy(), obs["observation"].copy()]
            rng = np.random.default_rng(0)
            for _ in range(3):
                obs, *_ = e.step(rng.uniform(-1, 1, 3).astype(np.float32))
                trace.append(obs["observation"].copy())
            obs, _ = e.reset()
            trace.append(obs["desired_goal"].copy())
            runs.append(trace)
        finally:
            e.close()
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_sending_the_goal_as_reference_reaches_it(env):
    """The QP does the low-level reach: the action that maps to the goal ends the episode with success."""
    obs, _ = env.reset(seed=7)
    u = env.unwrapped
    action = 2.0 * (obs["desired_goal"] - u.low) / (u.high - u.low) - 1.0
    for k in range(40):
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        if terminated:
            break
    assert terminated and info["is_success"]
    assert reward == pytest.approx(-info["reach_error_m"])
    assert info["tracking_error_rad"] < 0.01
    assert set(info["qp_status"]) == {"optimal"}


def test_compute_reward_is_vectorized_and_matches_step(env):
    obs, _ = env.reset(seed=1)
    obs, reward, *_ , info = env.step(np.zeros(3, dtype=np.float32))
    u = env.unwrapped
    assert u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == pytest.approx(reward)
    batch_a = np.stack([obs["achieved_goal"], obs["desired_goal"]])
    batch_d = np.stack([obs["desired_goal"], obs["desired_goal"]])
    np.testing.assert_allclose(u.compute_reward(batch_a, batch_d, [info, info]), [reward, 0.0])
    sparse = gym.make("TaskStack/Reach-v0", reward_type="sparse").unwrapped
    try:
        np.testing.assert_array_equal(sparse.compute_reward(batch_a, batch_d, None), [-1.0, 0.0])
    finally:
        sparse.close()


def test_bad_actions_raise_and_out_of_range_actions_are_clipped(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4, dtype=np.float32))
    env.step(np.array([5.0, -5.0, 5.0], dtype=np.float32))
    u = env.unwrapped
    np.testing.assert_allclose(u.reach.reference[0][0], [u.high[0], u.low[1], u.high[2]])


def test_dt_is_the_simulated_time_of_one_env_step(env):
    assert env.unwrapped.dt == pytest.approx(0.1)


def test_rgb_array_render_is_headless(env):
    e = gym.make("TaskStack/Reach-v0", render_mode="rgb_array")
    try:
        e.reset(seed=0)
        frame = e.render()
        assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    finally:
        e.close()
        e.close()


def test_make_with_the_module_prefix_imports_envs_itself():
    """gym.make("envs:TaskStack/Reach-v0") works in a fresh interpreter that never imported envs."""
    import subprocess
    import sys

    code = ("import gymnasium as gym; e = gym.make('envs:TaskStack/Reach-v0'); "
            "assert e.spec.max_episode_steps == 50; e.close(); print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_episodes_truncate_at_the_time_limit():
    e = gym.make("TaskStack/Reach-v0", max_episode_steps=3)
    try:
        e.reset(seed=0)
        flags = [e.step(np.zeros(3, dtype=np.float32))[3] for _ in range(3)]
    finally:
        e.close()
    assert flags == [False, False, True]


def test_a_thousand_random_steps_stay_finite_and_optimal():
    """1000 random actions (episodes reset on termination/truncation): no error, no NaN, every QP optimal."""
    e = gym.make("TaskStack/Reach-v0")
    try:
        e.reset(seed=3)
        e.action_space.seed(3)
        for _ in range(1000):
            obs, reward, terminated, truncated, info = e.step(e.action_space.sample())
            assert all(np.all(np.isfinite(x)) for x in obs.values()) and np.isfinite(reward)
            assert info["qp_status"] == ["optimal"]
            if terminated or truncated:
                e.reset()
    finally:
        e.close()


def test_make_close_cycles_leave_no_pybullet_connection_open():
    clients = []
    for _ in range(200):
        e = gym.make("TaskStack/Reach-v0")
        clients.append(e.unwrapped.world.client)
        e.close()
    assert not any(pybullet.isConnected(c) for c in set(clients))


def test_sync_vector_env_with_two_envs():
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("TaskStack/Reach-v0") for _ in range(2)])
    try:
        obs, _ = vec.reset(seed=[0, 1])
        assert obs["desired_goal"].shape == (2, 3)
        assert not np.allclose(obs["desired_goal"][0], obs["desired_goal"][1])
        obs, reward, *_ = vec.step(np.zeros((2, 3), dtype=np.float32))
        assert reward.shape == (2,) and np.all(np.isfinite(reward))
    finally:
        vec.close()


def _make_reach():
    import envs  # noqa: F401  (registers the ids in the worker process)

    return gym.make("TaskStack/Reach-v0")


def test_async_vector_env_with_two_envs():
    vec = gym.vector.AsyncVectorEnv([_make_reach, _make_reach])
    try:
        obs, _ = vec.reset(seed=[0, 1])
        obs, reward, terminated, truncated, info = vec.step(np.zeros((2, 3), dtype=np.float32))
        assert obs["observation"].shape[0] == 2 and np.all(np.isfinite(reward))
    finally:
        vec.close()
