"""Dense QP back-ends behind one interface, named as in qpsolvers, every answer certified.

Every back-end solves::

    min_x ½ xᵀ H x + gᵀ x   s.t.   A x = b,   l ≤ C x ≤ u

and returns a :class:`QPResult`. The default, ``dual_active_set``, is
taskstack's own Goldfarb–Idnani dual active set, compiled
(:mod:`taskstack.solvers._dual_active_set`): exact, and a few microseconds on
the tens-of-variables QPs of a control step, where a call into an external
solver from Python costs 10–30 µs. ``proxqp`` holds a persistent
``proxsuite.proxqp.dense.QP`` per problem size, warm-started; ``quadprog`` and
``daqp`` are active-set solvers without set-up cost; any other installed
qpsolvers name goes through ``qpsolvers.solve_problem`` (a new problem each
call).

**Certification.** A result is ``optimal`` only if it passes the KKT
certificate of :mod:`taskstack.solvers.certificate` (primal rows, stationarity,
complementarity, all relative to the data, ≤ 1e-9) on the problem as given,
with the multipliers the solver returns. A result that fails it — or any
non-optimal answer — goes to the next method of the back-end's ``fallback``
chain, which is certified the same way. An infeasibility claim is confirmed
by the compiled dual active set, which either verifies a Farkas vector (then
the status is ``infeasible``) or finds a certified optimum; a claim nobody can
certify is reported ``uncertified``. :attr:`QPResult.method` names the method
whose answer is returned and :attr:`QPResult.fallbacks` how many ran before it.

A back-end never returns NaN: on failure ``x`` is all zeros and the status
says why.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from .._linalg import backward, cholesky, forward
from ..exceptions import InvalidParameterError, UnknownSolverError
from ._dual_active_set import QP_INFEASIBLE, QP_MAX_ITERATIONS, QP_NOT_CONVEX, QP_OPTIMAL, dual_active_set_qp
from .certificate import Certificate, certify

#: Stand-in for an infinite bound (proxqp and daqp take large finite values).
INF = 1e20

#: Back-end used when none is named: the compiled dual active set (exact, a few µs per control-step QP).
DEFAULT_SOLVER = "dual_active_set"

#: Method name of a QP settled by its unconstrained minimizer (a Cholesky solve, no solver call).
CLOSED_FORM = "closed_form"


class SolveStatus(str, enum.Enum):
    """Outcome of a QP solve (or of a stack level).

    * ``optimal`` — certified (KKT residuals ≤ 1e-9, :mod:`taskstack.solvers.certificate`);
    * ``infeasible`` — certified: a verified Farkas vector, no point satisfies the rows;
    * ``uncertified`` — a method returned a point, but it fails the certificate (and so did every fallback);
    * ``max_iterations`` — the iteration cap was reached;
    * ``error`` — the solver raised or returned garbage;
    * ``non_finite_input`` — NaN/inf in the problem data.
    """

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    UNCERTIFIED = "uncertified"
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
        message: Human-readable detail (why a method failed, which fallback answered); empty on a
            first-choice success.
        duals: Multipliers of the rows, ``H x + g + Aᵀ y + Cᵀ z = 0``: ``(y, z)`` concatenated,
            equality rows first (None unless optimal).
        method: Name of the method whose answer this is (``"closed_form"``, ``"dual_active_set"``,
            ``"daqp"``, …; the last one tried on failure).
        fallbacks: How many methods of the chain failed before ``method``.
        certificate: The KKT :class:`~taskstack.solvers.certificate.Certificate` of the returned
            (or, on ``uncertified``, the best rejected) point; None if no point was produced.
    """

    x: np.ndarray
    status: SolveStatus
    iterations: int = 0
    message: str = ""
    duals: np.ndarray | None = None
    method: str = ""
    fallbacks: int = 0
    certificate: Certificate | None = None

    @property
    def ok(self) -> bool:
        """True if the solve was optimal (certified)."""
        return self.status is SolveStatus.OPTIMAL


class RawSolution(NamedTuple):
    """What a method's :meth:`QPBackend._solve` returns, before certification.

    Attributes:
        x: The point (n,), or None if the method produced none.
        status: The method's own claim.
        duals: ``(y, z)`` multipliers in the convention of :class:`QPResult` (on the rows the method saw).
        iterations: Iterations the method reports.
        message: The method's detail on failure.
        farkas: True if an ``infeasible`` claim comes with a verified Farkas vector (then it is final).
    """

    x: np.ndarray | None
    status: SolveStatus
    duals: np.ndarray | None = None
    iterations: int = 0
    message: str = ""
    farkas: bool = False


_reduce = np.add.reduce
_EMPTY = np.zeros(0)


def _all_finite(H, g, A, b, C, l, u) -> bool:  # noqa: E741
    """One reduction per array: a NaN or inf entry makes its sum non-finite (bounds: only NaN counts)."""
    total = _reduce(H, axis=None) + _reduce(g)
    if A is not None:
        total += _reduce(A, axis=None) + _reduce(b)
    if C is not None:
        total += _reduce(C, axis=None)
        if math.isnan(_reduce(l)) or math.isnan(_reduce(u)):
            return False
    return math.isfinite(total)


@njit(cache=True, nogil=True)
def equilibrate_rows(C, lower, upper, big):
    """Exact row equilibration of ``lower ≤ C x ≤ upper``: every row scaled to unit max-norm.

    Rows that a nullspace projection scaled down to ~1e-5 otherwise fool QP
    solvers' infeasibility tests. All-zero rows keep scale 1. Bounds are then
    clipped to ``±big`` (proxqp and daqp take large finite values for
    infinity).

    Returns:
        ``(C_scaled, lower_scaled, upper_scaled, scale, bad)``: row i was divided by ``scale[i]``;
        ``bad`` is the index of the first row with ``lower > upper`` (the QP is infeasible), or −1.
    """
    m, n = C.shape
    out = np.empty((m, n))
    lo = np.empty(m)
    hi = np.empty(m)
    scales = np.ones(m)
    for i in range(m):
        if lower[i] > upper[i]:
            return out, lo, hi, scales, i
        scale = 0.0
        for j in range(n):
            a = abs(C[i, j])
            if a > scale:
                scale = a
        if scale > 0.0:
            scales[i] = scale
        inv = 1.0 / scales[i]
        for j in range(n):
            out[i, j] = C[i, j] * inv
        lo[i] = min(max(lower[i] * inv, -big), big)
        hi[i] = min(max(upper[i] * inv, -big), big)
    return out, lo, hi, scales, -1


@njit(cache=True, nogil=True)
def unconstrained_minimizer(H, g, C, lower, upper):
    """Minimizer of ``½ xᵀHx + gᵀx`` if H is positive definite; returns ``(ok, feasible, x)``.

    ``ok`` is False when the Cholesky factorization fails or the solution is not
    finite; ``feasible`` says whether ``lower ≤ C x ≤ upper`` holds exactly for every
    row (C may have 0 rows). A feasible unconstrained minimizer of a convex QP is
    its constrained optimum too.
    """
    n = H.shape[0]
    ok, L = cholesky(H)
    if not ok:
        return False, False, np.zeros(n)
    y = np.zeros(n)
    x = np.zeros(n)
    forward(L, -g, y)
    backward(L, y, x)
    total = 0.0
    for i in range(n):
        total += x[i]
    if not math.isfinite(total):
        return False, False, np.zeros(n)
    for i in range(C.shape[0]):
        s = 0.0
        for k in range(n):
            s += C[i, k] * x[k]
        if not (s <= upper[i] and s >= lower[i]):
            return True, False, x
    return True, True, x


def _fallback_chain(fallback) -> list["QPBackend"]:
    if fallback is None:
        return []
    names = [fallback] if isinstance(fallback, (str, QPBackend)) else list(fallback)
    return [make_backend(name) for name in names]


class QPBackend(ABC):
    """One QP method plus its fallback chain. Subclasses implement :meth:`_solve`; :meth:`solve` checks
    inputs, certifies every answer and walks the chain.

    Attributes:
        name: The method's name (qpsolvers' where it has one).
        unconstrained_first: Without equality rows, first solve ``H x = −g`` by Cholesky and return that
            minimizer if it satisfies every row exactly — the constrained optimum too (convexity), with
            no solver call (method ``"closed_form"``).
        fallbacks: The back-ends tried, in order, when this one's answer is not certified.
    """

    name: str = ""
    unconstrained_first: bool = True

    def __init__(self, fallback=None):
        self.fallbacks: list[QPBackend] = _fallback_chain(fallback)

    def solve(self, H, g, A=None, b=None, C=None, l=None, u=None, *, validate: bool = True,  # noqa: E741
              start: int = 0) -> QPResult:
        """Solve the QP of the module docstring; the answer is certified or says why not.

        ``A``, ``b`` (equalities) and ``C``, ``l``, ``u`` (inequalities) may be None or have zero
        rows; ``l``/``u`` may hold ±inf for one-sided rows. ``validate=False`` skips the finiteness
        check, for callers that checked their inputs already. ``start`` skips the first methods of
        the chain ``[self, *fallbacks]`` (a caller that ran this back-end's method itself).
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
        rows = _Rows.of(n, A, b, C, l, u)
        if rows.bad >= 0:
            return QPResult(np.zeros(n), SolveStatus.INFEASIBLE, 0,
                            f"inequality row {rows.bad} has lower {l[rows.bad]:.6g} > upper {u[rows.bad]:.6g}",
                            method="input check")
        chain = [self, *self.fallbacks][start:]
        if start == 0 and A is None and self.unconstrained_first:
            ok, feasible, x0 = unconstrained_minimizer(H, g, rows.C_all, rows.lo_all, rows.hi_all)
            if ok and feasible:
                cert = certify(H, g, rows.C_all, rows.lo_all, rows.hi_all, x0, np.zeros(rows.m_all), INF)
                if cert.ok:
                    return QPResult(x0, SolveStatus.OPTIMAL, 0, "", np.zeros(rows.m_all), CLOSED_FORM, 0, cert)
        return _walk_chain(chain, H, g, A, b, rows, start)

    @abstractmethod
    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
        """Method-specific solve on validated, finite inputs; C rows equilibrated, bounds clipped to ±INF."""


class _Rows(NamedTuple):
    """The rows of one QP, as given (for certification) and equilibrated (for the methods)."""

    C_eq: np.ndarray | None
    l_eq: np.ndarray | None
    u_eq: np.ndarray | None
    scale: np.ndarray
    C_all: np.ndarray   # [A; C] as given, for the certificate
    lo_all: np.ndarray
    hi_all: np.ndarray
    m_eq: int
    m_all: int
    bad: int

    @classmethod
    def of(cls, n, A, b, C, l, u) -> "_Rows":  # noqa: E741
        m_eq = 0 if A is None else A.shape[0]
        if C is None:
            C_eq = l_eq = u_eq = None
            scale, bad = _EMPTY, -1
            C_all, lo_all, hi_all = (np.zeros((0, n)), _EMPTY, _EMPTY) if A is None else (A, b, b)
        else:
            C_eq, l_eq, u_eq, scale, bad = equilibrate_rows(C, l, u, INF)
            if A is None:
                C_all, lo_all, hi_all = C, l, u
            else:
                C_all, lo_all, hi_all = np.vstack((A, C)), np.concatenate((b, l)), np.concatenate((b, u))
        return cls(C_eq, l_eq, u_eq, scale, np.ascontiguousarray(C_all), lo_all, hi_all, m_eq,
                   C_all.shape[0], bad)


def _walk_chain(chain, H, g, A, b, rows: _Rows, start: int) -> QPResult:
    """Try each method of ``chain``; return the first certified answer, else the truth about the failures."""
    n = g.shape[0]
    notes: list[str] = []
    best: tuple[Certificate, np.ndarray, str] | None = None
    claimed_infeasible = False
    last, iters = "", 0
    for k, backend in enumerate(chain):
        last = backend.name
        try:
            raw = backend._solve(H, g, A, b, rows.C_eq, rows.l_eq, rows.u_eq)
        except Exception as exc:  # solver-specific exceptions become a status, never a crash mid-control
            notes.append(f"{backend.name}: {type(exc).__name__}: {exc}")
            continue
        iters = raw.iterations
        if raw.status is SolveStatus.OPTIMAL and raw.x is not None:
            x = np.asarray(raw.x, dtype=float)
            duals = _unscaled_duals(raw.duals, rows)
            if duals is None:
                notes.append(f"{backend.name}: returned no multipliers")
                continue
            cert = certify(H, g, rows.C_all, rows.lo_all, rows.hi_all, x, duals, INF)
            if cert.ok:
                return QPResult(x.copy(), SolveStatus.OPTIMAL, raw.iterations, "; ".join(notes), duals,
                                backend.name, start + k, cert)
            notes.append(f"{backend.name}: answer fails the KKT certificate (primal {cert.primal:.2e}, "
                         f"stationarity {cert.stationarity:.2e}, complementarity {cert.complementarity:.2e})")
            if best is None or cert.worst < best[0].worst:
                best = (cert, x, backend.name)
            continue
        if raw.status is SolveStatus.INFEASIBLE and raw.farkas:
            return QPResult(np.zeros(n), SolveStatus.INFEASIBLE, raw.iterations,
                            "; ".join(notes + [f"{backend.name}: {raw.message}"]), None, backend.name, start + k, None)
        claimed_infeasible |= raw.status is SolveStatus.INFEASIBLE
        notes.append(f"{backend.name}: {raw.message or raw.status.value}")
    if claimed_infeasible:
        confirmed = _confirm_with_dual_active_set(H, g, A, b, rows)
        if confirmed is not None:
            return confirmed._replace(message="; ".join(notes + [confirmed.message]).strip("; "),
                                      fallbacks=start + len(chain))
    message = "; ".join(notes)
    if best is not None:
        cert, _, name = best
        return QPResult(np.zeros(n), SolveStatus.UNCERTIFIED, iters, message, None, name, start + len(chain) - 1, cert)
    status = SolveStatus.ERROR
    if claimed_infeasible:
        status = SolveStatus.UNCERTIFIED
        message += "; the infeasibility claim could not be certified"
    elif notes and all("iteration" in note for note in notes):
        status = SolveStatus.MAX_ITERATIONS
    return QPResult(np.zeros(n), status, iters, message, None, last, max(start + len(chain) - 1, 0), None)


def _unscaled_duals(duals, rows: _Rows) -> np.ndarray | None:
    """Multipliers of the equilibrated rows mapped back to the rows as given (row i was divided by scale_i)."""
    if rows.m_all == 0:
        return np.zeros(0)
    if duals is None:
        return None
    duals = np.asarray(duals, dtype=float)
    if duals.shape != (rows.m_all,):
        return None
    out = duals.copy()
    if rows.scale.size:
        out[rows.m_eq:] /= rows.scale
    return out


def _confirm_with_dual_active_set(H, g, A, b, rows: _Rows) -> QPResult | None:
    """Check an infeasibility claim with the compiled dual active set: a verified Farkas vector gives
    ``infeasible``; a certified optimum is returned as the answer; None if it settles nothing."""
    raw = DualActiveSetBackend(max_iter=10_000, fallback=None)._solve(H, g, A, b, rows.C_eq, rows.l_eq, rows.u_eq)
    n = g.shape[0]
    if raw.status is SolveStatus.INFEASIBLE and raw.farkas:
        return QPResult(np.zeros(n), SolveStatus.INFEASIBLE, raw.iterations,
                        "dual_active_set: Farkas vector verified", None, DualActiveSetBackend.name, 0, None)
    if raw.status is SolveStatus.OPTIMAL:
        if raw.x is None:
            raise RuntimeError("dual_active_set claims an optimum without a point (a bug of its kernel wrapper)")
        z = _unscaled_duals(raw.duals, rows)
        cert = certify(H, g, rows.C_all, rows.lo_all, rows.hi_all, raw.x, z, INF)
        if cert.ok:
            return QPResult(raw.x, SolveStatus.OPTIMAL, raw.iterations, "dual_active_set: certified optimum", z,
                            DualActiveSetBackend.name, 0, cert)
    return None


class DualActiveSetBackend(QPBackend):
    """taskstack's own compiled dual active-set solver (Goldfarb–Idnani, least-distance form).

    :func:`taskstack.solvers._dual_active_set.dual_active_set` runs entirely in
    compiled code, so a control step's small QPs cost a few microseconds
    instead of a solver call from Python. Equality rows enter as two-sided rows
    ``b ≤ A x ≤ b``.

    Args:
        max_iter: Cap on active-set changes; reaching it reports MAX_ITERATIONS.
        fallback: Back-end name(s), tried in order when an answer is not certified (default
            ``("daqp", "proxqp")``; None for none).

    Raises:
        InvalidParameterError: a negative or non-integer ``max_iter``.
        UnknownSolverError: an unknown fallback name.
    """

    name = "dual_active_set"
    unconstrained_first = False  # the active set starts at the unconstrained minimizer anyway
    _STATUS = {QP_INFEASIBLE: SolveStatus.INFEASIBLE, QP_MAX_ITERATIONS: SolveStatus.MAX_ITERATIONS,
               QP_NOT_CONVEX: SolveStatus.ERROR}
    _MESSAGE = {QP_INFEASIBLE: "infeasible (verified Farkas vector)", QP_MAX_ITERATIONS: "iteration limit reached",
                QP_NOT_CONVEX: "H is not positive definite"}

    def __init__(self, max_iter: int = 1000, fallback: str | Sequence[str] | None = ("daqp", "proxqp")):
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            raise InvalidParameterError(f"max_iter must be an integer >= 0, got {max_iter!r}")
        self.max_iter = int(max_iter)
        super().__init__(fallback)

    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
        n = g.shape[0]
        m_eq = 0 if A is None else A.shape[0]
        if C is None:
            C, l, u = np.zeros((0, n)), _EMPTY, _EMPTY  # noqa: E741
        if m_eq:
            C, l, u = np.vstack((A, C)), np.concatenate((b, l)), np.concatenate((b, u))  # noqa: E741
        code, x, duals, iters = dual_active_set_qp(H, g, np.ascontiguousarray(C), l, u, INF, self.max_iter)
        if code == QP_OPTIMAL:
            return RawSolution(x, SolveStatus.OPTIMAL, duals, iters)
        status = self._STATUS.get(code, SolveStatus.ERROR)
        return RawSolution(None, status, None, iters,
                           f"{self._MESSAGE.get(code, 'no certified answer (degenerate active set)')}",
                           farkas=code == QP_INFEASIBLE)


class ProxQPBackend(QPBackend):
    """proxsuite's dense ProxQP with a persistent, warm-started problem per (n, n_eq, n_in).

    Args:
        eps_abs: Absolute primal/dual residual tolerance.
        max_iter: Iteration cap; reaching it reports MAX_ITERATIONS.
        fallback: Back-end name(s) tried when proxqp's answer is not certified (default ``"daqp"``).
    """

    name = "proxqp"

    def __init__(self, eps_abs: float = 1e-10, max_iter: int = 200, fallback: str | Sequence[str] | None = "daqp"):
        import proxsuite  # imported here so that other back-ends work without it

        self._proxqp = proxsuite.proxqp
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self._problems: dict[tuple[int, int, int], Any] = {}  # proxsuite.proxqp.dense.QP (no stubs)
        self._initialized: set[tuple[int, int, int]] = set()
        super().__init__(fallback)

    def _problem(self, key):
        qp = self._problems.get(key)
        if qp is None:
            qp = self._proxqp.dense.QP(*key)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = self.max_iter
            qp.settings.max_iter_in = self.max_iter  # inner iterations per outer one (default 1500)
            # The dual-infeasibility test flags directions with ‖H d‖ ≤ eps_dual_inf ‖d‖; with the default
            # 1e-4 it declares QPs regularized by ε = 1e-6 "unbounded". H ≥ εI > 0 is strictly convex.
            qp.settings.eps_dual_inf = 1e-12
            qp.settings.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.settings.verbose = False
            self._problems[key] = qp
        return qp

    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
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
            duals = np.concatenate((np.asarray(qp.results.y, dtype=float).reshape(-1),
                                    np.asarray(qp.results.z, dtype=float).reshape(-1)))
            return RawSolution(qp.results.x.copy(), SolveStatus.OPTIMAL, duals, int(info.iter))
        self._initialized.discard(key)  # a failed solve leaves a bad warm start behind: start the next one cold
        self._problems.pop(key, None)
        if status == out.PROXQP_MAX_ITER_REACHED:
            return RawSolution(None, SolveStatus.MAX_ITERATIONS, None, int(info.iter),
                               f"iteration limit max_iter={self.max_iter} reached")
        if status in (out.PROXQP_PRIMAL_INFEASIBLE, out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE):
            return RawSolution(None, SolveStatus.INFEASIBLE, None, int(info.iter), "claims primal infeasible")
        if status == out.PROXQP_DUAL_INFEASIBLE:
            return RawSolution(None, SolveStatus.INFEASIBLE, None, int(info.iter), "claims dual infeasible")
        return RawSolution(None, SolveStatus.ERROR, None, int(info.iter), f"status {status}")


class QuadprogBackend(QPBackend):
    """Goldfarb–Idnani dual active set (quadprog); needs H positive definite (ε > 0).

    Args:
        fallback: Back-end name(s) tried when quadprog's answer is not certified (default none).
    """

    name = "quadprog"

    def __init__(self, fallback: str | Sequence[str] | None = None):
        import quadprog

        self._solve_qp = quadprog.solve_qp
        super().__init__(fallback)

    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
        n = g.shape[0]
        m_eq = 0 if A is None else A.shape[0]
        A, b = (np.zeros((0, n)), np.zeros(0)) if A is None else (A, b)
        if C is None:
            C, l, u = np.zeros((0, n)), np.zeros(0), np.zeros(0)  # noqa: E741
        lo = np.flatnonzero(l > -INF)
        hi = np.flatnonzero(u < INF)
        # quadprog: min ½xᵀGx − aᵀx s.t. Mᵀ x ≥ c (first meq rows equalities), G x − a = M λ, λ ≥ 0.
        M = np.vstack([A, C[lo], -C[hi]]).T
        c = np.concatenate([b, l[lo], -u[hi]])
        try:
            if M.shape[1]:
                x, _, _, iters, lagrangian, _ = self._solve_qp(H, -g, np.ascontiguousarray(M), c, m_eq)
            else:
                x, _, _, iters, lagrangian, _ = self._solve_qp(H, -g)
        except ValueError as exc:
            text = str(exc)
            status = SolveStatus.INFEASIBLE if "inconsistent" in text else SolveStatus.ERROR
            return RawSolution(None, status, None, 0, text)
        lagrangian = np.asarray(lagrangian, dtype=float)
        duals = np.zeros(m_eq + C.shape[0])
        duals[:m_eq] = -lagrangian[:m_eq]
        duals[m_eq + lo] -= lagrangian[m_eq:m_eq + lo.size]
        duals[m_eq + hi] += lagrangian[m_eq + lo.size:]
        return RawSolution(np.asarray(x), SolveStatus.OPTIMAL, duals, int(iters[0]))


class DaqpBackend(QPBackend):
    """DAQP dual active set; equality rows are passed as immutable active constraints.

    Args:
        iter_limit: Iteration cap.
        fallback: Back-end name(s) tried when daqp's answer is not certified (default none).
    """

    name = "daqp"
    _EXIT = {
        -1: (SolveStatus.INFEASIBLE, "claims primal infeasible"),
        -2: (SolveStatus.ERROR, "cycling detected"),
        -3: (SolveStatus.INFEASIBLE, "claims unbounded"),
        -4: (SolveStatus.MAX_ITERATIONS, "iteration limit reached"),
        -5: (SolveStatus.ERROR, "non-convex problem"),
        -6: (SolveStatus.INFEASIBLE, "initial working set overdetermined (dependent equalities)"),
    }

    def __init__(self, iter_limit: int = 1000, fallback: str | Sequence[str] | None = None):
        import daqp

        self._daqp = daqp
        self.iter_limit = iter_limit
        super().__init__(fallback)

    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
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
            iter_limit=self.iter_limit, primal_tol=1e-11,  # its default 1e-6 leaves rows the certificate rejects
        )
        iters = int(info["iterations"] if "iterations" in info else info.get("iter", 0)) if isinstance(info, dict) else 0
        if exitflag > 0:
            lam = np.asarray(info.get("lam"), dtype=float).reshape(-1) if isinstance(info, dict) else None
            duals = None if lam is None or lam.size != M.shape[0] else np.concatenate((lam[C.shape[0]:],
                                                                                       lam[:C.shape[0]]))
            return RawSolution(np.asarray(x, dtype=float), SolveStatus.OPTIMAL, duals, iters)
        status, msg = self._EXIT.get(int(exitflag), (SolveStatus.ERROR, f"exit flag {exitflag}"))
        return RawSolution(None, status, None, iters, msg)


class QpsolversBackend(QPBackend):
    """Any solver installed for qpsolvers, through ``qpsolvers.solve_problem`` (new problem each call)."""

    def __init__(self, name: str, fallback: str | Sequence[str] | None = None):
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = name
        super().__init__(fallback)

    def _solve(self, H, g, A, b, C, l, u) -> RawSolution:  # noqa: E741
        G = h = None
        lo = hi = np.zeros(0, dtype=np.intp)  # rows of C with a finite lower / upper bound
        if C is not None:
            lo = np.flatnonzero(l > -INF)
            hi = np.flatnonzero(u < INF)
            G = np.vstack([-C[lo], C[hi]])
            h = np.concatenate([-l[lo], u[hi]])
        problem = self._qpsolvers.Problem(H, g, G, h, A, b)
        solution = self._qpsolvers.solve_problem(problem, solver=self.name)
        if not (solution.found and solution.x is not None):
            return RawSolution(None, SolveStatus.INFEASIBLE, None, 0, "no solution found")
        m_eq = 0 if A is None else A.shape[0]
        duals = np.zeros(m_eq + (0 if C is None else C.shape[0]))
        if m_eq and solution.y is not None:
            duals[:m_eq] = solution.y
        if C is not None and solution.z is not None:
            z = np.asarray(solution.z, dtype=float)
            duals[m_eq + lo] -= z[:lo.size]
            duals[m_eq + hi] += z[lo.size:]
        return RawSolution(np.asarray(solution.x, dtype=float), SolveStatus.OPTIMAL, duals)


_NATIVE = {"proxqp": ProxQPBackend, "quadprog": QuadprogBackend, "daqp": DaqpBackend,
           "dual_active_set": DualActiveSetBackend}


def available_solvers() -> list[str]:
    """Names accepted by :func:`make_backend`: the native back-ends plus every installed qpsolvers solver."""
    import qpsolvers

    return sorted(set(qpsolvers.available_solvers) | set(_NATIVE))


def check_solver(solver) -> None:
    """Raise at once for a bad back-end name (instead of at the first solve).

    Raises:
        UnknownSolverError: a name that is not an available solver.
        TypeError: neither a name nor a :class:`QPBackend`.
    """
    if isinstance(solver, QPBackend):
        return
    if not isinstance(solver, str):
        raise TypeError(f"solver must be a back-end name or a QPBackend, got {solver!r}; "
                        f"valid names: {', '.join(available_solvers())}")
    if solver not in _NATIVE and solver not in available_solvers():
        raise UnknownSolverError(solver, available_solvers())


def make_backend(solver: str | QPBackend = DEFAULT_SOLVER, **settings) -> QPBackend:
    """Create a back-end by name: ``"dual_active_set"`` (default), ``"proxqp"``, ``"quadprog"``, ``"daqp"``, or
    any other installed qpsolvers name; ``settings`` go to its constructor (e.g. ``fallback``).

    Raises:
        UnknownSolverError: the name is not an installed solver.
        TypeError: neither a name nor a back-end.
    """
    if isinstance(solver, QPBackend):
        return solver
    check_solver(solver)
    if solver in _NATIVE:
        return _NATIVE[solver](**settings)
    return QpsolversBackend(solver, **settings)
