"""The trained models shipped in models/ reproduce the success rates the README reports.

Each ``models/<name>/`` holds ``model.zip`` (Stable-Baselines3), the ``config.json`` of its training
run (algorithm, env id and kwargs, hyperparameters, seeds) and ``evaluation.json``: the evaluation
that ``scripts/evaluate.py --model models/<name>/model.zip`` printed when the README table was made
(its seeds, episode count, success rate and collisions). The test re-runs that evaluation.

Tolerance: the policy (deterministic mean action) and the environment (seeded, PyBullet in DIRECT
mode) are deterministic on one machine, and the evaluation is reproduced exactly here; on other CPUs
floating-point differences in torch or PyBullet could flip an episode near a threshold, so up to
``TOLERANCE`` of the episodes (3 of 50) may differ.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(p.parent for p in MODELS.glob("*/evaluation.json"))
TOLERANCE = 0.06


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
        summary = evaluate_policy(model, cfg["env_id"], reported["n_episodes"], reported["seed"], kwargs, env=env)
    finally:
        env.close()
    assert abs(summary["success_rate"] - reported["success_rate"]) <= TOLERANCE, (summary["success_rate"], reported)
    assert abs(summary["collisions"] - reported["collisions"]) <= round(TOLERANCE * reported["n_episodes"])
