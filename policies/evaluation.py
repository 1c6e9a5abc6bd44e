"""Seeded evaluation of any high-level policy on the TaskStack environments.

:func:`evaluate_policy` runs ``n_episodes`` episodes, episode ``i`` from
``env.reset(seed=seed + i)``, so every policy evaluated with the same
``seed`` meets the same scenes (goals, inspection points, panels) and the
numbers are comparable across policies. A *policy* is anything with the
Stable-Baselines3 ``predict(obs, state, episode_start, deterministic) ->
(action, state)`` signature on one (unbatched) Dict observation: SB3 models
(``MultiInputPolicy``), :class:`taskstack.policies.scripted.ScriptedPolicy` and
:class:`RandomPolicy`. A ``reset()`` method, if the policy has one, is
called at every episode start.

The summary is a JSON-safe dict (plain floats/ints/bools/lists, ``None``
instead of NaN); see :func:`evaluate_policy` for its keys.

This module needs neither torch nor Stable-Baselines3.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from taskstack.envs.scenes import ENV_ROBOTS

#: Namespace of the registered ids; :func:`resolve_env_id` prefixes short ids with it.
NAMESPACE = "TaskStack"


def resolve_env_id(env_id: str) -> str:
    """Full registered id of ``env_id``: ``"ReachGazeAvoid-v0"`` → ``"TaskStack/ReachGazeAvoid-v0"``.

    Ids that already contain a ``/`` (or a ``:`` module prefix) are returned unchanged.
    """
    env_id = str(env_id)
    if "/" in env_id or ":" in env_id:
        return env_id
    return f"{NAMESPACE}/{env_id}"


#: ``gym.make`` keyword arguments the train/evaluate CLIs expose: (option, env keyword, choices, help).
ENV_OPTIONS = (
    ("--robot", "robot", ENV_ROBOTS, "env robot (the robots with a setup record, taskstack.robots.KNOWN_ROBOTS)"),
    ("--action-mode", "action_mode", ("references", "joint"), "env action mode"),
    ("--reward-type", "reward_type", ("dense", "sparse"), "env reward"),
    ("--stack-mode", "mode", ("strict", "soft"), "env task-stack mode ('mode')"),
    ("--reference", "reference", ("workspace", "goal_offset"),
     "env 'reference': how the references action's first 3 entries place the reach reference"),
)


def add_env_arguments(parser, default_note: str = "the env default") -> None:
    """Add the :data:`ENV_OPTIONS` (all default ``None``: ``default_note``) and ``--env-kwargs
    KEY=VALUE ...`` (any other ``gym.make`` keyword, values as Python literals) to an argparse parser."""
    for option, _, choices, text in ENV_OPTIONS:
        parser.add_argument(option, choices=list(choices), default=None, help=f"{text} (None: {default_note})")
    parser.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE", default=None,
                        help="other gym.make keyword arguments, values as Python literals, e.g. blend_time=0.2 "
                             "fade_radius=0.0 (the residual ids)")


def parse_env_kwargs(items) -> dict:
    """``["blend_time=0.2", "robot='ur5'"]`` → ``{"blend_time": 0.2, "robot": "ur5"}``.

    Values are Python literals (``ast.literal_eval``); a value that is not one is kept as a
    string (``robot=ur5``). Raises ``ValueError`` on an item without ``=`` or a bad key.
    """
    import ast

    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--env-kwargs expects KEY=VALUE with KEY a Python name, got {item!r}")
        try:
            out[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[key] = text
    return out


def env_kwargs_from_args(args) -> dict:
    """The ``gym.make`` keyword arguments set on the command line: ``--env-kwargs`` first, then the
    :data:`ENV_OPTIONS` (options left at ``None`` are omitted)."""
    out = parse_env_kwargs(getattr(args, "env_kwargs", None))
    for option, key, _, _ in ENV_OPTIONS:
        value = getattr(args, option[2:].replace("-", "_"))
        if value is not None:
            out[key] = value
    return out


def make_env(env_id: str, env_kwargs: dict | None = None) -> gym.Env:
    """``gym.make`` of a (short or full) TaskStack id after ``import taskstack.envs`` (which registers the ids)."""
    import taskstack.envs  # noqa: F401  (registers the TaskStack/* ids)

    return gym.make(resolve_env_id(env_id), **dict(env_kwargs or {}))


class RandomPolicy:
    """Uniformly random actions from the env's action space, with its own seeded generator.

    The lower bound of what a policy should achieve; reproducible (the generator is
    re-seeded by :meth:`reset_rng`, not by the per-episode :meth:`reset`).

    Args:
        env: The environment (wrapped or not) whose ``action_space`` (a bounded ``Box``) is sampled.
        seed: Seed of the generator.
    """

    def __init__(self, env: gym.Env, seed: int | None = 0):
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or not (np.all(np.isfinite(space.low))
                                                          and np.all(np.isfinite(space.high))):
            raise ValueError(f"RandomPolicy needs a bounded Box action space, got {space}")
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)
        self.dtype = space.dtype
        self.seed = seed
        self.reset_rng()

    def reset_rng(self) -> None:
        """Restart the generator from :attr:`seed`."""
        self.rng = np.random.default_rng(self.seed)

    def reset(self) -> None:
        """Episode start: nothing to reset (the generator runs on)."""

    def __call__(self, obs) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(self.dtype)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style ``predict``; ``deterministic`` is ignored (the policy is random by definition)."""
        return self(obs), state


def _float(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _stat(values, fn) -> float | None:
    return _float(fn(values)) if len(values) else None


def _step_dt(env: gym.Env) -> float:
    """Simulated time (s) of one step of ``env``: its unwrapped env's ``dt`` (a TaskStack env's).

    Raises:
        ValueError: an env whose unwrapped env has no ``dt``.
    """
    dt = getattr(env.unwrapped, "dt", None)
    if dt is None:
        raise ValueError(f"{env.unwrapped!r} has no step period dt (s): not a TaskStack env")
    return float(dt)


def _render_frame(env: gym.Env) -> np.ndarray:
    """The (H, W, 3) uint8 frame of ``env.render()`` in the ``rgb_array`` render mode.

    Raises:
        RuntimeError: ``render()`` returned something else (``None``, a list of frames).
    """
    frame = env.render()
    if not isinstance(frame, np.ndarray):
        raise RuntimeError(f"{env.unwrapped!r}.render() in the rgb_array mode returned {type(frame).__name__}, "
                           f"not an image array")
    return frame


def run_episode(policy, env: gym.Env, seed: int, deterministic: bool = True, on_reset=None):
    """Yield ``(reward, info)`` after every step of one episode of ``policy`` from ``env.reset(seed=seed)``.

    The one episode loop of :func:`evaluate_policy` and :func:`record_episode`: resets the policy
    (if it has ``reset``), calls its SB3-style ``predict`` with ``episode_start`` on the first step,
    and stops after the step that terminates or truncates. ``on_reset()`` runs right after the reset.
    """
    obs, _ = env.reset(seed=int(seed))
    if hasattr(policy, "reset"):
        policy.reset()
    if on_reset is not None:
        on_reset()
    state, first, done = None, True, False
    while not done:
        action, state = policy.predict(obs, state=state, episode_start=np.array([first]), deterministic=deterministic)
        obs, reward, terminated, truncated, info = env.step(action)
        first, done = False, terminated or truncated
        yield float(reward), info


def record_episode(policy, env: gym.Env, seed: int, deterministic: bool = True) -> tuple[list[np.ndarray], dict]:
    """Run one seeded episode of ``policy`` and keep every frame (for a GIF or a video).

    Args:
        policy: As in :func:`evaluate_policy` (SB3-style ``predict``).
        env: An env made with ``render_mode="rgb_array"`` (not closed here).
        seed: ``env.reset(seed=seed)``; the same seed gives the scene :func:`evaluate_policy` meets as
            its episode ``seed − SEED``.
        deterministic: Passed to ``predict``.

    Returns:
        ``(frames, info)``: the (H, W, 3) uint8 frames (the reset frame, then one per env step, i.e.
        one per ``env.unwrapped.dt`` of simulated time) and the last step's ``info``.

    Raises:
        ValueError: an env without ``render_mode="rgb_array"``.
        RuntimeError: its ``render()`` returned no image array.
    """
    if env.render_mode != "rgb_array":
        raise ValueError(f"record_episode needs an env made with render_mode='rgb_array', not {env.render_mode!r}")
    frames: list[np.ndarray] = []
    info: dict = {}

    def grab() -> None:  # the reset frame, then one per step
        frames.append(_render_frame(env))

    for _, step_info in run_episode(policy, env, seed, deterministic, on_reset=grab):
        grab()
        info = step_info
    return frames, info


def evaluate_baselines(env_id: str, n_episodes: int, seed: int, reward_type: str = "dense",
                       progress: bool = False) -> list[dict[str, Any]]:
    """The reference rows of every results table, on the scenes ``seed … seed + n_episodes − 1``.

    :class:`RandomPolicy` (generator seed 0) in both action modes (``references`` and ``joint``)
    and :class:`taskstack.policies.scripted.ScriptedPolicy` (references mode), each an
    :func:`evaluate_policy` summary on ``env_id`` with ``reward_type``, plus ``name``
    (``"random (references)"``, ``"random (joint)"``, ``"scripted"``), ``policy``, ``action_mode``
    and ``train_steps`` (0).
    """
    from .scripted import ScriptedPolicy

    rows = []
    for name, policy_name, mode in (("random (references)", "random", "references"),
                                    ("random (joint)", "random", "joint"),
                                    ("scripted", "scripted", "references")):
        kwargs = {"action_mode": mode, "reward_type": reward_type}
        env = make_env(env_id, kwargs)
        try:
            policy = RandomPolicy(env, seed=0) if policy_name == "random" else ScriptedPolicy(env)
            summary = evaluate_policy(policy, env_id, n_episodes, seed, kwargs, env=env, progress=progress)
        finally:
            env.close()
        rows.append(dict(summary, name=name, policy=policy_name, action_mode=mode, train_steps=0))
    return rows


def evaluate_policy(policy, env_id: str, n_episodes: int = 50, seed: int = 1000, env_kwargs: dict | None = None,
                    deterministic: bool = True, progress: bool = False, env: gym.Env | None = None) -> dict[str, Any]:
    """Run ``n_episodes`` seeded episodes of ``policy`` and summarize them.

    Args:
        policy: An object with SB3-style ``predict(obs, state, episode_start, deterministic)``
            on a single Dict observation (an SB3 model, ``ScriptedPolicy``, :class:`RandomPolicy`).
        env_id: Registered id, short (``"ReachGazeAvoid-v0"``) or full (``"TaskStack/ReachGazeAvoid-v0"``).
        n_episodes: Number of episodes (>= 1).
        seed: Episode ``i`` starts from ``env.reset(seed=seed + i)``.
        env_kwargs: Keyword arguments of ``gym.make`` (``action_mode``, ``reward_type``, ``mode``, ...).
        deterministic: Passed to ``predict`` (SB3 models: the mean action).
        progress: Show a tqdm bar over the episodes.
        env: Use this environment (not closed) instead of making one from ``env_id``/``env_kwargs``;
            it must have the registered time limit (``gym.make`` adds it).

    Returns:
        A JSON-safe dict: ``env_id``, ``env_kwargs``, ``n_episodes``, ``seed``, ``deterministic``,
        ``success_rate``, ``mean_return``, ``std_return``, ``collisions`` (episodes with a collision),
        ``collision_rate``, ``mean_time_to_success_s`` / ``median_time_to_success_s`` (simulated time
        to success, steps × ``env.unwrapped.dt``, over the successful episodes; ``None`` if there are
        none), ``mean_episode_steps``, ``mean_final_reach_error_m``, ``wall_time_s``, and per-episode
        lists ``episode_success``, ``episode_return``, ``episode_steps``, ``episode_collision``,
        ``episode_seed``.
    """
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    env_id = resolve_env_id(env_id)
    own_env = env is None
    if env is None:
        env = make_env(env_id, env_kwargs)
    dt = _step_dt(env)
    successes, returns, steps, collisions, final_errors, seeds = [], [], [], [], [], []
    t0 = time.perf_counter()
    episodes = range(int(n_episodes))
    if progress:
        from tqdm.auto import tqdm

        episodes = tqdm(episodes, desc=f"evaluate {env_id}", unit="ep")
    try:
        for i in episodes:
            ep_seed = int(seed) + i
            ret, n, collided, info = 0.0, 0, False, {}
            for reward, info in run_episode(policy, env, ep_seed, deterministic):
                ret += reward
                n += 1
                collided = collided or bool(info.get("collision", False))
            successes.append(bool(info.get("is_success", False)))
            returns.append(ret)
            steps.append(n)
            collisions.append(collided)
            final_errors.append(float(info.get("reach_error_m", math.nan)))
            seeds.append(ep_seed)
    finally:
        if own_env:
            env.close()
    success_times = [s * dt for s, ok in zip(steps, successes) if ok]
    n_coll = int(sum(collisions))
    return {
        "env_id": env_id,
        "env_kwargs": dict(env_kwargs or {}),
        "n_episodes": int(n_episodes),
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "success_rate": float(np.mean(successes)),
        "mean_return": _float(np.mean(returns)),
        "std_return": _float(np.std(returns)),
        "collisions": n_coll,
        "collision_rate": n_coll / int(n_episodes),
        "mean_time_to_success_s": _stat(success_times, np.mean),
        "median_time_to_success_s": _stat(success_times, np.median),
        "mean_episode_steps": float(np.mean(steps)),
        "mean_final_reach_error_m": _stat([e for e in final_errors if math.isfinite(e)], np.mean),
        "step_dt_s": dt,
        "wall_time_s": time.perf_counter() - t0,
        "episode_success": successes,
        "episode_return": [_float(r) for r in returns],
        "episode_steps": steps,
        "episode_collision": collisions,
        "episode_seed": seeds,
    }
