"""Tests of scripts/bench.py: the interleaved timing, the pink comparison and its problems.

No speed numbers are asserted (the machine is shared and noisy): only that the
reported ratio is the ratio of the reported medians, that the loops take turns
as documented, and that each pink problem is the case's problem (same frame,
target and rest pose), so that the ratio compares like with like.
``scripts/`` is not a package, so the script is imported from its file.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pinocchio as pin
import pytest
from _support import load_script

bench = load_script("bench.py")
common = load_script("_common.py")


class _Recorder:
    """A fake closed loop: each step appends its name to a shared log and 'takes' a fixed time."""

    def __init__(self, name: str, log: list, micros: float):
        self.name, self.log, self.micros = name, log, micros

    def step(self) -> float:
        self.log.append(self.name)
        return self.micros


def test_loops_take_turns_in_blocks_after_their_warmups():
    log: list[str] = []
    a, b = _Recorder("a", log, 1.0), _Recorder("b", log, 2.0)
    ta, tb = bench.time_interleaved([a, b], steps=7, warmup=2, block=3)
    assert log == list("aabb" + "aaabbb" + "aaabbb" + "ab")
    np.testing.assert_array_equal(ta, np.full(7, 1.0))
    np.testing.assert_array_equal(tb, np.full(7, 2.0))


def _frame_error(loop) -> tuple[float, float]:
    """Position (m) and rotation (rad) error of the loop's frame at its current q, computed afresh."""
    data = loop.model.createData()
    pin.framesForwardKinematics(loop.model, data, loop.q)
    pose = data.oMf[loop.model.getFrameId(loop.frame)]
    return (float(np.linalg.norm(pose.translation - loop.target.translation)),
            float(np.linalg.norm(pin.log3(pose.rotation.T @ loop.target.rotation))))


def test_compare_reports_the_ratio_of_its_own_medians(capfd):
    pytest.importorskip("pink")
    cases = ["ur5_task_points", "panda_pose_posture_bounds"]
    argv = ["--steps", "30", "--warmup", "5", "--block", "7", "--compare", "--json"]
    doc = bench.main(argv + [a for c in cases for a in ("--case", c)])
    assert json.loads(capfd.readouterr().out) == doc  # stdout is the JSON document only
    assert list(doc["cases"]) == cases
    assert doc["setup"]["cpu_count"] == os.cpu_count()
    assert doc["setup"]["versions"]["pin-pink"] is not None
    assert doc["params"]["compare"] and doc["params"]["peer_solver"] == "daqp"
    for name, r in doc["cases"].items():
        assert r["peer"] == bench.CASES[name].peer and r["same_problem"] is True
        assert r["peer"] in doc["peers"]
        for prefix in ("", "peer_"):
            lo, mid, hi = (r[f"{prefix}{k}_us"] for k in ("p10", "median", "p90"))
            assert 0 < lo <= mid <= hi
        assert r["ratio"] == pytest.approx(r["median_us"] / r["peer_median_us"])


def test_without_compare_there_is_no_ratio(capfd):
    doc = bench.main(["--steps", "5", "--warmup", "1", "--case", "ur5_task_points"])
    out = capfd.readouterr().out
    assert "× pink" not in out and "ur5_task_points" in out
    r = doc["cases"]["ur5_task_points"]
    assert r["ratio"] is None and r["peer"] is None and r["median_us"] > 0


def test_ur5_case_and_its_pink_problem_reach_the_same_configuration():
    pytest.importorskip("pink")
    ours = bench.CASES["ur5_task_points"].build("dual_active_set")
    theirs = bench.PEERS["pink_ur5_frame"][1]()
    np.testing.assert_array_equal(ours.q, theirs.q)
    assert ours.target.isApprox(theirs.target) and ours.frame == theirs.frame
    assert _frame_error(ours)[0] > 0.5  # the target is far from the start
    for _ in range(1000):
        ours.step()
        theirs.step()
    for loop in (ours, theirs):
        position, rotation = _frame_error(loop)
        assert position < 1e-4 and rotation < 1e-3
    np.testing.assert_allclose(ours.q, theirs.q, atol=1e-3)  # the same inverse-kinematics branch


def test_panda_case_and_its_pink_problem_rest_at_about_the_same_pose_within_limits():
    pytest.importorskip("pink")
    ours = bench.CASES["panda_pose_posture_bounds"].build("dual_active_set")
    theirs = bench.PEERS["pink_panda_pose_posture_limits"][1]()
    start = _frame_error(ours)[0]
    for _ in range(1000):
        ours.step()
        theirs.step()
    model = ours.model
    for loop in (ours, theirs):
        assert np.all(loop.q >= model.lowerPositionLimit) and np.all(loop.q <= model.upperPositionLimit)
        position, rotation = _frame_error(loop)
        assert position < 0.05 * start and rotation < 0.1  # both trade a little pose for the posture
    assert np.max(np.abs(ours.q - theirs.q)) < 0.1


def test_quiet_native_output_discards_descriptor_writes_inside_only(capfd):
    os.write(1, b"before\n")
    with common.quiet_native_output(1, 2):
        os.write(1, b"native stdout\n")
        os.write(2, b"native stderr\n")
    os.write(1, b"after\n")
    out, err = capfd.readouterr()
    assert out == "before\nafter\n" and err == ""
