"""Multi-seed sweeps of the SB3 trainings on Ray Tune: named configurations × seeds, resumable.

A *trial* is one :func:`taskstack.policies.sb3.train` run (the code path of ``scripts/train.py``) of a named
:class:`TrainingConfig` with one seed, followed by the evaluation of its ``best_model.zip`` on the
held-out scenes :data:`HELD_OUT_SEEDS` (:func:`taskstack.policies.sb3.evaluate_run`). Each trial has its own
folder ``SWEEP_DIR/trials/<config>_s<seed>/`` holding what ``scripts/train.py`` writes
(``config.json``, ``progress.csv``, ``evaluations.npz``, ``checkpoints/``, ``best_model.zip``,
``final_model.zip``, ``monitor/``, TensorBoard events) plus ``trial.json`` (the trial's
specification) and ``report.json`` (:func:`trial_report`: held-out evaluation, learning curve,
training cost).

:func:`run_sweep` runs the trials that are not finished on Ray Tune, one CPU and one torch thread
per trial: by default on an embedded local Ray with the machine's cores, with ``address`` on an
existing cluster (then ``SWEEP_DIR`` must be on a filesystem every node mounts). A trial is
*finished* when its ``report.json`` exists for the same specification; finished trials are never
rerun (so an interrupted sweep resumes with the same call), a trained but unevaluated trial is
only evaluated, and a partial one is wiped and trained again from step 0 (an SB3 checkpoint has
no replay buffer, so continuing from it would not be the same training). A folder whose
``trial.json`` differs from the requested specification (another budget, other hyperparameters)
is an error, never silently reused.

Seeds: training envs are seeded ``seed + rank`` and the trainer's eval env ``seed + 10_000``
(:func:`taskstack.policies.sb3.train`); each draws its later scenes from that generator. The held-out scenes
are ``reset(seed=s)`` for ``s`` in :data:`HELD_OUT_SEEDS`, seeds no trainer uses
(:func:`check_seeds` enforces it) and not the README's earlier 1000–1049.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, NamedTuple, Sequence

if TYPE_CHECKING:  # Ray is imported where a sweep runs (a heavy import)
    from ray.tune import ResultGrid

#: The held-out scenes of the sweep's table: episode ``i`` is ``reset(seed=HELD_OUT_SEEDS[i])``.
#: Disjoint from every trainer's seeds (training ``seed + rank``, trainer evaluation ``seed + 10_000 …``
#: for seeds 0…999) and from the README's earlier held-out seeds 1000–1049.
HELD_OUT_SEEDS = range(2000, 2100)

#: Env of the sweep's table (the baselines are evaluated on it; the residual configuration wraps it).
SWEEP_ENV = "TaskStack/ReachGazeAvoid-v0"

#: Trial folder of a finished training (``taskstack.policies.sb3.train``) that this module adds.
SPEC_FILE, REPORT_FILE = "trial.json", "report.json"


class TrainingConfig(NamedTuple):
    """A named training configuration: everything of a :func:`taskstack.policies.sb3.train` call but the seed and budget.

    Attributes:
        name: Identifier (``[a-z0-9_]``), the prefix of its trial folders.
        label: Its row in the results table.
        algo: ``"sac"`` or ``"ppo"``.
        env_id: Registered id (``"TaskStack/ReachGazeAvoid-v0"``, or with a module prefix).
        env_kwargs: ``gym.make`` keyword arguments (JSON values).
        hyperparams: Overrides of ``taskstack.policies.sb3`` defaults (SB3 names, JSON values; ``None`` allowed).
        n_envs: Training envs per trial.
        vec: ``"dummy"`` (all envs in the trial's process) or ``"subproc"`` (one process per env).
        n_seeds: Default number of seeds (0, 1, ...).
    """

    name: str
    label: str
    algo: str
    env_id: str
    env_kwargs: dict
    hyperparams: dict
    n_envs: int = 1
    vec: str = "dummy"
    n_seeds: int = 3


def _configs() -> dict[str, TrainingConfig]:
    refs = {"action_mode": "references", "reference": "workspace"}
    joint = {"action_mode": "joint"}
    residual = "taskstack.policies.residual:TaskStackResidual/ReachGazeAvoid-v0"
    # PPO steps two envs in one DummyVecEnv: the same update (n_steps = PPO_ROLLOUT // n_envs, 2048
    # transitions) as the README's single-env rows, one batched policy forward pass per two env
    # steps (~12 % less CPU per env step than one env, measured). A SubprocVecEnv spends ~10 % more
    # CPU than that on IPC and only pays off when a trial has a core per env (--cpus-per-trial 2
    # --ppo-vec subproc on a cluster); with one CPU per trial it gains nothing.
    rows = [
        TrainingConfig("sac_residual", "SAC, residual on the scripted policy", "sac", residual, {},
                       {"replay_buffer_class": None}, n_seeds=5),
        TrainingConfig("sac_workspace", "SAC + HER, workspace references", "sac", SWEEP_ENV, refs, {}, n_seeds=5),
        TrainingConfig("sac_joint", "SAC + HER, joint targets", "sac", SWEEP_ENV, joint, {}, n_seeds=3),
        TrainingConfig("ppo_workspace", "PPO, workspace references", "ppo", SWEEP_ENV, refs, {}, n_envs=2, vec="dummy", n_seeds=3),
        TrainingConfig("ppo_joint", "PPO, joint targets", "ppo", SWEEP_ENV, joint, {}, n_envs=2, vec="dummy", n_seeds=3),
    ]
    return {c.name: c for c in rows}


#: The README's configurations (same hyperparameters as its single-seed rows), by name.
CONFIGS: dict[str, TrainingConfig] = _configs()


class SweepSettings(NamedTuple):
    """What every trial of a sweep shares.

    Attributes:
        budget: Env steps per trial (``total_timesteps``; PPO rounds up to whole rollouts).
        eval_freq: Trainer's periodic evaluation every this many env steps (the learning curve).
        n_eval_episodes: Episodes per periodic evaluation.
        checkpoint_freq: ``checkpoints/`` every this many env steps.
        heldout_seed: First held-out scene seed (default ``HELD_OUT_SEEDS.start``).
        heldout_episodes: Held-out scenes (default ``len(HELD_OUT_SEEDS)``).
        reward_type: Reward of the held-out evaluation (all rows alike, whatever they trained on).
        torch_threads: ``torch.set_num_threads`` of each trial.
    """

    budget: int = 20_000  # the README's grid (19 trials) in about 2 hours on a 2-core machine
    eval_freq: int = 5_000
    n_eval_episodes: int = 20
    checkpoint_freq: int = 10_000  # two checkpoints per trial at the default budget
    heldout_seed: int = HELD_OUT_SEEDS.start
    heldout_episodes: int = len(HELD_OUT_SEEDS)
    reward_type: str = "dense"
    torch_threads: int = 1


class Trial(NamedTuple):
    """One configuration with one seed."""

    config: TrainingConfig
    seed: int

    @property
    def name(self) -> str:
        """Folder name: ``<config>_s<seed>``."""
        return f"{self.config.name}_s{self.seed}"


class TrialStatus(NamedTuple):
    """The progress view's row of a trial folder (:func:`sweep_status`).

    Attributes:
        name: Trial folder name.
        state: ``"done"`` (evaluated), ``"trained"`` (not yet evaluated), ``"running"`` (or interrupted).
        timesteps: Env steps of the latest periodic evaluation (0: none yet).
        eval_success: Success rate of that evaluation, or ``None``.
        heldout_success: Held-out success rate (``"done"`` only), or ``None``.
    """

    name: str
    state: str
    timesteps: int
    eval_success: float | None
    heldout_success: float | None


class SweepOutcome(NamedTuple):
    """What one :func:`run_sweep` call did, as trial names, and its wall time (s).

    ``ran``: finished in this call; ``skipped``: finished before; ``failed``: raised (Ray's error
    files are under ``SWEEP_DIR/ray``); ``unfinished``: stopped without an error (an interrupted
    sweep: the same call resumes them).
    """

    ran: list[str]
    skipped: list[str]
    failed: list[str]
    unfinished: list[str]
    wall_time_s: float


def trial_grid(configs: Sequence[TrainingConfig | str] | None = None, n_seeds: int | None = None) -> list[Trial]:
    """Configurations × seeds ``0 … n − 1`` (``n`` = ``n_seeds`` or each configuration's own), in order.

    Raises:
        ValueError: an unknown configuration name (the valid ones listed), a repeated one, or ``n_seeds < 1``.
    """
    chosen = []
    for c in (list(CONFIGS.values()) if configs is None else configs):
        if isinstance(c, str):
            if c not in CONFIGS:
                raise ValueError(f"unknown configuration {c!r}; valid: {', '.join(CONFIGS)}")
            c = CONFIGS[c]
        chosen.append(c)
    names = [c.name for c in chosen]
    if len(set(names)) != len(names):
        raise ValueError(f"configuration names must be unique, got {names}")
    if n_seeds is not None and (int(n_seeds) != n_seeds or n_seeds < 1):
        raise ValueError(f"n_seeds must be a positive integer, got {n_seeds!r}")
    return [Trial(c, s) for c in chosen for s in range(int(n_seeds if n_seeds is not None else c.n_seeds))]


def check_seeds(trials: Sequence[Trial], settings: SweepSettings) -> None:
    """Raise ``ValueError`` if a trainer seed (``seed + rank`` or its evaluation's ``seed + 10_000 + i``)
    falls among the held-out scene seeds of ``settings``."""
    held = range(settings.heldout_seed, settings.heldout_seed + settings.heldout_episodes)
    for t in trials:
        used = set(range(t.seed, t.seed + t.config.n_envs))
        used |= set(range(t.seed + 10_000, t.seed + 10_000 + settings.n_eval_episodes))
        clash = sorted(s for s in used if s in held)
        if clash:
            raise ValueError(f"trial {t.name}: trainer seeds {clash} are held-out scene seeds "
                             f"{held.start}…{held.stop - 1}; choose seeds that keep them disjoint")


def trial_spec(trial: Trial, settings: SweepSettings, sweep_dir: str | os.PathLike) -> dict[str, Any]:
    """The JSON specification of a trial (its ``trial.json``, and the Ray Tune config of its run)."""
    spec = {"name": trial.name, "config": trial.config._asdict(), "seed": int(trial.seed),
            "settings": settings._asdict(), "trial_dir": str(Path(sweep_dir).resolve() / "trials" / trial.name)}
    return json.loads(json.dumps(spec, allow_nan=False))  # JSON-normal form: tuples → lists, and a deep copy


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _read_json_list(path: Path) -> list[dict[str, Any]] | None:
    """The rows of a JSON list file (``baselines.json``), or ``None`` if missing, unreadable or not a list."""
    try:
        rows = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rows if isinstance(rows, list) else None


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def trial_state(spec: dict) -> str:
    """``"new"`` (no folder), ``"partial"`` (started, not trained), ``"trained"`` or ``"done"``.

    Raises:
        ValueError: the folder's ``trial.json`` is another specification (the keys that differ are named).
    """
    folder = Path(spec["trial_dir"])
    stored = _read_json(folder / SPEC_FILE)
    if stored is None:
        return "partial" if folder.exists() and any(folder.iterdir()) else "new"
    keys = [k for k in ("config", "seed", "settings") if stored.get(k) != spec[k]]
    if keys:
        detail = {k: (stored.get(k), spec[k]) for k in keys}
        raise ValueError(f"{folder} holds another trial ({', '.join(keys)} differ: {detail}); "
                         f"use another sweep folder or remove it")
    cfg = _read_json(folder / "config.json") or {}
    if cfg.get("status") != "done" or not (folder / "best_model.zip").is_file():
        return "partial"
    return "done" if (folder / REPORT_FILE).is_file() else "trained"


def trial_report(trial_dir: str | os.PathLike, heldout_seed: int, heldout_episodes: int,
                 reward_type: str = "dense", spec: dict | None = None) -> dict[str, Any]:
    """Evaluate a trained trial on the held-out scenes; the per-trial report that :mod:`taskstack.policies.aggregate` reads.

    Returns:
        ``name``, ``config`` (name), ``label``, ``algo``, ``env_id``, ``env_kwargs``, ``hyperparams``
        (as trained, ``config.json``), ``seed``, ``budget``, ``heldout`` (the
        :func:`taskstack.policies.sb3.evaluate_run` summary of ``best_model.zip`` on scenes ``heldout_seed …``),
        ``curve`` (the trainer's periodic evaluations: ``timesteps``, ``success_rate``,
        ``mean_reward``, ``n_eval_episodes``, ``eval_seed``) and ``train`` (``num_timesteps``,
        ``wall_time_s``, ``steps_per_s`` = env steps per second of wall time of the whole training
        including its periodic evaluations, ``n_envs``, ``vec``, ``torch_threads``, ``versions``).
    """
    import numpy as np

    from .sb3 import evaluate_run, learning_curve

    folder = Path(trial_dir)
    spec = spec or _read_json(folder / SPEC_FILE)
    if spec is None:
        raise FileNotFoundError(f"{folder} has no {SPEC_FILE} (not a sweep trial folder)")
    cfg = _read_json(folder / "config.json")
    if not cfg or cfg.get("status") != "done":
        raise FileNotFoundError(f"{folder}: training not finished (config.json status != 'done')")
    heldout = evaluate_run(folder, heldout_episodes, heldout_seed, "best", reward_type)
    heldout["model"] = "best_model.zip"  # relative to the trial folder: the report is committed, the folder is not
    curve = learning_curve(folder)
    steps, success = (np.zeros(0, int), np.zeros(0)) if curve is None else curve
    data = np.load(folder / "evaluations.npz") if (folder / "evaluations.npz").is_file() else None
    rewards = [] if data is None else np.asarray(data["results"], float).mean(axis=1).tolist()
    wall = float(cfg["wall_time_s"])
    return {
        "name": spec["name"], "config": spec["config"]["name"], "label": spec["config"]["label"],
        "algo": cfg["algo"], "env_id": cfg["env_id"], "env_kwargs": cfg.get("env_kwargs") or {},
        "hyperparams": cfg.get("hyperparams"), "seed": int(cfg["seed"]), "budget": int(cfg["total_timesteps"]),
        "heldout": heldout,
        "curve": {"timesteps": [int(t) for t in steps], "success_rate": [float(s) for s in success],
                  "mean_reward": rewards, "n_eval_episodes": int(cfg["n_eval_episodes"]),
                  "eval_seed": int(cfg["eval_seed"])},
        "train": {"num_timesteps": int(cfg["num_timesteps"]), "wall_time_s": wall,
                  "steps_per_s": int(cfg["num_timesteps"]) / wall if wall > 0 else None,
                  "n_envs": int(cfg["n_envs"]), "vec": cfg["vec"], "torch_threads": cfg.get("torch_threads"),
                  "versions": cfg.get("versions")},
    }


def run_trial(spec: dict, report: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Run one trial to the end from whatever state its folder is in (see the module docstring).

    Args:
        spec: :func:`trial_spec`.
        report: Called with ``{"timesteps", "eval_success", "eval_reward"}`` after every periodic
            evaluation (Ray Tune's ``report`` in a sweep).

    Returns:
        The trial's report (:func:`trial_report`), also written to ``report.json``.
    """
    from .sb3 import train

    folder = Path(spec["trial_dir"])
    state = trial_state(spec)
    if state == "done":
        return json.loads((folder / REPORT_FILE).read_text())
    c, s = spec["config"], spec["settings"]
    if state in ("new", "partial"):
        if folder.exists():
            shutil.rmtree(folder)  # stale best_model.zip/evaluations.npz of an interrupted run must not survive
        folder.mkdir(parents=True)
        _write_json(folder / SPEC_FILE, spec)

        def on_evaluation(point) -> None:
            if report is not None:
                rate = math.nan if point.success_rate is None else point.success_rate
                report({"timesteps": point.timesteps, "eval_success": rate, "eval_reward": point.mean_reward})

        train(c["algo"], c["env_id"], s["budget"], n_envs=c["n_envs"], seed=spec["seed"], out_dir=folder,
              env_kwargs=c["env_kwargs"], eval_freq=s["eval_freq"], n_eval_episodes=s["n_eval_episodes"],
              checkpoint_freq=s["checkpoint_freq"], progress_bar=False, log_formats=("csv", "tensorboard"),
              vec=c["vec"], torch_threads=s["torch_threads"], verbose=0, on_evaluation=on_evaluation,
              **c["hyperparams"])
    result = trial_report(folder, s["heldout_seed"], s["heldout_episodes"], s["reward_type"], spec)
    _write_json(folder / REPORT_FILE, result)
    return result


def _tune_trainable(config: dict, specs: dict[str, dict]) -> None:
    """The Ray Tune function trainable: :func:`run_trial` of ``specs[config["trial"]]``, reporting to Tune."""
    from ray import tune

    result = run_trial(specs[config["trial"]], report=tune.report)
    curve = result["curve"]
    tune.report({"timesteps": result["train"]["num_timesteps"],
                 "eval_success": curve["success_rate"][-1] if curve["success_rate"] else math.nan,
                 "heldout_success": result["heldout"]["success_rate"]})


def _log_invocation(sweep_dir: Path, entry: dict) -> None:
    with open(sweep_dir / "sweep_log.jsonl", "a") as f:
        f.write(json.dumps(entry, allow_nan=False) + "\n")


def run_sweep(trials: Sequence[Trial], settings: SweepSettings, sweep_dir: str | os.PathLike, *,
              address: str | None = None, num_cpus: int | None = None, cpus_per_trial: float = 1,
              max_concurrent: int | None = None, verbose: int = 1) -> SweepOutcome:
    """Run the unfinished ``trials`` on Ray Tune; finished ones are skipped (see the module docstring).

    Args:
        trials: :func:`trial_grid`.
        settings: Shared settings.
        sweep_dir: Root folder (``trials/``, Ray Tune's ``ray/``, ``sweep_log.jsonl``: one line per call).
        address: Ray cluster to join (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``); ``None``:
            start an embedded local Ray with ``num_cpus`` CPUs (default: the machine's cores). If Ray
            is already initialized in this process, that instance is used and left running.
        num_cpus: CPUs of the local Ray (``None``: all cores); ignored with ``address``.
        cpus_per_trial: Ray CPU resource of each trial (each trial runs torch on one thread).
        max_concurrent: At most this many trials at once (``None``: as many as the CPUs allow).
        verbose: Ray Tune verbosity (0 silent, 1 the progress table, 2 more).

    Returns:
        The :class:`SweepOutcome`.

    Raises:
        ValueError: held-out seeds used by a trainer, a trial folder of another specification, a
            bad ``num_cpus``/``cpus_per_trial``/``max_concurrent``.
    """
    import ray
    from ray import tune

    if num_cpus is not None and (int(num_cpus) != num_cpus or num_cpus < 1):
        raise ValueError(f"num_cpus must be a positive integer, got {num_cpus!r}")
    if not (cpus_per_trial > 0):
        raise ValueError(f"cpus_per_trial must be > 0, got {cpus_per_trial!r}")
    if max_concurrent is not None and (int(max_concurrent) != max_concurrent or max_concurrent < 1):
        raise ValueError(f"max_concurrent must be a positive integer, got {max_concurrent!r}")
    check_seeds(trials, settings)
    root = Path(sweep_dir).resolve()
    (root / "trials").mkdir(parents=True, exist_ok=True)
    specs = [trial_spec(t, settings, root) for t in trials]
    states = {s["name"]: trial_state(s) for s in specs}  # raises on a mismatched folder before Ray starts
    todo = [s for s in specs if states[s["name"]] != "done"]
    skipped = [s["name"] for s in specs if states[s["name"]] == "done"]
    t0, started = time.perf_counter(), datetime.now(timezone.utc).isoformat(timespec="seconds")
    ran: list[str] = []
    failed: list[str] = []
    unfinished: list[str] = []
    if todo:
        own_ray = not ray.is_initialized()
        if own_ray:
            if address is None:
                # "local": always a new embedded Ray, never a cluster that RAY_ADDRESS or an earlier
                # `ray start` left behind
                ray.init(address="local", num_cpus=int(num_cpus or os.cpu_count() or 1), include_dashboard=False)
            else:
                ray.init(address=address)
        try:
            # The grid is over trial names (the progress table's "trial" column); the specifications
            # reach the workers through Ray's object store. Ray's table shows each trial's latest
            # reported evaluation (timesteps, eval_success, eval_reward) and, at its end, heldout_success.
            trainable = tune.with_parameters(_tune_trainable, specs={s["name"]: s for s in todo})
            tuner = tune.Tuner(
                tune.with_resources(trainable, {"cpu": cpus_per_trial}),
                param_space={"trial": tune.grid_search([s["name"] for s in todo])},
                tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent,
                                            trial_name_creator=lambda t: t.config["trial"],
                                            trial_dirname_creator=lambda t: t.config["trial"]),
                run_config=tune.RunConfig(name=f"run_{started.replace(':', '-')}", storage_path=str(root / "ray"),
                                          verbose=verbose, failure_config=tune.FailureConfig(max_failures=0)))
            results = tuner.fit()
        finally:
            if own_ray:
                ray.shutdown()
        errors = _failed_trials(results)
        for spec in todo:  # the folders, not Ray's statuses, say what is finished (also after a Ctrl-C)
            if trial_state(spec) == "done":
                ran.append(spec["name"])
            else:
                (failed if spec["name"] in errors else unfinished).append(spec["name"])
    outcome = SweepOutcome(ran, skipped, failed, unfinished, time.perf_counter() - t0)
    _log_invocation(root, {"started_utc": started, "wall_time_s": outcome.wall_time_s, "ran": outcome.ran,
                           "skipped": outcome.skipped, "failed": outcome.failed, "unfinished": outcome.unfinished,
                           "address": address,
                           "num_cpus": num_cpus or (os.cpu_count() if address is None else None),
                           "cpus_per_trial": cpus_per_trial, "max_concurrent": max_concurrent,
                           "settings": settings._asdict()})
    return outcome


def _failed_trials(results: ResultGrid) -> set[str]:
    """Names of the trials of a Ray Tune ``ResultGrid`` that ended with an error.

    Raises:
        RuntimeError: a failed result without its config (its trial name).
    """
    failed: set[str] = set()
    for i in range(len(results)):  # a ResultGrid is indexed, not iterable (no __iter__)
        result = results[i]
        if result.error is None:
            continue
        if result.config is None:
            raise RuntimeError(f"Ray Tune result {i} failed ({result.error!r}) but has no config: no trial name")
        failed.add(str(result.config["trial"]))
    return failed


def sweep_status(sweep_dir: str | os.PathLike) -> list[TrialStatus]:
    """The state and latest periodic evaluation of every trial folder under ``sweep_dir/trials`` (by name)."""
    from .sb3 import learning_curve

    rows = []
    for folder in sorted((Path(sweep_dir) / "trials").glob("*")):
        if not folder.is_dir():
            continue
        report = _read_json(folder / REPORT_FILE)
        cfg = _read_json(folder / "config.json") or {}
        state = "done" if report else ("trained" if cfg.get("status") == "done" else "running")
        try:
            curve = learning_curve(folder)
        except (OSError, ValueError, KeyError):  # being written by the trial right now
            curve = None
        steps, rate = (int(curve[0][-1]), float(curve[1][-1])) if curve is not None else (0, None)
        rows.append(TrialStatus(folder.name, state, steps, rate, report["heldout"]["success_rate"] if report else None))
    return rows


def sweep_wall_time(sweep_dir: str | os.PathLike) -> dict[str, Any]:
    """Wall time of a sweep from its ``sweep_log.jsonl``: the calls that ran trials, summed.

    Returns:
        ``{"wall_time_s", "invocations"}`` (``invocations``: the log's entries that ran, failed or
        left unfinished a trial), or zero and ``[]`` without a log.
    """
    path = Path(sweep_dir) / "sweep_log.jsonl"
    entries = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    active = [e for e in entries if e["ran"] or e["failed"] or e.get("unfinished")]
    return {"wall_time_s": float(sum(e["wall_time_s"] for e in active)), "invocations": active}


def aggregate_sweep(out_dir: str | os.PathLike, sweep_dir: str | os.PathLike | None = None,
                    names: Sequence[str] | None = None, reps: int | None = None) -> dict[str, Any]:
    """A sweep's results table from its per-trial reports (:func:`taskstack.policies.aggregate.aggregate`).

    Writes into ``out_dir``: ``trials/<trial>.json`` (with ``sweep_dir``: replaced by copies of the
    reports of its finished trials, restricted to ``names`` if given; without ``sweep_dir`` the
    reports already there are used, so the table is re-derived without re-training),
    ``sweep_log.json`` (:func:`sweep_wall_time`, with ``sweep_dir``), ``baselines.json`` (scripted
    and random on the same held-out scenes, :func:`taskstack.policies.evaluation.evaluate_baselines`:
    evaluated with ``sweep_dir``, or if missing or on other scenes; otherwise reused),
    ``aggregate.json`` (plus ``sweep``: wall time, env steps and env steps per
    second of the whole sweep, when its log is there), ``table.md`` and ``learning_curves.png``.

    Returns:
        The aggregate (as in ``aggregate.json``).

    Raises:
        FileNotFoundError: no reports.
        ValueError: reports that do not fit together (see :func:`taskstack.policies.aggregate.aggregate`).
    """
    from . import aggregate as agg
    from .evaluation import evaluate_baselines

    out = Path(out_dir)
    trials_out = out / "trials"
    trials_out.mkdir(parents=True, exist_ok=True)
    if sweep_dir is not None:
        for stale in trials_out.glob("*.json"):  # copies of an earlier aggregation: the sweep's own replace them
            stale.unlink()
        wanted = None if names is None else set(names)
        for folder in sorted((Path(sweep_dir) / "trials").glob("*")):
            if (folder / REPORT_FILE).is_file() and (wanted is None or folder.name in wanted):
                shutil.copyfile(folder / REPORT_FILE, trials_out / f"{folder.name}.json")
        _write_json(out / "sweep_log.json", sweep_wall_time(sweep_dir))
    order = {name: i for i, name in enumerate(CONFIGS)}  # the README's row order, other configurations after
    reports = sorted((json.loads(p.read_text()) for p in trials_out.glob("*.json")),
                     key=lambda r: (order.get(r["config"], len(order)), r["config"], r["seed"]))
    if not reports:
        raise FileNotFoundError(f"no trial reports in {trials_out} (aggregate a finished sweep folder first)")
    scenes = {(r["heldout"]["seed"], r["heldout"]["n_episodes"]) for r in reports}
    if len(scenes) != 1:
        raise ValueError(f"the reports in {trials_out} were evaluated on different scenes {sorted(scenes)}")
    (seed, episodes), = scenes
    reward_type = reports[0]["heldout"]["env_kwargs"].get("reward_type", "dense")
    base_path = out / "baselines.json"
    baselines = _read_json_list(base_path) if base_path.is_file() else None
    if sweep_dir is not None or not baselines or {(b["seed"], b["n_episodes"]) for b in baselines} != scenes:
        baselines = evaluate_baselines(SWEEP_ENV, episodes, seed, reward_type)
        base_path.write_text(json.dumps(baselines, indent=2, allow_nan=False) + "\n")
    result = agg.aggregate(reports, baselines, **({} if reps is None else {"reps": reps}))
    log = _read_json(out / "sweep_log.json")
    if log is not None:
        steps = sum(r["train"]["num_timesteps"] for r in reports)
        wall = log["wall_time_s"]
        result["sweep"] = {"wall_time_s": wall, "env_steps": steps, "env_steps_per_s": steps / wall if wall > 0 else None}
    _write_json(out / "aggregate.json", result)
    (out / "table.md").write_text(agg.markdown_table(result))
    agg.plot_learning_curves(result, out / "learning_curves.png")
    return result


__all__ = ["HELD_OUT_SEEDS", "SWEEP_ENV", "CONFIGS", "TrainingConfig", "SweepSettings", "Trial", "TrialStatus",
           "SweepOutcome", "trial_grid", "check_seeds", "trial_spec", "trial_state", "trial_report", "run_trial",
           "run_sweep", "sweep_status", "sweep_wall_time", "aggregate_sweep"]
