"""Tests of scripts/reproduce_thesis.py: its metric functions and the reference reach it reproduces.

The reference case is DESIGN.md section 5 (thesis section 4.2.2): UR5 tool0
pose reach with three task points, k_p = 3, k_d = 2√3, 100 Hz. For a
critically damped scalar error e(t) = e₀ (1 + ωt) e^{−ωt}, ω = √k_p, the 2 %
settling time solves (1 + ωt) e^{−ωt} = 0.02: ≈ 3.37 s.

``scripts/`` is not a package, so the script is imported from its file.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _support import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_thesis.py"




rt = load_script("reproduce_thesis.py")

OMEGA = math.sqrt(3.0)


def critically_damped_settle_time(omega: float, fraction: float = 0.02) -> float:
    """Analytic t with (1 + ωt) e^{−ωt} = fraction."""
    brentq = pytest.importorskip("scipy.optimize").brentq
    x = brentq(lambda x: (1.0 + x) * math.exp(-x) - fraction, 1.0, 50.0)
    return x / omega


# ---------------------------------------------------------------- settle_time
class TestSettleTime:
    @pytest.mark.parametrize("amplitude", [1.0, 0.7071, -0.25])
    def test_critically_damped_matches_analytic(self, amplitude):
        t = np.arange(0.0, 8.0, 0.01)
        e = amplitude * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)
        expected = critically_damped_settle_time(OMEGA)
        assert expected == pytest.approx(3.368, abs=1e-3)
        # Linear interpolation between samples: error O(dt²), far below dt.
        assert rt.settle_time(t, np.abs(e)) == pytest.approx(expected, abs=1e-4)

    def test_other_fraction(self):
        t = np.arange(0.0, 10.0, 0.005)
        e = (1.0 + 2.0 * t) * np.exp(-2.0 * t)
        assert rt.settle_time(t, e, fraction=0.05) == pytest.approx(critically_damped_settle_time(2.0, 0.05), abs=1e-4)

    def test_last_exit_counts_not_first(self):
        # Dips below 2 % at t = 1, comes back to 0.5 at t = 2, then 0 at t = 3:
        # the threshold 0.02 is crossed for good between t = 2 and 3, at 2 + (0.5 − 0.02)/0.5.
        t = np.arange(6.0)
        e = np.array([1.0, 0.01, 0.5, 0.0, 0.0, 0.0])
        assert rt.settle_time(t, e) == pytest.approx(2.96)

    def test_combined_criterion_is_the_later_signal(self):
        t = np.arange(0.0, 12.0, 0.01)
        fast = (1.0 + 2.0 * t) * np.exp(-2.0 * t)
        slow = 3.0 * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)  # own initial value: scale-free
        both = rt.settle_time(t, np.column_stack([fast, slow]))
        assert both == pytest.approx(critically_damped_settle_time(OMEGA), abs=1e-4)
        assert both == pytest.approx(max(rt.settle_time(t, fast), rt.settle_time(t, slow)))

    def test_never_settles_is_nan(self):
        t = np.linspace(0.0, 1.0, 11)
        assert math.isnan(rt.settle_time(t, np.exp(-t)))

    def test_zero_start_columns_are_ignored_and_all_zero_raises(self):
        t = np.linspace(0.0, 10.0, 1001)
        e = (1.0 + t) * np.exp(-t)
        expected = critically_damped_settle_time(1.0)
        assert rt.settle_time(t, np.column_stack([e, np.zeros_like(t)])) == pytest.approx(expected, abs=1e-4)
        with pytest.raises(ValueError):
            rt.settle_time(t, np.zeros_like(t))

    def test_bad_shapes_raise(self):
        with pytest.raises(ValueError):
            rt.settle_time(np.arange(5.0), np.ones(4))
        with pytest.raises(ValueError):
            rt.settle_time(np.arange(5.0), np.ones(5), fraction=0.0)


# ------------------------------------------------------------------ overshoot
class TestOvershoot:
    def test_critically_damped_has_none(self):
        t = np.linspace(0.0, 10.0, 2001)
        assert rt.overshoot(-0.6 * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)) == 0.0

    @pytest.mark.parametrize("amplitude", [1.0, -0.3])
    def test_zero_crossing_signal(self, amplitude):
        # e(t) = a (1 − ωt) e^{−ωt} crosses zero at t = 1/ω and peaks on the other
        # side at t = 2/ω with e = −a e^{−2}: overshoot |a| e^{−2}.
        omega = 2.0
        t = np.linspace(0.0, 10.0, 100001)
        e = amplitude * (1.0 - omega * t) * np.exp(-omega * t)
        assert rt.overshoot(e) == pytest.approx(abs(amplitude) * math.exp(-2.0), rel=1e-6)

    @pytest.mark.parametrize("sign", [1.0, -1.0])
    def test_zero_start_uses_largest_excursion(self, sign):
        # e(t) = ±0.2 t e^{−t}: largest |e| is 0.2/e at t = 1.
        t = np.linspace(0.0, 10.0, 10001)
        assert rt.overshoot(sign * 0.2 * t * np.exp(-t)) == pytest.approx(0.2 / math.e, rel=1e-6)

    def test_tiny_start_counts_as_zero(self):
        e = np.array([1e-12, 0.003, -0.004, 0.0])
        assert rt.overshoot(e) == pytest.approx(0.004)
        # Just above the tolerance: a positive start, only the negative side counts.
        assert rt.overshoot(np.array([1e-6, 0.003, -0.004, 0.0])) == pytest.approx(0.004)
        assert rt.overshoot(np.array([1e-6, 0.003, 0.001, 0.0])) == 0.0


# ---------------------------------------------------------- path_length_ratio
class TestPathLengthRatio:
    def test_right_angle_is_sqrt2(self):
        s = np.linspace(0.0, 1.0, 50)
        leg1 = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
        leg2 = np.column_stack([np.ones_like(s), s, np.zeros_like(s)])
        assert rt.path_length_ratio(np.vstack([leg1, leg2[1:]])) == pytest.approx(math.sqrt(2.0))

    def test_straight_line_is_one(self):
        s = np.linspace(0.0, 1.0, 100) ** 2  # uneven sampling does not matter
        assert rt.path_length_ratio(np.outer(s, [0.5, 0.0, 0.5])) == pytest.approx(1.0)

    def test_semicircle_is_half_pi(self):
        a = np.linspace(0.0, np.pi, 20001)
        path = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
        assert rt.path_length_ratio(path) == pytest.approx(np.pi / 2, rel=1e-6)

    def test_degenerate_paths_raise(self):
        with pytest.raises(ValueError):
            rt.path_length_ratio(np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0]]))
        with pytest.raises(ValueError):
            rt.path_length_ratio(np.zeros((1, 3)))


def test_rotation_angle():
    import pinocchio as pin

    rng = np.random.default_rng(0)
    for _ in range(5):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)
        assert rt.rotation_angle(pin.exp3(w)) == pytest.approx(np.linalg.norm(w), abs=1e-7)


# ----------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    result = rt.main(["--out", str(out), "--no-plots"])
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == result
    assert not list(out.glob("*.png"))
    return result


def test_reference_target_matches_design():
    # DESIGN.md section 5: d_1 = (0.49085, −0.2976, 0.246459) m.
    ref = rt.run_reference(duration=0.05)
    assert ref.pose_task.reference[0][0] == pytest.approx([0.49085, -0.2976, 0.246459], abs=1e-6)
    np.testing.assert_allclose(ref.target.rotation, np.eye(3))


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


def test_figures_are_written(tmp_path):
    pytest.importorskip("matplotlib")
    rt.main(["--out", str(tmp_path / "figs"), "--duration", "3.0"])
    for name in ("joints.png", "point_errors.png", "point_paths_3d.png", "se3_vs_task_points.png"):
        path = tmp_path / "figs" / name
        assert path.is_file(), name
        assert path.stat().st_size > 20_000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "figs" / "summary.json").is_file()


def test_help_runs():
    result = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0
    for flag in ("--out", "--duration", "--dt", "--no-plots"):
        assert flag in result.stdout
