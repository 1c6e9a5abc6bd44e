"""QP back-ends and the soft-weighted solve (docs/design.md#design-stack).

The reference solutions here are computed independently of every back-end:
a KKT solve for equality-only problems, and exhaustive active-set enumeration
for problems with two-sided inequalities (exact for small strictly convex QPs).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taskstack as ts
from _support import FixedRows, FixedTask

BACKENDS = ["dual_active_set", "proxqp", "quadprog", "daqp"]


# --------------------------------------------------------------------------- reference solutions
def kkt_solve(H, g, A, b):
    """Minimizer of ½xᵀHx + gᵀx s.t. Ax = b from the KKT system."""
    n, m = H.shape[0], A.shape[0]
    K = np.block([[H, A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([-g, b]))[:n]


def enumerate_active_sets(H, g, A, b, C, lo, hi, tol=1e-9):
    """Exact minimizer of a small strictly convex QP by trying every (inactive, lower, upper) assignment.

    The optimum is the equality-constrained minimizer for its own active set,
    so the feasible candidate with the lowest objective is the optimum.
    Returns (x, number of active inequality rows).
    """
    best, best_f, best_active = None, np.inf, 0
    for choice in itertools.product((None, "lo", "hi"), repeat=C.shape[0]):
        rows = [A] + [C[i : i + 1] for i, c in enumerate(choice) if c]
        rhs = [b] + [np.array([lo[i] if c == "lo" else hi[i]]) for i, c in enumerate(choice) if c]
        Aeq, beq = np.vstack(rows), np.concatenate(rhs)
        if np.linalg.matrix_rank(Aeq) < Aeq.shape[0]:
            continue
        x = kkt_solve(H, g, Aeq, beq)
        if np.all(C @ x >= lo - tol) and np.all(C @ x <= hi + tol):
            f = 0.5 * x @ H @ x + g @ x
            if f < best_f:
                best, best_f, best_active = x, f, sum(c is not None for c in choice)
    return best, best_active


def random_qp(seed, n=6, n_eq=2, n_in=4):
    """A well-conditioned strictly convex QP with equalities and two-sided inequalities, some of them active."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    H = M @ M.T + np.eye(n)
    g = 5.0 * rng.standard_normal(n)
    A = rng.standard_normal((n_eq, n))
    x_feasible = rng.standard_normal(n)
    b = A @ x_feasible
    C = rng.standard_normal((n_in, n))
    lo = C @ x_feasible - rng.uniform(0.05, 0.5, n_in)
    hi = C @ x_feasible + rng.uniform(0.05, 0.5, n_in)
    return H, g, A, b, C, lo, hi


def term(A, b, W=None):
    """A LeastSquaresTerm with weight W (default identity)."""
    W = np.eye(A.shape[0]) if W is None else W
    w, U = np.linalg.eigh(W)
    sqrt_W = (U * np.sqrt(np.clip(w, 0.0, None))).T
    return ts.LeastSquaresTerm(A, b, W, sqrt_W, np.zeros(A.shape[0]), np.zeros(A.shape[0]))


# --------------------------------------------------------------------------- agreement
@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_solves_equality_constrained_qp(solver, seed):
    """With equality constraints only, every back-end returns the KKT solution to 1e-6."""
    H, g, A, b, _, _, _ = random_qp(seed)
    result = ts.make_backend(solver).solve(H, g, A=A, b=b)
    assert result.status is ts.SolveStatus.OPTIMAL
    np.testing.assert_allclose(result.x, kkt_solve(H, g, A, b), atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_solves_qp_with_two_sided_inequalities(solver, seed):
    """With equalities and active two-sided inequalities, every back-end returns the exact optimum to 1e-6."""
    H, g, A, b, C, lo, hi = random_qp(seed)
    expected, n_active = enumerate_active_sets(H, g, A, b, C, lo, hi)
    assert n_active >= 1, "the problem must exercise the inequalities"
    result = ts.make_backend(solver).solve(H, g, A=A, b=b, C=C, l=lo, u=hi)
    assert result.status is ts.SolveStatus.OPTIMAL
    np.testing.assert_allclose(result.x, expected, atol=1e-6)


def test_backend_accepts_one_sided_rows_with_infinite_bounds():
    """±inf bounds mark one-sided rows: x0 ≤ -1 alone, with the unconstrained optimum at x0 = 0, is active at -1."""
    H, g = np.eye(3), np.zeros(3)
    C = np.eye(3)[:1]
    for solver in BACKENDS:
        result = ts.make_backend(solver).solve(H, g, C=C, l=np.array([-np.inf]), u=np.array([-1.0]))
        assert result.status is ts.SolveStatus.OPTIMAL, solver
        np.testing.assert_allclose(result.x, [-1.0, 0.0, 0.0], atol=1e-6)


# --------------------------------------------------------------------------- failures
@pytest.mark.parametrize("solver", BACKENDS)
def test_contradictory_inequalities_are_not_optimal_and_return_zeros(solver):
    """x0 ≤ −1 and x0 ≥ 1 cannot both hold: the status is not OPTIMAL and x is all zeros (never NaN)."""
    n = 4
    H, g = np.eye(n) + 0.1, np.ones(n)
    row = np.eye(n)[:1]
    C = np.vstack([row, row])
    result = ts.make_backend(solver).solve(H, g, C=C, l=np.array([-np.inf, 1.0]), u=np.array([-1.0, np.inf]))
    assert result.status is not ts.SolveStatus.OPTIMAL
    assert np.all(np.isfinite(result.x))
    np.testing.assert_array_equal(result.x, np.zeros(n))


@pytest.mark.parametrize("solver", ["dual_active_set", "quadprog", "daqp"])
def test_active_set_backends_report_contradictory_inequalities_as_infeasible(solver):
    """The active-set back-ends detect x0 ≤ −1, x0 ≥ 1 as INFEASIBLE (proxqp only reports MAX_ITERATIONS)."""
    n = 4
    row = np.eye(n)[:1]
    result = ts.make_backend(solver).solve(
        np.eye(n), np.ones(n), C=np.vstack([row, row]), l=np.array([-np.inf, 1.0]), u=np.array([-1.0, np.inf])
    )
    assert result.status is ts.SolveStatus.INFEASIBLE


@pytest.mark.parametrize("solver", BACKENDS)
def test_contradictory_equalities_are_infeasible_and_return_zeros(solver):
    """x0 = 0 and x0 = 1: INFEASIBLE, x all zeros."""
    n = 4
    row = np.eye(n)[:1]
    result = ts.make_backend(solver).solve(np.eye(n), np.ones(n), A=np.vstack([row, row]), b=np.array([0.0, 1.0]))
    assert result.status is ts.SolveStatus.INFEASIBLE
    np.testing.assert_array_equal(result.x, np.zeros(n))


@pytest.mark.parametrize("solver", BACKENDS)
def test_row_with_lower_above_upper_is_infeasible(solver):
    """A single row with l > u is infeasible, and the message names the row's bounds."""
    result = ts.make_backend(solver).solve(np.eye(2), np.zeros(2), C=np.eye(2)[:1], l=np.array([1.0]), u=np.array([-1.0]))
    assert result.status is ts.SolveStatus.INFEASIBLE
    assert "row 0" in result.message
    np.testing.assert_array_equal(result.x, np.zeros(2))


@pytest.mark.parametrize("where", ["H", "g", "A", "C"])
@pytest.mark.parametrize("solver", BACKENDS)
def test_non_finite_input_is_reported_not_solved(solver, where):
    """A NaN in H, g, A or C gives NON_FINITE_INPUT and x = 0."""
    n = 3
    data = {"H": np.eye(n), "g": np.ones(n), "A": np.ones((1, n)), "b": np.zeros(1), "C": np.eye(n), "l": -np.ones(n), "u": np.ones(n)}
    data[where] = data[where].copy()
    data[where].flat[0] = np.nan
    result = ts.make_backend(solver).solve(**data)
    assert result.status is ts.SolveStatus.NON_FINITE_INPUT
    np.testing.assert_array_equal(result.x, np.zeros(n))


# --------------------------------------------------------------------------- the compiled dual active set
def own_dual_active_set():
    """The compiled back-end without its daqp fallback: every answer below is its own."""
    return ts.make_backend("dual_active_set", fallback=None)


@pytest.mark.parametrize("seed", range(8))
def test_dual_active_set_finds_the_exact_optimum_of_inequality_qps(seed):
    """Two-sided rows only (its domain): the result equals exhaustive active-set enumeration to 1e-9."""
    H, g, _, _, C, lo, hi = random_qp(seed, n=5, n_eq=0, n_in=6)
    expected, n_active = enumerate_active_sets(H, g, np.zeros((0, 5)), np.zeros(0), C, lo, hi)
    assert n_active >= 1, "the problem must exercise the inequalities"
    result = own_dual_active_set().solve(H, g, C=C, l=lo, u=hi)
    assert result.status is ts.SolveStatus.OPTIMAL, result.message
    np.testing.assert_allclose(result.x, expected, atol=1e-9)


def test_recorded_borderline_qp_is_certified():
    """The random QP (seed 20353671, n = 19, m = 21) on which the certificate used to reject the dual active set's
    answer: its condition estimate from the factor's diagonal was ~1e5 where cond(H) is ~1e8, so a stationarity
    residual of 2.8e-9 failed a 2.5e-9 tolerance. The 1-norm estimate brings the tolerance to cond(H)'s."""
    test_dual_active_set_agrees_with_quadprog_on_random_qps.hypothesis.inner_test(20353671, 19, 21)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 25), st.floats(0.0, 12.0))
def test_condition_estimate_is_a_close_lower_bound_of_the_1_norm_condition_number(seed, n, decades):
    """``condition_estimate`` against numpy's exact ``cond(H, 1)`` on random SPD matrices (random orthogonal basis,
    eigenvalues spread over up to 12 decades): never above it (it is a lower bound, up to the rounding of both,
    relative u·κ), and within
    a factor of 10 of it (Hager–Higham is exact or nearly so in practice); the diagonal ratio it refines can be
    off by orders of magnitude on the same matrices."""
    from taskstack._linalg import cholesky
    from taskstack.solvers.certificate import condition_estimate

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    H = (Q * 10.0 ** rng.uniform(-decades, 0.0, n)) @ Q.T
    H = 0.5 * (H + H.T)
    ok, L = cholesky(H)
    if not ok:  # rounding made H indefinite (only at the far end of the spread)
        return
    exact = np.linalg.cond(L @ L.T, 1)
    estimate = condition_estimate(L)
    # Both are computed with rounding: an inverse of cond κ is known to a relative u·κ, so "never above" holds
    # to that (and a margin of 1000).
    assert estimate <= exact * (1.0 + max(1e-6, 1e3 * np.finfo(float).eps * exact)), (estimate, exact)
    assert estimate >= exact / 10.0, (estimate, exact)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 20), st.integers(0, 30))
def test_dual_active_set_agrees_with_quadprog_on_random_qps(seed, n, m):
    """Random strictly convex QPs (ill-conditioned H with ε = 1e-6 directions, one- and two-sided rows):
    same feasibility verdict as quadprog, and when feasible the same objective and no violated row."""
    import quadprog

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((max(1, n - 2), n))
    H = A.T @ A + 1e-6 * np.eye(n)  # rank-deficient tasks + the stack's regularization
    g = 10.0 * rng.standard_normal(n)
    C = rng.standard_normal((m, n))
    lo = rng.standard_normal(m) - 1.0
    hi = lo + 3.0 * rng.random(m)
    lo[rng.random(m) < 0.3] = -np.inf
    hi[rng.random(m) < 0.3] = np.inf
    fl, fh = np.isfinite(lo), np.isfinite(hi)
    M, c = np.vstack([C[fl], -C[fh]]).T, np.concatenate([lo[fl], -hi[fh]])
    try:
        ref = quadprog.solve_qp(H, -g, M, c, 0)[0] if M.shape[1] else np.linalg.solve(H, -g)
    except ValueError:  # quadprog: "constraints are inconsistent, no solution"
        ref = None
    result = own_dual_active_set().solve(H, g, C=C, l=lo, u=hi)
    if ref is None:
        assert result.status is ts.SolveStatus.INFEASIBLE
        return
    assert result.status is ts.SolveStatus.OPTIMAL, result.message
    f = lambda x: 0.5 * x @ H @ x + g @ x  # noqa: E731
    # cond(H) ~ 1e8: quadprog itself misses rows by up to ~2e-8 here (and gains objective from it),
    # so the objective is compared at 1e-6; the rows are held to 1e-8.
    assert abs(f(result.x) - f(ref)) <= 1e-6 * max(1.0, abs(f(ref)))
    if m:
        assert np.all(C @ result.x >= lo - 1e-8) and np.all(C @ result.x <= hi + 1e-8)


def test_dual_active_set_handles_duplicated_active_rows():
    """The same binding row three times (degenerate: dependent active rows) still gives the exact optimum."""
    H, g = np.eye(3), -np.array([2.0, 1.0, 0.0])  # unconstrained optimum (2, 1, 0)
    row = np.array([[1.0, 1.0, 0.0]])
    C = np.vstack([row, row, 2.0 * row])
    result = own_dual_active_set().solve(H, g, C=C, l=np.full(3, -np.inf), u=np.array([1.0, 1.0, 2.0]))
    assert result.status is ts.SolveStatus.OPTIMAL
    np.testing.assert_allclose(result.x, [1.0, 0.0, 0.0], atol=1e-12)  # projection onto x0 + x1 ≤ 1


def test_dual_active_set_solves_a_degenerate_strict_level_without_a_false_infeasibility():
    """A QP recorded from the ``panda_collision`` benchmark scene (level 2: pose rows on 7 joints, 20
    inequality locks widened to pass through z = 0, joint bounds): 10 rows hold at the optimum in 7
    dimensions. Rounding makes rows that depend on the active ones look violated by ~1e-11; that is no
    infeasibility certificate. The solver alone (no fallback) returns an optimum that satisfies every row
    and is at least as good as daqp's."""
    data = np.load(Path(__file__).parent / "data" / "degenerate_level_qp.npz")
    H, g, C, lo, hi = (data[k] for k in ("H", "g", "C", "lower", "upper"))
    result = own_dual_active_set().solve(H, g, C=C, l=lo, u=hi)
    assert result.status is ts.SolveStatus.OPTIMAL, result.message
    x = result.x
    assert np.all(C @ x >= lo - 1e-9) and np.all(C @ x <= hi + 1e-9)
    reference = ts.make_backend("daqp").solve(H, g, C=C, l=lo, u=hi)
    assert reference.ok
    f = lambda y: 0.5 * y @ H @ y + g @ y  # noqa: E731
    assert f(x) <= f(reference.x) + 1e-9 * max(1.0, abs(f(reference.x)))
    assert np.count_nonzero(np.isclose(C @ x, hi, atol=1e-9) | np.isclose(C @ x, lo, atol=1e-9)) > H.shape[0]


def test_dual_active_set_certifies_infeasibility_itself():
    """x0 + x1 ≥ 2, x0 ≤ 0, x1 ≤ 0 (no fallback): INFEASIBLE, x all zeros, and the message says why."""
    C = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    result = own_dual_active_set().solve(np.eye(2), np.zeros(2), C=C, l=np.array([2.0, -np.inf, -np.inf]),
                                         u=np.array([np.inf, 0.0, 0.0]))
    assert result.status is ts.SolveStatus.INFEASIBLE
    assert "infeasible" in result.message
    np.testing.assert_array_equal(result.x, np.zeros(2))


def test_dual_active_set_solves_equality_rows_as_two_sided_rows():
    """Equality rows enter the compiled method as rows b ≤ A x ≤ b: its own answer, certified, equals the KKT
    solution."""
    H, g, A, b, _, _, _ = random_qp(0)
    result = own_dual_active_set().solve(H, g, A=A, b=b)
    assert result.status is ts.SolveStatus.OPTIMAL and result.method == "dual_active_set" and not result.fallbacks
    assert result.certificate.ok
    np.testing.assert_allclose(result.x, kkt_solve(H, g, A, b), atol=1e-8)


@pytest.mark.parametrize("bad", [-1, 2.5, True, "10"])
def test_dual_active_set_rejects_a_bad_iteration_cap_naming_it(bad):
    """``max_iter`` must be an integer ≥ 0; the message names the bad value."""
    with pytest.raises(ts.InvalidParameterError, match=f"max_iter must be an integer >= 0, got {bad!r}"):
        ts.make_backend("dual_active_set", max_iter=bad)


def test_dual_active_set_rejects_an_unknown_fallback_listing_the_choices():
    """An unknown fallback name raises UnknownSolverError, which lists the installed solvers."""
    with pytest.raises(ts.UnknownSolverError, match="daqp"):
        ts.make_backend("dual_active_set", fallback="no_such_solver")


def test_dual_active_set_reports_a_non_convex_problem():
    """An indefinite H (no fallback) is an ERROR naming the cause, never a NaN solution."""
    H = np.diag([1.0, -1.0])
    result = own_dual_active_set().solve(H, np.ones(2), C=np.eye(2), l=-np.ones(2), u=np.ones(2))
    assert result.status is ts.SolveStatus.ERROR
    assert "positive definite" in result.message
    np.testing.assert_array_equal(result.x, np.zeros(2))


# --------------------------------------------------------------------------- proxqp warm start
def test_proxqp_same_problem_twice_gives_same_solution():
    """The persistent, warm-started proxqp problem returns the same solution when solved twice, no slower the second time."""
    backend = ts.make_backend("proxqp")
    H, g, A, b, C, lo, hi = random_qp(11)
    first = backend.solve(H, g, A=A, b=b, C=C, l=lo, u=hi)
    second = backend.solve(H, g, A=A, b=b, C=C, l=lo, u=hi)
    assert first.ok and second.ok
    np.testing.assert_allclose(second.x, first.x, atol=1e-9)
    assert second.iterations <= first.iterations


def test_proxqp_warm_start_does_not_leak_previous_problem():
    """After solving one problem, a different one of the same size gets its own solution (same as a fresh back-end)."""
    warm = ts.make_backend("proxqp")
    H1, g1, A1, b1, C1, lo1, hi1 = random_qp(21)
    H2, g2, A2, b2, C2, lo2, hi2 = random_qp(22)
    warm.solve(H1, g1, A=A1, b=b1, C=C1, l=lo1, u=hi1)
    result = warm.solve(H2, g2, A=A2, b=b2, C=C2, l=lo2, u=hi2)
    expected, _ = enumerate_active_sets(H2, g2, A2, b2, C2, lo2, hi2)
    assert result.ok
    np.testing.assert_allclose(result.x, expected, atol=1e-6)


def test_proxqp_recovers_after_an_infeasible_solve():
    """An infeasible solve does not poison the next one of the same size."""
    backend = ts.make_backend("proxqp")
    n = 4
    row = np.eye(n)[:1]
    bad = backend.solve(np.eye(n), np.ones(n), A=np.vstack([row, row]), b=np.array([0.0, 1.0]))
    good = backend.solve(np.eye(n), np.ones(n), A=np.vstack([row, np.eye(n)[1:2]]), b=np.array([0.0, 1.0]))
    assert not bad.ok
    assert good.ok
    np.testing.assert_allclose(good.x, [0.0, 1.0, -1.0, -1.0], atol=1e-6)


# --------------------------------------------------------------------------- soft-weighted solve (eq. 1.10)
class FakeRobot:
    """What a TaskStack needs from a robot when every term ignores the kinematics."""

    def __init__(self, nv: int):
        self.nv = nv
        self.name = f"fake{nv}"
        self.kinematics = None


def soft_stack(n, tasks, weights=None, hard=(), eps=1e-6, solver="dual_active_set"):
    """A soft one-level stack of fixed tasks (``SoftController``'s engine) on a fake robot."""
    return ts.SoftController(FakeRobot(n), tasks, weights, hard=hard, solver=solver, epsilon=eps)


def scale(*rows):
    """μ: the largest row norm of the weighted rows (the soft QP's ε is ε μ²)."""
    return max(np.linalg.norm(np.vstack(rows), axis=1))


@pytest.mark.parametrize("solver", BACKENDS)
def test_soft_solve_identity_term_shrinks_by_regularization(solver):
    """One term A = I, weight 1 (μ = 1): min ½‖x − b‖² + ½ε‖x‖² gives x = b / (1 + ε)."""
    eps = 0.5
    b = np.array([1.0, -2.0, 3.0, 0.5])
    out = soft_stack(4, [FixedTask(np.eye(4), b)], eps=eps, solver=solver).solve(None)
    assert out.ok
    np.testing.assert_allclose(out.qdd, b / (1.0 + eps), atol=1e-8)


@pytest.mark.parametrize("solver", BACKENDS)
def test_soft_solve_weighted_term_matches_normal_equations(solver, rng):
    """A term with weight matrix W and task weight w: x = (w AᵀWA + εμ²I)⁻¹ w AᵀW b, μ the largest norm of
    the rows √w L A (LᵀL = W)."""
    n, m, w, eps = 5, 4, 2.5, 0.1
    A = rng.standard_normal((m, n))
    b = rng.standard_normal(m)
    L = rng.standard_normal((m, m))
    W = L @ L.T + 0.1 * np.eye(m)
    task = FixedTask(A, b, W)
    mu = scale(np.sqrt(w) * task.sqrt_W @ A)
    out = soft_stack(n, [task], [w], eps=eps, solver=solver).solve(None)
    expected = np.linalg.solve(w * A.T @ W @ A + eps * mu**2 * np.eye(n), w * A.T @ W @ b)
    assert out.ok
    np.testing.assert_allclose(out.qdd, expected, atol=1e-7)


@pytest.mark.parametrize("solver", BACKENDS)
def test_soft_solve_combines_terms_by_weight(solver, rng):
    """Two terms: x = (Σ w_k A_kᵀW_kA_k + εμ²I)⁻¹ Σ w_k A_kᵀW_k b_k; a zero weight drops a term."""
    n, eps = 4, 0.05
    A1, b1 = rng.standard_normal((3, n)), rng.standard_normal(3)
    A2, b2 = rng.standard_normal((2, n)), rng.standard_normal(2)
    W2 = np.diag([2.0, 0.0])
    mu = scale(A1, np.sqrt(3.0) * np.sqrt(W2) @ A2)
    H = 1.0 * A1.T @ A1 + 3.0 * A2.T @ W2 @ A2 + eps * mu**2 * np.eye(n)
    rhs = 1.0 * A1.T @ b1 + 3.0 * A2.T @ W2 @ b2
    second = FixedTask(A2, b2, name="two")
    second.W, second.sqrt_W = W2, np.sqrt(W2)  # a PSD weight with a zero entry (no Cholesky factor)
    both = soft_stack(n, [FixedTask(A1, b1, name="one"), second], [1.0, 3.0], eps=eps, solver=solver).solve(None)
    np.testing.assert_allclose(both.qdd, np.linalg.solve(H, rhs), atol=1e-7)
    only_first = soft_stack(n, [FixedTask(A1, b1, name="one"), second], [1.0, 0.0], eps=eps,
                            solver=solver).solve(None)
    mu1 = scale(A1)
    np.testing.assert_allclose(
        only_first.qdd, np.linalg.solve(A1.T @ A1 + eps * mu1**2 * np.eye(n), A1.T @ b1), atol=1e-7
    )


@pytest.mark.parametrize("solver", BACKENDS)
def test_soft_solve_respects_hard_inequality(solver):
    """With A = I, the bound x0 ≤ c (c < b0/(1+ε)) clips x0 to c and leaves the other coordinates at b/(1+ε)."""
    eps = 0.25
    b = np.array([2.0, -1.0, 0.5])
    bound = FixedRows(np.eye(3)[:1], [-np.inf], [0.3])
    out = soft_stack(3, [FixedTask(np.eye(3), b)], hard=[bound], eps=eps, solver=solver).solve(None)
    assert out.ok
    np.testing.assert_allclose(out.qdd, [0.3, -1.0 / (1 + eps), 0.5 / (1 + eps)], atol=1e-6)


@pytest.mark.parametrize("solver", BACKENDS)
def test_soft_solve_respects_hard_equality(solver):
    """With A = I and the hard row x0 + x1 = 0 (lower = upper), the optimum is the projection of b/(1+ε)
    onto that plane."""
    eps = 0.25
    b = np.array([2.0, 1.0, 0.5])
    equality = FixedRows(np.array([[1.0, 1.0, 0.0]]), [0.0], [0.0])
    out = soft_stack(3, [FixedTask(np.eye(3), b)], hard=[equality], eps=eps, solver=solver).solve(None)
    y = b / (1 + eps)
    assert out.ok
    np.testing.assert_allclose(out.qdd, [(y[0] - y[1]) / 2, (y[1] - y[0]) / 2, y[2]], atol=1e-6)


@pytest.mark.parametrize("weight", [1e-3, 1.0, 1e7])
def test_soft_slack_weight_is_the_level_weight(weight, rng):
    """Eq. (1.10) as documented: level k's slack is weighted w_k exactly. Two levels on x ∈ ℝ²: level 1
    pulls x0 to 1, level 2 (weight w) holds the row x0 ≤ 0 with slack. The soft QP
    min ½(x0 − 1)² + ½x1² + w ½s² (+ ε terms) s.t. x0 − s ≤ 0 gives x0 = s = 1 / (1 + w)."""
    pull = FixedTask(np.eye(2), np.array([1.0, 0.0]), name="pull")
    row = FixedRows(np.array([[1.0, 0.0]]), [-np.inf], [0.0], name="row")
    stack = ts.TaskStack(FakeRobot(2), [ts.Level([pull]), ts.Level(inequalities=[row])], mode="soft",
                         level_weights=[1.0, weight], epsilon=1e-12)
    out = stack.solve(None)
    assert out.ok
    assert out.qdd[0] == pytest.approx(1.0 / (1.0 + weight), rel=1e-6)
    assert out.levels[1].slack == pytest.approx(out.qdd[0], rel=1e-6)


# --------------------------------------------------------------------------- regularized redundant least squares
def redundant_least_squares(seed):
    """H = JᵀJ + εI, g = −Jᵀb for a 6×7 J (one null direction) and the controller's default ε = 1e-6."""
    rng = np.random.default_rng(seed)
    J = 0.1 * rng.standard_normal((6, 7))
    b = rng.standard_normal(6)
    return J.T @ J + 1e-6 * np.eye(7), -J.T @ b


@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_solves_regularized_redundant_least_squares(solver):
    """The QP of a task with fewer rows than joints (H ≥ εI, ε = 1e-6) is strictly convex: every back-end solves it.

    Regression: proxqp's default dual-infeasibility threshold (1e-4) declared
    such QPs "unbounded" (INFEASIBLE) in about 8 of 10 of these cases.
    """
    for seed in range(10):
        H, g = redundant_least_squares(seed)
        result = ts.make_backend(solver).solve(H, g)
        assert result.status is ts.SolveStatus.OPTIMAL, f"seed {seed}: {result.status} {result.message}"
        x = np.linalg.solve(H, -g)
        objective = lambda y: 0.5 * y @ H @ y + g @ y  # noqa: E731
        assert objective(result.x) - objective(x) < 1e-9


def test_default_controller_tracks_se3_on_redundant_arm_without_failures(panda):
    """Panda (7 DoF), one SE3Task following a moving pose with its twist, default solver and ε: no step fails (regression, see above)."""
    q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    panda.update(q0)
    start = panda.kinematics.spatial_frame(panda.frame_id("panda_hand_tcp")).placement
    target0 = start * pin.SE3(pin.exp3(np.array([0.05, 0.02, -0.03])), np.array([0.02, -0.02, 0.03]))
    xi = ts.spatial_twist(target0.translation, [0.05, -0.03, 0.04], [0.1, -0.15, 0.08])
    task = ts.SE3Task(panda, "panda_hand_tcp", target0, kp=10.0)

    def before_step(t, q, v):
        task.set_target(pin.exp6(pin.Motion(t * xi)) * target0, twist=xi)

    traj = ts.simulate(ts.SoftController(panda, [task]), q0, duration=1.0, before_step=before_step)
    assert traj.solver_failures == 0


# --------------------------------------------------------------------------- controller plumbing
def test_controller_step_runs_kinematics_once(ur5):
    """One SoftController.step with three tasks on three different frames updates the kinematics exactly once."""
    tasks = [
        ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4]),
        ts.OrientationTask(ur5, "wrist_2_link", np.eye(3)),
        ts.SE3Task(ur5, "forearm_link", pin.SE3.Identity()),
    ]
    controller = ts.SoftController(ur5, tasks)
    q = np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])
    before = ur5.kinematics.update_count
    out = controller.step(q, np.zeros(6))
    assert ur5.kinematics.update_count == before + 1
    assert set(out.terms) == {t.name for t in tasks}


def test_controller_step_returns_the_soft_optimum(ur5):
    """The controller's q̈ is the minimizer of Σ w_k ½‖A_k q̈ − b_k‖²_{W_k} + ½εμ²‖q̈‖² over the terms it
    reports (μ: the largest norm of the weighted rows √w_k L_k A_k)."""
    eps = 1e-3
    tasks = [ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], kp=5.0, name="p"), ts.PostureTask(ur5, np.zeros(6), name="j")]
    controller = ts.SoftController(ur5, tasks, weights={"j": 0.1}, epsilon=eps)
    q, v = np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]), np.full(6, 0.1)
    out = controller.step(q, v)
    rows = []
    H = np.zeros((6, 6))
    rhs = np.zeros(6)
    for name, w in (("p", 1.0), ("j", 0.1)):
        t = out.terms[name]
        H += w * t.A.T @ t.W @ t.A
        rhs += w * t.A.T @ t.W @ t.b
        rows.append(np.sqrt(w) * t.sqrt_W @ t.A)
    mu = np.max(np.linalg.norm(np.vstack(rows), axis=1))
    H += eps * mu**2 * np.eye(6)
    assert out.ok
    np.testing.assert_allclose(out.qdd, np.linalg.solve(H, rhs), atol=1e-6)


@pytest.mark.parametrize("seed", range(40))
def test_active_row_qr_extended_row_by_row_equals_the_qr_from_scratch_to_the_bit(seed):
    """The dual active set factors the active rows incrementally: after an added row only the new column
    is reflected. That must be the same arithmetic as a factorization from scratch (the solver's answers,
    and every seeded rollout, stay bit-identical), and both must be a QR of the active rows."""
    from taskstack.solvers._dual_active_set import _active_qr

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    p = int(rng.integers(n, 3 * n))
    G = rng.normal(size=(p, n)) * rng.choice([1e-3, 1.0, 1e3], size=(p, 1))
    na = int(rng.integers(1, n + 1))
    active = rng.permutation(p)[:n].astype(np.int64)

    def workspace():
        return np.eye(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)

    Q0, R0, A0, V0, vv0 = workspace()
    ok0, done0 = _active_qr(G, active, na, Q0, R0, A0, V0, vv0, 0)
    Q1, R1, A1, V1, vv1 = workspace()
    done = 0
    for k in range(1, na + 1):  # one row at a time, as the solver adds them
        ok1, done = _active_qr(G, active, k, Q1, R1, A1, V1, vv1, done)
    assert ok0 and ok1 and done0 == done == na
    assert np.array_equal(Q0, Q1) and np.array_equal(R0[:na, :na], R1[:na, :na])
    # and it is a QR of the active rows: G_Aᵀ = Q [R; 0], Q orthogonal
    full = np.zeros((n, na))
    full[:na] = R0[:na, :na]
    np.testing.assert_allclose(Q0 @ full, G[active[:na]].T, atol=1e-12 * np.abs(G).max())
    np.testing.assert_allclose(Q0.T @ Q0, np.eye(n), atol=1e-12)
