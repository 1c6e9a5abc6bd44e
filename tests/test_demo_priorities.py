"""Tests of taskstack.reproductions.priorities: strict vs soft priorities and a position→pose switch.

Part 1 (thesis Fig. 1.4): task A (TCP position) and task B (wrist-centre
position) on the Panda cannot both be achieved — the two points are always
0.228 m apart, their targets are not — so ‖e_A‖ + ‖e_B‖ ≥ gap. A strict
hierarchy achieves the higher task and leaves the lower one the whole gap;
swapping the levels swaps that; soft weighting lies in between.

Part 2 (thesis 3.4.1): the switching controller goes position → pose exactly
once, at the first step whose measured position error is below ε = 0.01 m,
and the pose error then converges; the blend keeps q̈ from jumping.

scripts/demo_priorities.py is run once, as a subprocess, and must write
exactly the library's summary.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack.exceptions import InvalidParameterError
from taskstack.reproductions import priorities as prio

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "demo_priorities.py"
DURATION = 3.5  # s: long enough for the strict levels to settle and the pose to converge after the switch at ~1.7 s
DT = 0.01  # s


class Result:
    """The library's runs and summary, as a test sees them."""

    def __init__(self, runs: prio.PrioritiesResult):
        self.setup, self.conflict, self.switching = runs.setup, runs.conflict, runs.switching
        self.summary = prio.summarize(runs)


@pytest.fixture(scope="module")
def result():
    return Result(prio.run_all(DURATION, DT))


def _final(summary, mode):
    r = summary["conflicting_points"][mode]["final_residual_m"]
    return r["A"], r["B"]


# --------------------------------------------------------------------------- script and summary
def test_script_writes_the_library_summary_and_the_figures(tmp_path, result):
    pytest.importorskip("matplotlib")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "prio"
    run = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--duration", str(DURATION), "--dt", str(DT)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert json.loads((out / "summary.json").read_text(encoding="utf-8")) == result.summary
    assert "Conflicting point tasks" in run.stdout and "position -> pose" in run.stdout
    for name in ("fig_1_4_errors.png", "position_then_pose.png"):
        png = out / name
        assert png.is_file() and png.stat().st_size > 10_000, name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_is_plain_json(result):
    s = result.summary
    assert json.loads(json.dumps(s, allow_nan=False)) == s
    assert set(s["conflicting_points"]) == set(prio.MODES) == {"strict_A_over_B", "strict_B_over_A", "soft",
                                                                "soft_equal"}
    assert (s["setup"]["duration_s"], s["setup"]["dt_s"]) == (DURATION, DT)


def test_unknown_run_name_is_refused(panda):
    setup = prio.conflict_setup(panda)
    with pytest.raises(InvalidParameterError, match="unknown run 'strict'.*strict_A_over_B"):
        prio.run_conflict(panda, setup, "strict", 0.1, DT)


# --------------------------------------------------------------------------- part 1
def test_targets_conflict(result):
    setup = result.setup
    assert setup.gap > 0.05  # m: the conflict is large compared with the tolerances below
    # Each point alone is reachable: its target is the forward kinematics of a configuration within the limits.
    robot = ts.load_robot(prio.ROBOT)
    for q in (prio.Q_TARGET_A, prio.Q_TARGET_B):
        assert np.all(q > robot.lower_position_limit) and np.all(q < robot.upper_position_limit)
    # The gap rests on A and B being rigidly rigid_distance apart: check it in random configurations.
    rng = np.random.default_rng(5)
    model, data = robot.model, robot.model.createData()
    fa, fb = robot.frame_id(prio.FRAME_A), robot.frame_id(prio.FRAME_B)
    for _ in range(20):
        q = rng.uniform(robot.lower_position_limit, robot.upper_position_limit)
        pin.framesForwardKinematics(model, data, q)
        d = np.linalg.norm(data.oMf[fa].translation - data.oMf[fb].translation)
        assert d == pytest.approx(setup.rigid_distance, abs=1e-9)
    assert setup.gap == pytest.approx(abs(np.linalg.norm(setup.target_a - setup.target_b) - setup.rigid_distance))


def test_strict_a_over_b_achieves_a_and_leaves_b_the_gap(result):
    a, b = _final(result.summary, "strict_A_over_B")
    assert a < 1e-3
    assert b > 1e-2
    assert b == pytest.approx(result.setup.gap, abs=2e-3)  # the lower level gets the best it can: the whole gap


def test_strict_b_over_a_swaps_which_task_is_achieved(result):
    a, b = _final(result.summary, "strict_B_over_A")
    assert b < 1e-3
    assert a > 1e-2
    assert a == pytest.approx(result.setup.gap, abs=2e-3)


@pytest.mark.parametrize("mode", ["soft", "soft_equal"])
def test_soft_lies_between_the_two_strict_orders(result, mode):
    s = result.summary
    a_ab, b_ab = _final(s, "strict_A_over_B")
    a_ba, b_ba = _final(s, "strict_B_over_A")
    a, b = _final(s, mode)
    assert a_ab < a < a_ba
    assert b_ba < b < b_ab


def test_soft_weights_set_the_split_of_the_gap(result):
    gap = result.setup.gap
    w_a, w_b, _ = result.summary["conflicting_points"]["soft"]["level_weights"]
    a, b = _final(result.summary, "soft")  # steady state: w_A ‖e_A‖ ≈ w_B ‖e_B‖ with ‖e_A‖ + ‖e_B‖ ≈ gap
    assert a == pytest.approx(gap * w_b / (w_a + w_b), rel=0.2)
    assert b == pytest.approx(gap * w_a / (w_a + w_b), rel=0.2)
    a, b = _final(result.summary, "soft_equal")  # equal weights: about half each
    assert a == pytest.approx(gap / 2, rel=0.1)
    assert b == pytest.approx(gap / 2, rel=0.1)


def test_no_run_beats_the_conflict_gap_and_no_solve_fails(result):
    gap = result.setup.gap
    for mode, m in result.summary["conflicting_points"].items():
        a, b = _final(result.summary, mode)
        assert a + b >= gap - 1e-6, mode  # triangle inequality: the points are rigidly 0.228 m apart
        assert m["solver_failures"] == 0, mode
        assert m["max_abs_qdd_rad_s2"] <= 10.0 + 1e-9, mode  # JointBounds' default acceleration limit


def test_summary_residuals_are_the_logged_final_errors(result):
    for mode, run in result.conflict.items():
        a, b = _final(result.summary, mode)
        assert a == pytest.approx(np.linalg.norm(run.traj.tasks["A"].error[-1]), rel=1e-12)
        assert b == pytest.approx(np.linalg.norm(run.traj.tasks["B"].error[-1]), rel=1e-12)


# --------------------------------------------------------------------------- part 2
def test_switch_run_errors_are_those_of_forward_kinematics(result, panda):
    # Independent FK (pinocchio directly) of the logged configurations: the TCP position error, the
    # 3-point pose error and the orientation angle ‖log3(R_Dᵀ R)‖ of the summary's arrays.
    sw = result.switching
    model, data = panda.model, panda.model.createData()
    fid = panda.frame_id(prio.FRAME_POSE)
    D = sw.target
    points = prio.POINT_LENGTH * np.eye(3)  # the pose task's points along the TCP axes (m, TCP frame)
    for k in range(0, len(sw.traj.t), 37):
        pin.framesForwardKinematics(model, data, sw.traj.q[k])
        M = data.oMf[fid]
        assert sw.position_error[k] == pytest.approx(np.linalg.norm(M.translation - D.translation), abs=1e-12)
        world = M.translation + points @ M.rotation.T
        assert sw.pose_error[k] == pytest.approx(np.linalg.norm(world - (D.translation + points @ D.rotation.T)),
                                                 abs=1e-12)
        assert sw.orientation_error[k] == pytest.approx(np.linalg.norm(pin.log3(D.rotation.T @ M.rotation)),
                                                        abs=1e-7)
    # The target: the initial TCP pose moved by POSE_OFFSET and turned by POSE_RPY about world axes.
    start = panda.update(prio.Q0).frame(fid)
    np.testing.assert_allclose(D.translation, start.position + prio.POSE_OFFSET, atol=1e-12)
    assert math.isclose(np.linalg.norm(pin.log3(D.rotation @ start.rotation.T)),
                        np.linalg.norm(pin.log3(pin.rpy.rpyToMatrix(*prio.POSE_RPY))), abs_tol=1e-9)


def test_switch_fires_once_at_the_first_step_below_epsilon(result):
    sw = result.switching
    traj = sw.traj
    events = result.summary["position_then_pose"]["events"]
    assert len(events) == 1
    (event,) = events
    assert (event["from"], event["to"]) == ("position", "pose")
    assert "position" in event["cause"]
    pos_err = np.linalg.norm(traj.tasks[sw.position_task.name].error, axis=1)  # NaN once the task is inactive
    k = int(np.flatnonzero(pos_err < prio.SWITCH_EPSILON)[0])
    assert event["time_s"] == pytest.approx(traj.t[k], abs=1e-9)
    assert np.all(pos_err[:k] >= prio.SWITCH_EPSILON)
    phases = traj.extra["phase"]
    assert phases[:k] == ["position"] * k
    assert phases[k:] == ["pose"] * (len(phases) - k)
    assert result.summary["position_then_pose"]["first_time_position_error_below_epsilon_s"] == pytest.approx(traj.t[k])


def test_pose_error_converges_after_the_switch(result):
    sw = result.switching
    k = int(round(sw.controller.events[0].time / sw.traj.dt))
    pose_log = np.linalg.norm(sw.traj.tasks[sw.pose_task.name].error, axis=1)
    assert np.all(np.isnan(pose_log[:k])) and not np.any(np.isnan(pose_log[k:]))  # active only in phase "pose"
    np.testing.assert_allclose(sw.pose_error[k:], pose_log[k:], atol=1e-9)  # FK error = logged error where active
    final = result.summary["position_then_pose"]["final_error"]
    assert final["pose_m"] < 0.1 * sw.pose_error[k]
    assert final["position_m"] < prio.SWITCH_EPSILON  # the pose task keeps the position it inherited
    assert result.summary["position_then_pose"]["solver_failures"] == 0


def test_blend_keeps_qdd_continuous(result):
    step = result.summary["position_then_pose"]["max_qdd_step_change_rad_s2"]
    assert step["blend"] < 0.25 * step["no_blend"]
    assert step["blend"] < 1.0  # rad/s² per 10 ms step
    assert [(e.source, e.target) for e in result.switching.events_no_blend] == [("position", "pose")]
