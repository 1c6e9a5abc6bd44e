"""Stable-Baselines3 agents (PPO, SAC + HER) for the TaskStack environments: build, train, load.

The agents play the high-level policy: in the default ``action_mode="references"``
they pick reach/gaze references and priority-phase switch scores every 0.1 s and the
task-stack QP does the reaching; with ``action_mode="joint"`` they command joint
target increments directly (the RL baseline without the stack).

* :func:`make_vec_env` — a ``DummyVecEnv`` or ``SubprocVecEnv`` of ``Monitor``-wrapped envs
  (success logged through ``info_keywords=("is_success",)``), seeded ``seed + rank``;
* :func:`build_model` — PPO or SAC (+ ``HerReplayBuffer``) with :data:`PPO_DEFAULTS` /
  :data:`SAC_DEFAULTS` and overrides;
* :func:`train` — the whole run into one folder: ``final_model.zip``, ``best_model.zip``
  and ``evaluations.npz`` (``EvalCallback`` on a separately seeded eval env),
  ``checkpoints/``, ``monitor/``, ``progress.csv`` + TensorBoard events, ``config.json``;
  (``on_evaluation`` hands each periodic evaluation, an :class:`EvaluationPoint`, to a caller:
  ``taskstack.policies.sweep`` reports it to Ray Tune);
* :func:`load_model` — reads the algorithm from that ``config.json`` (or tries PPO, then SAC);
* :func:`evaluate_run` — a run folder's model on seeded scenes (with its own env kwargs), and
  :func:`learning_curve` — its periodic evaluations: what ``scripts/report_results.py`` and
  ``taskstack.policies.sweep`` both use.

Observations are the envs' ``Dict(observation, achieved_goal, desired_goal)``; both agents
use ``MultiInputPolicy`` on it (no ``VecNormalize``: the quantities are O(1) in SI units —
metres, radians, rad/s — and an unnormalized model is self-contained in its zip, so
:mod:`taskstack.policies.evaluation` can run it without extra statistics files).

Torch runs on one thread by default (``torch_threads=1``): these are small MLPs, and on a
2-core machine a second torch thread only competes with the PyBullet/QP workers.

Example::

    from taskstack.policies.sb3 import train, load_model
    path = train("sac", "TaskStack/ReachGazeAvoid-v0", 200_000, n_envs=2, seed=0, out_dir="runs/sac_rga")
    model = load_model(path)
"""

from __future__ import annotations

import copy
import json
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
from stable_baselines3 import PPO, SAC, HerReplayBuffer
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from .evaluation import evaluate_policy, make_env, resolve_env_id

ALGOS = ("ppo", "sac")

# --------------------------------------------------------------------------------------------------
# Default hyperparameters (documented; every key can be overridden through train(..., **overrides)).
# --------------------------------------------------------------------------------------------------

#: Transitions per PPO update, summed over the parallel envs: ``n_steps = PPO_ROLLOUT // n_envs``
#: unless ``n_steps`` is overridden (so the update is the same for any ``n_envs``).
PPO_ROLLOUT = 2048

#: PPO defaults (SB3 argument names).
PPO_DEFAULTS: dict[str, Any] = dict(
    policy="MultiInputPolicy",
    # 2048 transitions = ~40–70 episodes of <= 50 steps per update: enough episodes per batch
    # for a low-variance advantage estimate in a task whose episodes end early on success.
    n_steps=PPO_ROLLOUT,
    # 64-sample minibatches × 10 epochs: SB3's/the PPO paper's MuJoCo setting (32 minibatches per epoch).
    batch_size=64,
    n_epochs=10,
    learning_rate=3e-4,
    # Horizon ~1/(1-γ) = 50 steps = one episode (5 s); 0.99 would mostly add variance here.
    gamma=0.98,
    gae_lambda=0.95,
    clip_range=0.2,
    # No entropy bonus: the state-independent Gaussian log-std already explores, and with a dense
    # distance reward an entropy term mainly keeps the references jittering around the goal.
    ent_coef=0.0,
    vf_coef=0.5,
    max_grad_norm=0.5,
    # Separate 256-256 actor and critic (tanh, SB3's PPO default activation): the optimal
    # reference is a smooth function of the goal and the obstacle, and the critic also has to
    # read the collision penalty off the panel geometry.
    policy_kwargs=dict(net_arch=dict(pi=[256, 256], vf=[256, 256])),
)

#: HER settings of SAC (Andrychowicz et al. 2017): 4 relabelled goals per real one, drawn from
#: the future of the same episode.
HER_KWARGS: dict[str, Any] = dict(n_sampled_goal=4, goal_selection_strategy="future")

#: SAC defaults (SB3 argument names); ``replay_buffer_class`` is filled in by :func:`sac_defaults`.
SAC_DEFAULTS: dict[str, Any] = dict(
    policy="MultiInputPolicy",
    # Fetch/panda-gym HER settings (RL Zoo's FetchReach, the HER paper): lr 1e-3, batch 256,
    # γ 0.95 (a short 50-step horizon, relabelled goals are reached quickly), Polyak τ 0.05.
    learning_rate=1e-3,
    batch_size=256,
    gamma=0.95,
    tau=0.05,
    ent_coef="auto",
    # 1000 random transitions (~20+ episodes) before the first gradient step, so that HER has
    # whole episodes to relabel from.
    learning_starts=1000,
    # Holds a 2e5-step run entirely; train() caps it at total_timesteps (no point in more).
    # Obs are float64: 3e5 × 2 × 46 × 8 B ≈ 0.2 GB at most for ReachGazeAvoid.
    buffer_size=300_000,
    # One gradient step per two collected transitions (update-to-data ratio 0.5). Cost measured
    # on one torch thread here, batch 256 with HER sampling: 7.9 ms per update for 128-128 nets,
    # 14 ms for 256-256, against ~3.3 ms per env step; at ratio 1 with 256-256, 2e5 steps took
    # about 1 h, at these settings about 25 min.
    train_freq=2,
    gradient_steps=1,
    # 128-128: the policy maps ~40 O(1) inputs to a via point and a few scores; wider nets cost
    # 1.8x per update (above) for a smooth, low-dimensional function.
    policy_kwargs=dict(net_arch=[128, 128]),
)


def sac_defaults() -> dict[str, Any]:
    """A copy of :data:`SAC_DEFAULTS` with ``replay_buffer_class=HerReplayBuffer`` and :data:`HER_KWARGS`."""
    params = copy.deepcopy(SAC_DEFAULTS)
    params["replay_buffer_class"] = HerReplayBuffer
    params["replay_buffer_kwargs"] = copy.deepcopy(HER_KWARGS)
    return params


def default_hyperparams(algo: str) -> dict[str, Any]:
    """A fresh copy of the defaults of ``algo`` (``"ppo"`` or ``"sac"``)."""
    algo = _check_algo(algo)
    return copy.deepcopy(PPO_DEFAULTS) if algo == "ppo" else sac_defaults()


def _check_algo(algo: str) -> str:
    algo = str(algo).lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; valid: {', '.join(map(repr, ALGOS))}")
    return algo


def _algo_class(algo: str):
    return {"ppo": PPO, "sac": SAC}[_check_algo(algo)]


def set_torch_threads(n: int | None = 1) -> None:
    """``torch.set_num_threads(n)`` (``None`` or <= 0 leaves torch's default)."""
    if n is not None and n > 0:
        import torch

        torch.set_num_threads(int(n))


# --------------------------------------------------------------------------------------------------
# Environments
# --------------------------------------------------------------------------------------------------

class EnvFactory:
    """Picklable env constructor for (Subproc)VecEnv workers.

    ``import taskstack.envs`` runs inside the worker before ``gym.make``, so the ``TaskStack/*`` ids are
    registered in ``forkserver``/``spawn`` processes too. The env is wrapped in a
    ``Monitor`` (episode return/length and ``is_success`` at episode end; a CSV in
    ``monitor_dir`` if given) and its action space seeded ``seed + rank``.
    """

    def __init__(self, env_id: str, env_kwargs: dict | None = None, rank: int = 0, seed: int | None = None,
                 monitor_dir: str | None = None):
        self.env_id = resolve_env_id(env_id)
        self.env_kwargs = dict(env_kwargs or {})
        self.rank = int(rank)
        self.seed = seed
        self.monitor_dir = None if monitor_dir is None else str(monitor_dir)

    def __call__(self) -> gym.Env:
        import taskstack.envs  # noqa: F401  (registers the ids in this process)

        env = gym.make(self.env_id, **self.env_kwargs)
        filename = None
        if self.monitor_dir is not None:
            os.makedirs(self.monitor_dir, exist_ok=True)
            filename = os.path.join(self.monitor_dir, str(self.rank))
        env = Monitor(env, filename=filename, info_keywords=("is_success",))
        if self.seed is not None:
            env.action_space.seed(int(self.seed) + self.rank)
        return env


def make_vec_env(env_id: str, n_envs: int = 1, seed: int | None = 0, env_kwargs: dict | None = None,
                 vec: str = "subproc", monitor_dir: str | None = None, start_method: str = "forkserver") -> VecEnv:
    """A VecEnv of ``n_envs`` Monitor-wrapped TaskStack envs; env ``k`` is seeded ``seed + k``.

    Args:
        env_id: Short (``"Reach-v0"``) or full (``"TaskStack/Reach-v0"``) id.
        n_envs: Number of parallel environments (>= 1).
        seed: Seed of the first reset (``VecEnv.seed``) and of the action spaces; ``None``: unseeded.
        env_kwargs: Keyword arguments of ``gym.make``.
        vec: ``"subproc"`` (a ``SubprocVecEnv`` when ``n_envs > 1``, one process per env) or
            ``"dummy"`` (all envs in this process). With ``n_envs == 1`` it is always a ``DummyVecEnv``.
        monitor_dir: Folder of the Monitor CSVs (``<rank>.monitor.csv``), or ``None``.
        start_method: Multiprocessing start method of the workers (``"forkserver"`` or ``"spawn"``;
            not ``"fork"``: PyBullet and torch do not survive a fork reliably).
    """
    if int(n_envs) != n_envs or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    if vec not in ("subproc", "dummy"):
        raise ValueError(f"unknown vec {vec!r}; valid: 'subproc', 'dummy'")
    fns: list[Callable[[], gym.Env]] = [EnvFactory(env_id, env_kwargs, rank=k, seed=seed, monitor_dir=monitor_dir)
                                        for k in range(int(n_envs))]
    venv: VecEnv
    if vec == "subproc" and n_envs > 1:
        venv = SubprocVecEnv(fns, start_method=start_method)
    else:
        venv = DummyVecEnv(fns)
    if seed is not None:
        venv.seed(int(seed))
    return venv


# --------------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------------

def build_model(algo: str, env, seed: int | None = 0, tensorboard_log: str | None = None, verbose: int = 0,
                **overrides):
    """A PPO or SAC model on ``env`` (a VecEnv) with the default hyperparameters updated by ``overrides``.

    ``replay_buffer_class``/``replay_buffer_kwargs`` may be given as classes/dicts or, as in the
    RL Zoo YAML, as strings (``"HerReplayBuffer"``, ``"dict(n_sampled_goal=4)"``);
    ``replay_buffer_class=None`` turns HER off (plain ``DictReplayBuffer``).
    """
    algo = _check_algo(algo)
    params = _resolve_hyperparams(algo, overrides, n_envs=getattr(env, "num_envs", 1))
    cls = _algo_class(algo)
    return cls(env=env, seed=seed, tensorboard_log=tensorboard_log, verbose=verbose, **params)


def _resolve_hyperparams(algo: str, overrides: dict[str, Any], n_envs: int = 1) -> dict[str, Any]:
    params = default_hyperparams(algo)
    if algo == "ppo":
        params["n_steps"] = max(PPO_ROLLOUT // max(int(n_envs), 1), 1)
    for key, value in copy.deepcopy(overrides).items():  # SB3 adds keys to policy_kwargs: not to the caller's dict
        if key == "replay_buffer_class" and isinstance(value, str):
            value = getattr(sb3, value) if hasattr(sb3, value) else getattr(sb3.common.buffers, value)
        elif key in ("replay_buffer_kwargs", "policy_kwargs") and isinstance(value, str):
            value = eval(value, {"dict": dict})  # RL Zoo convention: "dict(net_arch=[256, 256])"
        if key == "replay_buffer_kwargs" and isinstance(value, dict) and isinstance(params.get(key), dict):
            value = {**params[key], **value}
        params[key] = value
    if "replay_buffer_class" in params and "replay_buffer_kwargs" not in overrides:
        rb = params["replay_buffer_class"]
        if not (isinstance(rb, type) and issubclass(rb, HerReplayBuffer)):
            params.pop("replay_buffer_kwargs", None)  # the HER kwargs do not fit another buffer
    if params.get("replay_buffer_class", "absent") is None:
        params.pop("replay_buffer_kwargs", None)
    return params


def _jsonable(obj):
    """Hyperparameters as JSON: classes and callables by qualified name, tuples as lists."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, type) or callable(obj):
        return f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', repr(obj))}"
    return repr(obj)


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("stable_baselines3", "torch", "gymnasium", "numpy", "pybullet", "pinocchio", "taskstack"):
        try:
            if name == "taskstack":
                from importlib.metadata import version

                out[name] = version("taskstack")
            else:
                mod = __import__(name)
                out[name] = str(getattr(mod, "__version__", "unknown"))
        except Exception:  # noqa: BLE001  (a version is informative only)
            out[name] = "unknown"
    return out


class SeededEvalCallback(EvalCallback):
    """``EvalCallback`` that re-seeds its eval env before every evaluation: each evaluation meets
    the same ``n_eval_episodes`` scenes, so ``best_model.zip`` is picked on a fixed set of scenes."""

    def __init__(self, eval_seed: int, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.eval_seed = int(eval_seed)

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.eval_seed)
        return super()._on_step()


class EvaluationPoint(NamedTuple):
    """One periodic evaluation of :func:`train` (the trainer's eval env, not the held-out scenes).

    Attributes:
        timesteps: Environment steps trained so far (summed over the parallel envs).
        success_rate: Fraction of the ``n_eval_episodes`` episodes that succeeded, in [0, 1]
            (``None`` if the env reports no ``is_success``).
        mean_reward: Mean episode return of the evaluation (the training env's reward).
        best_mean_reward: Best ``mean_reward`` so far (the one ``best_model.zip`` was saved at).
    """

    timesteps: int
    success_rate: float | None
    mean_reward: float
    best_mean_reward: float


class _EvaluationHook(BaseCallback):
    """``EvalCallback(callback_after_eval=...)`` child: hands each evaluation to ``fn`` as an
    :class:`EvaluationPoint` (e.g. a Ray Tune ``report``)."""

    def __init__(self, fn: Callable[[EvaluationPoint], None]):
        super().__init__(verbose=0)
        self.fn = fn

    def _on_step(self) -> bool:
        parent = self.parent
        if not isinstance(parent, EvalCallback):
            raise RuntimeError(f"_EvaluationHook runs as the callback_after_eval of an EvalCallback, its parent is "
                               f"{parent!r}")
        successes = parent.evaluations_successes
        rate = float(np.mean(successes[-1])) if successes else None
        self.fn(EvaluationPoint(int(self.num_timesteps), rate, float(parent.last_mean_reward),
                                float(parent.best_mean_reward)))
        return True


def train(algo: str, env_id: str, total_timesteps: int, *, n_envs: int = 1, seed: int = 0,
          out_dir: str | os.PathLike = "runs/run", env_kwargs: dict | None = None, eval_freq: int = 10_000,
          n_eval_episodes: int = 20, eval_seed: int | None = None, checkpoint_freq: int = 50_000,
          progress_bar: bool = True, log_formats: Sequence[str] = ("stdout", "csv", "tensorboard"),
          vec: str = "subproc", torch_threads: int | None = 1, verbose: int = 1,
          on_evaluation: Callable[[EvaluationPoint], None] | None = None, **hyperparams) -> Path:
    """Train PPO or SAC (+HER) on a TaskStack env; everything goes into ``out_dir``.

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        env_id: Short or full registered id.
        total_timesteps: Environment steps (summed over the parallel envs).
        n_envs: Parallel training environments (``SubprocVecEnv`` when > 1 and ``vec="subproc"``).
        seed: Seed of the model (torch, numpy) and of the training envs (``seed + rank``).
        out_dir: Output folder (created).
        env_kwargs: Keyword arguments of ``gym.make`` (``action_mode``, ``reward_type``, ``mode``, ...),
            for the training and the eval env alike.
        eval_freq: Evaluate every ``eval_freq`` environment steps (total over the envs); <= 0: never.
        n_eval_episodes: Episodes per evaluation.
        eval_seed: Seed of the single eval env (default ``seed + 10_000``, disjoint from the training
            envs' seeds and from ``scripts/evaluate.py``'s default 1000…). It is re-seeded before every
            evaluation, so all evaluations of a run (and runs with the same ``eval_seed``) meet the
            same ``n_eval_episodes`` scenes.
        checkpoint_freq: Save ``checkpoints/model_<steps>_steps.zip`` every this many env steps; <= 0: never.
        progress_bar: SB3's tqdm/rich progress bar.
        log_formats: SB3 logger formats (``"stdout"``, ``"csv"``, ``"tensorboard"``, ``"log"``, ``"json"``)
            written to ``out_dir`` (``progress.csv``, ``events.out.tfevents.*``).
        vec: ``"subproc"`` or ``"dummy"`` (see :func:`make_vec_env`).
        torch_threads: ``torch.set_num_threads`` (default 1; ``None`` leaves it).
        verbose: SB3 verbosity of the model and the callbacks.
        on_evaluation: Called with an :class:`EvaluationPoint` after every periodic evaluation
            (``scripts/sweep.py`` reports it to Ray Tune); ``None``: nothing.
        **hyperparams: Overrides of :data:`PPO_DEFAULTS` / :func:`sac_defaults` (SB3 argument names).

    Returns:
        The path of ``out_dir/final_model.zip``.
    """
    algo = _check_algo(algo)
    env_id = resolve_env_id(env_id)
    total_timesteps = int(total_timesteps)
    if total_timesteps < 1:
        raise ValueError(f"total_timesteps must be >= 1, got {total_timesteps}")
    set_torch_threads(torch_threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(env_kwargs or {})
    eval_seed = int(seed) + 10_000 if eval_seed is None else int(eval_seed)

    if algo == "sac" and "buffer_size" not in hyperparams:
        hyperparams["buffer_size"] = min(SAC_DEFAULTS["buffer_size"], max(total_timesteps, 1000))
    params = _resolve_hyperparams(algo, hyperparams, n_envs=n_envs)
    params_json = _jsonable(params)  # before SB3 adds its own keys to policy_kwargs

    t0 = time.time()
    env = make_vec_env(env_id, n_envs, seed, env_kwargs, vec=vec, monitor_dir=str(out / "monitor"))
    eval_env = None
    try:
        model = _algo_class(algo)(env=env, seed=seed, verbose=verbose, **params)
        model.set_logger(configure(str(out), list(log_formats)))
        callbacks: list[BaseCallback] = []
        if eval_freq > 0:
            eval_env = make_vec_env(env_id, 1, eval_seed, env_kwargs, vec="dummy")
            hook = None if on_evaluation is None else _EvaluationHook(on_evaluation)
            callbacks.append(SeededEvalCallback(eval_seed, eval_env, n_eval_episodes=n_eval_episodes,
                                                eval_freq=max(int(eval_freq) // n_envs, 1), callback_after_eval=hook,
                                                best_model_save_path=str(out), log_path=str(out),
                                                deterministic=True, verbose=verbose))
        if checkpoint_freq > 0:
            callbacks.append(CheckpointCallback(save_freq=max(int(checkpoint_freq) // n_envs, 1),
                                                save_path=str(out / "checkpoints"), name_prefix="model",
                                                verbose=verbose))
        config = {
            "algo": algo, "env_id": env_id, "env_kwargs": env_kwargs, "hyperparams": params_json,
            "seed": int(seed), "eval_seed": eval_seed, "n_envs": int(n_envs), "vec": vec,
            "total_timesteps": total_timesteps, "eval_freq": int(eval_freq), "n_eval_episodes": int(n_eval_episodes),
            "checkpoint_freq": int(checkpoint_freq), "torch_threads": torch_threads, "versions": _versions(),
            "status": "running",
        }
        _write_json(out / "config.json", config)
        with warnings.catch_warnings():
            # EvalCallback warns when the training env is a SubprocVecEnv and the eval env a DummyVecEnv:
            # intended here (one eval env in-process), and there is no VecNormalize to keep in sync.
            warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            model.learn(total_timesteps=total_timesteps, callback=CallbackList(callbacks), progress_bar=progress_bar)
        final = out / "final_model.zip"
        model.save(str(final))
        config.update(status="done", wall_time_s=time.time() - t0, num_timesteps=int(model.num_timesteps))
        _write_json(out / "config.json", config)
    finally:
        env.close()
        if eval_env is not None:
            eval_env.close()
    return final


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def read_config(model_path: str | os.PathLike) -> dict | None:
    """The ``config.json`` written by :func:`train` for a model zip (its folder or the parent, for
    ``checkpoints/``), or ``None``."""
    p = Path(model_path)
    for folder in (p.parent, p.parent.parent):
        cfg = folder / "config.json"
        if cfg.is_file():
            try:
                return json.loads(cfg.read_text())
            except (OSError, ValueError):
                return None
    return None


def load_model(path: str | os.PathLike, env=None, algo: str | None = None, device: str = "cpu"):
    """Load a saved PPO/SAC model.

    The algorithm is ``algo``, else the one in the ``config.json`` next to the zip (see
    :func:`read_config`), else PPO is tried, then SAC. A SAC + HER model loaded without
    ``env`` (SB3 needs an env to build a ``HerReplayBuffer``) gets a one-transition
    ``DictReplayBuffer`` instead: fine for ``predict``; pass ``env`` to continue training.
    """
    path = str(path)
    if not os.path.isfile(path) and os.path.isfile(path + ".zip"):
        path += ".zip"
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no model file {path!r}")
    if algo is None:
        cfg = read_config(path)
        algo = cfg.get("algo") if cfg else None
    candidates = [_check_algo(algo)] if algo else list(ALGOS)
    errors = []
    for name in candidates:
        try:
            return _load(name, path, env, device)
        except Exception as exc:  # noqa: BLE001  (try the next algorithm, report all failures)
            errors.append(f"{name}: {type(exc).__name__}: {exc}")
    raise ValueError(f"could not load {path!r} as {' or '.join(candidates)}:\n  " + "\n  ".join(errors))


def _load(algo: str, path: str, env, device: str):
    cls = _algo_class(algo)
    try:
        return cls.load(path, env=env, device=device)
    except AssertionError as exc:
        if env is not None or "HerReplayBuffer" not in str(exc):
            raise
    return cls.load(path, env=None, device=device, custom_objects={
        "replay_buffer_class": DictReplayBuffer, "replay_buffer_kwargs": {}, "buffer_size": 1})


def learning_curve(run_dir: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """(env steps, success rate) of the periodic evaluations of a :func:`train` run, or ``None``.

    Read from ``run_dir/evaluations.npz`` (``EvalCallback``): ``timesteps`` (int, env steps summed
    over the parallel envs) and the per-evaluation success fraction in [0, 1] over its
    ``n_eval_episodes`` episodes. ``None`` without that file or without successes logged.
    """
    path = Path(run_dir) / "evaluations.npz"
    if not path.is_file():
        return None
    data = np.load(path)
    if "successes" not in data.files or not len(data["timesteps"]):
        return None
    return np.asarray(data["timesteps"], dtype=np.int64), np.asarray(data["successes"], dtype=float).mean(axis=1)


def evaluate_run(run_dir: str | os.PathLike, n_episodes: int, seed: int, model_file: str = "best",
                 reward_type: str | None = "dense", progress: bool = False) -> dict[str, Any]:
    """Evaluate the model of a :func:`train` run folder on seeded scenes (:func:`taskstack.policies.evaluation.evaluate_policy`).

    The env id and kwargs come from the run's ``config.json`` (so a joint-mode run is evaluated in
    the joint mode); ``reward_type`` replaces the training reward (``None``: keep it), so that mean
    returns of runs trained on different rewards are comparable (the reward changes neither the
    dynamics nor the success test).

    Args:
        run_dir: Folder written by :func:`train` (``config.json``, ``best_model.zip``, ``final_model.zip``).
        n_episodes: Episodes; episode ``i`` starts from ``reset(seed=seed + i)``.
        seed: First episode seed.
        model_file: ``"best"`` (``best_model.zip``, picked by the periodic evaluation) or ``"final"``.
        reward_type: Reward of the evaluation env, or ``None``.
        progress: A tqdm bar over the episodes.

    Returns:
        The :func:`~taskstack.policies.evaluation.evaluate_policy` summary plus ``policy`` (the algo),
        ``action_mode``, ``train_reward_type``, ``train_steps``, ``train_wall_time_s`` and ``model`` (path).

    Raises:
        FileNotFoundError: no ``config.json`` or no model file in ``run_dir``.
        ValueError: a bad ``model_file``.
    """
    if model_file not in ("best", "final"):
        raise ValueError(f"model_file must be 'best' or 'final', got {model_file!r}")
    folder = Path(run_dir)
    cfg_path = folder / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{folder} has no config.json (not a taskstack.policies.sb3.train output folder)")
    cfg = json.loads(cfg_path.read_text())
    model_path = folder / f"{model_file}_model.zip"
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path} does not exist (is the run finished?)")
    train_kwargs = dict(cfg.get("env_kwargs") or {})
    kwargs = dict(train_kwargs) if reward_type is None else dict(train_kwargs, reward_type=reward_type)
    env = make_env(cfg["env_id"], kwargs)
    try:
        model = load_model(model_path, algo=cfg.get("algo"))
        summary = evaluate_policy(model, cfg["env_id"], n_episodes, seed, kwargs, env=env, progress=progress)
    finally:
        env.close()
    return dict(summary, policy=cfg["algo"], action_mode=kwargs.get("action_mode", "references"),
                train_reward_type=train_kwargs.get("reward_type", "dense"),
                train_steps=int(cfg.get("num_timesteps", cfg.get("total_timesteps", 0))),
                train_wall_time_s=cfg.get("wall_time_s"), model=str(model_path))


def make_env_for_model(model_path: str | os.PathLike, env_id: str | None = None,
                       env_kwargs: dict | None = None) -> tuple[str, dict]:
    """The env id and kwargs a saved model was trained with (its ``config.json``), updated by the arguments."""
    cfg = read_config(model_path) or {}
    eid = resolve_env_id(env_id) if env_id else cfg.get("env_id")
    if eid is None:
        raise ValueError(f"no config.json next to {model_path!r}: pass the env id")
    kwargs = dict(cfg.get("env_kwargs") or {})
    kwargs.update(env_kwargs or {})
    return eid, kwargs


__all__ = ["ALGOS", "PPO_DEFAULTS", "SAC_DEFAULTS", "HER_KWARGS", "PPO_ROLLOUT", "default_hyperparams", "sac_defaults",
           "EnvFactory", "make_vec_env", "build_model", "train", "load_model", "read_config", "make_env_for_model",
           "set_torch_threads", "SeededEvalCallback", "EvaluationPoint", "learning_curve", "evaluate_run"]
