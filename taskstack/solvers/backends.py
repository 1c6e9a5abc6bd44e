"""Dense QP back-ends behind one interface, named as in qpsolvers.

Every back-end solves::

    min_x ½ xᵀ H x + gᵀ x   s.t.   A x = b,   l ≤ C x ≤ u

and returns a :class:`QPResult` with a :class:`SolveStatus`. The default,
``dual_active_set``, is taskstack's own Goldfarb–Idnani dual active set,
compiled (:func:`taskstack._kernels.dual_active_set_qp`): exact, and a few
microseconds on the tens-of-variables QPs of a control step, where a call
into any external solver from Python costs 10–30 µs; problems with equality
rows go to its fallback (daqp). Back-ends keep
their solver objects between calls: ``proxqp`` holds a persistent
``proxsuite.proxqp.dense.QP`` per problem size, updated and warm-started each
step; ``quadprog`` and ``daqp`` are active-set solvers without set-up cost;
any other installed qpsolvers name goes through ``qpsolvers.solve_problem``
(a new problem each call — fine for experiments, slow on a hot path).

A back-end never returns NaN: on failure ``x`` is all zeros and the status
says why.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from .._kernels import dual_active_set_qp, equilibrate_rows, unconstrained_minimizer
from ..exceptions import InvalidParameterError, UnknownSolverError

#: Stand-in for an infinite bound (proxqp and daqp take large finite values).
INF = 1e20

#: Back-end used when none is named: the compiled dual active set (exact, a few µs per control-step QP).
DEFAULT_SOLVER = "dual_active_set"


class SolveStatus(str, enum.Enum):
    """Outcome of a QP solve."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    ERROR = "error"
    NON_FINITE_INPUT = "non_finite_input"

    def __str__(self) -> str:
        return self.value


class QPResult(NamedTuple):
    """Solution of one QP.

    Attributes:
        x: Minimizer (zeros unless ``status`` is OPTIMAL), shape (n,).
        status: A :class:`SolveStatus`.
        iterations: Solver iterations (0 where the solver does not report them).
        message: Human-readable detail on failure, empty on success.
    """

    x: np.ndarray
    status: SolveStatus
    iterations: int = 0
    message: str = ""

    @property
    def ok(self) -> bool:
        """True if the solve was optimal."""
        return self.status is SolveStatus.OPTIMAL


_reduce = np.add.reduce
_EMPTY = np.zeros(0)


def _all_finite(H, g, A, b, C, l, u) -> bool:  # noqa: E741
    """One reduction per array: a NaN or inf entry makes its sum non-finite.

    Bounds may hold ±inf (one-sided rows), so for them only NaN counts (a
    lower bound of +inf is then caught as an infeasible row).
    """
    total = _reduce(H, axis=None) + _reduce(g)
    if A is not None:
        total += _reduce(A, axis=None) + _reduce(b)
    if C is not None:
        total += _reduce(C, axis=None)
        if math.isnan(_reduce(l)) or math.isnan(_reduce(u)):
            return False
    return math.isfinite(total)


class QPBackend(ABC):
    """One QP solver. Subclasses implement :meth:`_solve`; :meth:`solve` checks inputs and outputs.

    Attributes:
        unconstrained_first: Without equality rows, first solve ``H x = −g``
            by Cholesky (H is positive definite with ε > 0) and return that
            minimizer if it satisfies every inequality row exactly — it is
            then the constrained optimum too (convexity); a QP without rows is
            just that linear system. This is the first iteration of a dual
            active-set method. Besides saving the solver call on steps where
            no bound is active, it is exact where an iterative solver is not:
            with curvature ε in directions no task sees, a dual-residual stop
            at ``eps_abs`` leaves x off by up to ``eps_abs / ε`` there. Set
            False to always call the solver.
    """

    name: str = ""
    unconstrained_first: bool = True

    def solve(self, H, g, A=None, b=None, C=None, l=None, u=None, *, validate: bool = True) -> QPResult:  # noqa: E741
        """Solve the QP of the module docstring.

        ``A``, ``b`` (equalities) and ``C``, ``l``, ``u`` (inequalities) may be
        None or have zero rows; ``l``/``u`` may hold ±inf for one-sided rows.
        Back-ends receive None for absent blocks and finite bounds.
        ``validate=False`` skips the finiteness check, for callers that
        checked their inputs already (the task stack checks once per step).
        """
        n = g.shape[0]
        if A is not None and not A.shape[0]:
            A = b = None
        if C is not None and C.shape[0]:
            m = C.shape[0]
            l = np.full(m, -np.inf) if l is None else l  # noqa: E741
            u = np.full(m, np.inf) if u is None else u
        else:
            C = l = u = None  # noqa: E741
        if validate and not _all_finite(H, g, A, b, C, l, u):
            return QPResult(np.zeros(n), SolveStatus.NON_FINITE_INPUT, 0, "non-finite entry in H, g, A, b, C, l or u")
        if A is None and self.unconstrained_first:
            ok, feasible, x0 = unconstrained_minimizer(H, g, np.zeros((0, n)) if C is None else C,
                                                       _EMPTY if l is None else l, _EMPTY if u is None else u)
            if ok and feasible:
                return QPResult(x0, SolveStatus.OPTIMAL, 0, "")
        if C is not None:
            # Row equilibration (exact, unit max-norm rows; bounds clipped to ±INF) and the empty-row check.
            C_eq, l_eq, u_eq, bad = equilibrate_rows(C, l, u, INF)
            if bad >= 0:
                return QPResult(np.zeros(n), SolveStatus.INFEASIBLE, 0,
                                f"inequality row {bad} has lower {l[bad]:.6g} > upper {u[bad]:.6g}")
            C, l, u = C_eq, l_eq, u_eq  # noqa: E741
        try:
            result = self._solve(H, g, A, b, C, l, u)
        except Exception as exc:  # solver-specific exceptions become a status, never a crash mid-control
            return QPResult(np.zeros(n), SolveStatus.ERROR, 0, f"{self.name}: {type(exc).__name__}: {exc}")
        if result.status is SolveStatus.OPTIMAL:
            if not math.isfinite(result.x.sum()):
                return QPResult(np.zeros(n), SolveStatus.ERROR, result.iterations, f"{self.name} returned a non-finite solution")
            return result
        return QPResult(np.zeros(n), result.status, result.iterations, result.message)

    @abstractmethod
    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        """Back-end specific solve on validated, finite inputs."""


class ProxQPBackend(QPBackend):
    """proxsuite's dense ProxQP with a persistent, warm-started problem per (n, n_eq, n_in).

    Args:
        eps_abs: Absolute primal/dual residual tolerance (tight by default so
            that hierarchy locks hold to ~1e-9).
        max_iter: Iteration cap; reaching it reports MAX_ITERATIONS.
        fallback: Back-end name (or None) that re-solves a problem proxqp did
            not solve. ProxQP's tolerance-based stop struggles where a feasible
            set is thinner than ``eps_abs`` (a lower strict level whose joints
            are saturated by the levels above) and never certifies plain
            infeasibility within the iteration cap; DAQP, an exact dual
            active-set method, settles both. The result's message names the
            fallback when it was used.
    """

    name = "proxqp"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 50, fallback: str | None = "daqp"):
        import proxsuite  # imported here so that other back-ends work without it

        self._proxqp = proxsuite.proxqp
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self._problems: dict[tuple[int, int, int], object] = {}
        self._initialized: set[tuple[int, int, int]] = set()
        self._fallback = None if fallback is None else make_backend(fallback)

    def _problem(self, key):
        qp = self._problems.get(key)
        if qp is None:
            qp = self._proxqp.dense.QP(*key)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = self.max_iter
            qp.settings.max_iter_in = self.max_iter  # inner iterations per outer one (default 1500)
            # The dual-infeasibility test flags directions with ‖H d‖ ≤ eps_dual_inf ‖d‖; with the
            # default 1e-4 it declares QPs regularized by ε = 1e-6 "unbounded". Our H ≥ εI > 0
            # is strictly convex, so only a far smaller threshold is meaningful.
            qp.settings.eps_dual_inf = 1e-12
            qp.settings.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.settings.verbose = False
            self._problems[key] = qp
        return qp

    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        key = (g.shape[0], 0 if A is None else A.shape[0], 0 if C is None else C.shape[0])
        qp = self._problems.get(key) or self._problem(key)
        if key in self._initialized:
            qp.update(H, g, A, b, C, l, u)
        else:
            qp.init(H, g, A, b, C, l, u)
            self._initialized.add(key)
        qp.solve()
        info = qp.results.info
        status = info.status
        out = self._proxqp.QPSolverOutput
        if status == out.PROXQP_SOLVED:
            return QPResult(qp.results.x.copy(), SolveStatus.OPTIMAL, int(info.iter))
        # A failed solve leaves a bad warm start behind: start the next one cold.
        self._initialized.discard(key)
        self._problems.pop(key, None)
        if self._fallback is not None:
            res = self._fallback._solve(H, g, A, b, C, l, u)
            return res._replace(message=f"proxqp status {status.name}; {self._fallback.name} fallback: "
                                        f"{res.message or res.status.value}")
        if status == out.PROXQP_MAX_ITER_REACHED:
            return QPResult(np.zeros(key[0]), SolveStatus.MAX_ITERATIONS, int(info.iter), f"proxqp reached max_iter={self.max_iter}")
        if status in (out.PROXQP_PRIMAL_INFEASIBLE, out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE):
            return QPResult(np.zeros(key[0]), SolveStatus.INFEASIBLE, int(info.iter), "proxqp: primal infeasible")
        if status == out.PROXQP_DUAL_INFEASIBLE:
            return QPResult(np.zeros(key[0]), SolveStatus.INFEASIBLE, int(info.iter), "proxqp: dual infeasible (unbounded)")
        return QPResult(np.zeros(key[0]), SolveStatus.ERROR, int(info.iter), f"proxqp status {status}")


class DualActiveSetBackend(QPBackend):
    """taskstack's own compiled dual active-set solver (Goldfarb–Idnani, least-distance form).

    :func:`taskstack._kernels.dual_active_set_qp` runs entirely in compiled
    code, so a control step's small QPs (tens of variables and rows) cost a
    few microseconds instead of a solver call from Python. Exact: each
    active-set step is solved, not iterated to a tolerance. Inequality rows
    only (the task stack passes none of the equality kind); problems with
    equality rows go to the fallback.

    Args:
        max_iter: Cap on active-set changes; reaching it reports MAX_ITERATIONS.
        fallback: Back-end name (or None) that re-solves a problem this one
            did not solve (default ``"daqp"``); the result's message names it.

    Raises:
        InvalidParameterError: a negative or non-integer ``max_iter``.
        UnknownSolverError: an unknown fallback name.
    """

    name = "dual_active_set"
    unconstrained_first = False  # the active set starts at the unconstrained minimizer anyway
    _STATUS = {0: SolveStatus.OPTIMAL, 1: SolveStatus.INFEASIBLE, 2: SolveStatus.MAX_ITERATIONS, 3: SolveStatus.ERROR}
    _MESSAGE = {1: "infeasible (a violated row depends on the active ones)", 2: "iteration limit reached",
                3: "H is not positive definite"}

    def __init__(self, max_iter: int = 1000, fallback: str | None = "daqp"):
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            raise InvalidParameterError(f"max_iter must be an integer >= 0, got {max_iter!r}")
        self.max_iter = int(max_iter)
        self._fallback = None if fallback is None else make_backend(fallback)
        self._no_rows: dict[int, np.ndarray] = {}

    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        n = g.shape[0]
        if A is None:
            if C is None:
                rows = self._no_rows.get(n)
                if rows is None:
                    rows = self._no_rows[n] = np.zeros((0, n))
                C, l, u = rows, _EMPTY, _EMPTY  # noqa: E741
            code, x, iters = dual_active_set_qp(H, g, C, l, u, INF, self.max_iter)
            if code == 0:
                return QPResult(x, SolveStatus.OPTIMAL, iters)
            status, message = self._STATUS[code], f"dual_active_set: {self._MESSAGE[code]}"
        else:
            status, message, iters = SolveStatus.ERROR, "dual_active_set: equality rows are not supported", 0
        if self._fallback is not None:
            res = self._fallback._solve(H, g, A, b, C, l, u)
            return res._replace(message=f"{message}; {self._fallback.name} fallback: {res.message or res.status.value}")
        return QPResult(np.zeros(n), status, iters, message)


class QuadprogBackend(QPBackend):
    """Goldfarb–Idnani dual active set (quadprog); needs H positive definite (ε > 0)."""

    name = "quadprog"

    def __init__(self):
        import quadprog

        self._solve_qp = quadprog.solve_qp

    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        n = g.shape[0]
        A, b = (np.zeros((0, n)), np.zeros(0)) if A is None else (A, b)
        if C is None:
            C, l, u = np.zeros((0, n)), np.zeros(0), np.zeros(0)  # noqa: E741
        lo = l > -INF
        hi = u < INF
        # quadprog: min ½xᵀGx − aᵀx  s.t.  Mᵀ x ≥ c, the first meq rows equalities.
        M = np.vstack([A, C[lo], -C[hi]]).T
        c = np.concatenate([b, l[lo], -u[hi]])
        try:
            if M.shape[1]:
                x, _, _, iters, _, _ = self._solve_qp(H, -g, np.ascontiguousarray(M), c, A.shape[0])
            else:
                x, _, _, iters, _, _ = self._solve_qp(H, -g)
        except ValueError as exc:
            text = str(exc)
            if "inconsistent" in text:
                return QPResult(np.zeros(n), SolveStatus.INFEASIBLE, 0, f"quadprog: {text}")
            return QPResult(np.zeros(n), SolveStatus.ERROR, 0, f"quadprog: {text}")
        return QPResult(np.asarray(x), SolveStatus.OPTIMAL, int(iters[0]))


class DaqpBackend(QPBackend):
    """DAQP dual active set; equality rows are passed as immutable active constraints."""

    name = "daqp"
    _EXIT = {
        -1: (SolveStatus.INFEASIBLE, "primal infeasible"),
        -2: (SolveStatus.ERROR, "cycling detected"),
        -3: (SolveStatus.INFEASIBLE, "unbounded"),
        -4: (SolveStatus.MAX_ITERATIONS, "iteration limit reached"),
        -5: (SolveStatus.ERROR, "non-convex problem"),
        -6: (SolveStatus.INFEASIBLE, "initial working set overdetermined (dependent equalities)"),
    }

    def __init__(self, iter_limit: int = 1000):
        import daqp

        self._daqp = daqp
        self.iter_limit = iter_limit

    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        from ctypes import c_int

        n = g.shape[0]
        A, b = (np.zeros((0, n)), np.zeros(0)) if A is None else (A, b)
        if C is None:
            C, l, u = np.zeros((0, n)), np.zeros(0), np.zeros(0)  # noqa: E741
        M = np.vstack([C, A])
        upper = np.concatenate([u, b])
        lower = np.concatenate([l, b])
        sense = np.zeros(M.shape[0], dtype=c_int)
        sense[C.shape[0]:] = 5  # active + immutable: an equality
        x, _, exitflag, info = self._daqp.solve(
            np.ascontiguousarray(H), np.ascontiguousarray(g), np.ascontiguousarray(M), upper, lower, sense,
            iter_limit=self.iter_limit,
        )
        iters = int(info.get("iter", 0)) if isinstance(info, dict) else 0
        if exitflag > 0:
            return QPResult(np.asarray(x, dtype=float), SolveStatus.OPTIMAL, iters)
        status, msg = self._EXIT.get(int(exitflag), (SolveStatus.ERROR, f"exit flag {exitflag}"))
        return QPResult(np.zeros(n), status, iters, f"daqp: {msg}")


class QpsolversBackend(QPBackend):
    """Any solver installed for qpsolvers, through ``qpsolvers.solve_problem`` (new problem each call)."""

    def __init__(self, name: str):
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = name

    def _solve(self, H, g, A, b, C, l, u) -> QPResult:  # noqa: E741
        G = h = None
        if C is not None:
            lo = l > -INF
            hi = u < INF
            G = np.vstack([-C[lo], C[hi]])
            h = np.concatenate([-l[lo], u[hi]])
        problem = self._qpsolvers.Problem(H, g, G, h, A, b)
        solution = self._qpsolvers.solve_problem(problem, solver=self.name)
        if solution.found and solution.x is not None:
            return QPResult(np.asarray(solution.x, dtype=float), SolveStatus.OPTIMAL)
        return QPResult(np.zeros(g.shape[0]), SolveStatus.INFEASIBLE, 0, f"{self.name}: no solution found")


_NATIVE = {"proxqp": ProxQPBackend, "quadprog": QuadprogBackend, "daqp": DaqpBackend,
           "dual_active_set": DualActiveSetBackend}


def available_solvers() -> list[str]:
    """Names accepted by :func:`make_backend`: the native back-ends plus every installed qpsolvers solver."""
    import qpsolvers

    return sorted(set(qpsolvers.available_solvers) | set(_NATIVE))


def make_backend(solver: str | QPBackend = DEFAULT_SOLVER, **settings) -> QPBackend:
    """Create a back-end by name: ``"dual_active_set"`` (default), ``"proxqp"``, ``"quadprog"``, ``"daqp"``, or
    any other installed qpsolvers name.

    Raises:
        UnknownSolverError: the name is not an installed solver.
    """
    if isinstance(solver, QPBackend):
        return solver
    if solver in _NATIVE:
        return _NATIVE[solver](**settings)
    choices = available_solvers()
    if solver not in choices:
        raise UnknownSolverError(solver, choices)
    return QpsolversBackend(solver)
