"""The trained models shipped in models/ reproduce the success rates the README reports.

Each ``models/<name>/`` holds ``model.zip`` (Stable-Baselines3), the ``config.json`` of its training
run (algorithm, env id and kwargs, hyperparameters, seeds) and ``evaluation.json``: the evaluation
that ``scripts/evaluate.py --model models/<name>/model.zip`` printed when the README table was made
(its seeds, episode count, success rate and collisions, and every episode's seed, success, steps and
collision). The test re-runs the first :data:`CHECKED` of those episodes and compares them one by one.

Episode by episode is sharper than the aggregate: a success rate within a tolerance can hide two episodes
that swapped outcomes, a per-episode comparison cannot. 20 episodes of the 50 keep both outcomes in the
check (7–10 successes and 10–13 failures of the references agent) at 40 % of the time.

Tolerance: the policy (deterministic mean action) and the environment (seeded, PyBullet in DIRECT
mode) are deterministic on one machine, and the episodes are reproduced exactly here; on other CPUs
floating-point differences in torch or PyBullet could change an episode near a threshold, so up to
``TOLERANCE`` of the checked episodes (1 of 20) may differ.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(p.parent for p in MODELS.glob("*/evaluation.json"))
TOLERANCE = 0.06
#: Episodes re-run per model: the first ones of its evaluation.json.
CHECKED = 20


def test_the_flagship_model_is_shipped():
    """The README's flagship (SAC correcting the scripted policy on ReachGazeAvoid-v0) and the best pure
    SAC + HER agent (references action mode) are in the repository."""
    names = [p.name for p in SHIPPED]
    assert "sac_rga_residual" in names and "sac_rga_refs" in names, names
    for folder in SHIPPED:
        assert (folder / "model.zip").stat().st_size < 5_000_000  # small files only


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_model_reproduces_its_reported_evaluation(folder):
    pytest.importorskip("stable_baselines3")
    from taskstack.policies.evaluation import evaluate_policy, make_env
    from taskstack.policies.sb3 import load_model, read_config, set_torch_threads

    set_torch_threads(1)
    reported = json.loads((folder / "evaluation.json").read_text())
    cfg = read_config(folder / "model.zip")
    assert cfg is not None and cfg["env_id"] == reported["env_id"]
    kwargs = dict(cfg.get("env_kwargs") or {})
    env = make_env(cfg["env_id"], kwargs)
    try:
        model = load_model(folder / "model.zip")
        summary = evaluate_policy(model, cfg["env_id"], CHECKED, reported["seed"], kwargs, env=env)
    finally:
        env.close()
    assert summary["episode_seed"] == reported["episode_seed"][:CHECKED]
    fields = ("episode_success", "episode_steps", "episode_collision")
    again = list(zip(*(summary[f] for f in fields)))
    recorded = list(zip(*(reported[f][:CHECKED] for f in fields)))
    differ = [(seed, a, r) for seed, a, r in zip(summary["episode_seed"], again, recorded) if a != r]
    assert len(differ) <= int(TOLERANCE * CHECKED), differ  # (seed, (success, steps, collision) now, recorded)
    # the recorded aggregate is the recorded episodes' (the README quotes the aggregate)
    assert reported["success_rate"] == sum(reported["episode_success"]) / reported["n_episodes"]
    assert reported["collisions"] == sum(reported["episode_collision"])
