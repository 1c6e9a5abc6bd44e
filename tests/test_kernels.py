"""Specification of the compiled linear algebra of the task stack (taskstack._linalg, taskstack.stack._kernels).

Every expectation is computed here with plain numpy (``numpy.linalg.svd``, ``solve``, ``lstsq``) from the
formulas in the kernels' docstrings, never copied from a run:

* ``nullspace_basis``: ``Z N`` with N an orthonormal basis of the nullspace of MZ, the rank being the number
  of singular values above the threshold;
* ``least_squares_factor``: ``L Lᵀ = FᵀF`` and the minimizer of ``‖F z − f‖`` (``lstsq``), without the
  squared condition number of the normal equations;
* ``unconstrained_minimizer``: ``solve(H, −g)`` and the exact row check;
* the rows of a level on z: ``lower − C x̂ ≤ CZ z ≤ upper − C x̂``, widened to 0 only within the
  certificate's tolerance, constant rows dropped or reported infeasible;
* a level's normalized QP: ``H = (MZ)ᵀMZ/μ² + εI``, ``g = −(MZ)ᵀ(r − M x̂)/μ² + εZᵀx̂`` (μ the largest
  row norm of M), the slack block the identity.

Matrices with a prescribed rank are built as ``U diag(σ) Vᵀ`` with their singular values kept at least a
factor 100 away from the rank threshold, so the SVD's rank is unambiguous. The first call of each kernel
compiles it: property tests run with ``deadline=None``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taskstack as ts
from taskstack._linalg import least_squares_factor, nullspace_basis
from taskstack.solvers.backends import unconstrained_minimizer
from taskstack.solvers.certificate import TOLERANCE
from taskstack.stack import _kernels as K

PROPERTY = settings(deadline=None, max_examples=40)
RANK_TOL = 1e-6  # TaskStack's default
SEEDS = st.integers(0, 2**32 - 1)


# --------------------------------------------------------------------------- independent references
def orthonormal(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """A random (n, k) matrix with orthonormal columns (k ≤ n)."""
    if k == 0:
        return np.zeros((n, 0))
    q, _ = np.linalg.qr(rng.standard_normal((n, k)))
    return np.ascontiguousarray(q)


def with_singular_values(rng: np.random.Generator, m: int, n: int, sigma) -> np.ndarray:
    """A random (m, n) matrix whose non-zero singular values are ``sigma`` (len ≤ min(m, n))."""
    sigma = np.asarray(sigma, dtype=float)
    k = sigma.size
    return np.ascontiguousarray(orthonormal(rng, m, k) @ np.diag(sigma) @ orthonormal(rng, n, k).T)


def svd_rank(A: np.ndarray, threshold: float) -> int:
    """Number of singular values above ``threshold`` (0 for an empty matrix)."""
    if A.size == 0:
        return 0
    return int(np.sum(np.linalg.svd(A, compute_uv=False) > threshold))


def nullspace_projector(MZ: np.ndarray, Z: np.ndarray, threshold: float) -> np.ndarray:
    """Orthogonal projector (nv, nv) onto ``Z · null(MZ)``, from the SVD of MZ."""
    if MZ.shape[0] == 0:
        return Z @ Z.T
    _, _, Vt = np.linalg.svd(MZ)
    N = Vt[svd_rank(MZ, threshold):].T
    return Z @ N @ N.T @ Z.T


def assert_orthonormal(N: np.ndarray) -> None:
    np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-12)


# --------------------------------------------------------------------------- nullspace_basis
@st.composite
def ranked_rows(draw):
    """``(MZ, Z, threshold)``: MZ (m, nz) of a drawn rank, σ in [0.1, 1]·scale, Z (nv, nz) orthonormal, and
    the stack's threshold ``rank_tol · μ`` (μ the largest row norm)."""
    rng = np.random.default_rng(draw(SEEDS))
    nz = draw(st.integers(1, 8))
    nv = nz + draw(st.integers(1, 4))
    m = draw(st.integers(0, 12))
    rank = draw(st.integers(0, min(m, nz)))
    scale = 10.0 ** draw(st.floats(-3, 7))
    MZ = with_singular_values(rng, m, nz, scale * rng.uniform(0.1, 1.0, rank))
    mu = max(np.linalg.norm(MZ, axis=1).max(initial=0.0), 1e-300)
    return MZ, orthonormal(rng, nv, nz), RANK_TOL * mu


@PROPERTY
@given(ranked_rows())
def test_nullspace_basis_is_orthonormal_annihilated_and_spans_the_svd_nullspace(case):
    """Z N: orthonormal columns, ``MZ (Zᵀ Z N) = 0``, nz − rank(MZ) columns (SVD rank), and the same span as
    ``Z · null(MZ)`` — at every scale of the rows (the threshold is relative to them)."""
    MZ, Z, threshold = case
    ZN, rank = nullspace_basis(MZ, Z, threshold)
    assert rank == svd_rank(MZ, threshold)
    assert ZN.shape == (Z.shape[0], Z.shape[1] - rank)
    assert_orthonormal(ZN)
    scale = np.abs(MZ).max(initial=0.0)
    np.testing.assert_allclose(MZ @ (Z.T @ ZN), 0.0, atol=1e-12 * max(scale, 1e-300))
    np.testing.assert_allclose(ZN @ ZN.T, nullspace_projector(MZ, Z, threshold), atol=1e-10)


def _nullspace_cases():
    rng = np.random.default_rng(7)
    nz = 7
    three_points = rng.standard_normal((9, 6)) @ rng.standard_normal((6, nz))  # 9 rows of rank 6
    A = rng.standard_normal((3, nz))
    return {
        "full row rank (4 of 7)": rng.standard_normal((4, nz)),
        "full column rank (10 rows on 7)": rng.standard_normal((10, nz)),
        "9 rows of rank 6 on 7": three_points,
        "duplicated rows": np.vstack([A, A, 2.0 * A[:1]]),
        "zero rows": np.zeros((0, nz)),
        "all zero": np.zeros((5, nz)),
        "weight 1e7": 1e3 * three_points,
        "weight 1e-3": 0.03 * three_points,
    }


NULLSPACE_CASES = _nullspace_cases()


@pytest.mark.parametrize("name", list(NULLSPACE_CASES))
def test_nullspace_basis_on_named_cases(name):
    """Full-rank, rank-deficient, duplicated, zero-row, all-zero and heavily/lightly weighted rows."""
    MZ = NULLSPACE_CASES[name]
    Z = orthonormal(np.random.default_rng(11), 9, MZ.shape[1])
    threshold = RANK_TOL * max(np.linalg.norm(MZ, axis=1).max(initial=0.0), 1e-300)
    ZN, rank = nullspace_basis(MZ, Z, threshold)
    if MZ.size and np.abs(MZ).max() > 0:  # the rank is unambiguous: no singular value near the threshold
        s = np.linalg.svd(MZ, compute_uv=False)
        assert np.all((s > 1e3 * threshold) | (s < 1e-3 * threshold))
    assert rank == svd_rank(MZ, threshold)
    assert_orthonormal(ZN)
    np.testing.assert_allclose(ZN @ ZN.T, nullspace_projector(MZ, Z, threshold), atol=1e-10)


def test_nullspace_basis_rank_does_not_depend_on_the_rows_scale():
    """The same rows scaled by 1e-4 and 1e4 (a level's weight from 1e-8 to 1e8) lock the same rank."""
    MZ = NULLSPACE_CASES["9 rows of rank 6 on 7"]
    Z = orthonormal(np.random.default_rng(5), 8, 7)
    ranks = []
    for factor in (1e-4, 1.0, 1e4):
        rows = factor * MZ
        ranks.append(nullspace_basis(rows, Z, RANK_TOL * np.linalg.norm(rows, axis=1).max())[1])
    assert ranks == [6, 6, 6]


# --------------------------------------------------------------------------- least_squares_factor
@PROPERTY
@given(seed=SEEDS, n=st.integers(1, 8), extra=st.integers(0, 6), log_cond=st.floats(0, 7))
def test_least_squares_factor_gives_the_lstsq_minimizer_and_a_factor_of_the_gram_matrix(seed, n, extra, log_cond):
    """``L Lᵀ = FᵀF`` (L lower triangular) and z = ``lstsq(F, f)``, for F up to cond 1e7: the error of z is
    that of a backward-stable least squares, ~ u·cond(F), not u·cond(F)² as the normal equations give."""
    rng = np.random.default_rng(seed)
    sigma = np.logspace(0, -log_cond, n)
    F = with_singular_values(rng, n + extra, n, sigma)
    f = rng.standard_normal(n + extra)
    ok, L, z = least_squares_factor(F, f)
    assert ok
    np.testing.assert_array_equal(np.triu(L, 1), 0.0)
    np.testing.assert_allclose(L @ L.T, F.T @ F, atol=1e-13 * np.abs(F.T @ F).max())
    z_ref = np.linalg.lstsq(F, f, rcond=None)[0]
    cond = 10.0 ** log_cond
    np.testing.assert_allclose(z, z_ref, atol=1e-13 * cond * max(1.0, np.abs(z_ref).max()) * (1 + extra))


def test_least_squares_factor_reports_rank_deficiency():
    """A column of zeros: no factor (ok False)."""
    F = np.array([[1.0, 0.0], [2.0, 0.0], [0.5, 0.0]])
    ok, _, _ = least_squares_factor(F, np.ones(3))
    assert not ok


# --------------------------------------------------------------------------- unconstrained_minimizer
def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random symmetric positive definite matrix, eigenvalues in [0.1, 10]."""
    Q = orthonormal(rng, n, n)
    return Q @ np.diag(rng.uniform(0.1, 10.0, n)) @ Q.T


@PROPERTY
@given(seed=SEEDS, n=st.integers(1, 8))
def test_unconstrained_minimizer_equals_numpy_solve(seed, n):
    """For a positive definite H the minimizer is ``numpy.linalg.solve(H, −g)``, ok and (no rows) feasible."""
    rng = np.random.default_rng(seed)
    H, g = spd(rng, n), rng.standard_normal(n)
    ok, feasible, x = unconstrained_minimizer(H, g, np.zeros((0, n)), np.zeros(0), np.zeros(0))
    assert ok and feasible
    np.testing.assert_allclose(x, np.linalg.solve(H, -g), rtol=1e-10, atol=1e-12)


@PROPERTY
@given(seed=SEEDS, n=st.integers(1, 8), n_neg=st.integers(1, 3), zero_extra=st.booleans())
def test_unconstrained_minimizer_rejects_non_positive_definite_h(seed, n, n_neg, zero_extra):
    """An H with a negative (or, besides, an exactly zero) eigenvalue is reported not ok, with x = 0."""
    rng = np.random.default_rng(seed)
    lam = rng.uniform(0.1, 10.0, n)
    neg = rng.choice(n, size=min(n_neg, n), replace=False)
    lam[neg] = -rng.uniform(0.1, 10.0, neg.size)
    Q = orthonormal(rng, n, n)
    H = Q @ np.diag(lam) @ Q.T
    assert np.linalg.eigvalsh(H).min() < 0.0
    ok, feasible, x = unconstrained_minimizer(H, rng.standard_normal(n), np.zeros((0, n)), np.zeros(0), np.zeros(0))
    assert not ok and not feasible
    np.testing.assert_array_equal(x, 0.0)
    if zero_extra:
        ok0, _, _ = unconstrained_minimizer(np.zeros((n, n)), np.ones(n), np.zeros((0, n)), np.zeros(0), np.zeros(0))
        assert not ok0


def test_unconstrained_minimizer_rejects_non_finite_solution():
    """A non-finite g gives a non-finite solution: not ok."""
    H = np.eye(3)
    g = np.array([0.0, np.nan, 1.0])
    ok, feasible, _ = unconstrained_minimizer(H, g, np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    assert not ok and not feasible


@PROPERTY
@given(seed=SEEDS, n=st.integers(1, 6), m=st.integers(1, 8))
def test_unconstrained_minimizer_feasible_iff_every_row_holds(seed, n, m):
    """``feasible`` is True exactly when ``lower ≤ C x ≤ upper`` holds for every row at x = −H⁻¹g."""
    rng = np.random.default_rng(seed)
    H, g, C = spd(rng, n), rng.standard_normal(n), rng.standard_normal((m, n))
    s = C @ np.linalg.solve(H, -g)
    # Each bound lies on a random side of C x (mostly the holding one), at least 1e-6 (relative) away:
    # rounding cannot decide.
    def gap():
        return np.where(rng.random(m) < 0.85, 1.0, -1.0) * rng.uniform(1e-6, 1.0, m) * (1.0 + np.abs(s))

    lower, upper = s - gap(), s + gap()
    lower[rng.random(m) < 0.2] = -np.inf
    upper[rng.random(m) < 0.2] = np.inf
    ok, feasible, x = unconstrained_minimizer(H, g, C, lower, upper)
    assert ok
    assert feasible == bool(np.all((lower <= s) & (s <= upper)))
    np.testing.assert_allclose(x, np.linalg.solve(H, -g), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_unconstrained_minimizer_one_row_violated_by_a_tiny_amount_is_infeasible(side):
    """One row off by 1e-10 (relative) among loose rows makes the minimizer infeasible, still ok and returned."""
    rng = np.random.default_rng(13)
    n, m = 5, 4
    H, g, C = spd(rng, n), rng.standard_normal(n), rng.standard_normal((m, n))
    x_ref = np.linalg.solve(H, -g)
    s = C @ x_ref
    lower, upper = s - 1.0, s + 1.0
    ok, feasible, _ = unconstrained_minimizer(H, g, C, lower, upper)
    assert ok and feasible  # the loose rows hold
    tiny = 1e-10 * (1.0 + abs(s[2]))
    if side == "upper":
        upper[2] = s[2] - tiny
    else:
        lower[2] = s[2] + tiny
    ok, feasible, x = unconstrained_minimizer(H, g, C, lower, upper)
    assert ok and not feasible
    np.testing.assert_allclose(x, x_ref, rtol=1e-10, atol=1e-12)


@PROPERTY
@given(seed=SEEDS, n=st.integers(1, 6))
def test_unconstrained_minimizer_row_met_with_equality_holds(seed, n):
    """Bounds ``lower = upper = x_i`` on rows ``x_i`` (C = I, so C x is x itself, bit for bit) hold: feasible."""
    rng = np.random.default_rng(seed)
    H, g = spd(rng, n), rng.standard_normal(n)
    _, _, x = unconstrained_minimizer(H, g, np.zeros((0, n)), np.zeros(0), np.zeros(0))
    ok, feasible, x_again = unconstrained_minimizer(H, g, np.eye(n), x.copy(), x.copy())
    assert ok and feasible
    np.testing.assert_array_equal(x_again, x)


def test_unconstrained_minimizer_zero_rows_is_feasible():
    """With a (0, n) C every row holds vacuously."""
    rng = np.random.default_rng(17)
    H, g = spd(rng, 4), rng.standard_normal(4)
    ok, feasible, x = unconstrained_minimizer(H, g, np.zeros((0, 4)), np.zeros(0), np.zeros(0))
    assert ok and feasible
    np.testing.assert_allclose(x, np.linalg.solve(H, -g), rtol=1e-10)


# --------------------------------------------------------------------------- a level's rows on z
def state_with(Z, x_hat, widen=True):
    """A state after solved levels (``widen``) or before any (x̂ from no level: nothing is widened)."""
    nv = Z.shape[0]
    return K.State(np.ascontiguousarray(x_hat, dtype=float), np.ascontiguousarray(Z), np.zeros((0, nv)), np.zeros(0),
                   widen)


@st.composite
def hard_rows(draw):
    """``(C, lower, upper, Z, x̂)``: random two-sided rows, some bounds ±inf, Z (nv, nz) orthonormal."""
    rng = np.random.default_rng(draw(SEEDS))
    nz = draw(st.integers(1, 6))
    nv = nz + draw(st.integers(1, 3))
    m = draw(st.integers(0, 8))
    C = rng.standard_normal((m, nv))
    center, half = rng.standard_normal(m), rng.uniform(0.01, 2.0, m)
    lower, upper = center - half, center + half
    lower[rng.random(m) < 0.25] = -np.inf
    upper[rng.random(m) < 0.25] = np.inf
    return C, lower, upper, orthonormal(rng, nv, nz), 3.0 * rng.standard_normal(nv)


@PROPERTY
@given(hard_rows())
def test_rows_on_z_shift_bounds_by_C_x_hat(case):
    """``CZ = C Z``, bounds ``lower − C x̂`` and ``upper − C x̂``: every generic row kept; infinite sides stay
    infinite; a bound that z = 0 misses by more than the tolerance is not widened."""
    C, lower, upper, Z, x_hat = case
    rows, lo, hi, feasible = K._rows_on_z(C, lower, upper, state_with(Z, x_hat), 1e20, Z.shape[1])
    assert feasible and rows.shape == (C.shape[0], Z.shape[1])
    np.testing.assert_allclose(rows, C @ Z, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lo, lower - C @ x_hat, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hi, upper - C @ x_hat, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("miss, after_a_level, widened", [(0.1, True, True), (10.0, True, False), (0.1, False, False)])
def test_rows_on_z_widen_only_a_miss_within_the_certificate_tolerance(miss, after_a_level, widened):
    """After a solved level, z = 0 missing a bound by 0.1× the tolerance (that level's rounding) is made
    feasible; a miss of 10× the tolerance is kept: the QP must restore the row (a real violation is never
    hidden). Before any level (x̂ = 0 is nobody's answer) nothing is widened. The tolerance uses the missed
    side's own bound, not the other side's."""
    rng = np.random.default_rng(3)
    Z, x_hat = orthonormal(rng, 5, 3), rng.standard_normal(5)
    C = rng.standard_normal((1, 5))
    s = float((C @ x_hat)[0])
    size = np.abs(C * x_hat).sum() + abs(s) + np.abs(C).max()
    upper = np.array([s - miss * TOLERANCE * size])  # approximately: |bound| ≈ |s|
    lower = np.array([-1e6])  # a far bound on the other side must not loosen the test
    _, _, hi, _ = K._rows_on_z(C, lower, upper, state_with(Z, x_hat, after_a_level), 1e20, 3)
    assert (hi[0] == 0.0) == widened
    if not widened:
        assert hi[0] < 0.0


def _rows_with_constant_ones():
    """C (5, nv) whose rows 1 and 3 are orthogonal to span Z (constant once x = x̂ + Zz)."""
    rng = np.random.default_rng(9)
    nv, nz = 7, 4
    Z = orthonormal(rng, nv, nz)
    C = rng.standard_normal((5, nv))
    C[[1, 3]] = C[[1, 3]] @ (np.eye(nv) - Z @ Z.T)
    return C, Z, rng.standard_normal(nv)


def test_rows_on_z_drop_constant_rows_that_hold_and_report_those_that_cannot():
    """Rows with C Z ≈ 0 are dropped when they hold at x̂; one that does not hold makes the stage infeasible."""
    C, Z, x_hat = _rows_with_constant_ones()
    s = C @ x_hat
    lower, upper = s - 1.0, s + 1.0
    rows, lo, hi, feasible = K._rows_on_z(C, lower, upper, state_with(Z, x_hat), 1e20, 4)
    keep = [0, 2, 4]
    assert feasible
    np.testing.assert_allclose(rows, C[keep] @ Z, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lo, lower[keep] - s[keep], rtol=1e-12, atol=1e-12)
    upper[3] = s[3] - 0.5  # the constant row 3 is violated by 0.5 whatever z
    _, _, _, feasible = K._rows_on_z(C, lower, upper, state_with(Z, x_hat), 1e20, 4)
    assert not feasible


def test_rows_on_z_zero_rows():
    """No rows in, no rows out (shape (0, n))."""
    Z = orthonormal(np.random.default_rng(1), 4, 2)
    rows, lo, hi, feasible = K._rows_on_z(np.zeros((0, 4)), np.zeros(0), np.zeros(0), state_with(Z, np.ones(4)),
                                          1e20, 2)
    assert feasible and rows.shape == (0, 2) and lo.shape == (0,) and hi.shape == (0,)


# --------------------------------------------------------------------------- a level's normalized QP
@st.composite
def level_problem(draw):
    """A level on a free basis: ``(M, r, G, h, x̂, Z, ε, weight)``."""
    rng = np.random.default_rng(draw(SEEDS))
    nz = draw(st.integers(1, 7))
    nv = nz + draw(st.integers(0, 3))
    m = draw(st.integers(0, 9))
    ms = draw(st.integers(0, 4))
    eps = 10.0 ** draw(st.floats(-10, -2))
    weight = 10.0 ** draw(st.floats(-3, 7))
    return (np.sqrt(weight) * rng.standard_normal((m, nv)), np.sqrt(weight) * rng.standard_normal(m),
            rng.standard_normal((ms, nv)), rng.standard_normal(ms), rng.standard_normal(nv),
            orthonormal(rng, nv, nz), eps, weight)


def one_level(M, r, G, h):
    nv = M.shape[1]
    tasks = K.TaskRows(np.ascontiguousarray(M), r, np.zeros(1, dtype=np.int64), np.full(1, M.shape[0], dtype=np.int64))
    own = K.OwnRows(np.ascontiguousarray(G), h, np.ones(G.shape[0]), np.zeros(1, dtype=np.int64),
                    np.full(1, G.shape[0], dtype=np.int64))
    hard = K.HardRows(np.zeros((0, nv)), np.zeros(0), np.zeros(0))
    return tasks, own, hard


@PROPERTY
@given(level_problem(), st.sampled_from([K.HARD, K.SLACK]))
def test_level_qp_is_the_normalized_least_squares_of_the_level(case, stage):
    """``H = (MZ)ᵀMZ/μ² + εI`` and ``g = −(MZ)ᵀ(r − M x̂)/μ² + εZᵀx̂`` with μ the largest row norm of M
    (of G without tasks): multiplying the level's weights by any factor leaves H and g unchanged; the slack
    block (slack stage) is the identity with g = 0; the own rows carry −μ on their slack."""
    M, r, G, h, x_hat, Z, eps, _ = case
    tasks, own, hard = one_level(M, r, G, h)
    settings_ = K.Settings(eps, RANK_TOL, 1e20, 100, True)
    H, g, rows, lo, hi, feasible = K.level_qp(tasks, own, hard, state_with(Z, x_hat), 0, stage, settings_)
    mu = np.linalg.norm(M, axis=1).max() if M.shape[0] and np.abs(M).max() > 0 else (
        np.linalg.norm(G, axis=1).max() if G.shape[0] and np.abs(G).max() > 0 else 1.0)
    nz, ms = Z.shape[1], G.shape[0]
    MZ = M @ Z
    H_ref = MZ.T @ MZ / mu**2 + eps * np.eye(nz)
    g_ref = -MZ.T @ (r - M @ x_hat) / mu**2 + eps * Z.T @ x_hat
    n = nz + ms if stage == K.SLACK else nz
    assert H.shape == (n, n)
    np.testing.assert_allclose(H[:nz, :nz], H_ref, atol=1e-12 * np.abs(H_ref).max())
    np.testing.assert_allclose(g[:nz], g_ref, atol=1e-12 * max(1.0, np.abs(g_ref).max()))
    if stage == K.SLACK and ms:
        np.testing.assert_array_equal(H[nz:, nz:], np.eye(ms))
        np.testing.assert_array_equal(g[nz:], 0.0)
        np.testing.assert_allclose(rows[-ms:, nz:], -mu * np.eye(ms), rtol=1e-14)
        np.testing.assert_allclose(rows[-ms:, :nz], G @ Z, atol=1e-12)
        np.testing.assert_allclose(hi[-ms:], h - G @ x_hat, atol=1e-12)


# --------------------------------------------------------------------------- through the public API
START = {
    "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
    "panda": np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
}


def _pose_target(robot, q) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    H = data.oMf[robot.frame_id(robot.end_frame)]
    return pin.SE3(H.rotation @ pin.exp3(np.array([0.2, -0.1, 0.1])), H.translation + np.array([0.05, -0.08, 0.1]))


def _rank_deficient_top(robot, q, kind):
    """Level 1 with dependent rows: a pose task (3 points, 9 rows of rank ≤ 6) or two identical position tasks."""
    if kind == "pose (9 rows)":
        return [ts.PoseTask(robot, robot.end_frame, _pose_target(robot, q), kp=10.0, name="pose")]
    target = _pose_target(robot, q).translation
    return [ts.PositionTask(robot, robot.end_frame, target, kp=10.0, name=f"same {i}") for i in range(2)]


TOP_KINDS = ["pose (9 rows)", "two identical position tasks"]


def _strict_step(robot, kind):
    q, v = START[robot.name], 0.1 * np.ones(robot.nv)
    top = _rank_deficient_top(robot, q, kind)
    posture = ts.PostureTask(robot, q + 0.3, kp=4.0, name="posture")
    out = ts.TaskStack(robot, [ts.Level(top), posture], mode="strict", epsilon=1e-10).step(q, v)
    A = np.vstack([out.terms[t.name].A for t in top])
    b = np.concatenate([out.terms[t.name].b for t in top])
    return out, A, b


@pytest.mark.parametrize("kind", TOP_KINDS)
def test_strict_stack_with_rank_deficient_top_level_reports_free_dof_from_svd_rank(robot, kind):
    """A rank-deficient top level solves OPTIMAL and leaves the next level ``nv − rank`` (SVD) free DoF."""
    out, A, _ = _strict_step(robot, kind)
    threshold = RANK_TOL * np.linalg.norm(A, axis=1).max()
    assert A.shape[0] > svd_rank(A, threshold)  # the top level really has dependent rows
    assert out.status is ts.SolveStatus.OPTIMAL
    assert all(lvl.status is ts.SolveStatus.OPTIMAL for lvl in out.levels)
    assert out.levels[0].free_dof == robot.nv
    assert out.levels[1].free_dof == robot.nv - svd_rank(A, threshold)


@pytest.mark.parametrize("kind", TOP_KINDS)
def test_strict_stack_with_rank_deficient_top_level_reaches_its_least_squares_residual(robot, kind):
    """The rank-deficient top level reaches the least-squares residual of its rows (numpy lstsq)."""
    out, A, b = _strict_step(robot, kind)
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    best = np.linalg.norm(A @ x_ls - b)
    assert np.linalg.norm(A @ out.qdd - b) == pytest.approx(best, abs=1e-6 * max(1.0, np.linalg.norm(b)))


@pytest.mark.parametrize("seed", range(6))
def test_a_packed_state_unpacks_to_the_same_state(seed):
    """The compiled step hands a state to Python packed in one array (K.pack_state); unpacking gives the same
    arrays (bit for bit, C-contiguous) and flag, for empty and non-empty nullspaces and lock sets."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    nz, m = int(rng.integers(0, n + 1)), int(rng.integers(0, 5))
    Z = np.asfortranarray(rng.normal(size=(n, nz)))  # any layout in; C-contiguous out
    state = K.State(rng.normal(size=n), Z, rng.normal(size=(m, n)), rng.normal(size=m), bool(seed % 2))
    back = K.unpack_state(K.pack_state(K.State(state.x_hat, np.ascontiguousarray(Z), state.LG, state.Lh,
                                               state.widen)))
    for a, b in zip(state[:4], back[:4]):
        assert a.shape == b.shape and np.array_equal(a, b) and b.flags["C_CONTIGUOUS"]
    assert back.widen is state.widen
