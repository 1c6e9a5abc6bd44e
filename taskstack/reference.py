"""An independent, slow reference solution of a task stack, to check the fast one against.

:class:`~taskstack.stack.TaskStack` solves a strict hierarchy level by level in
the nullspace parametrization ``x = x̂ + Z z``, with its own compiled dual
active set. This module solves the *same problem as posed* by other means: the equality
locks ``M_j x = M_j x_j*`` by classical nullspace projections — the free
directions N from an SVD of each level's rows on what the levels above left
free (the stack's rank rule: singular values above ``rank_tol · μ_j``), each
level solved in ``x = x_{k−1}* + N w`` — with the inequality locks
``G_j x ≤ h_j + s_j*`` as explicit rows, every level one generic QP solved
through qpsolvers by three methods of other authors (DAQP's dual active set,
Clarabel's interior point, ProxQP's proximal augmented Lagrangian), each
answer polished by an exact KKT solve on the rows it found active, and the
best one that holds every row kept (degenerate vertices stall one method or
another).

The problem as posed (eq. 1.9, design document section 3), level k of K::

    x_k* = argmin ½‖M_k x − r_k‖² + ½‖s‖² + ½ε μ_k² ‖x‖²
           s.t. lower ≤ C x ≤ upper,  G_k x ≤ h_k + s,
                M_j x = M_j x_j*,  G_j x ≤ h_j + s_j*     (j < k)

with ``M_k, r_k`` the level's weighted task rows (``√w_i L_i A_i``, ``√w_i L_i b_i``),
``G_k x ≤ h_k`` its inequality rows, and ``μ_k`` the largest row norm of M_k
(of G_k for a level without tasks). A level without tasks first keeps its
rows hard (least ‖x‖ with ``s = 0``) and only if that is infeasible trades
slack. The soft mode (eq. 1.10) is one QP,
``min Σ_k w_k (½‖M_k x − r_k‖² + ½‖s_k‖²) + ½εμ²‖x‖²``.

Every objective is divided by μ_k² before the solve (the same minimizer,
better conditioned for the interior-point method).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .exceptions import InvalidParameterError
from .kinematics import Kinematics


class ReferenceSolution(NamedTuple):
    """The reference's answer.

    Attributes:
        qdd: Joint accelerations (rad/s²).
        residuals: Per level, ‖M_k q̈ − r_k‖ (task acceleration units).
        slacks: Per level, the largest slack of its inequality rows (0 if they hold).
        feasible: Per level, False if no reference solver solved the level's QP (then the
            levels below keep what was solved above).
    """

    qdd: np.ndarray
    residuals: list[float]
    slacks: list[float]
    feasible: list[bool]


def _level_rows(stack, kin: Kinematics):
    """Per level: weighted task rows (M, r) and one-sided rows (G, h); and the hard rows (C, lo, hi)."""
    nv = stack.nv
    levels = []
    for lvl in stack.levels:
        Ms, rs = [np.zeros((0, nv))], [np.zeros(0)]
        for w, task in zip(lvl.weights, lvl.tasks):
            term = task.compute(kin)
            Ms.append(np.sqrt(w) * term.sqrt_W @ term.A)
            rs.append(np.sqrt(w) * term.sqrt_W @ term.b)
        Gs, hs = [np.zeros((0, nv))], [np.zeros(0)]
        for ineq in lvl.inequalities:
            rows = ineq.compute(kin)
            up, lo = np.isfinite(rows.upper), np.isfinite(rows.lower)
            Gs += [rows.C[up], -rows.C[lo]]
            hs += [rows.upper[up], -rows.lower[lo]]
        levels.append((np.vstack(Ms), np.concatenate(rs), np.vstack(Gs), np.concatenate(hs)))
    Cs, los, his = [np.zeros((0, nv))], [np.zeros(0)], [np.zeros(0)]
    for term in stack.hard:
        rows = term.compute(kin)
        Cs.append(rows.C)
        los.append(rows.lower)
        his.append(rows.upper)
    return levels, (np.vstack(Cs), np.concatenate(los), np.concatenate(his))


def _scale(M, G) -> float:
    for A in (M, G):
        if A.shape[0] and np.abs(A).max() > 0.0:
            return float(np.linalg.norm(A, axis=1).max())
    return 1.0


def _significant_rows(M: np.ndarray, free: np.ndarray, threshold: float):
    """The rows a level locks, as the stack's rank rule defines them: with the SVD ``M N = U S Vᵀ`` on the free
    basis N, the combinations ``u_iᵀ M`` of the singular values above ``threshold``; and the new free basis
    ``N V_rest``."""
    if not M.shape[0] or not free.shape[1]:
        return np.zeros((0, M.shape[1])), free
    U, S, Vt = np.linalg.svd(M @ free, full_matrices=True)
    rank = int(np.sum(S > threshold))
    return U[:, :rank].T @ M, free @ Vt[rank:].T


def _qp(P, q, G, h, A, b, solvers):
    """``min ½xᵀPx + qᵀx s.t. G x ≤ h, A x = b``: each of ``solvers``, polished on its active set; the answer
    that holds every row with the lowest objective (degenerate vertices stall one method or another)."""
    import qpsolvers

    has_eq = A is not None and A.shape[0] > 0
    problem = qpsolvers.Problem(P, q, G if G.shape[0] else None, h if G.shape[0] else None,
                                A if has_eq else None, b if has_eq else None)
    size = (np.abs(G).max(axis=1, initial=0.0) + np.abs(h)) if G.shape[0] else np.zeros(0)
    best, best_f = None, np.inf
    for solver in solvers:
        settings = _SETTINGS.get(solver, {})
        try:
            solution = qpsolvers.solve_problem(problem, solver=solver, **settings)
        except Exception:  # noqa: BLE001 — a solver that fails is one answer fewer, not an error of the reference
            continue
        if not (solution.found and solution.x is not None and np.all(np.isfinite(solution.x))):
            continue
        x = _polish(P, q, G, h, A if has_eq else None, b if has_eq else None, np.asarray(solution.x, dtype=float))
        if G.shape[0] and np.any(G @ x - h > 1e-8 * (np.abs(G) @ np.abs(x) + size + 1.0)):
            continue
        f = 0.5 * x @ P @ x + q @ x
        if f < best_f:
            best, best_f = x, f
    return best


_SETTINGS = {"clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500},
             "daqp": {"primal_tol": 1e-12, "iter_limit": 10_000},
             # 1 000 outer iterations: with 10 000, a degenerate level of the stress run held proxqp for more than
             # 18 minutes; an unfinished solve is one answer fewer.
             "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "max_iter": 1_000}}
#: The reference's solvers: three methods (dual active set, interior point, proximal augmented Lagrangian).
REFERENCE_SOLVERS = ("daqp", "clarabel", "proxqp")


def _polish(P, q, G, h, A, b, x):
    """The exact minimizer on the rows active at x (equalities plus the inequality rows within 1e-7 of their
    bound): a least-squares KKT solve, kept only if it holds every row and does not raise the objective.
    An interior-point answer is accurate in its objective to its tolerance, but in x only to about its
    square root in flat directions; the polish makes it exact."""
    n = x.shape[0]
    slack = h - G @ x
    size = np.abs(G) @ np.abs(x) + np.abs(h) + np.abs(G).max(axis=1, initial=0.0) if G.shape[0] else np.zeros(0)
    active = slack <= 1e-7 * size
    E = np.vstack([A if A is not None else np.zeros((0, n)), G[active]])
    e = np.concatenate([b if b is not None else np.zeros(0), h[active]])
    K = np.block([[P, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    sol = np.linalg.lstsq(K, np.concatenate([-q, e]), rcond=1e-13)[0]
    y = sol[:n]
    f = lambda z: 0.5 * z @ P @ z + q @ z  # noqa: E731
    holds = np.all(G @ y - h <= 1e-10 * (size + 1.0)) if G.shape[0] else True
    if A is not None:
        holds &= bool(np.all(np.abs(A @ y - b) <= 1e-10 * (np.abs(A) @ np.abs(y) + np.abs(b) + 1.0)))
    if holds and f(y) <= f(x) + 1e-12 * (abs(f(x)) + 1.0):
        return y
    return x


def _hard_as_one_sided(C, lo, hi):
    up, low = np.isfinite(hi), np.isfinite(lo)
    return np.vstack([C[up], -C[low]]), np.concatenate([hi[up], -lo[low]])


def _level_qp(M, r, G, h, eps, mu, x0, N, hard_G, hard_h, lock_G, lock_h, with_slack, solvers):
    """Level k's QP in ``x = x0 + N w`` (and s), divided by μ²; returns (x, s) or None.

    The rows' bounds at ``w = 0`` are relaxed to include it where x0 misses them by rounding only
    (≤ 1e-10 of the row's size): x0 is the answer of the levels above, exact only to that.
    """
    nv, d = N.shape
    ms = G.shape[0] if with_slack else 0
    n = d + ms
    MN = M @ N
    P = np.zeros((n, n))
    q = np.zeros(n)
    P[:d, :d] = MN.T @ MN / mu**2 + eps * np.eye(d)
    q[:d] = N.T @ (M.T @ (M @ x0 - r) / mu**2 + eps * x0)
    P[d:, d:] = np.eye(ms) / mu**2
    rows, rhs = [], []
    for Gb, hb in ((hard_G, hard_h), (lock_G, lock_h), (G, h)):
        room = hb - Gb @ x0
        tol = 1e-10 * (np.abs(Gb) @ np.abs(x0) + np.abs(hb) + 1.0)
        rhs.append(np.where((room < 0.0) & (room >= -tol), 0.0, room))
        rows.append(np.hstack([Gb @ N, np.zeros((Gb.shape[0], ms))]))
    if with_slack:
        rows[-1][:, d:] = -np.eye(ms)
    y = _qp(P, q, np.vstack(rows), np.concatenate(rhs), None, None, solvers)
    if y is None:
        return None
    x = x0 + N @ y[:d]
    return x, (np.maximum(G @ x - h, 0.0) if G.shape[0] else np.zeros(0))


def reference_solve(stack, kin: Kinematics, *, solvers=REFERENCE_SOLVERS) -> ReferenceSolution:
    """Solve ``stack`` at ``kin`` by nullspace projections and a generic QP per level (module docstring).

    Args:
        stack: A :class:`~taskstack.stack.TaskStack` (its levels, weights, hard rows, mode, ε and rank tolerance).
        kin: Kinematics already updated at the state to solve at.
        solvers: qpsolvers solver names; each level takes the best answer among them that holds every row
            (default: DAQP, Clarabel and ProxQP — a dual active set, an interior point, a proximal method; each
            answer polished on its active set).

    Raises:
        InvalidParameterError: a solver of ``solvers`` is not installed for qpsolvers.
    """
    import qpsolvers

    solvers = (solvers,) if isinstance(solvers, str) else tuple(solvers)
    missing = [name for name in solvers if name not in qpsolvers.available_solvers]
    if missing or not solvers:
        raise InvalidParameterError(f"reference solvers {missing or solvers!r} are not installed; available: "
                                    f"{', '.join(qpsolvers.available_solvers)}")
    levels, (C, lo, hi) = _level_rows(stack, kin)
    hard_G, hard_h = _hard_as_one_sided(C, lo, hi)
    nv = stack.nv
    if stack.mode == "soft":
        return _soft(stack, levels, hard_G, hard_h, solvers)
    x = np.zeros(nv)
    free = np.eye(nv)  # orthonormal basis of what the equality locks leave free (SVD rank rule)
    lock_G, lock_h = np.zeros((0, nv)), np.zeros(0)
    residuals, slacks, feasible = [], [], []
    for M, r, G, h in levels:
        mu = _scale(M, G)
        answer = None
        if not free.shape[1]:
            answer = x, (np.maximum(G @ x - h, 0.0) if G.shape[0] else np.zeros(0))
        if answer is None and not M.shape[0] and G.shape[0]:
            answer = _level_qp(M, r, G, h, stack.epsilon, mu, x, free, hard_G, hard_h, lock_G, lock_h, False, solvers)
        if answer is None:
            answer = _level_qp(M, r, G, h, stack.epsilon, mu, x, free, hard_G, hard_h, lock_G, lock_h, True, solvers)
        feasible.append(answer is not None)
        if answer is not None:
            x, s = answer
            _, free = _significant_rows(M, free, stack.rank_tol * mu)
            lock_G = np.vstack([lock_G, G])
            lock_h = np.concatenate([lock_h, h + s])
        slacks.append(float(np.maximum(G @ x - h, 0.0).max()) if G.shape[0] else 0.0)
    for M, r, _, _ in levels:
        residuals.append(float(np.linalg.norm(M @ x - r)))
    return ReferenceSolution(x, residuals, slacks, feasible)


def _soft_rows(stack, levels):
    """Eq. (1.10)'s one QP: the weighted task rows ``√w_k M_k`` and targets, the inequality rows of the levels
    with ``w_k > 0`` with each row's slack weight, and the scale μ."""
    nv = stack.nv
    Ms = [np.sqrt(w) * M for w, (M, _, _, _) in zip(stack.level_weights, levels)]
    rs = [np.sqrt(w) * r for w, (_, r, _, _) in zip(stack.level_weights, levels)]
    M, r = np.vstack(Ms), np.concatenate(rs)
    kept = [(w, G, h) for w, (_, _, G, h) in zip(stack.level_weights, levels) if w > 0.0 and G.shape[0]]
    G = np.vstack([g for _, g, _ in kept]) if kept else np.zeros((0, nv))
    h = np.concatenate([hh for _, _, hh in kept]) if kept else np.zeros(0)
    weights = np.concatenate([np.full(g.shape[0], w) for w, g, _ in kept]) if kept else np.zeros(0)
    return M, r, G, h, weights, _scale(M, G)


def _soft_objective(M, r, G, h, weights, eps, mu, x) -> float:
    """Eq. (1.10)'s objective ``½‖M x − r‖² + ½ Σ w_i s_i² + ½εμ²‖x‖²`` with ``s = max(G x − h, 0)``."""
    s = np.maximum(G @ x - h, 0.0) if G.shape[0] else np.zeros(0)
    return float(0.5 * np.sum((M @ x - r) ** 2) + 0.5 * weights @ (s * s) + 0.5 * eps * mu**2 * x @ x)


def _soft(stack, levels, hard_G, hard_h, solvers) -> ReferenceSolution:
    nv = stack.nv
    M, r, G, h, weights, mu = _soft_rows(stack, levels)
    ms = G.shape[0]
    n = nv + ms
    P = np.zeros((n, n))
    q = np.zeros(n)
    P[:nv, :nv] = M.T @ M / mu**2 + stack.epsilon * np.eye(nv)
    q[:nv] = -M.T @ r / mu**2
    P[nv:, nv:] = np.diag(weights) / mu**2
    rows = [np.hstack([hard_G, np.zeros((hard_G.shape[0], ms))]), np.hstack([G, -np.eye(ms)])]
    y = _qp(P, q, np.vstack(rows), np.concatenate([hard_h, h]), None, None, solvers)
    x = np.zeros(nv) if y is None else y[:nv]
    residuals = [float(np.linalg.norm(Mk @ x - rk)) for Mk, rk, _, _ in levels]
    slacks = [float(np.maximum(Gk @ x - hk, 0.0).max()) if Gk.shape[0] else 0.0 for _, _, Gk, hk in levels]
    return ReferenceSolution(x, residuals, slacks, [y is not None] * len(levels))


def _holds(C, x, bound, tol, side) -> bool:
    """``side · (C x − bound) ≤ tol · (|C||x| + |bound| + 1)`` for every row (side +1: ≤, −1: ≥)."""
    if not C.shape[0]:
        return True
    finite = np.isfinite(bound)
    Cx = C[finite] @ x
    size = np.abs(C[finite]) @ np.abs(x) + np.abs(bound[finite]) + 1.0
    return bool(np.all(side * (Cx - bound[finite]) <= tol * size))


def _objective(M, r, G, h, eps, mu, x) -> float:
    """Eq. (1.9)'s level objective ``½‖M x − r‖² + ½‖s‖² + ½εμ²‖x‖²`` with ``s = max(G x − h, 0)``."""
    s = np.maximum(G @ x - h, 0.0) if G.shape[0] else np.zeros(0)
    return float(0.5 * np.sum((M @ x - r) ** 2) + 0.5 * s @ s + 0.5 * eps * mu**2 * x @ x)


def improves_on(stack, kin: Kinematics, ref: ReferenceSolution, k: int, qdd: np.ndarray, *,
                tol: float = 1e-7) -> bool:
    """True if ``qdd`` proves that the reference missed the optimum of level ``k``.

    That is the case when ``qdd`` is a feasible point of the reference's own level-k problem (module
    docstring) and its objective is lower by more than ``tol`` of the objective's size. Feasible means
    three things, each to ``tol`` of the row's size ``|C_i||x| + |bound| + 1``:

    * the hard rows hold;
    * ``M_j q̈ = M_j q̈_ref`` for every level j above, which is sufficient for the reference's equality
      locks;
    * ``G_j q̈ ≤ max(h_j, G_j q̈_ref)``, so no slack above grows.

    A soft stack is one QP, so it checks the hard rows and eq. (1.10)'s whole objective. A generic QP
    method can stall at a degenerate vertex, or stop at its tolerance on a badly scaled level. Such a
    point is then a failure of the reference, not of the answer under test.

    Args:
        stack: The :class:`~taskstack.stack.TaskStack` that ``ref`` solved.
        kin: The kinematics ``ref`` was solved at.
        ref: :func:`reference_solve`'s answer.
        k: Level index (0 = highest priority).
        qdd: The joint accelerations under test (rad/s²).
        tol: Relative tolerance of the rows and of the objective.

    Raises:
        InvalidParameterError: ``k`` is not a level index of ``stack``.
    """
    n_levels = len(stack.levels)
    if not 0 <= k < n_levels:
        raise InvalidParameterError(f"level index k={k!r} is not one of the stack's levels 0..{n_levels - 1}")
    x = np.asarray(qdd, dtype=float)
    levels, (C, lo, hi) = _level_rows(stack, kin)
    if not (_holds(C, x, hi, tol, 1.0) and _holds(C, x, lo, tol, -1.0)):
        return False
    if stack.mode == "soft":
        M, r, G, h, weights, mu = _soft_rows(stack, levels)
        f_ref = _soft_objective(M, r, G, h, weights, stack.epsilon, mu, ref.qdd)
        return _soft_objective(M, r, G, h, weights, stack.epsilon, mu, x) < f_ref - tol * (abs(f_ref) + 1.0)
    for M, _, G, h in levels[:k]:
        target = M @ ref.qdd
        if not (_holds(M, x, target, tol, 1.0) and _holds(M, x, target, tol, -1.0)):
            return False
        if not _holds(G, x, np.maximum(h, G @ ref.qdd), tol, 1.0):
            return False
    M, r, G, h = levels[k]
    mu = _scale(M, G)
    f_ref = _objective(M, r, G, h, stack.epsilon, mu, ref.qdd)
    return _objective(M, r, G, h, stack.epsilon, mu, x) < f_ref - tol * (abs(f_ref) + 1.0)
