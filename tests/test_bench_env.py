"""Tests of scripts/bench_env.py: the JSON document of a tiny run and the id validation.

No speed numbers are asserted (the machine is shared and noisy): only that the
timings are finite and positive and consistent with ``env.unwrapped.dt``.
``scripts/`` is not a package, so the script is imported from its file.
"""

from __future__ import annotations

import json
import math
import os

import pytest
from _support import load_script

be = load_script("bench_env.py")

REACH = "TaskStack/Reach-v0"


def test_tiny_run_returns_and_prints_json(capsys, tmp_path):
    out = tmp_path / "bench.json"
    doc = be.main(["--steps", "30", "--repeats", "1", "--resets", "2", "--id", "Reach-v0", "--json",
                   "--no-progress", "--out", str(out)])
    printed = json.loads(capsys.readouterr().out)  # stdout is the JSON document only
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
    assert "meets_target" not in r  # only the target id gets the flag
    assert doc["setup"]["cpu_count"] == os.cpu_count()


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
