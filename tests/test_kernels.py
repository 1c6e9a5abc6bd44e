"""Specification of the compiled per-level kernels (taskstack._kernels) of the strict hierarchy.

Every expectation is computed here with plain numpy (``numpy.linalg.svd``,
``solve``, ``lstsq``) from the formulas in the kernels' docstrings, never
copied from a run:

* ``level_normal_equations``: ``H = (MZ)ᵀMZ + εI``, ``g = (MZ)ᵀ(M x̂ − r) + ε Zᵀx̂``;
* ``rows_in_free_space``: ``lower − C x̂ ≤ CZ z ≤ upper − C x̂``, widened to 0, constant rows dropped;
* ``unconstrained_minimizer``: ``solve(H, −g)`` and the exact row check;
* ``nullspace_update``: ``Z N`` with N an orthonormal basis of the nullspace of MZ, the rank being
  the number of singular values above ``rank_tol · max(1, σ_max)``;
* ``equality_level`` / ``advance``: the level's step ``x̂ + Z z`` and the locked basis.

Matrices with a prescribed rank are built as ``U diag(σ) Vᵀ`` with their singular values kept at
least a factor 100 away from the rank threshold, so the SVD's rank is unambiguous. The first call
of each kernel compiles it: property tests run with ``deadline=None``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taskstack as ts
from taskstack._kernels import (
    advance,
    equality_level,
    level_normal_equations,
    nullspace_update,
    rows_in_free_space,
    unconstrained_minimizer,
)

PROPERTY = settings(deadline=None, max_examples=50)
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


def svd_rank(A: np.ndarray, rank_tol: float = RANK_TOL) -> int:
    """Number of singular values above ``rank_tol · max(1, σ_max)`` (0 for an empty or zero matrix)."""
    if A.size == 0:
        return 0
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > rank_tol * max(1.0, s[0])))


def nullspace_projector(MZ: np.ndarray, Z: np.ndarray, rank_tol: float = RANK_TOL) -> np.ndarray:
    """Orthogonal projector (nv, nv) onto ``Z · null(MZ)``, from the SVD of MZ."""
    nz = Z.shape[1]
    if MZ.shape[0] == 0:
        return Z @ Z.T
    _, _, Vt = np.linalg.svd(MZ)
    N = Vt[svd_rank(MZ, rank_tol):].T  # (nz, nz − rank)
    assert N.shape == (nz, nz - svd_rank(MZ, rank_tol))
    return Z @ N @ N.T @ Z.T


def normal_equations(M, r, x_hat, Z, eps):
    """``(MZ, H, g)`` of ``½‖M(x̂ + Zz) − r‖² + ½ε‖x̂ + Zz‖²`` in z (up to a constant)."""
    MZ = M @ Z
    H = MZ.T @ MZ + eps * np.eye(Z.shape[1])
    g = MZ.T @ (M @ x_hat - r) + eps * Z.T @ x_hat
    return MZ, H, g


def regularized_lstsq(M, r, x_hat, Z, eps):
    """Minimizer z of ``½‖M(x̂ + Zz) − r‖² + ½ε‖x̂ + Zz‖²`` by ``lstsq`` on the stacked rows.

    With ZᵀZ = I, ``‖x̂ + Zz‖² = ‖Zᵀx̂ + z‖² + const``, so the problem is the least squares
    ``[MZ; √ε I] z ≈ [r − M x̂; −√ε Zᵀx̂]``.
    """
    nz = Z.shape[1]
    A = np.vstack([M @ Z, np.sqrt(eps) * np.eye(nz)])
    b = np.concatenate([r - M @ x_hat, -np.sqrt(eps) * Z.T @ x_hat])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def assert_orthonormal(N: np.ndarray) -> None:
    np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-12)


@st.composite
def level_problem(draw):
    """A level on a free basis: ``(M, r, x̂, Z, ε)`` with M (m, nv), Z (nv, nz) orthonormal, nv > nz."""
    rng = np.random.default_rng(draw(SEEDS))
    nz = draw(st.integers(1, 7))
    nv = nz + draw(st.integers(1, 3))
    m = draw(st.integers(0, 9))
    eps = 10.0 ** draw(st.floats(-10, -2))
    return (rng.standard_normal((m, nv)), rng.standard_normal(m), rng.standard_normal(nv),
            orthonormal(rng, nv, nz), eps)


@st.composite
def ranked_rows(draw):
    """``(MZ, Z)``: MZ (m, nz) of a drawn rank, σ in [0.1, 1]·scale, Z (nv, nz) orthonormal, nv > nz."""
    rng = np.random.default_rng(draw(SEEDS))
    nz = draw(st.integers(1, 8))
    nv = nz + draw(st.integers(1, 4))
    m = draw(st.integers(0, 12))
    rank = draw(st.integers(0, min(m, nz)))
    scale = 10.0 ** draw(st.floats(-2, 3))
    sigma = scale * rng.uniform(0.1, 1.0, rank)
    return with_singular_values(rng, m, nz, sigma), orthonormal(rng, nv, nz)


# --------------------------------------------------------------------------- nullspace_update
@PROPERTY
@given(ranked_rows())
def test_nullspace_update_is_orthonormal(case):
    """The returned basis Z N has orthonormal columns."""
    MZ, Z = case
    assert_orthonormal(nullspace_update(MZ, Z, RANK_TOL))


@PROPERTY
@given(ranked_rows())
def test_nullspace_update_is_annihilated_by_the_level_rows(case):
    """``MZ (Zᵀ Z N) = 0``: the level's rows do not see the directions left free."""
    MZ, Z = case
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    scale = max(1.0, np.abs(MZ).max(initial=0.0))
    np.testing.assert_allclose(MZ @ (Z.T @ ZN), 0.0, atol=1e-12 * scale)


@PROPERTY
@given(ranked_rows())
def test_nullspace_update_keeps_nz_minus_svd_rank_columns(case):
    """Z N has nz − rank(MZ) columns, the rank taken from the SVD."""
    MZ, Z = case
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    assert ZN.shape == (Z.shape[0], Z.shape[1] - svd_rank(MZ))


@PROPERTY
@given(ranked_rows())
def test_nullspace_update_spans_the_svd_nullspace_inside_z(case):
    """Z N spans exactly ``Z · null(MZ)`` (equal orthogonal projectors), so it stays inside span Z."""
    MZ, Z = case
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    np.testing.assert_allclose(ZN @ ZN.T, nullspace_projector(MZ, Z), atol=1e-10)


def _nullspace_cases():
    rng = np.random.default_rng(7)
    nv, nz = 9, 7
    three_points = rng.standard_normal((9, 6)) @ rng.standard_normal((6, nz))  # 9 rows of rank 6
    A = rng.standard_normal((3, nz))
    return {
        "full row rank (4 of 7)": (rng.standard_normal((4, nz)), nv),
        "full column rank (10 rows on 7)": (rng.standard_normal((10, nz)), nv),
        "9 rows of rank 6 on 7": (three_points, nv),
        "duplicated rows": (np.vstack([A, A, 2.0 * A[:1]]), nv),
        "zero rows": (np.zeros((0, nz)), nv),
        "all zero": (np.zeros((5, nz)), nv),
    }


NULLSPACE_CASES = _nullspace_cases()


@pytest.mark.parametrize("name", list(NULLSPACE_CASES))
def test_nullspace_update_on_named_cases(name):
    """Full-rank, rank-deficient, zero-row and all-zero rows: orthonormal, annihilated, nz − rank columns."""
    MZ, nv = NULLSPACE_CASES[name]
    Z = orthonormal(np.random.default_rng(11), nv, MZ.shape[1])
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    rank = svd_rank(MZ)
    if MZ.size:  # the rank is unambiguous: no singular value near the threshold
        s = np.linalg.svd(MZ, compute_uv=False)
        assert np.all((s > 1e-3) | (s < 1e-12))
    assert ZN.shape == (nv, MZ.shape[1] - rank)
    assert_orthonormal(ZN)
    np.testing.assert_allclose(MZ @ (Z.T @ ZN), 0.0, atol=1e-12 * max(1.0, np.abs(MZ).max(initial=0.0)))
    np.testing.assert_allclose(ZN @ ZN.T, nullspace_projector(MZ, Z), atol=1e-10)


def test_nullspace_update_of_no_rows_is_z():
    """Without rows nothing is locked: Z N spans span Z (all nz columns)."""
    Z = orthonormal(np.random.default_rng(3), 8, 5)
    ZN = nullspace_update(np.zeros((0, 5)), Z, RANK_TOL)
    np.testing.assert_allclose(ZN @ ZN.T, Z @ Z.T, atol=1e-14)


@PROPERTY
@given(seed=SEEDS, nz=st.integers(2, 7), m=st.integers(2, 9), log_scale=st.floats(-4, 3),
       log_factor=st.one_of(st.floats(-4, -2), st.floats(2, 4)))
def test_nullspace_update_rank_threshold_on_a_tiny_singular_value(seed, nz, m, log_scale, log_factor):
    """σ a factor ≥ 100 below ``rank_tol · max(1, σ_max)``: a dependent direction; ≥ 100 above: kept."""
    rng = np.random.default_rng(seed)
    k = min(m, nz)
    sigma_max = 10.0 ** log_scale
    threshold = RANK_TOL * max(1.0, sigma_max)
    tiny = 10.0 ** log_factor * threshold
    others = np.maximum(sigma_max * rng.uniform(0.1, 1.0, k - 2), 100.0 * threshold)  # clearly independent
    sigma = np.concatenate([[max(sigma_max, 100.0 * threshold)], others, [tiny]])
    MZ = with_singular_values(rng, m, nz, sigma)
    assert tiny > 0.0 and np.linalg.svd(MZ, compute_uv=False)[k - 1] > 0.0  # non-zero, only small
    Z = orthonormal(rng, nz + 2, nz)
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    expected_rank = svd_rank(MZ)
    assert expected_rank == (k if log_factor > 0 else k - 1)  # the reference itself sees the split
    assert ZN.shape[1] == nz - expected_rank
    if log_factor < 0:
        assert_dropped_direction_is_small(MZ, Z, ZN, tiny)
    else:
        assert_orthonormal(ZN)
        np.testing.assert_allclose(MZ @ (Z.T @ ZN), 0.0, atol=1e-12 * max(1.0, sigma_max))


def assert_dropped_direction_is_small(MZ, Z, ZN, tiny):
    """The rows act on the returned basis only at the size of the dropped σ (‖·‖₂ ≤ 10 σ_tiny)."""
    assert_orthonormal(ZN)
    assert np.linalg.norm(MZ @ (Z.T @ ZN), 2) <= 10.0 * tiny


def _rows_with_one_tiny_direction(sigma_max: float, tiny: float):
    rng = np.random.default_rng(19)
    MZ = with_singular_values(rng, 6, 5, [sigma_max, sigma_max, 0.5 * sigma_max, tiny])
    return MZ, orthonormal(rng, 7, 5)


def test_nullspace_update_threshold_is_absolute_below_unit_scale():
    """Rows of size 1e-4 with a 1e-9 direction: 1e-9 < rank_tol · max(1, σ_max) = 1e-6, so it is dependent
    (although it is 1e-5 of σ_max, above a purely relative threshold)."""
    MZ, Z = _rows_with_one_tiny_direction(1e-4, 1e-9)
    s = np.linalg.svd(MZ, compute_uv=False)
    assert s[3] > RANK_TOL * s[0]  # a purely relative rule would keep it
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    assert ZN.shape[1] == 5 - svd_rank(MZ)
    assert_dropped_direction_is_small(MZ, Z, ZN, s[3])


def test_nullspace_update_threshold_is_relative_above_unit_scale():
    """Rows of size 1e3 with a 1e-5 direction: 1e-5 < rank_tol · σ_max = 1e-3, so it is dependent
    (although it is above rank_tol in absolute terms)."""
    MZ, Z = _rows_with_one_tiny_direction(1e3, 1e-5)
    s = np.linalg.svd(MZ, compute_uv=False)
    assert s[3] > RANK_TOL  # a purely absolute rule would keep it
    ZN = nullspace_update(MZ, Z, RANK_TOL)
    assert ZN.shape[1] == 5 - svd_rank(MZ)
    assert_dropped_direction_is_small(MZ, Z, ZN, s[3])


# --------------------------------------------------------------------------- level_normal_equations
@PROPERTY
@given(level_problem())
def test_level_normal_equations_returns_MZ(case):
    """The first output is the level's rows on z, ``M Z``."""
    M, r, x_hat, Z, eps = case
    MZ, _, _ = level_normal_equations(M, r, x_hat, Z, eps, False)
    np.testing.assert_allclose(MZ, M @ Z, rtol=1e-12, atol=1e-12)


@PROPERTY
@given(level_problem())
def test_level_normal_equations_hessian_is_gram_plus_eps(case):
    """``H = (MZ)ᵀ MZ + ε I`` (symmetric)."""
    M, r, x_hat, Z, eps = case
    _, H, _ = level_normal_equations(M, r, x_hat, Z, eps, False)
    _, H_ref, _ = normal_equations(M, r, x_hat, Z, eps)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(H, H.T)


@PROPERTY
@given(level_problem())
def test_level_normal_equations_gradient_includes_eps_on_x_hat(case):
    """``g = (MZ)ᵀ(M x̂ − r) + ε Zᵀ x̂``."""
    M, r, x_hat, Z, eps = case
    _, _, g = level_normal_equations(M, r, x_hat, Z, eps, False)
    _, _, g_ref = normal_equations(M, r, x_hat, Z, eps)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)


@PROPERTY
@given(level_problem())
def test_level_normal_equations_minimizer_is_the_regularized_least_squares(case):
    """``−H⁻¹g`` minimizes ``½‖M(x̂ + Zz) − r‖² + ½ε‖x̂ + Zz‖²`` (numpy lstsq, stacked rows)."""
    M, r, x_hat, Z, eps = case
    _, H, g = level_normal_equations(M, r, x_hat, Z, eps, False)
    z_ref = regularized_lstsq(M, r, x_hat, Z, eps)
    z = np.linalg.solve(H, -g)
    cond = np.linalg.cond(H)
    np.testing.assert_allclose(z, z_ref, atol=1e-13 * cond * max(1.0, np.abs(z_ref).max()))


@PROPERTY
@given(level_problem())
def test_level_normal_equations_first_equals_general_with_zero_x_hat_and_identity(case):
    """The ``first`` shortcut gives the general formula at ``x̂ = 0``, ``Z = I``."""
    M, r, _, _, eps = case
    nv = M.shape[1]
    fast = level_normal_equations(M, r, np.zeros(nv), np.eye(nv), eps, True)
    general = level_normal_equations(M, r, np.zeros(nv), np.eye(nv), eps, False)
    reference = normal_equations(M, r, np.zeros(nv), np.eye(nv), eps)
    for a, b, c in zip(fast, general, reference):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(a, c, rtol=1e-12, atol=1e-12)


def test_level_normal_equations_first_returns_a_copy_of_M():
    """With ``first`` the returned MZ is a new array: writing to it leaves M intact."""
    M = np.random.default_rng(5).standard_normal((3, 4))
    before = M.copy()
    MZ, _, _ = level_normal_equations(M, np.ones(3), np.zeros(4), np.eye(4), 1e-6, True)
    MZ[:] = 0.0
    np.testing.assert_array_equal(M, before)


# --------------------------------------------------------------------------- rows_in_free_space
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
def test_rows_in_free_space_shifts_bounds_by_C_x_hat(case):
    """Without widening: ``CZ = C Z``, bounds ``lower − C x̂`` and ``upper − C x̂``, every row kept."""
    C, lower, upper, Z, x_hat = case
    CZ, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, False)
    np.testing.assert_allclose(CZ, C @ Z, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lo, lower - C @ x_hat, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hi, upper - C @ x_hat, rtol=1e-12, atol=1e-12)


@PROPERTY
@given(hard_rows())
def test_rows_in_free_space_widen_includes_zero(case):
    """With widening the bounds are ``min(lower − C x̂, 0)`` and ``max(upper − C x̂, 0)``: z = 0 is feasible."""
    C, lower, upper, Z, x_hat = case
    CZ, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, True)
    assert CZ.shape[0] == C.shape[0]  # generic rows: none is constant on span Z
    np.testing.assert_allclose(lo, np.minimum(lower - C @ x_hat, 0.0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hi, np.maximum(upper - C @ x_hat, 0.0), rtol=1e-12, atol=1e-12)
    assert np.all(lo <= 0.0) and np.all(hi >= 0.0)


@pytest.mark.parametrize("widen", [False, True])
def test_rows_in_free_space_preserves_infinite_bounds(widen):
    """``−inf`` and ``+inf`` bounds stay infinite after the shift (and the widening)."""
    rng = np.random.default_rng(2)
    C, Z, x_hat = rng.standard_normal((4, 5)), orthonormal(rng, 5, 3), rng.standard_normal(5)
    lower = np.array([-np.inf, -1.0, -np.inf, 0.5])
    upper = np.array([np.inf, np.inf, 2.0, 1.0])
    _, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, widen)
    np.testing.assert_array_equal(np.isneginf(lo), np.isneginf(lower))
    np.testing.assert_array_equal(np.isposinf(hi), np.isposinf(upper))
    assert np.all(np.isfinite(lo[np.isfinite(lower)])) and np.all(np.isfinite(hi[np.isfinite(upper)]))


def _rows_with_constant_ones():
    """C (5, nv) whose rows 1 and 3 are orthogonal to span Z (constant once x = x̂ + Zz)."""
    rng = np.random.default_rng(9)
    nv, nz = 7, 4
    Z = orthonormal(rng, nv, nz)
    C = rng.standard_normal((5, nv))
    P_perp = np.eye(nv) - Z @ Z.T
    C[[1, 3]] = C[[1, 3]] @ P_perp
    assert np.abs(C[[1, 3]] @ Z).max() <= 1e-12 and np.abs(C[[0, 2, 4]] @ Z).max() > 1e-3
    lower, upper = -np.ones(5), np.ones(5)
    return C, lower, upper, Z, rng.standard_normal(nv)


def test_rows_in_free_space_drops_constant_rows_when_widened():
    """Widened, rows with C Z ≈ 0 are dropped; the others keep their order and bounds."""
    C, lower, upper, Z, x_hat = _rows_with_constant_ones()
    CZ, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, True)
    keep = [0, 2, 4]
    np.testing.assert_allclose(CZ, C[keep] @ Z, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lo, np.minimum(lower[keep] - C[keep] @ x_hat, 0.0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hi, np.maximum(upper[keep] - C[keep] @ x_hat, 0.0), rtol=1e-12, atol=1e-12)


def test_rows_in_free_space_keeps_constant_rows_when_not_widened():
    """Without widening constant rows are kept (level 1 must still see an infeasible constant row)."""
    C, lower, upper, Z, x_hat = _rows_with_constant_ones()
    CZ, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, False)
    assert CZ.shape == (5, Z.shape[1])
    np.testing.assert_allclose(lo, lower - C @ x_hat, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hi, upper - C @ x_hat, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("size, kept", [(1e-10, True), (1e-14, False)])
def test_rows_in_free_space_constant_row_threshold(size, kept):
    """Widened, a row with max |C Z| above 1e-12 is kept and one below is dropped."""
    rng = np.random.default_rng(4)
    Z = orthonormal(rng, 5, 3)
    c = Z[:, 0] + 0.5 * Z[:, 2]
    C = (size / np.abs(c @ Z).max() * c)[None, :]
    assert np.isclose(np.abs(C @ Z).max(), size)
    CZ, _, _ = rows_in_free_space(C, -np.ones(1), np.ones(1), Z, np.zeros(5), True)
    assert CZ.shape[0] == int(kept)


def test_rows_in_free_space_zero_rows():
    """No rows in, no rows out (shape (0, nz))."""
    Z = orthonormal(np.random.default_rng(1), 4, 2)
    for widen in (False, True):
        CZ, lo, hi = rows_in_free_space(np.zeros((0, 4)), np.zeros(0), np.zeros(0), Z, np.ones(4), widen)
        assert CZ.shape == (0, 2) and lo.shape == (0,) and hi.shape == (0,)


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


# --------------------------------------------------------------------------- equality_level / advance
def no_rows(nv: int):
    return np.zeros((0, nv)), np.zeros(0), np.zeros(0)


@PROPERTY
@given(level_problem(), st.booleans())
def test_equality_level_solved_returns_x_hat_plus_z_step(case, lock):
    """Without hard rows the level is solved: ``x̂ + Z z`` with z the regularized least squares (lstsq)."""
    M, r, x_hat, Z, eps = case
    out = equality_level(M, r, x_hat, Z, eps, False, *no_rows(M.shape[1]), RANK_TOL, lock)
    assert out[0]
    _, H, g = normal_equations(M, r, x_hat, Z, eps)
    z_ref = np.linalg.solve(H, -g)
    tol = 1e-13 * np.linalg.cond(H) * max(1.0, np.abs(z_ref).max())
    np.testing.assert_allclose(out[1], x_hat + Z @ z_ref, atol=tol)
    np.testing.assert_allclose(out[1], x_hat + Z @ regularized_lstsq(M, r, x_hat, Z, eps), atol=tol)


@PROPERTY
@given(level_problem())
def test_equality_level_solved_with_lock_returns_the_svd_nullspace(case):
    """With ``lock`` the new basis spans ``Z · null(MZ)`` (SVD), orthonormal, with nz − rank columns."""
    M, r, x_hat, Z, eps = case
    out = equality_level(M, r, x_hat, Z, eps, False, *no_rows(M.shape[1]), RANK_TOL, True)
    Z_new, MZ = out[2], M @ Z
    assert out[0]
    assert Z_new.shape == (Z.shape[0], Z.shape[1] - svd_rank(MZ))
    assert_orthonormal(Z_new)
    np.testing.assert_allclose(Z_new @ Z_new.T, nullspace_projector(MZ, Z), atol=1e-10)


@PROPERTY
@given(level_problem())
def test_equality_level_solved_without_lock_keeps_z(case):
    """Without ``lock`` (the last level) Z is returned unchanged."""
    M, r, x_hat, Z, eps = case
    out = equality_level(M, r, x_hat, Z, eps, False, *no_rows(M.shape[1]), RANK_TOL, False)
    assert out[0]
    np.testing.assert_array_equal(out[2], Z)


def test_equality_level_first_level_solves_the_regularized_least_squares():
    """Level 1 (``first``, x̂ = 0, Z = I): ``x = (MᵀM + εI)⁻¹ Mᵀ r``, locking the row space of M."""
    rng = np.random.default_rng(21)
    nv, eps = 7, 1e-6
    M = rng.standard_normal((9, 6)) @ rng.standard_normal((6, nv))  # rank 6
    r = rng.standard_normal(9)
    Z = np.eye(nv)
    solved, x, Z_new, *_ = equality_level(M, r, np.zeros(nv), Z, eps, True, *no_rows(nv), RANK_TOL, True)
    assert solved
    H = M.T @ M + eps * np.eye(nv)  # cond ≈ σ_max² / ε: the normal equations lose about 8 digits
    tol = 1e-14 * np.linalg.cond(H)
    np.testing.assert_allclose(x, np.linalg.solve(H, M.T @ r), atol=tol)
    np.testing.assert_allclose(x, regularized_lstsq(M, r, np.zeros(nv), Z, eps), atol=tol)
    assert Z_new.shape == (nv, nv - svd_rank(M))
    np.testing.assert_allclose(Z_new @ Z_new.T, nullspace_projector(M, Z), atol=1e-10)


def _blocking_row(M, r, x_hat, Z, eps, first):
    """A hard row ``lower ≤ c x ≤ upper`` that the level's unconstrained minimizer x̂ + Z z* breaks.

    Below level 1 (widened): ``c x ≤ c x̂ + move/2`` with ``move = c Z z* > 0`` (hi ≥ 0, widening keeps it).
    Level 1 (not widened): ``c x̂ + 1.5 move ≤ c x ≤ c x̂ + 2 move``, which z = 0 breaks too: widened, the row
    would admit z*.
    """
    _, H, g = normal_equations(M, r, x_hat, Z, eps)
    z_star = np.linalg.solve(H, -g)
    c = (Z @ z_star)[None, :]  # c Z z* = ‖z*‖² > 0
    move = float((c @ Z @ z_star)[0])
    assert move > 1e-6
    base = float((c @ x_hat)[0])
    if first:
        return c, np.array([base + 1.5 * move]), np.array([base + 2.0 * move])
    return c, np.array([-np.inf]), np.array([base + 0.5 * move])


@pytest.mark.parametrize("first", [False, True])
def test_equality_level_unsolved_returns_inputs_and_the_qp_data(first):
    """If the minimizer breaks a hard row: not solved, x̂ and Z unchanged, and the QP (H, g, CZ, lo, hi, MZ) on z."""
    rng = np.random.default_rng(23)
    nv, nz, eps = 6, 6 if first else 4, 1e-6
    M, r = rng.standard_normal((3, nv)), 5.0 * rng.standard_normal(3)
    x_hat = np.zeros(nv) if first else rng.standard_normal(nv)
    Z = np.eye(nv) if first else orthonormal(rng, nv, nz)
    C, lower, upper = _blocking_row(M, r, x_hat, Z, eps, first)
    solved, x_out, Z_out, H, g, CZ, lo, hi, MZ = equality_level(M, r, x_hat, Z, eps, first, C, lower, upper,
                                                                RANK_TOL, True)
    assert not solved
    np.testing.assert_array_equal(x_out, x_hat)
    np.testing.assert_array_equal(Z_out, Z)
    MZ_ref, H_ref, g_ref = normal_equations(M, r, x_hat, Z, eps)
    np.testing.assert_allclose(MZ, MZ_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(CZ, C @ Z, rtol=1e-12, atol=1e-12)
    shifted_lo, shifted_hi = lower - C @ x_hat, upper - C @ x_hat
    if not first:  # levels below the first are widened to keep z = 0 feasible
        shifted_lo, shifted_hi = np.minimum(shifted_lo, 0.0), np.maximum(shifted_hi, 0.0)
    np.testing.assert_allclose(lo, shifted_lo, rtol=1e-12, atol=1e-12)  # equal infinities pass
    np.testing.assert_allclose(hi, shifted_hi, rtol=1e-12, atol=1e-12)


def test_equality_level_with_holding_hard_rows_is_solved():
    """Hard rows the minimizer satisfies do not stop the level: same step as without rows."""
    rng = np.random.default_rng(29)
    nv, nz, eps = 6, 4, 1e-6
    M, r, x_hat = rng.standard_normal((3, nv)), rng.standard_normal(3), rng.standard_normal(nv)
    Z = orthonormal(rng, nv, nz)
    C = rng.standard_normal((2, nv))
    _, H, g = normal_equations(M, r, x_hat, Z, eps)
    s = C @ (x_hat + Z @ np.linalg.solve(H, -g))
    solved, x, *_ = equality_level(M, r, x_hat, Z, eps, False, C, s - 1.0, s + 1.0, RANK_TOL, True)
    assert solved
    np.testing.assert_allclose(x, x_hat + Z @ np.linalg.solve(H, -g), rtol=1e-9, atol=1e-12)


@PROPERTY
@given(ranked_rows(), SEEDS, st.integers(0, 3))
def test_advance_applies_z_and_locks_the_svd_nullspace(case, seed, n_slack):
    """``advance``: ``x̂ + Z z[:nz]`` (trailing slack entries ignored) and the basis of ``Z · null(MZ)``."""
    MZ, Z = case
    rng = np.random.default_rng(seed)
    nv, nz = Z.shape
    x_hat, z = rng.standard_normal(nv), rng.standard_normal(nz + n_slack)
    x_new, Z_new = advance(x_hat, Z, z, MZ, RANK_TOL, True)
    np.testing.assert_allclose(x_new, x_hat + Z @ z[:nz], rtol=1e-12, atol=1e-12)
    assert Z_new.shape == (nv, nz - svd_rank(MZ))
    np.testing.assert_allclose(Z_new @ Z_new.T, nullspace_projector(MZ, Z), atol=1e-10)


@pytest.mark.parametrize("lock, m", [(False, 3), (True, 0)])
def test_advance_keeps_z_without_lock_or_rows(lock, m):
    """Without ``lock``, or with a level of no rows, Z is returned unchanged (x̂ still moves)."""
    rng = np.random.default_rng(31)
    Z, x_hat, z = orthonormal(rng, 6, 4), rng.standard_normal(6), rng.standard_normal(4)
    x_new, Z_new = advance(x_hat, Z, z, rng.standard_normal((m, 4)), RANK_TOL, lock)
    np.testing.assert_array_equal(Z_new, Z)
    np.testing.assert_allclose(x_new, x_hat + Z @ z, rtol=1e-12, atol=1e-12)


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
    assert A.shape[0] > svd_rank(A)  # the top level really has dependent rows
    assert out.status is ts.SolveStatus.OPTIMAL
    assert all(lvl.status is ts.SolveStatus.OPTIMAL for lvl in out.levels)
    assert out.levels[0].free_dof == robot.nv
    assert out.levels[1].free_dof == robot.nv - svd_rank(A)


@pytest.mark.parametrize("kind", TOP_KINDS)
def test_strict_stack_with_rank_deficient_top_level_reaches_its_least_squares_residual(robot, kind):
    """The rank-deficient top level reaches the least-squares residual of its rows (numpy lstsq)."""
    out, A, b = _strict_step(robot, kind)
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    best = np.linalg.norm(A @ x_ls - b)
    assert np.linalg.norm(A @ out.qdd - b) == pytest.approx(best, abs=1e-6 * max(1.0, np.linalg.norm(b)))
