"""Bad input to the environments raises at the call that takes it, naming the bad value and what is valid.

After ``close()``: ``reset``, ``step`` and ``render`` raise gymnasium's ``ClosedEnvironmentError``
(wrapped or not) instead of PyBullet's "Not connected to physics server"; ``close`` stays
idempotent. Bad keyword arguments of ``gym.make`` raise there (not at the first step), complex,
bool or string actions raise ``TypeError`` instead of losing their imaginary part, and the
unwrapped env refuses ``step`` before ``reset``.
"""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")
from taskstack import envs  # noqa: E402, F401  (registers the ids)
import taskstack as ts  # noqa: E402

ID = "TaskStack/Reach-v0"


@pytest.mark.parametrize("unwrapped", [False, True], ids=["wrapped", "unwrapped"])
@pytest.mark.parametrize("call", ["step", "reset", "render"])
def test_calls_after_close_raise_a_clear_error(call, unwrapped):
    env = gym.make(ID)  # render() checks for a closed env before its render mode
    env.reset(seed=0)
    target = env.unwrapped if unwrapped else env
    env.close()
    args = {"step": (np.zeros(3, dtype=np.float32),), "reset": (), "render": ()}[call]
    with pytest.raises(gym.error.ClosedEnvironmentError, match=rf"{call}\(\) on a closed TaskStack env"):
        getattr(target, call)(*args)
    env.close()  # still idempotent
    target.close()


def test_a_closed_world_says_so():
    from taskstack.envs.world import PyBulletWorld

    world = PyBulletWorld(ts.load_robot("panda"))
    world.close()
    for call in (world.measured_state, world.step, lambda: world.floor_distance(0.1)):
        with pytest.raises(RuntimeError, match="PyBulletWorld is closed"):
            call()
    world.close()


@pytest.mark.parametrize("size, error", [((0, 0), ValueError), ((320, -1), ValueError), ((320.5, 240), TypeError),
                                         ((True, 240), TypeError), ("320x240", TypeError), ((320,), TypeError)])
def test_render_size_is_checked_at_make(size, error):
    with pytest.raises(error, match=re.escape("render_size must be")):
        gym.make(ID, render_mode="rgb_array", render_size=size)


def test_a_valid_render_size_gives_frames_of_that_size():
    env = gym.make(ID, render_mode="rgb_array", render_size=(64, 48))
    try:
        env.reset(seed=0)
        assert env.render().shape == (48, 64, 3)
    finally:
        env.close()


@pytest.mark.parametrize("action", [np.array([0.1 + 0.5j, 0.0, 0.0]), np.array([True, False, True]),
                                    np.array([0.1, None, 0.0], dtype=object), ["a", "b", "c"]],
                         ids=["complex", "bool", "object", "str"])
def test_actions_that_are_not_real_numbers_raise_type_error(action):
    env = gym.make(ID)
    try:
        env.reset(seed=0)
        with pytest.raises(TypeError, match="action must hold real numbers"):
            env.unwrapped.step(action)
    finally:
        env.close()


def test_the_unwrapped_env_refuses_step_before_reset():
    env = gym.make(ID)
    try:
        with pytest.raises(gym.error.ResetNeeded, match=r"reset\(\) before step\(\)"):
            env.unwrapped.step(np.zeros(3, dtype=np.float32))
        env.reset(seed=0)
        env.unwrapped.step(np.zeros(3, dtype=np.float32))  # then it steps
    finally:
        env.close()


def test_an_unknown_solver_is_reported_at_make_with_the_valid_names():
    with pytest.raises(ts.UnknownSolverError, match="nope") as info:
        gym.make(ID, solver="nope")
    for name in ts.available_solvers():
        assert name in str(info.value)
    with pytest.raises(TypeError, match="solver"):
        gym.make(ID, solver=3)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"physics_dt": "0.005"}, TypeError, "physics_dt must be a real number"),
    ({"distance_threshold": True}, TypeError, "distance_threshold must be a real number"),
    ({"gaze_threshold_deg": -1.0}, ValueError, "gaze_threshold_deg must be finite and > 0"),
    ({"blend_time": float("nan")}, ValueError, "blend_time must be finite and >= 0"),
    ({"control_steps": True}, TypeError, "control_steps must be a positive integer"),
    ({"control_steps": 2.5}, ValueError, "control_steps must be a positive integer"),
    ({"control_dt": 0.0123}, ValueError, "must be a multiple of physics_dt"),
])
def test_bad_numbers_raise_at_make_naming_the_argument(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make(ID, **kwargs)


def test_reset_rejects_options_it_would_ignore():
    env = gym.make(ID)
    try:
        with pytest.raises(ValueError, match="takes no options"):
            env.reset(seed=0, options={"goal": [0.5, 0.0, 0.3]})
        env.reset(seed=0, options={})  # nothing to ignore
    finally:
        env.close()
