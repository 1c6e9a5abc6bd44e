"""Multi-seed sweeps on Ray Tune and their aggregation (policies/sweep.py, policies/aggregate.py, scripts/sweep.py).

* A tiny sweep (2 trials × 256 env steps: a residual SAC and a PPO trial) runs end to end on a
  local Ray; its trial folders hold what ``scripts/train.py`` writes plus the held-out report,
  whose evaluation is re-run independently; Ray Tune received the periodic evaluations; rerunning
  the sweep reruns nothing; a trained-but-unevaluated and an interrupted trial resume as documented;
  a folder of another specification is refused.
* The statistics (IQM, stratified-bootstrap intervals, bands) are checked against independent
  computations: the IQM by sorting by hand, the intervals against the *exact* bootstrap
  distribution (every resample enumerated), the stratification with two tasks enumerated separately.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ray

from taskstack import envs  # noqa: F401  (registers the ids)
from taskstack.policies import aggregate as agg
from taskstack.policies.sb3 import evaluate_run, learning_curve
from taskstack.policies.sweep import (CONFIGS, HELD_OUT_SEEDS, SWEEP_ENV, SweepSettings, TrainingConfig, Trial, aggregate_sweep,
                            check_seeds, run_sweep, run_trial, sweep_status, trial_grid, trial_spec, trial_state)

REPO = Path(__file__).resolve().parents[1]

TINY_SAC = TrainingConfig("tiny_sac", "SAC residual (tiny)", "sac", "taskstack.policies.residual:TaskStackResidual/ReachGazeAvoid-v0",
                          {}, {"replay_buffer_class": None, "learning_starts": 64, "batch_size": 32,
                               "policy_kwargs": {"net_arch": [16]}}, n_seeds=1)
TINY_PPO = TrainingConfig("tiny_ppo", "PPO (tiny)", "ppo", SWEEP_ENV, {"action_mode": "references"},
                          {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [16]}},
                          n_seeds=1)
TINY = SweepSettings(budget=256, eval_freq=128, n_eval_episodes=1, checkpoint_freq=128, heldout_episodes=2)
TRIALS = [Trial(TINY_SAC, 0), Trial(TINY_PPO, 3)]


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    import torch

    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def _mtimes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The tiny sweep, run once on a local 2-CPU Ray (shut down afterwards)."""
    root = tmp_path_factory.mktemp("sweep")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        outcome = run_sweep(TRIALS, TINY, root, verbose=0)
    finally:
        ray.shutdown()
    return root, outcome


def test_tiny_sweep_trial_folders(sweep):
    root, outcome = sweep
    assert outcome.failed == [] == outcome.unfinished == outcome.skipped
    assert sorted(outcome.ran) == sorted(t.name for t in TRIALS)
    for t in TRIALS:
        folder = root / "trials" / t.name
        cfg = json.loads((folder / "config.json").read_text())
        assert cfg["status"] == "done" and cfg["algo"] == t.config.algo and cfg["seed"] == t.seed
        assert cfg["total_timesteps"] == TINY.budget and cfg["num_timesteps"] >= TINY.budget
        assert cfg["torch_threads"] == 1 and cfg["eval_seed"] == t.seed + 10_000
        for name in ("best_model.zip", "final_model.zip", "evaluations.npz", "trial.json", "report.json"):
            assert (folder / name).is_file(), name
        assert sorted(p.name for p in (folder / "checkpoints").iterdir()) == ["model_128_steps.zip", "model_256_steps.zip"]
        header, *rows = (folder / "progress.csv").read_text().splitlines()
        assert "time/total_timesteps" in header.split(",") and rows
        steps, success = learning_curve(folder)
        assert steps.tolist() == [128, 256] and np.all((0 <= success) & (success <= 1))
        report = json.loads((folder / "report.json").read_text())
        assert report["config"] == t.config.name and report["seed"] == t.seed and report["budget"] == TINY.budget
        assert report["curve"]["timesteps"] == [128, 256] and report["curve"]["success_rate"] == success.tolist()
        held = report["heldout"]
        assert held["episode_seed"] == list(range(HELD_OUT_SEEDS.start, HELD_OUT_SEEDS.start + TINY.heldout_episodes))
        # the held-out evaluation, re-run independently of the sweep, gives the same episodes
        again = evaluate_run(folder, TINY.heldout_episodes, HELD_OUT_SEEDS.start)
        assert again["episode_success"] == held["episode_success"] and again["episode_steps"] == held["episode_steps"]
        assert held["env_kwargs"]["reward_type"] == "dense"


def test_tiny_sweep_reported_evaluations_to_ray(sweep):
    root, _ = sweep
    for t in TRIALS:
        (result_file,) = (root / "ray").glob(f"run_*/{t.name}/result.json")
        results = [json.loads(line) for line in result_file.read_text().splitlines()]
        curve = json.loads((root / "trials" / t.name / "report.json").read_text())["curve"]
        periodic = [r for r in results if "eval_reward" in r]
        assert [r["timesteps"] for r in periodic] == curve["timesteps"]
        assert [r["eval_success"] for r in periodic] == curve["success_rate"]
        assert results[-1]["heldout_success"] == json.loads(
            (root / "trials" / t.name / "report.json").read_text())["heldout"]["success_rate"]
    status = {r.name: r for r in sweep_status(root)}
    assert set(status) == {t.name for t in TRIALS} and all(r.state == "done" and r.timesteps == 256
                                                          for r in status.values())


def test_rerun_skips_finished_trials(sweep):
    root, _ = sweep
    before = _mtimes(root / "trials")
    assert not ray.is_initialized()
    outcome = run_sweep(TRIALS, TINY, root, verbose=0)  # nothing to run: Ray is not even started
    assert outcome.ran == [] and outcome.failed == [] and sorted(outcome.skipped) == sorted(t.name for t in TRIALS)
    assert _mtimes(root / "trials") == before and not ray.is_initialized()
    log = [json.loads(line) for line in (root / "sweep_log.jsonl").read_text().splitlines()]
    assert len(log) == 2 and sorted(log[0]["ran"]) == sorted(log[1]["skipped"])


def test_resume_states_and_mismatch(sweep, tmp_path):
    root, _ = sweep
    spec = trial_spec(TRIALS[1], TINY, root)
    folder = Path(spec["trial_dir"])
    assert trial_state(spec) == "done"
    with pytest.raises(ValueError, match="settings"):  # another budget in the same folder: refused, not reused
        run_sweep([TRIALS[1]], TINY._replace(budget=512), root, verbose=0)
    # trained but not evaluated: only the evaluation runs, the training files stay as they are
    report = json.loads((folder / "report.json").read_text())
    (folder / "report.json").unlink()
    trained = _mtimes(folder)
    assert trial_state(spec) == "trained"
    assert run_trial(spec)["heldout"]["episode_success"] == report["heldout"]["episode_success"]
    assert {k: v for k, v in _mtimes(folder).items() if k != "report.json"} == trained
    # interrupted during training: the folder is wiped (no stale file survives) and trained again
    cfg = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(dict(cfg, status="running")))
    (folder / "report.json").unlink()
    (folder / "checkpoints" / "model_9999_steps.zip").write_text("stale")
    assert trial_state(spec) == "partial"
    again = run_trial(spec)
    assert not (folder / "checkpoints" / "model_9999_steps.zip").exists() and trial_state(spec) == "done"
    assert again["curve"]["timesteps"] == [128, 256]


def test_aggregate_sweep_end_to_end(sweep, tmp_path):
    root, _ = sweep
    out = tmp_path / "agg"
    result = aggregate_sweep(out, root, reps=1000)
    assert sorted(p.name for p in (out / "trials").iterdir()) == sorted(f"{t.name}.json" for t in TRIALS)
    for name in ("aggregate.json", "table.md", "baselines.json", "sweep_log.json"):
        assert (out / name).is_file(), name
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    by_name = {c["name"]: c for c in result["configs"]}
    assert set(by_name) == {"tiny_sac", "tiny_ppo"}
    for t in TRIALS:
        report = json.loads((root / "trials" / t.name / "report.json").read_text())
        c = by_name[t.config.name]
        assert c["per_seed_success"] == [report["heldout"]["success_rate"]] and c["seeds"] == [t.seed]
        assert c["collisions"] == report["heldout"]["collisions"] and c["episodes"] == TINY.heldout_episodes
    assert {b["name"] for b in result["baselines"]} == {"scripted", "random (references)", "random (joint)"}
    assert result["heldout"] == {"seed": HELD_OUT_SEEDS.start, "n_episodes": TINY.heldout_episodes}
    reports = [json.loads((out / "trials" / f"{t.name}.json").read_text()) for t in TRIALS]
    assert result["sweep"]["env_steps"] == sum(r["train"]["num_timesteps"] for r in reports)
    assert result["sweep"]["wall_time_s"] > 0
    table = (out / "table.md").read_text()
    assert TINY_SAC.label in table and TINY_PPO.label in table and "scripted" in table
    # the CLI re-derives the same aggregate from the copied reports alone (no sweep folder, no training)
    (out / "aggregate.json").unlink()
    subprocess.run([sys.executable, str(REPO / "scripts" / "sweep.py"), "aggregate", "--out", str(out), "--reps", "1000"],
                   check=True, capture_output=True, cwd=REPO)
    assert json.loads((out / "aggregate.json").read_text()) == json.loads(json.dumps(result))


# ----------------------------------------------------------------------------------------------------
# Statistics against independent computations
# ----------------------------------------------------------------------------------------------------

def _iqm_by_hand(x) -> float:
    """Sort and drop floor(n/4) runs at each end (the 25 % trimmed mean), without scipy."""
    s = sorted(float(v) for v in x)
    k = len(s) // 4
    middle = s[k:len(s) - k]
    return sum(middle) / len(middle)


def _exact_bootstrap(x, stat) -> np.ndarray:
    """The statistic of every one of the n^n equally likely resamples of x (with replacement)."""
    x = np.asarray(x, float)
    return np.array([stat(x[list(idx)]) for idx in itertools.product(range(len(x)), repeat=len(x))])


def test_iqm_matches_sorting_by_hand_and_rliable():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for n in range(1, 14):
        for _ in range(5):
            x = rng.uniform(size=n)
            assert agg.iqm(x) == pytest.approx(_iqm_by_hand(x), abs=1e-12)
            assert agg.iqm(x) == pytest.approx(float(metrics.aggregate_iqm(x[:, None])), abs=1e-12)


@pytest.mark.parametrize("case", range(3))
def test_intervals_match_the_exact_bootstrap_distribution(case):
    rng = np.random.default_rng(100 + case)
    x = rng.uniform(size=5)
    got = agg.interval_estimates(x, reps=5_000, seed=case)
    for key, stat in (("mean", np.mean), ("iqm", _iqm_by_hand)):
        dist = _exact_bootstrap(x, stat)
        iv = got[key]
        assert iv.estimate == pytest.approx(stat(x), abs=1e-12)
        # Monte-Carlo percentiles of 5,000 resamples (sd 0.2 % of probability): within ±1 % of the exact ones
        assert np.quantile(dist, 0.015) <= iv.low <= np.quantile(dist, 0.035), key
        assert np.quantile(dist, 0.965) <= iv.high <= np.quantile(dist, 0.985), key


def test_intervals_are_stratified_by_task():
    """Runs × 2 tasks: runs are resampled within each task independently (not whole rows)."""
    rng = np.random.default_rng(7)
    x = rng.uniform(size=(3, 2))
    means = [(a.mean() + b.mean()) / 2 for a in _exact_columns(x[:, 0]) for b in _exact_columns(x[:, 1])]
    got = agg.interval_estimates(x, reps=5_000, seed=1)["mean"]
    assert got.estimate == pytest.approx(x.mean())
    assert np.quantile(means, 0.015) <= got.low <= np.quantile(means, 0.035)
    assert np.quantile(means, 0.965) <= got.high <= np.quantile(means, 0.985)
    # whole-row resampling would give a different (here: wider or narrower) distribution's tails
    rows = _exact_bootstrap(np.arange(3), lambda idx: x[idx.astype(int)].mean())
    assert not np.isclose(np.quantile(rows, 0.025), np.quantile(means, 0.025))


def _exact_columns(col):
    col = np.asarray(col)
    return [col[list(idx)] for idx in itertools.product(range(len(col)), repeat=len(col))]


def test_curve_band_matches_the_exact_pointwise_bootstrap():
    rng = np.random.default_rng(3)
    curves = rng.uniform(size=(4, 3))
    mean, low, high = agg.curve_band(curves, reps=5_000, seed=2)
    np.testing.assert_allclose(mean, curves.mean(axis=0), atol=1e-12)
    for j in range(3):
        dist = _exact_bootstrap(curves[:, j], np.mean)
        assert np.quantile(dist, 0.015) <= low[j] <= np.quantile(dist, 0.035)
        assert np.quantile(dist, 0.965) <= high[j] <= np.quantile(dist, 0.985)


def test_intervals_reproducible_and_leave_numpy_global_state_alone():
    x = [0.2, 0.9, 0.5, 0.7]
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    a = agg.interval_estimates(x, reps=500, seed=5)
    assert np.array_equal(np.random.get_state()[1], state)
    assert agg.interval_estimates(x, reps=500, seed=5) == a


def test_steps_to_threshold_matches_a_loop():
    rng = np.random.default_rng(11)
    for _ in range(50):
        t = np.cumsum(rng.integers(1, 5, size=8)) * 1000
        s = rng.uniform(size=8)
        expected = next((int(ti) for ti, si in zip(t, s) if si >= 0.9), None)
        assert agg.steps_to_threshold(t, s) == expected


def _report(config, seed, success, collisions=0, time_s=1.0, budget=1000, heldout_seed=2000, steps=(500, 1000)):
    n = 10
    ok = [i < round(success * n) for i in range(n)]
    return {"config": config, "label": config.upper(), "algo": "sac", "env_id": SWEEP_ENV, "seed": seed, "budget": budget,
            "heldout": {"seed": heldout_seed, "n_episodes": n, "success_rate": sum(ok) / n, "collisions": collisions,
                        "mean_time_to_success_s": time_s if any(ok) else None, "mean_return": -float(seed),
                        "action_mode": "references"},
            "curve": {"timesteps": list(steps), "success_rate": [success / 2, success]},
            "train": {"steps_per_s": 100.0 + seed, "wall_time_s": 10.0, "num_timesteps": budget}}


def test_aggregate_records_per_configuration():
    reports = [_report("a", 2, 0.3, 1, 2.0), _report("a", 0, 1.0, 0, 1.0), _report("a", 1, 0.0, 2),
               _report("b", 0, 0.5)]
    result = agg.aggregate(reports, reps=500)
    a = {c["name"]: c for c in result["configs"]}["a"]
    assert a["seeds"] == [0, 1, 2] and a["per_seed_success"] == [1.0, 0.0, 0.3]
    assert a["collisions"] == 3 and a["episodes"] == 30
    assert a["mean_time_to_success_s"] == pytest.approx(1.5)  # the seed without a success is left out
    assert a["steps_to_threshold"] == [1000, None, None] and a["median_steps_to_threshold"] == 1000
    assert a["success"]["mean"]["estimate"] == pytest.approx(np.mean([1.0, 0.0, 0.3]))
    assert a["success"]["mean"]["low"] <= a["success"]["mean"]["estimate"] <= a["success"]["mean"]["high"]
    np.testing.assert_allclose(a["curve"]["mean"], [np.mean([0.5, 0.0, 0.15]), np.mean([1.0, 0.0, 0.3])])
    table = agg.markdown_table(result)
    assert "| A |" in table and "1.00, 0.00, 0.30" in table and "3 / 30" in table


@pytest.mark.parametrize("bad", ["budget", "heldout_seed", "steps"])
def test_aggregate_refuses_reports_that_do_not_fit(bad):
    other = {"budget": {"budget": 2000}, "heldout_seed": {"heldout_seed": 1000}, "steps": {"steps": (400, 1000)}}[bad]
    with pytest.raises(ValueError):
        agg.aggregate([_report("a", 0, 0.5), _report("a", 1, 0.5, **other)], reps=500)


def test_bad_input():
    with pytest.raises(ValueError, match="finite"):
        agg.interval_estimates([0.5, math.nan], reps=500)
    with pytest.raises(ValueError, match="reps"):
        agg.interval_estimates([0.5, 0.6], reps=10)
    with pytest.raises(ValueError, match="sac_residual"):
        trial_grid(["nope"])
    with pytest.raises(ValueError, match="held-out"):
        check_seeds([Trial(CONFIGS["sac_residual"], HELD_OUT_SEEDS.start)], SweepSettings())
    with pytest.raises(ValueError, match="no trial reports"):
        agg.aggregate([])


def test_readme_grid():
    """The README's sweep: 5 configurations, 5 + 5 + 3 + 3 + 3 seeds, held-out seeds disjoint from the trainers'."""
    trials = trial_grid()
    counts = {name: sum(t.config.name == name for t in trials) for name in CONFIGS}
    assert counts == {"sac_residual": 5, "sac_workspace": 5, "sac_joint": 3, "ppo_workspace": 3, "ppo_joint": 3}
    check_seeds(trials, SweepSettings())
    assert CONFIGS["sac_residual"].hyperparams == {"replay_buffer_class": None}
    assert {CONFIGS[n].env_kwargs.get("action_mode") for n in ("sac_joint", "ppo_joint")} == {"joint"}


def test_cli_status_and_bad_arguments(sweep):
    root, _ = sweep
    script = [sys.executable, str(REPO / "scripts" / "sweep.py")]
    out = subprocess.run(script + ["status", "--sweep-dir", str(root)], check=True, capture_output=True, text=True,
                         cwd=REPO).stdout
    assert "2 of 2 trials done" in out and all(t.name in out for t in TRIALS)
    bad = subprocess.run(script + ["run", "--budget", "0", "--sweep-dir", str(root)], capture_output=True, text=True,
                         cwd=REPO)
    assert bad.returncode == 2 and "--budget must be >= 1" in bad.stderr
    bad = subprocess.run(script + ["run", "--configs", "nope"], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "sac_residual" in bad.stderr
