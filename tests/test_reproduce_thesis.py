"""Tests of the reference reach (taskstack.reproductions.reference_reach) and its script.

The reference case is thesis section 4.2.2 (the design document, section 5):
UR5 tool0 pose reach with three task points, k_p = 3, k_d = 2√3, 100 Hz. For a
critically damped scalar error e(t) = e₀ (1 + ωt) e^{−ωt}, ω = √k_p, the 2 %
settling time solves (1 + ωt) e^{−ωt} = 0.02: ≈ 3.37 s. The metrics themselves
are tested in test_analysis.py; scripts/reproduce_thesis.py is run once, as a
subprocess, and must write exactly the library's summary.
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

from taskstack.analysis import rotation_angle, settle_time
from taskstack.reproductions import reference_reach as reach

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_thesis.py"
DURATION = 6.0  # s, the script's default
OMEGA = math.sqrt(reach.KP)


def critically_damped_settle_time(omega: float, fraction: float = 0.02) -> float:
    """Analytic t with (1 + ωt) e^{−ωt} = fraction."""
    brentq = pytest.importorskip("scipy.optimize").brentq
    return brentq(lambda x: (1.0 + x) * math.exp(-x) - fraction, 1.0, 50.0) / omega


@pytest.fixture(scope="module")
def ref():
    return reach.run_reference(duration=DURATION)


@pytest.fixture(scope="module")
def summary(ref):
    return reach.summarize(ref)


def test_reference_target_matches_design():
    # Design document, section 5: d_1 = (0.49085, −0.2976, 0.246459) m.
    ref = reach.run_reference(duration=0.05)
    assert ref.pose_task.reference[0][0] == pytest.approx([0.49085, -0.2976, 0.246459], abs=1e-6)
    np.testing.assert_allclose(ref.target.rotation, np.eye(3))
    # k_p = 3 1/s², k_d = 2√3 1/s (critical damping), per point (3×3 gains) and for the SE(3) task.
    np.testing.assert_allclose(ref.pose_task.kp, np.broadcast_to(3.0 * np.eye(3), (3, 3, 3)))
    np.testing.assert_allclose(ref.pose_task.kd, np.broadcast_to(2.0 * math.sqrt(3.0) * np.eye(3), (3, 3, 3)))
    assert (ref.se3_task.kp, ref.se3_task.kd) == pytest.approx((3.0, 2.0 * math.sqrt(3.0)))


def test_runs_are_consistent_with_forward_kinematics(ref):
    # The task-points run's errors come from forward kinematics; the SE(3) run's from its task log:
    # both must agree with an independent FK of the logged configurations.
    fid = ref.robot.frame_id(reach.FRAME)
    model, data = ref.robot.model, ref.robot.model.createData()
    for run in (ref.task_points, ref.se3):
        for k in (0, len(run.traj.t) // 2, len(run.traj.t) - 1):
            pin.framesForwardKinematics(model, data, run.traj.q[k])
            M = data.oMf[fid]
            np.testing.assert_allclose(run.origin[k], M.translation, atol=1e-9)
            np.testing.assert_allclose(run.position_error[k], M.translation - ref.target.translation, atol=1e-9)
            angle = np.linalg.norm(pin.log3(ref.target.rotation.T @ M.rotation))
            assert run.rotation_error[k] == pytest.approx(angle, abs=1e-6)
    # The task points' world positions are tool0's pose applied to the points 0.1 m along its axes.
    P = reach.point_positions(ref)
    pin.framesForwardKinematics(model, data, ref.task_points.traj.q[-1])
    M = data.oMf[fid]
    np.testing.assert_allclose(P[-1], M.translation + reach.POINT_LENGTH * M.rotation.T, atol=1e-9)


def test_summary_structure(summary):
    assert set(summary) == {"task_points", "se3"}
    tp = summary["task_points"]
    assert {"points", "max_abs_qdd", "solver_failures"} <= set(tp)
    assert len(tp["points"]) == 3
    for p in tp["points"]:
        assert set(p) == {"initial_error_m", "settle_time_2pct_s", "final_error_m", "max_overshoot_m"}
        assert set(p["max_overshoot_m"]) == {"x", "y", "z"}
    assert {
        "initial_position_error_m", "initial_rotation_error_rad", "settle_time_2pct_s",
        "final_position_error_m", "final_rotation_error_rad", "path_length_ratio",
    } <= set(summary["se3"])
    assert json.loads(json.dumps(summary, allow_nan=False)) == summary  # plain, strict JSON


def test_task_points_critically_damped(summary):
    tp = summary["task_points"]
    assert tp["solver_failures"] == 0
    assert 0.0 < tp["max_abs_qdd"] < 50.0
    analytic = critically_damped_settle_time(OMEGA)
    # Initial point errors: (−0.6, −0.1, −0.5), (−0.4, −0.1, −0.5), (−0.5, 0, −0.5) m.
    expected_e0 = [math.sqrt(0.62), math.sqrt(0.42), math.sqrt(0.5)]
    for p, e0 in zip(tp["points"], expected_e0):
        assert p["initial_error_m"] == pytest.approx(e0, abs=1e-6)
        assert 3.0 < p["settle_time_2pct_s"] < 4.0
        assert p["final_error_m"] < 1e-3
    # Point 3 lies on the rotation axis (tool0 z ≈ world z): a pure translation, so it
    # follows the scalar critically damped law closely.
    assert tp["points"][2]["settle_time_2pct_s"] == pytest.approx(analytic, abs=0.02)
    assert tp["path_length_ratio"] >= 1.0


def test_settle_times_are_those_of_the_logged_errors(ref, summary):
    errors = ref.task_points.traj.point_errors(ref.pose_task.name)
    for i, p in enumerate(summary["task_points"]["points"]):
        norm = np.linalg.norm(errors[:, i], axis=1)
        ts = p["settle_time_2pct_s"]
        assert np.all(norm[ref.task_points.traj.t > ts] < 0.02 * norm[0])  # settled: stays below 2 %
        assert settle_time(ref.task_points.traj.t, norm) == ts


def test_task_points_do_not_overshoot(summary):
    zero_start = {(2, "y")}  # the only error component that starts at 0: point 3's y
    for i, p in enumerate(summary["task_points"]["points"]):
        for axis, value in p["max_overshoot_m"].items():
            if (i, axis) in zero_start:
                # Not an overshoot but a lateral excursion: the three per-point laws are not
                # rigid-consistent while the orientation changes (90° about z), so the
                # least-squares compromise moves point 3 ~4 mm off its straight line.
                assert value < 1e-2
            else:
                assert value < 1e-3, (i, axis, value)


def test_se3_run(summary):
    se3 = summary["se3"]
    assert se3["initial_position_error_m"] == pytest.approx(math.hypot(0.5, 0.5), abs=1e-6)
    # tool0 at q0 is rotated 90° about world z relative to the world-aligned target.
    assert se3["initial_rotation_error_rad"] > 0.0
    assert se3["initial_rotation_error_rad"] == pytest.approx(math.pi / 2, abs=1e-6)
    assert 3.0 < se3["settle_time_2pct_s"] < 4.0
    assert se3["final_position_error_m"] < 1e-3
    assert se3["final_rotation_error_rad"] < 2e-3
    assert se3["path_length_ratio"] >= 1.0
    # The SE(3) law follows the screw motion of log6: the origin path is curved.
    assert se3["path_length_ratio"] > summary["task_points"]["path_length_ratio"]


def test_task_points_and_se3_agree_on_the_rotation_they_start_from(ref):
    # Both runs start at the same configuration: the task-points run's FK angle and the SE(3) task's
    # logged log3 error are the same quantity at t = 0.
    assert ref.task_points.rotation_error[0] == pytest.approx(ref.se3.rotation_error[0], abs=1e-9)
    assert rotation_angle(ref.target.rotation.T @ ref.robot.update(ref.q0).frame(ref.robot.frame_id(reach.FRAME)).rotation) == \
        pytest.approx(math.pi / 2, abs=1e-9)


def test_script_writes_the_library_summary_and_the_figures(tmp_path, summary):
    pytest.importorskip("matplotlib")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "repro"
    result = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--duration", str(DURATION),
                             "--dt", "0.01"], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "summary.json").read_text()) == summary
    assert "Task points (PoseTask" in result.stdout and "SE(3) task (eq. 3.1)" in result.stdout
    for name in ("joints.png", "point_errors.png", "point_paths_3d.png", "se3_vs_task_points.png"):
        path = out / name
        assert path.is_file(), name
        assert path.stat().st_size > 20_000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
