"""The residual high-level policy's env: the scripted action plus a bounded, learned correction."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")
from taskstack.policies import residual  # noqa: E402  (registers the TaskStackResidual ids)
from taskstack.policies.scripted import ScriptedPolicy  # noqa: E402

ID = "TaskStackResidual/ReachGazeAvoid-v0"


def _wrapper(env) -> residual.ResidualScriptedEnv:
    """The ResidualScriptedEnv inside what ``gym.make`` returns (under TimeLimit and OrderEnforcing)."""
    while not isinstance(env, residual.ResidualScriptedEnv):
        env = env.env
    return env


def test_zero_correction_is_the_scripted_policy():
    """With a zero agent action every executed action equals the scripted policy's, step for step."""
    env = gym.make(ID)
    base = gym.make("TaskStack/ReachGazeAvoid-v0")
    scripted = ScriptedPolicy(base)
    try:
        for seed in range(2):
            obs, _ = env.reset(seed=seed)
            obs_b, _ = base.reset(seed=seed)
            scripted.reset()
            n = obs_b["observation"].size
            for _ in range(50):
                obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
                obs_b, reward_b, terminated_b, truncated_b, info_b = base.step(scripted(obs_b))
                np.testing.assert_array_equal(obs["observation"][:n], obs_b["observation"])
                assert reward == reward_b and terminated == terminated_b
                if terminated or truncated:
                    break
            assert info["is_success"]
    finally:
        env.close()
        base.close()


def test_the_agent_observes_the_scripted_action_and_leg():
    """``observation`` = env observation, then the scripted action for it, then the leg one-hot."""
    env = gym.make(ID)
    base = gym.make("TaskStack/ReachGazeAvoid-v0")
    scripted = ScriptedPolicy(base)
    try:
        assert env.observation_space["observation"].shape[0] == (
            base.observation_space["observation"].shape[0] + env.action_space.shape[0] + len(ScriptedPolicy.MODES) + 1)
        obs, _ = env.reset(seed=3)
        obs_b, _ = base.reset(seed=3)
        scripted.reset()
        n, m = obs_b["observation"].size, env.action_space.shape[0]
        legs = set()
        for _ in range(50):
            expected = scripted(obs_b)
            np.testing.assert_allclose(obs["observation"][n:n + m], expected, atol=1e-6)
            leg = obs["observation"][n + m:-1]
            distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
            assert obs["observation"][-1] == pytest.approx(min(1.0, distance / residual.FADE_RADIUS), abs=1e-6)
            assert leg.sum() == 1.0 and ScriptedPolicy.MODES[int(np.argmax(leg))] == scripted.mode
            legs.add(scripted.mode)
            assert env.observation_space.contains(obs)
            obs, _, terminated, truncated, _ = env.step(np.zeros(m, np.float32))
            obs_b, _, done_b, trunc_b, _ = base.step(expected)
            if terminated or truncated:
                break
        assert len(legs) >= 2  # seed 3 goes over the panel: the observed leg changed on the way
    finally:
        env.close()
        base.close()
    plain = gym.make(ID, observe_base=False)
    try:
        assert plain.observation_space == base.observation_space
    finally:
        plain.close()


def test_the_correction_is_scaled_and_can_overrule_the_phase():
    env = gym.make(ID)
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        action = np.zeros(env.action_space.shape, np.float32)
        action[6:] = [-1.0, -1.0, 1.0]  # scripted scores are +1/-1/-1: a correction of ±2 flips them
        obs, *_ , info = env.step(action)
        assert info["phase"] == u.phases[2]
        wrapper = _wrapper(env)
        np.testing.assert_allclose(wrapper.scale[:6], [0.3] * 3 + [0.5] * 3)
    finally:
        env.close()


def test_bad_corrections_raise_and_the_joint_mode_is_refused():
    env = gym.make(ID)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="finite"):
            env.step(np.full(env.action_space.shape, np.nan, np.float32))
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(3, np.float32))
    finally:
        env.close()
    with pytest.raises(ValueError, match="references"):
        gym.make(ID, action_mode="joint")


def test_the_correction_fades_to_zero_at_the_goal():
    """Executed action = scripted + min(1, d / r_fade) · scale · correction, d the hand–goal distance."""
    env = gym.make(ID)
    try:
        wrapper = _wrapper(env)
        executed = []
        inner_step = wrapper.env.step

        def record(action):
            executed.append(np.array(action, dtype=float))
            return inner_step(action)

        wrapper.env.step = record
        obs, _ = env.reset(seed=0)
        correction = np.full(env.action_space.shape, 0.5, np.float32)
        fades = []
        for _ in range(50):
            base, fade = wrapper._base.copy(), wrapper._fade
            distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
            assert fade == pytest.approx(min(1.0, distance / residual.FADE_RADIUS))
            obs, _, terminated, truncated, _ = env.step(correction)
            np.testing.assert_allclose(executed[-1], np.clip(base + fade * wrapper.scale * correction, -1, 1),
                                       atol=1e-6)
            fades.append(fade)
            if terminated or truncated:
                break
        assert max(fades) == 1.0 and min(fades) < 0.5  # far from the goal: full scale; near it: faded
    finally:
        env.close()
    with pytest.raises(ValueError, match="fade_radius"):
        gym.make(ID, fade_radius=-0.1)


def test_residual_env_passes_both_env_checkers():
    """Gymnasium's and SB3's checkers accept the wrapper (its observation space grew by the scripted action)."""
    import warnings

    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(ID)
    try:
        wrapper = _wrapper(env)
        with warnings.catch_warnings():
            warnings.simplefilter("error", category=UserWarning)  # the checkers' complaints fail the test,
            # except Gymnasium's notice that this is a wrapper (it is one by design)
            warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
            check_env(wrapper, skip_render_check=True)
            sb3_check_env(wrapper, warn=True, skip_render_check=True)
    finally:
        env.close()
