"""Multi-seed RL results as the field reports them: IQM and mean with stratified-bootstrap intervals.

Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS
2021), and their library ``rliable``, which does the statistics here:

* the **score** of one training seed (a *run*) is its success rate on the same held-out scenes
  (:data:`taskstack.policies.sweep.HELD_OUT_SEEDS`), a fraction in [0, 1];
* the **interquartile mean** (IQM) of the runs' scores is the 25 % trimmed mean
  (``rliable.metrics.aggregate_iqm`` = ``scipy.stats.trim_mean(·, 0.25)``, which drops
  ``floor(n / 4)`` runs at each end: with 3 or fewer seeds it *is* the mean);
* the **95 % interval** of each aggregate is a percentile bootstrap over runs, stratified by task
  (``rliable.library.get_interval_estimates``: runs are resampled with replacement within each
  task). With one task (this table) stratification changes nothing: it is the plain bootstrap over
  seeds. The interval describes the spread of the aggregate if the *seeds* were drawn again, the
  scenes held fixed; with 3–5 seeds the percentile bootstrap is known to be too narrow (it cannot
  produce a value outside the range of the observed runs).

rliable draws its resamples from NumPy's *global* generator (``np.random.choice``; the
``random_state`` it forwards to ``arch`` does not reach them), so :func:`interval_estimates` seeds
that generator for the call and restores its state afterwards: the intervals are reproducible and
the caller's random stream is untouched. The IQM statistic handed to the bootstrap is
:func:`iqm` (NumPy, the same trimmed mean as rliable's ``aggregate_iqm`` and tested against it):
scipy's ``trim_mean`` costs ~1 ms of argument handling per call, i.e. about a minute per interval
at 50,000 resamples.

:func:`aggregate` turns the per-trial reports of :func:`taskstack.policies.sweep.trial_report` into one
record per configuration (plus the scripted/random baselines on the same scenes);
:func:`markdown_table` renders it and :func:`plot_learning_curves` draws the mean learning curve
with its 95 % band across seeds.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, Iterable, NamedTuple, Sequence

import numpy as np

#: Coverage of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples (rliable's default).
BOOTSTRAP_REPS = 50_000
#: Success threshold of "env steps to first reach it" (trainer's periodic evaluation).
SUCCESS_THRESHOLD = 0.9

__all__ = ["CONFIDENCE", "BOOTSTRAP_REPS", "SUCCESS_THRESHOLD", "Interval", "iqm", "interval_estimates",
           "curve_band", "steps_to_threshold", "aggregate", "markdown_table", "plot_learning_curves"]


class Interval(NamedTuple):
    """A point estimate with its confidence interval (same units as the scores: success fraction)."""

    estimate: float
    low: float
    high: float


def _score_matrix(scores) -> np.ndarray:
    """Scores as the (runs, tasks) float matrix rliable expects; a 1-D input is one task."""
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim < 2 or x.shape[0] < 1 or x.size == 0:
        raise ValueError(f"scores must be a non-empty (runs,) or (runs, tasks, ...) array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"scores must be finite, got {x.ravel().tolist()}")
    return x


def _trimmed_mean(m: np.ndarray) -> float:
    """The 25 % trimmed mean of all entries: ``scipy.stats.trim_mean(m, 0.25, axis=None)`` (which
    ``rliable.metrics.aggregate_iqm`` calls), without scipy's per-call overhead (~1 ms, paid once per
    bootstrap resample)."""
    v = np.sort(m, axis=None)
    k = int(0.25 * v.size)
    return float(v[k:v.size - k].mean())


def iqm(scores) -> float:
    """Interquartile mean of the runs' scores (all tasks pooled), as ``rliable.metrics.aggregate_iqm``:
    drop ``floor(n / 4)`` of the ``n`` scores at each end and average the rest."""
    return _trimmed_mean(_score_matrix(scores))


@contextlib.contextmanager
def _seeded_global_numpy(seed: int):
    """Seed NumPy's global generator (rliable resamples from it) and restore its state afterwards."""
    state = np.random.get_state()
    np.random.seed(int(seed))
    try:
        yield
    finally:
        np.random.set_state(state)


def _check_bootstrap(reps: int, confidence: float) -> None:
    if int(reps) != reps or reps < 100:
        raise ValueError(f"reps must be an integer >= 100, got {reps!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def interval_estimates(scores, reps: int = BOOTSTRAP_REPS, confidence: float = CONFIDENCE,
                       seed: int = 0) -> dict[str, Interval]:
    """IQM and mean of the runs' scores with stratified-bootstrap percentile intervals (rliable).

    Args:
        scores: One score per run, ``(runs,)``, or ``(runs, tasks)`` (stratified by task).
        reps: Bootstrap resamples.
        confidence: Coverage of the intervals, in (0, 1).
        seed: Seed of the resampling.

    Returns:
        ``{"iqm": Interval, "mean": Interval}``.
    """
    from rliable import library

    x = _score_matrix(scores)
    _check_bootstrap(reps, confidence)

    def both(m):
        return np.array([_trimmed_mean(m), float(np.mean(m))])

    with _seeded_global_numpy(seed):
        point, ci = library.get_interval_estimates({"s": x}, both, reps=int(reps), confidence_interval_size=confidence)
    p, c = point["s"], ci["s"]
    return {"iqm": Interval(float(p[0]), float(c[0, 0]), float(c[1, 0])),
            "mean": Interval(float(p[1]), float(c[0, 1]), float(c[1, 1]))}


def curve_band(curves, reps: int = BOOTSTRAP_REPS, confidence: float = CONFIDENCE,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean learning curve across runs with a pointwise bootstrap interval (rliable, over runs).

    Args:
        curves: ``(runs, points)``: each run's evaluation success at the same env steps.

    Returns:
        ``(mean, low, high)``, each ``(points,)``.
    """
    from rliable import library

    y = np.asarray(curves, dtype=float)
    if y.ndim != 2 or y.shape[0] < 1 or y.shape[1] < 1:
        raise ValueError(f"curves must be a non-empty (runs, points) array, got shape {y.shape}")
    _check_bootstrap(reps, confidence)
    x = y[:, None, :]  # (runs, 1 task, points)
    with _seeded_global_numpy(seed):
        point, ci = library.get_interval_estimates({"c": x}, lambda m: np.mean(m, axis=(0, 1)), reps=int(reps),
                                                   confidence_interval_size=confidence)
    return np.asarray(point["c"], float), np.asarray(ci["c"][0], float), np.asarray(ci["c"][1], float)


def steps_to_threshold(timesteps: Sequence[int], success: Sequence[float],
                       threshold: float = SUCCESS_THRESHOLD) -> int | None:
    """Env steps of the first evaluation whose success rate is >= ``threshold``, or ``None`` if none is."""
    t, s = np.asarray(timesteps), np.asarray(success, dtype=float)
    if t.shape != s.shape:
        raise ValueError(f"timesteps {t.shape} and success {s.shape} differ in shape")
    hit = np.flatnonzero(s >= threshold)
    return int(t[hit[0]]) if len(hit) else None


def _mean_or_none(values: Iterable[float | None]) -> float | None:
    v = [float(x) for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _config_record(name: str, reports: list[dict], reps: int, confidence: float, seed: int) -> dict[str, Any]:
    """One configuration: the statistics over its seeds (see :func:`aggregate`)."""
    reports = sorted(reports, key=lambda r: r["seed"])
    first = reports[0]
    for r in reports:
        for key in ("label", "algo", "env_id", "budget"):
            if r[key] != first[key]:
                raise ValueError(f"configuration {name!r}: trials disagree on {key}: {first[key]!r} vs {r[key]!r}")
    held = [r["heldout"] for r in reports]
    scenes = {(h["seed"], h["n_episodes"]) for h in held}
    if len(scenes) != 1:
        raise ValueError(f"configuration {name!r}: trials were evaluated on different scenes {sorted(scenes)}")
    success = np.array([h["success_rate"] for h in held])
    times = [h["mean_time_to_success_s"] for h in held]
    curve_t = [tuple(r["curve"]["timesteps"]) for r in reports]
    record: dict[str, Any] = {
        "name": name, "label": first["label"], "algo": first["algo"], "env_id": first["env_id"],
        "action_mode": held[0].get("action_mode", "references"), "budget": first["budget"],
        "seeds": [r["seed"] for r in reports], "n_seeds": len(reports),
        "success": {k: v._asdict() for k, v in interval_estimates(success, reps, confidence, seed).items()},
        "per_seed_success": success.tolist(),
        "mean_time_to_success_s": _mean_or_none(times), "per_seed_time_to_success_s": times,
        "collisions": int(sum(h["collisions"] for h in held)), "episodes": int(sum(h["n_episodes"] for h in held)),
        "per_seed_collisions": [int(h["collisions"]) for h in held],
        "mean_return": float(np.mean([h["mean_return"] for h in held])),
        "steps_to_threshold": [steps_to_threshold(r["curve"]["timesteps"], r["curve"]["success_rate"])
                               for r in reports],
        "threshold": SUCCESS_THRESHOLD,
        "train_steps": [int(r["train"]["num_timesteps"]) for r in reports],
        "train_steps_per_s": [r["train"]["steps_per_s"] for r in reports],
        "train_wall_time_s": [r["train"]["wall_time_s"] for r in reports],
    }
    reached = [s for s in record["steps_to_threshold"] if s is not None]
    record["median_steps_to_threshold"] = float(np.median(reached)) if reached else None
    if len(set(curve_t)) == 1 and curve_t[0]:
        mean, low, high = curve_band([r["curve"]["success_rate"] for r in reports], reps, confidence, seed)
        record["curve"] = {"timesteps": list(curve_t[0]), "mean": mean.tolist(), "low": low.tolist(),
                           "high": high.tolist()}
    else:
        raise ValueError(f"configuration {name!r}: the trials' evaluations are at different env steps "
                         f"({[len(t) for t in curve_t]} points); were they trained with the same budget and eval_freq?")
    return record


def aggregate(trial_reports: Sequence[dict], baselines: Sequence[dict] = (), reps: int = BOOTSTRAP_REPS,
              confidence: float = CONFIDENCE, seed: int = 0) -> dict[str, Any]:
    """Per-configuration statistics of a sweep's per-trial reports, plus baseline rows.

    Args:
        trial_reports: :func:`taskstack.policies.sweep.trial_report` dicts (keys ``config``, ``label``, ``algo``,
            ``env_id``, ``seed``, ``budget``, ``heldout`` (an ``evaluate_policy`` summary), ``curve``
            (``timesteps``, ``success_rate``), ``train`` (``steps_per_s``, ``wall_time_s``)).
        baselines: ``evaluate_policy`` summaries with a ``name`` (scripted, random), on the same scenes.
        reps, confidence, seed: Of the bootstrap (:func:`interval_estimates`).

    Returns:
        ``{"configs": [record, ...], "baselines": [...], "heldout": {"seed", "n_episodes"},
        "confidence", "bootstrap_reps"}``. A record holds ``success`` (``iqm``/``mean`` →
        ``estimate``/``low``/``high``), ``per_seed_success``, ``mean_time_to_success_s`` (mean over
        the seeds of each seed's mean simulated time to success, s; seeds without a success are
        left out), ``collisions`` / ``episodes`` (summed over seeds), ``steps_to_threshold`` (per
        seed, env steps to the first periodic evaluation with success >= :data:`SUCCESS_THRESHOLD`;
        ``None``: never), ``train_steps`` (env steps trained, per seed: PPO rounds the budget up to
        whole rollouts), ``train_steps_per_s`` and ``curve`` (mean and band of the periodic
        evaluations' success across seeds).

    Raises:
        ValueError: no reports, or reports of one configuration that do not fit together (different
            budgets, held-out scenes or evaluation steps), or baselines on other scenes.
    """
    if not trial_reports:
        raise ValueError("no trial reports to aggregate")
    by_config: dict[str, list[dict]] = {}
    for r in trial_reports:
        by_config.setdefault(r["config"], []).append(r)
    configs = [_config_record(name, reps_, reps, confidence, seed) for name, reps_ in by_config.items()]
    scenes = {(r["heldout"]["seed"], r["heldout"]["n_episodes"]) for r in trial_reports}
    scenes |= {(b["seed"], b["n_episodes"]) for b in baselines}
    if len(scenes) != 1:
        raise ValueError(f"trials and baselines were evaluated on different scenes: {sorted(scenes)}")
    (first_seed, n_episodes), = scenes
    base = [{k: b[k] for k in ("name", "policy", "action_mode", "success_rate", "mean_return", "collisions",
                               "n_episodes", "mean_time_to_success_s")} for b in baselines]
    return {"configs": configs, "baselines": base, "heldout": {"seed": first_seed, "n_episodes": n_episodes},
            "confidence": confidence, "bootstrap_reps": int(reps), "bootstrap_seed": int(seed)}


def _fmt_interval(iv: dict) -> str:
    return f"{iv['estimate']:.2f} [{iv['low']:.2f}, {iv['high']:.2f}]"


def _fmt_steps(steps: list[int | None]) -> str:
    reached = [s for s in steps if s is not None]
    if not reached:
        return f"0 / {len(steps)} seeds"
    return f"{len(reached)} / {len(steps)} seeds; median {float(np.median(reached)) / 1000:.3g}k"


def _fmt_time(t: float | None) -> str:
    return "—" if t is None or not math.isfinite(t) else f"{t:.2f}"


def markdown_table(agg: dict) -> str:
    """The README table of :func:`aggregate`'s output: one line per configuration, then the baselines."""
    pct = f"{100 * agg['confidence']:.0f} %"
    head = (f"| policy | action mode | seeds × env steps | success IQM [{pct} CI] | success mean [{pct} CI] "
            f"| per-seed success | mean time to success (s) | collisions | env steps to {agg['configs'][0]['threshold']:.0%} "
            f"eval success |\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for c in agg["configs"]:
        per_seed = ", ".join(f"{s:.2f}" for s in c["per_seed_success"])
        steps = sorted(set(c["train_steps"]))  # PPO rounds the budget up to whole rollouts
        lines.append(f"| {c['label']} | {c['action_mode']} | {c['n_seeds']} × {'/'.join(f'{s:,}' for s in steps)} "
                     f"| {_fmt_interval(c['success']['iqm'])} | {_fmt_interval(c['success']['mean'])} | {per_seed} "
                     f"| {_fmt_time(c['mean_time_to_success_s'])} | {c['collisions']} / {c['episodes']} "
                     f"| {_fmt_steps(c['steps_to_threshold'])} |")
    for b in agg["baselines"]:
        lines.append(f"| {b['name']} | {b['action_mode']} | — | {b['success_rate']:.2f} | {b['success_rate']:.2f} | — "
                     f"| {_fmt_time(b['mean_time_to_success_s'])} | {b['collisions']} / {b['n_episodes']} | — |")
    return "\n".join(lines) + "\n"


def plot_learning_curves(agg: dict, path, title: str | None = None) -> None:
    """Mean success of the trainer's periodic evaluations vs env steps, one line per configuration,
    with its pointwise bootstrap band across seeds; scripted/random levels and the threshold as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for c in agg["configs"]:
        curve = c["curve"]
        seeds = f"{c['n_seeds']} seed{'s' if c['n_seeds'] > 1 else ''}"
        line, = ax.plot(curve["timesteps"], curve["mean"], marker="o", ms=3, label=f"{c['label']} ({seeds})")
        ax.fill_between(curve["timesteps"], curve["low"], curve["high"], color=line.get_color(), alpha=0.2, lw=0)
    for b in agg["baselines"]:
        if b["policy"] == "scripted":
            ax.axhline(b["success_rate"], color="black", ls="--", label="scripted (held-out scenes)")
    randoms = [b["success_rate"] for b in agg["baselines"] if b["policy"] == "random"]
    if randoms:
        ax.axhline(max(randoms), color="gray", ls=":", label="random (held-out scenes)")
    threshold = agg["configs"][0]["threshold"]
    ax.axhline(threshold, color="tab:red", lw=0.8, alpha=0.5, label=f"{threshold:.0%} target")
    ax.set_xlabel("env steps (0.1 s each)")
    ax.set_ylabel("success rate (trainer's periodic evaluation)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(title or f"mean over seeds, band: {100 * agg['confidence']:.0f} % bootstrap CI across seeds",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
