"""Tests of taskstack.analysis: every metric against a closed form or an independent computation.

References: the analytic 2 % settling time of a critically damped error and
the exact one of an exponential (with the linear-interpolation error bound);
the classic overshoot ``exp(−πζ/√(1−ζ²))`` of an underdamped second-order
response; the length of a helix; the cross-product distance from a line; the
rotation angle of a rotation vector (scipy's Rodrigues) and ``‖pin.log3(R)‖``;
plain Python loops for the per-step metrics. Random cases are seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from taskstack.analysis import (SETTLE_FRACTION, distance_from_chord, error_norms, final_value, first_below,
                                max_step_change, overshoot, path_length_ratio, rotation_angle, settle_time)
from taskstack.exceptions import InvalidParameterError, UnknownTaskError
from taskstack.simulation import TaskLog, Trajectory

OMEGA = math.sqrt(3.0)  # 1/s: √k_p of the thesis reference case (k_p = 3 1/s²)
N_RANDOM = 25


def critically_damped_settle_time(omega: float, fraction: float = SETTLE_FRACTION) -> float:
    """Analytic t with (1 + ωt) e^{−ωt} = fraction (scipy's brentq)."""
    brentq = pytest.importorskip("scipy.optimize").brentq
    return brentq(lambda x: (1.0 + x) * math.exp(-x) - fraction, 1.0, 50.0) / omega


def random_rotation(rng, angle: float | None = None) -> tuple[np.ndarray, float]:
    """A rotation matrix built by scipy (Rodrigues, not pinocchio) and its angle (rad)."""
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0.0, math.pi) if angle is None else angle
    return Rotation.from_rotvec(theta * axis).as_matrix(), theta


# ---------------------------------------------------------------- settle_time
class TestSettleTime:
    @pytest.mark.parametrize("amplitude", [1.0, 0.7071, -0.25])
    def test_critically_damped_matches_analytic(self, amplitude):
        t = np.arange(0.0, 8.0, 0.01)
        e = amplitude * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)
        expected = critically_damped_settle_time(OMEGA)
        assert expected == pytest.approx(3.368, abs=1e-3)
        # Linear interpolation between samples: error O(dt²), far below dt.
        assert settle_time(t, np.abs(e)) == pytest.approx(expected, abs=1e-4)
        assert settle_time(t, e) == pytest.approx(expected, abs=1e-4)  # the magnitude is used: sign-free

    def test_other_fraction(self):
        t = np.arange(0.0, 10.0, 0.005)
        e = (1.0 + 2.0 * t) * np.exp(-2.0 * t)
        assert settle_time(t, e, fraction=0.05) == pytest.approx(critically_damped_settle_time(2.0, 0.05), abs=1e-4)

    def test_exponential_within_the_interpolation_bound(self):
        # e = e₀ exp(−t/τ) crosses f·e₀ at τ ln(1/f). Linear interpolation of a convex decreasing
        # function between samples dt apart errs by at most dt²/(8τ) · e^{dt/τ} in time.
        rng = np.random.default_rng(1)
        for _ in range(N_RANDOM):
            tau, f, e0 = rng.uniform(0.2, 2.0), rng.uniform(0.005, 0.5), rng.uniform(0.01, 10.0)
            dt = rng.uniform(1e-3, 0.05)
            t0 = rng.uniform(-5.0, 5.0)
            t = t0 + np.arange(0.0, 10.0 * tau * math.log(1 / f) + 1.0, dt)
            got = settle_time(t, e0 * np.exp(-(t - t0) / tau), fraction=f)
            bound = dt**2 / (8 * tau) * math.exp(dt / tau)
            assert abs(got - (t0 + tau * math.log(1 / f))) <= bound + 1e-12

    def test_result_separates_above_from_below(self):
        # Semantics on arbitrary signals: every sample after the settling time is below the
        # threshold, the last sample at or before it is at or above it.
        rng = np.random.default_rng(2)
        for _ in range(N_RANDOM):
            n = int(rng.integers(5, 60))
            t = np.cumsum(rng.uniform(0.01, 0.2, size=n))
            e = rng.normal(size=n) * np.exp(-np.linspace(0.0, 6.0, n))
            e[0] = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0)
            e[-1] = 0.0  # settled at the end
            f = rng.uniform(0.01, 0.5)
            ts = settle_time(t, e, fraction=f)
            thr = f * abs(e[0])
            assert t[0] <= ts < t[-1]
            assert np.all(np.abs(e[t > ts]) < thr)
            assert abs(e[t <= ts][-1]) >= thr
            # Scale-free and shift-equivariant.
            assert settle_time(t, -3.7 * e, fraction=f) == pytest.approx(ts, abs=1e-12)
            assert settle_time(t + 2.5, e, fraction=f) == pytest.approx(ts + 2.5, abs=1e-12)

    def test_fraction_one_is_the_last_sample_at_the_initial_magnitude(self):
        t = np.arange(5.0)
        assert settle_time(t, [2.0, 1.5, 1.0, 0.5, 0.0], fraction=1.0) == 0.0  # decreasing: settled at once
        assert settle_time(t, [2.0, 1.0, -2.0, 0.5, 0.0], fraction=1.0) == 2.0  # |e| back at |e₀| at t = 2

    def test_last_exit_counts_not_first(self):
        # Dips below 2 % at t = 1, comes back to 0.5 at t = 2, then 0 at t = 3:
        # the threshold 0.02 is crossed for good between t = 2 and 3, at 2 + (0.5 − 0.02)/0.5.
        t = np.arange(6.0)
        e = np.array([1.0, 0.01, 0.5, 0.0, 0.0, 0.0])
        assert settle_time(t, e) == pytest.approx(2.96)

    def test_combined_criterion_is_the_later_signal(self):
        t = np.arange(0.0, 12.0, 0.01)
        fast = (1.0 + 2.0 * t) * np.exp(-2.0 * t)
        slow = 3.0 * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)  # own initial value: scale-free
        both = settle_time(t, np.column_stack([fast, slow]))
        assert both == pytest.approx(critically_damped_settle_time(OMEGA), abs=1e-4)
        assert both == pytest.approx(max(settle_time(t, fast), settle_time(t, slow)))
        assert both == settle_time(t, np.column_stack([slow, fast]))

    def test_not_settled_within_the_record_is_none(self):
        t = np.linspace(0.0, 1.0, 11)
        assert settle_time(t, np.exp(-t)) is None
        assert settle_time(t[:1], np.ones(1)) is None  # one sample: nothing after it
        fast = np.exp(-20.0 * t)
        assert settle_time(t, fast) is not None
        assert settle_time(t, np.column_stack([fast, np.exp(-t)])) is None  # one column unsettled: all unsettled

    def test_zero_start_columns_are_ignored_and_all_zero_raises(self):
        t = np.linspace(0.0, 10.0, 1001)
        e = (1.0 + t) * np.exp(-t)
        expected = critically_damped_settle_time(1.0)
        assert settle_time(t, np.column_stack([e, np.zeros_like(t)])) == pytest.approx(expected, abs=1e-4)
        with pytest.raises(InvalidParameterError, match="starts at zero"):
            settle_time(t, np.zeros_like(t))

    @pytest.mark.parametrize("t, signal, fraction, match", [
        (np.arange(5.0), np.ones(4), 0.02, "samples"),
        (np.arange(5.0), np.ones(5), 0.0, "fraction"),
        (np.arange(5.0), np.ones(5), 1.5, "fraction"),
        (np.arange(5.0), np.ones(5), math.nan, "fraction"),
        (np.array([0.0, 1.0, 1.0, 2.0, 3.0]), np.ones(5), 0.02, "increasing"),
        (np.arange(5.0), np.array([1.0, 0.5, math.nan, 0.0, 0.0]), 0.02, "finite"),
        (np.arange(5.0), np.ones((5, 2, 1)), 0.02, "dimension"),
        (np.zeros(0), np.zeros(0), 0.02, "at least one"),
    ])
    def test_bad_input_raises(self, t, signal, fraction, match):
        with pytest.raises(InvalidParameterError, match=match):
            settle_time(t, signal, fraction=fraction)


# ------------------------------------------------------------------ overshoot
class TestOvershoot:
    def test_critically_damped_has_none(self):
        t = np.linspace(0.0, 10.0, 2001)
        assert overshoot(-0.6 * (1.0 + OMEGA * t) * np.exp(-OMEGA * t)) == 0.0

    @pytest.mark.parametrize("amplitude", [1.0, -0.3])
    def test_zero_crossing_signal(self, amplitude):
        # e(t) = a (1 − ωt) e^{−ωt} crosses zero at t = 1/ω and peaks on the other
        # side at t = 2/ω with e = −a e^{−2}: overshoot |a| e^{−2}.
        omega = 2.0
        t = np.linspace(0.0, 10.0, 100001)
        e = amplitude * (1.0 - omega * t) * np.exp(-omega * t)
        assert overshoot(e) == pytest.approx(abs(amplitude) * math.exp(-2.0), rel=1e-6)

    def test_underdamped_second_order_matches_the_classic_formula(self):
        # Step-response error of ë + 2ζω ė + ω² e = 0, e(0) = e₀, ė(0) = 0:
        # e = e₀ e^{−ζωt} (cos ω_d t + ζ/√(1−ζ²) sin ω_d t); overshoot |e₀| exp(−πζ/√(1−ζ²)) at t = π/ω_d.
        rng = np.random.default_rng(3)
        for _ in range(N_RANDOM):
            zeta, omega = rng.uniform(0.05, 0.9), rng.uniform(0.5, 20.0)
            e0 = rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 5.0)
            wd = omega * math.sqrt(1.0 - zeta**2)
            t = np.linspace(0.0, 4 * math.pi / wd, 40001)
            e = e0 * np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
            expected = abs(e0) * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2))
            assert overshoot(e) == pytest.approx(expected, rel=1e-6)
            assert overshoot(-e) == overshoot(e)  # the side is relative to e₀

    @pytest.mark.parametrize("sign", [1.0, -1.0])
    def test_zero_start_uses_largest_excursion(self, sign):
        # e(t) = ±0.2 t e^{−t}: largest |e| is 0.2/e at t = 1.
        t = np.linspace(0.0, 10.0, 10001)
        assert overshoot(sign * 0.2 * t * np.exp(-t)) == pytest.approx(0.2 / math.e, rel=1e-6)

    def test_tiny_start_counts_as_zero(self):
        e = np.array([1e-12, 0.003, -0.004, 0.0])
        assert overshoot(e) == pytest.approx(0.004)
        # Just above the tolerance: a positive start, only the negative side counts.
        assert overshoot(np.array([1e-6, 0.003, -0.004, 0.0])) == pytest.approx(0.004)
        assert overshoot(np.array([1e-6, 0.003, 0.001, 0.0])) == 0.0
        assert overshoot(np.array([1e-6, 0.003, 0.001, 0.0]), zero_tol=1e-5) == pytest.approx(0.003)

    def test_against_a_loop(self):
        rng = np.random.default_rng(4)
        for _ in range(N_RANDOM):
            e = rng.normal(size=int(rng.integers(1, 30)))
            expected = max([0.0] + [-x if e[0] > 0 else x for x in e])
            assert overshoot(e) == expected

    @pytest.mark.parametrize("signal, kwargs, match", [
        (np.zeros(0), {}, "empty"),
        (np.array([1.0, math.inf]), {}, "finite"),
        (np.ones((3, 2)), {}, "dimension"),
        (np.ones(3), {"zero_tol": -1.0}, "zero_tol"),
    ])
    def test_bad_input_raises(self, signal, kwargs, match):
        with pytest.raises(InvalidParameterError, match=match):
            overshoot(signal, **kwargs)


# ---------------------------------------------------------- path_length_ratio
class TestPathLengthRatio:
    def test_right_angle_is_sqrt2(self):
        s = np.linspace(0.0, 1.0, 50)
        leg1 = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
        leg2 = np.column_stack([np.ones_like(s), s, np.zeros_like(s)])
        assert path_length_ratio(np.vstack([leg1, leg2[1:]])) == pytest.approx(math.sqrt(2.0), rel=1e-12)

    def test_straight_line_is_one(self):
        s = np.linspace(0.0, 1.0, 100) ** 2  # uneven sampling does not matter
        assert path_length_ratio(np.outer(s, [0.5, 0.0, 0.5])) == pytest.approx(1.0, rel=1e-12)

    def test_semicircle_is_half_pi(self):
        a = np.linspace(0.0, np.pi, 20001)
        path = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
        assert path_length_ratio(path) == pytest.approx(np.pi / 2, rel=1e-6)

    def test_helix_matches_its_arc_length(self):
        # (r cos φ, r sin φ, c φ), φ ∈ [0, Φ]: length Φ √(r² + c²); chord from its end points.
        rng = np.random.default_rng(5)
        for _ in range(N_RANDOM):
            r, c, phi = rng.uniform(0.01, 1.0), rng.uniform(0.01, 1.0), rng.uniform(0.5, 12.0)
            a = np.linspace(0.0, phi, 20001)
            path = np.column_stack([r * np.cos(a), r * np.sin(a), c * a])
            chord = math.sqrt((r * math.cos(phi) - r) ** 2 + (r * math.sin(phi)) ** 2 + (c * phi) ** 2)
            assert path_length_ratio(path) == pytest.approx(phi * math.hypot(r, c) / chord, rel=1e-6)

    def test_rigid_and_scale_invariant_and_at_least_one(self):
        rng = np.random.default_rng(6)
        for _ in range(N_RANDOM):
            path = np.cumsum(rng.normal(size=(int(rng.integers(2, 40)), 3)), axis=0)
            ratio = path_length_ratio(path)
            assert ratio >= 1.0 - 1e-12  # triangle inequality
            R, _ = random_rotation(rng)
            moved = rng.uniform(0.1, 10.0) * path @ R.T + rng.normal(size=3)
            assert path_length_ratio(moved) == pytest.approx(ratio, rel=1e-10)

    @pytest.mark.parametrize("path, match", [
        (np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0]]), "same point"),
        (np.zeros((1, 3)), "T >= 2"),
        (np.array([[0.0, 0, 0], [math.nan, 0, 0], [1, 0, 0]]), "finite"),
        (np.arange(3.0), "dimension"),
    ])
    def test_degenerate_paths_raise(self, path, match):
        with pytest.raises(InvalidParameterError, match=match):
            path_length_ratio(path)


# -------------------------------------------------------- distance_from_chord
class TestDistanceFromChord:
    def test_known_offsets_and_cross_product(self):
        # Points p₀ + s u + w with w ⊥ u lie ‖w‖ from the line; the distance is also ‖(p − p₀) × u‖.
        rng = np.random.default_rng(7)
        for _ in range(N_RANDOM):
            n = int(rng.integers(3, 30))
            p0, u = rng.normal(size=3), rng.normal(size=3)
            length = np.linalg.norm(u)
            u /= length
            s = np.concatenate([[0.0], rng.uniform(-1.0, 2.0, size=n - 2) * length, [length]])
            w = rng.normal(size=(n, 3))
            w -= np.outer(w @ u, u)
            w[0] = w[-1] = 0.0
            path = p0 + np.outer(s, u) + w
            got = distance_from_chord(path)
            np.testing.assert_allclose(got, np.linalg.norm(w, axis=1), atol=1e-12)
            np.testing.assert_allclose(got, np.linalg.norm(np.cross(path - path[0], u), axis=1), atol=1e-12)
            assert got[0] == 0.0 and got[-1] == pytest.approx(0.0, abs=1e-12)

    def test_rigid_invariance(self):
        rng = np.random.default_rng(8)
        path = np.cumsum(rng.normal(size=(20, 3)), axis=0)
        R, _ = random_rotation(rng)
        np.testing.assert_allclose(distance_from_chord(path @ R.T + [1.0, -2.0, 0.5]), distance_from_chord(path),
                                   atol=1e-12)

    def test_degenerate_paths_raise(self):
        with pytest.raises(InvalidParameterError, match="same point"):
            distance_from_chord(np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0]]))
        with pytest.raises(InvalidParameterError, match="T >= 2"):
            distance_from_chord(np.zeros((1, 3)))


# ------------------------------------------------------------- rotation_angle
class TestRotationAngle:
    @pytest.mark.parametrize("scale", ["uniform", "tiny", "near_pi"])
    def test_against_rotation_vectors_and_log3(self, scale):
        # Accurate to rounding over [0, π], also where arccos((tr R − 1)/2) alone would lose half the digits.
        rng = np.random.default_rng(9)
        for _ in range(N_RANDOM):
            angle = {"uniform": None, "tiny": 10.0 ** rng.uniform(-12, -3),
                     "near_pi": math.pi - 10.0 ** rng.uniform(-9, -3)}[scale]
            R, theta = random_rotation(rng, angle)
            assert rotation_angle(R) == pytest.approx(theta, rel=1e-12, abs=1e-15)
            assert rotation_angle(R) == pytest.approx(np.linalg.norm(pin.log3(R)), rel=1e-12, abs=1e-15)

    def test_identity_and_half_turns(self):
        assert rotation_angle(np.eye(3)) == 0.0
        for axis in np.eye(3):
            assert rotation_angle(2.0 * np.outer(axis, axis) - np.eye(3)) == pytest.approx(math.pi)

    def test_batches_keep_their_shape(self):
        rng = np.random.default_rng(10)
        Rs, thetas = zip(*(random_rotation(rng) for _ in range(12)))
        Rs = np.array(Rs).reshape(3, 4, 3, 3)
        got = rotation_angle(Rs)
        assert got.shape == (3, 4)
        np.testing.assert_allclose(got.ravel(), thetas, rtol=1e-12)

    def test_relative_angle_is_symmetric_and_conjugation_invariant(self):
        rng = np.random.default_rng(11)
        for _ in range(N_RANDOM):
            (A, _), (B, _), (Q, _) = (random_rotation(rng) for _ in range(3))
            assert rotation_angle(A.T @ B) == pytest.approx(rotation_angle(B.T @ A), abs=1e-12)
            assert rotation_angle(Q @ A @ Q.T) == pytest.approx(rotation_angle(A), abs=1e-12)

    @pytest.mark.parametrize("R, match", [
        (2.0 * np.eye(3), "not a rotation"),
        (np.diag([1.0, 1.0, -1.0]), "not a rotation"),  # a reflection: orthonormal, det −1
        (np.eye(2), r"\(\.\.\., 3, 3\)"),
        (np.full((3, 3), math.nan), "finite"),
        (np.ones(3), "dimension"),
    ])
    def test_bad_input_raises(self, R, match):
        with pytest.raises(InvalidParameterError, match=match):
            rotation_angle(R)


# --------------------------------------------------------- per-step metrics
def _trajectory(errors: dict[str, np.ndarray]) -> Trajectory:
    T = next(iter(errors.values())).shape[0]
    logs = {name: TaskLog(e, np.zeros_like(e), np.zeros(T)) for name, e in errors.items()}
    z = np.zeros((T, 2))
    return Trajectory(np.arange(T) * 0.01, z, z, z, [], logs, z[0], z[0], 0.01)


def test_error_norms_against_a_loop_and_nan_where_inactive():
    rng = np.random.default_rng(12)
    e = rng.normal(size=(15, 9))
    e[3:6] = np.nan  # inactive steps
    traj = _trajectory({"pose": e, "posture": rng.normal(size=(15, 2))})
    got = error_norms(traj, "pose")
    for k in range(15):
        if 3 <= k < 6:
            assert math.isnan(got[k])
        else:
            assert got[k] == pytest.approx(math.sqrt(sum(x * x for x in e[k])), rel=1e-14)
    with pytest.raises(UnknownTaskError, match="unknown task 'pos'.*did you mean 'pose'.*posture"):
        error_norms(traj, "pos")


def test_final_value():
    assert final_value([3.0, 2.0, 0.5]) == 0.5
    assert final_value(np.array([3.0, np.nan])) is None  # inactive at the last step
    for bad in (np.zeros(0), np.zeros((2, 2))):
        with pytest.raises(InvalidParameterError, match="shape"):
            final_value(bad)


def test_first_below_against_a_loop():
    rng = np.random.default_rng(13)
    for _ in range(N_RANDOM):
        n = int(rng.integers(1, 30))
        t = np.cumsum(rng.uniform(0.01, 0.1, size=n))
        s = rng.uniform(0.0, 1.0, size=n)
        s[rng.uniform(size=n) < 0.3] = np.nan  # NaN (inactive) never counts
        thr = rng.uniform(0.0, 0.5)
        expected = next((float(tk) for tk, x in zip(t, s) if not math.isnan(x) and x < thr), None)
        assert first_below(t, s, thr) == expected
    assert first_below([0.0, 1.0], [1.0, 1.0], 1.0) is None  # strict: equal is not below
    with pytest.raises(InvalidParameterError, match="samples"):
        first_below([0.0, 1.0], [1.0], 0.5)
    with pytest.raises(InvalidParameterError, match="threshold"):
        first_below([0.0, 1.0], [1.0, 0.0], math.nan)


def test_max_step_change_against_a_loop():
    rng = np.random.default_rng(14)
    for _ in range(N_RANDOM):
        qdd = rng.normal(size=(int(rng.integers(2, 20)), int(rng.integers(1, 8))))
        expected = max(math.sqrt(sum((a - b) ** 2 for a, b in zip(qdd[k + 1], qdd[k]))) for k in range(len(qdd) - 1))
        assert max_step_change(qdd) == pytest.approx(expected, rel=1e-14)
    assert max_step_change(np.ones((1, 7))) == 0.0
    assert max_step_change(np.ones((5, 7))) == 0.0
    jump = np.zeros((6, 3))
    jump[3:] = [3.0, 4.0, 0.0]
    assert max_step_change(jump) == pytest.approx(5.0)
    with pytest.raises(InvalidParameterError, match="finite"):
        max_step_change(np.array([[0.0], [math.inf]]))
