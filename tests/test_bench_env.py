"""Tests of scripts/bench_env.py: the JSON document of a tiny run and the id validation.

No speed numbers are asserted (the machine is shared and noisy): only that the
timings are finite and positive and consistent with ``env.unwrapped.dt``.
``scripts/`` is not a package, so the script is imported from its file.
"""

from __future__ import annotations

import json
import math
import os
import statistics

import pytest
from _support import load_script

be = load_script("bench_env.py")

REACH = "TaskStack/Reach-v0"


def test_tiny_run_returns_and_prints_json(capfd, tmp_path):
    out = tmp_path / "bench.json"
    doc = be.main(["--steps", "30", "--repeats", "1", "--resets", "2", "--id", "Reach-v0", "--json",
                   "--no-progress", "--out", str(out)])
    printed = json.loads(capfd.readouterr().out)  # stdout (the descriptor) is the JSON document only
    assert printed == doc
    assert json.loads(out.read_text(encoding="utf-8")) == doc
    assert set(doc["results"]) == {REACH}
    assert set(doc["results"][REACH]) == {"default"}
    r = doc["results"][REACH]["default"]
    for key in ("steps_per_s", "reset_ms", "make_s"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["dt_s"] == pytest.approx(0.1)
    assert r["sim_s_per_wall_s"] == pytest.approx(r["steps_per_s"] * 0.1)
    assert r["control_dt_s"] == pytest.approx(0.05)
    assert r["physics_dt_s"] == pytest.approx(0.005)
    assert r["kwargs"] == {}
    assert "meets_target" not in r  # only the target id gets the flag, and only with --compare
    assert r["peer"] is None and r["ratio"] is None
    assert doc["setup"]["cpu_count"] == os.cpu_count()
    assert doc["setup"]["versions"]["pybullet"] is not None


def test_compare_reports_the_ratio_of_its_own_rates(capfd, monkeypatch):
    pytest.importorskip("panda_gym")
    monkeypatch.setattr(be, "TARGET_ID", REACH)  # the flag's logic, on the cheapest id
    doc = be.main(["--steps", "20", "--repeats", "2", "--resets", "1", "--id", "Reach-v0", "--compare",
                   "--json", "--no-progress"])
    # panda-gym's connection prints its options from C: they must not reach the JSON on stdout
    assert json.loads(capfd.readouterr().out) == doc
    r = doc["results"][REACH]["default"]
    peer = r["peer"]
    assert peer["id"] == "PandaReach-v3"
    assert peer["dt_s"] == pytest.approx(0.04)  # 20 substeps of 2 ms
    assert len(peer["steps_per_s_repeats"]) == len(r["steps_per_s_repeats"]) == 2
    assert peer["steps_per_s"] == pytest.approx(statistics.median(peer["steps_per_s_repeats"]))
    assert peer["sim_s_per_wall_s"] == pytest.approx(peer["steps_per_s"] * 0.04)
    assert r["ratio"] == pytest.approx(r["sim_s_per_wall_s"] / peer["sim_s_per_wall_s"])
    assert r["meets_target"] == (r["ratio"] >= be.TARGET_RATIO)
    assert doc["params"]["peer"] == "PandaReach-v3" and doc["params"]["compare"] is True


def test_full_id_is_accepted():
    assert be.resolve_id("TaskStack/Reach-v0") == REACH
    assert be.resolve_id("Reach-v0") == REACH


def test_unknown_id_is_an_argparse_error_listing_valid_ids(capsys):
    with pytest.raises(SystemExit) as exc:
        be.main(["--id", "NoSuchEnv-v0", "--json", "--no-progress"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "NoSuchEnv-v0" in err
    for env_id in ("Reach-v0", "ReachGaze-v0", "ReachGazeAvoid-v0", "ReachGazeAvoidMoving-v0"):
        assert env_id in err
