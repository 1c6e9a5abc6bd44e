"""Compiled steps of the task stack: one level of the hierarchy (eq. 1.9), posed, solved, certified, applied.

This is the one implementation of a level's step, for both modes (the soft
mode, eq. 1.10, is one level holding every task) and for every QP back-end:
:func:`run` runs level after level with the compiled dual active set
until a level needs another method; the caller gets that level's QP from
:func:`level_qp`, solves it with its back-end and hands the answer to
:func:`finish_level`, then resumes :func:`run` below it.

**A level's QP, normalized.** Level k has weighted task rows ``M`` (m, nv)
with targets ``r`` and one-sided inequality rows ``G x ≤ h`` (ms rows); the
levels above left ``x = x̂ + Z z`` (Z an orthonormal basis of the free
directions, nz columns) and inequality locks ``LG x ≤ Lh``. With the level's
scale ``μ`` — the largest row norm of M (of G for a level without tasks;
1 if both are zero) — the level solves, in ``y = (z, σ)``::

    min ½‖M Z z − e‖²/μ² + ½ε‖x̂ + Z z‖² + ½‖σ‖²        e = r − M x̂
    s.t. lower ≤ C x ≤ upper                              (hard rows)
         LG x ≤ Lh                                        (locks of the levels above)
         G x − c ⊙ σ ≤ h                                  (the level's rows, slack s = c ⊙ σ)

which is eq. (1.9), ``½‖M x − r‖² + ½‖s‖² + ½εμ²‖x‖²``, divided by μ²
(``c_i = μ / √w_i`` with ``w_i`` the row's slack weight: 1 in strict mode,
the level weight in soft mode). So ε is relative to the level's own scale and
multiplying a level's task weights by any factor leaves the conditioning
unchanged. The objective is a least-squares problem ``½‖F z − f‖²`` with
``F = [MZ/μ; √ε I]``: it is factored by a Householder QR of F
(:func:`taskstack._linalg.least_squares_factor`), never through ``FᵀF``, and
the factor goes to the dual active set directly.

**Stages.** A level without task rows first solves with its own rows hard
(no σ): if they can hold, the slack is exactly 0 and x the least-norm point
that satisfies them — the lexicographic optimum. Only if that QP is
certified infeasible does the slack QP decide. A level with task rows and
inequality rows solves the slack QP at once (the trade-off of eq. 1.9).

**Rows on z.** ``lower − C x̂ ≤ C Z z ≤ upper − C x̂``. Once a level has
been applied, a bound that misses ``z = 0`` by no more than the
certificate's tolerance (the levels above are exact only to that) is
widened to include it; a larger miss is kept, and the QP must restore the
row. Rows the locks made constant
(``‖C_i Z‖∞ ≤ 1e-12 ‖C_i‖∞``) are dropped if they hold at ``z = 0`` and make
the stage infeasible if they do not. A row that z moves by less than the
certificate's tolerance per unit (``‖C_i Z‖∞ ≤ TOLERANCE ‖C_i‖∞``) gets the
certificate's room on both sides, ``TOLERANCE (|C_i||x̂| + |bound| + ‖C_i‖∞)``:
its coefficients on z are then of the size of the rounding in Z (a Jacobian
entry of 1e-12 that is 0 in exact kinematics survives the nullspace
constructions), and a bound active at x̂ would otherwise pin z at 0 in a
direction the problem leaves free (the levels below then report the residual
of a QP that is not eq. 1.9's). The room bounds the row's violation by what
the certificate accepts anyway; the box rows are projected exactly at the end.

**After the solve.** ``x̂ ← x̂ + Z z``; unless it is the last level,
``Z ← Z N`` with N a basis of the nullspace of ``MZ``, rank decided by QR
pivots above ``rank_tol · μ``; the level's rows join the locks with their
slack, ``G x ≤ h + s`` (with the certificate's room when s > 0, :func:`_lock_bound`). A level left with nz = 0 only reports how far its
rows are violated; a level with non-finite rows is skipped.

Every answer is certified (:mod:`taskstack.solvers.certificate`) on the
normalized QP before it is applied.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .._linalg import least_squares_factor, matmul, matvec, nullspace_basis, rmatvec
from ..solvers._dual_active_set import (ADD_TOLERANCE, QP_INFEASIBLE, QP_OPTIMAL, TIGHT_ADD_TOLERANCE,
                                        dual_active_set)
from ..solvers.certificate import TOLERANCE, dual_holds, kkt_residuals

_CONSTANT_ROW = 1e-12  # ‖C_i Z‖∞ / ‖C_i‖∞ at or below which a row no longer depends on z

# Stages of a level.
HARD = 0   # the level's own rows as hard rows (or no own rows)
SLACK = 1  # the level's own rows with slack

# Per-level outcome codes of run / finish_level.
DONE = 0          # solved and applied
SKIPPED = 1       # non-finite rows: skipped
# Method codes.
M_NONE = 0        # no QP: nothing left to move
M_CLOSED = 1      # the unconstrained minimizer holds every row
M_COMPILED = 2    # the compiled dual active set
M_EXTERNAL = 3    # the caller's back-end (its name is known to the caller)


class TaskRows(NamedTuple):
    """Every level's weighted task rows in one block: level k is ``B[starts[k]:stops[k]]``, ``r[…]``."""

    B: np.ndarray
    r: np.ndarray
    starts: np.ndarray
    stops: np.ndarray


class OwnRows(NamedTuple):
    """Every level's one-sided rows ``G x ≤ h`` in one block (level k: ``starts[k]:stops[k]``) and each
    row's slack weight ``w`` (1 in strict mode, the level weight in soft mode)."""

    G: np.ndarray
    h: np.ndarray
    w: np.ndarray
    starts: np.ndarray
    stops: np.ndarray


class HardRows(NamedTuple):
    """Rows ``lower ≤ C x ≤ upper`` that hold in every QP (±inf or ``|bound| ≥ big``: absent side)."""

    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class Settings(NamedTuple):
    """Numerical settings of a solve: ε (relative), the rank tolerance (relative), the infinite bound,
    the compiled solver's iteration cap, and whether run may use the compiled solver."""

    eps: float
    rank_tol: float
    big: float
    max_iter: int
    compiled: bool


class State(NamedTuple):
    """What the levels solved so far left: ``x = x̂ + Z z``, the inequality locks ``LG x ≤ Lh``, and whether
    x̂ comes from solved levels (only then are its rounding-size misses of a row widened away)."""

    x_hat: np.ndarray
    Z: np.ndarray
    LG: np.ndarray
    Lh: np.ndarray
    widen: bool


class Report(NamedTuple):
    """Per level: outcome code, method code, free dimension at the start, and the slack of every own row
    (physical units, aligned with :class:`OwnRows`)."""

    code: np.ndarray
    method: np.ndarray
    free: np.ndarray
    slack: np.ndarray


def new_report(K: int, n_own: int) -> Report:
    """An empty :class:`Report` for K levels and ``n_own`` own rows."""
    return Report(np.zeros(K, dtype=np.int64), np.zeros(K, dtype=np.int64), np.zeros(K, dtype=np.int64),
                  np.zeros(n_own))


@njit(cache=True, nogil=True)
def _max_row_norm(A):
    best = 0.0
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * A[i, j]
        best = max(best, s)
    return math.sqrt(best)


@njit(cache=True, nogil=True)
def level_scale(M, G):
    """The level's scale μ: the largest row norm of its task rows M, else of its own rows G, else 1."""
    mu = _max_row_norm(M)
    if mu > 0.0:
        return mu
    mu = _max_row_norm(G)
    return mu if mu > 0.0 else 1.0


@njit(cache=True, nogil=True)
def _objective(M, r, state, eps, mu):
    """``F = [MZ/μ; √ε I]``, ``f = [(r − M x̂)/μ; −√ε Zᵀx̂]`` of the level's least-squares objective in z."""
    Z, x_hat = state.Z, state.x_hat
    m = M.shape[0]
    nz = Z.shape[1]
    MZ = matmul(M, Z)
    e = np.empty(m)
    for i in range(m):  # r − M x̂, summed as matvec sums
        s = 0.0
        for j in range(M.shape[1]):
            s += M[i, j] * x_hat[j]
        e[i] = r[i] - s
    zx = rmatvec(Z, x_hat)
    F = np.zeros((m + nz, nz))
    f = np.zeros(m + nz)
    inv = 1.0 / mu
    se = math.sqrt(eps)
    for i in range(m):
        for j in range(nz):
            F[i, j] = MZ[i, j] * inv
        f[i] = e[i] * inv
    for j in range(nz):
        F[m + j, j] = se
        f[m + j] = -se * zx[j]
    return MZ, F, f


@njit(cache=True, nogil=True)
def _put_rows(C, lower, upper, has_lower, state, big, rows, lo, hi, count):
    """Write the rows ``lower ≤ C x ≤ upper`` on z into ``rows, lo, hi`` from index ``count`` on (``rows``
    zero there; a dropped row leaves its slot zero): widened within tolerance, constant rows dropped
    (module docstring). ``has_lower`` False: every lower side is −∞ (``lower`` is not read).

    Returns ``(count, feasible)``: the next free index, and False if a constant row cannot hold.
    """
    Z, x_hat = state.Z, state.x_hat
    nz = Z.shape[1]
    feasible = True
    for i in range(C.shape[0]):
        s = 0.0
        mag = 0.0
        cmax = 0.0
        for k in range(C.shape[1]):
            c = C[i, k]
            s += c * x_hat[k]
            mag += abs(c * x_hat[k])
            cmax = max(cmax, abs(c))
            if c != 0.0:  # row i of C Z, summed in the order of matmul
                for j in range(nz):
                    rows[count, j] += c * Z[k, j]
        czmax = 0.0
        for j in range(nz):
            czmax = max(czmax, abs(rows[count, j]))
        low = lower[i] if has_lower else -np.inf
        l_i = low - s if low > -big else -np.inf
        u_i = upper[i] - s if upper[i] < big else np.inf
        if state.widen:  # the certificate's row size at x̂, with the side's own bound
            if 0.0 < l_i <= TOLERANCE * (mag + abs(low) + cmax):
                l_i = 0.0
            if 0.0 > u_i >= -TOLERANCE * (mag + abs(upper[i]) + cmax):
                u_i = 0.0
        if not czmax > _CONSTANT_ROW * cmax:
            if l_i > 0.0 or u_i < 0.0:
                feasible = False
            for j in range(nz):
                rows[count, j] = 0.0
            continue
        if czmax <= TOLERANCE * cmax:  # z moves the row below the certificate's resolution: give it that room
            l_i -= TOLERANCE * (mag + abs(low) + cmax)
            u_i += TOLERANCE * (mag + abs(upper[i]) + cmax)
        lo[count] = l_i
        hi[count] = u_i
        count += 1
    return count, feasible


@njit(cache=True, nogil=True)
def _trimmed(rows, lo, hi, count):
    """The first ``count`` rows and bounds (views: a leading slice keeps the arrays C-contiguous)."""
    return rows[:count], lo[:count], hi[:count]


@njit(cache=True, nogil=True)
def _rows_on_z(C, lower, upper, state, big, n):
    """Rows ``lower ≤ C x ≤ upper`` on z (padded to n columns): widened within tolerance, constant rows
    dropped. Returns ``(rows, lo, hi, feasible)``; ``feasible`` False if a constant row cannot hold."""
    m = C.shape[0]
    rows = np.zeros((m, n))
    lo = np.empty(m)
    hi = np.empty(m)
    count, feasible = _put_rows(C, lower, upper, True, state, big, rows, lo, hi, 0)
    rows, lo, hi = _trimmed(rows, lo, hi, count)
    return rows, lo, hi, feasible


@njit(cache=True, nogil=True)
def _stage_rows(hard, own_G, own_h, own_c, state, stage, big, n):
    """Every row of a stage's QP on ``y = (z, σ)``: hard rows, locks, the level's own rows, written into
    one array (no intermediate per-block arrays)."""
    Z, x_hat = state.Z, state.x_hat
    nz = Z.shape[1]
    ms = own_G.shape[0]
    total = hard.C.shape[0] + state.LG.shape[0] + ms
    if total == 0:  # an unconstrained stage (no hard rows, locks or own rows)
        return np.zeros((0, n)), np.empty(0), np.empty(0), True
    rows = np.zeros((total, n))
    lo = np.empty(total)
    hi = np.empty(total)
    count, ok1 = _put_rows(hard.C, hard.lower, hard.upper, True, state, big, rows, lo, hi, 0)
    count, ok2 = _put_rows(state.LG, state.Lh, state.Lh, False, state, big, rows, lo, hi, count)
    ok3 = True
    if stage == SLACK:  # G x − c ⊙ σ ≤ h on (z, σ)
        for i in range(ms):
            s = 0.0
            for k in range(own_G.shape[1]):
                s += own_G[i, k] * x_hat[k]
            for k in range(own_G.shape[1]):
                a = own_G[i, k]
                if a != 0.0:
                    for j in range(nz):
                        rows[count, j] += a * Z[k, j]
            rows[count, nz + i] = -own_c[i]
            lo[count] = -np.inf
            hi[count] = own_h[i] - s
            count += 1
    else:
        count, ok3 = _put_rows(own_G, own_h, own_h, False, state, big, rows, lo, hi, count)
    rows, lo, hi = _trimmed(rows, lo, hi, count)
    return rows, lo, hi, ok1 and ok2 and ok3


class _Stage(NamedTuple):
    """One stage's QP: the least-squares objective ``½‖F z − f‖² + ½‖σ‖²``, its factor L (H = L Lᵀ),
    unconstrained minimizer y0, the rows, and whether every constant row holds (another back-end gets
    ``H = FᵀF`` and ``g`` from :func:`level_qp` instead)."""

    F: np.ndarray
    f: np.ndarray
    L: np.ndarray
    y0: np.ndarray
    rows: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    feasible: bool
    ok: bool


@njit(cache=True, nogil=True)
def _pose_stage(F, f, hard, own_G, own_h, own_c, state, stage, big):
    nz = F.shape[1]
    ms = own_G.shape[0]
    n = nz + ms if stage == SLACK else nz
    ok, Lz, z0 = least_squares_factor(F, f)
    if n == nz:
        L, y0 = Lz, z0
    else:
        L = np.zeros((n, n))
        y0 = np.zeros(n)
        for i in range(nz):
            y0[i] = z0[i]
            for j in range(i + 1):
                L[i, j] = Lz[i, j]
        for i in range(nz, n):
            L[i, i] = 1.0
    rows, lo, hi, feasible = _stage_rows(hard, own_G, own_h, own_c, state, stage, big, n)
    return _Stage(F, f, L, y0, rows, lo, hi, feasible, ok)


@njit(cache=True, nogil=True)
def _normal_equations(F, f, n):
    """``H = FᵀF`` (padded with the slack block I to n) and ``g = −Fᵀf``: the stage's QP for other back-ends."""
    nz = F.shape[1]
    H = np.zeros((n, n))
    g = np.zeros(n)
    for i in range(nz, n):
        H[i, i] = 1.0
    for i in range(nz):
        for j in range(i, nz):
            s = 0.0
            for k in range(F.shape[0]):
                s += F[k, i] * F[k, j]
            H[i, j] = s
            H[j, i] = s
        s = 0.0
        for k in range(F.shape[0]):
            s += F[k, i] * f[k]
        g[i] = -s
    return H, g


@njit(cache=True, nogil=True)
def certified(stage_qp, y, duals, big):
    """True if ``y`` with ``duals`` passes the KKT certificate of the stage's QP.

    The gradient is taken in the least-squares form, ``Fᵀ(F z − f)`` and σ, measured against the larger of
    the magnitudes of its terms ``|F|ᵀ(|F||z| + |f|)`` and the normwise size ``‖F‖(‖F‖‖y‖₁ + ‖f‖∞)`` that
    a backward-stable solve leaves (a level the levels above determine, ``F ≈ [0; √ε I]`` with large
    targets in the vanished rows, has a gradient of that rounding size).
    """
    F, f = stage_qp.F, stage_qp.f
    p, nz = F.shape
    n = y.shape[0]
    per_coordinate = np.zeros((2, n))
    grad, mag = per_coordinate[0], per_coordinate[1]
    per_row = np.zeros((2, p))
    res, res_mag = per_row[0], per_row[1]
    for k in range(p):
        s = -f[k]
        a = abs(f[k])
        for j in range(nz):
            t = F[k, j] * y[j]
            s += t
            a += abs(t)
        res[k] = s
        res_mag[k] = a
    fmax = 0.0
    for j in range(nz):
        s = 0.0
        a = 0.0
        for k in range(p):
            s += F[k, j] * res[k]
            a += abs(F[k, j]) * res_mag[k]
            fmax = max(fmax, abs(F[k, j]))
        grad[j] = s
        mag[j] = a
    for j in range(nz, n):
        grad[j] = y[j]
        mag[j] = abs(y[j])
    # Normwise floor: a backward-stable solve leaves a gradient of u·‖F‖(‖F‖‖y‖ + ‖f‖), whatever the
    # components (rows of F that vanish still carry their targets into the rounding).
    ysum = 0.0
    for j in range(n):
        ysum += abs(y[j])
    fvec = 0.0
    for k in range(p):
        fvec = max(fvec, abs(f[k]))
    floor = max(fmax, 1.0 if n > nz else 0.0) * (fmax * ysum + fvec)
    pr, st, c = kkt_residuals(grad, mag, floor, stage_qp.rows, stage_qp.lo, stage_qp.hi, y, duals, big)
    return pr <= TOLERANCE and dual_holds(stage_qp.L, st, c)[0]


@njit(cache=True, nogil=True)
def _holds(rows, lo, hi, y):
    for i in range(rows.shape[0]):
        s = 0.0
        for j in range(rows.shape[1]):
            s += rows[i, j] * y[j]
        if not (s <= hi[i] and s >= lo[i]):
            return False
    return True


class _Level(NamedTuple):
    """Level k's slices of the problem."""

    M: np.ndarray
    r: np.ndarray
    G: np.ndarray
    h: np.ndarray
    c: np.ndarray
    mu: float


@njit(cache=True, nogil=True)
def _level(tasks, own, k):
    M = tasks.B[tasks.starts[k]:tasks.stops[k]]
    r = tasks.r[tasks.starts[k]:tasks.stops[k]]
    G = own.G[own.starts[k]:own.stops[k]]
    h = own.h[own.starts[k]:own.stops[k]]
    w = own.w[own.starts[k]:own.stops[k]]
    mu = level_scale(M, G)
    c = np.empty(w.shape[0])
    for i in range(w.shape[0]):
        c[i] = mu / math.sqrt(w[i])
    return _Level(M, r, G, h, c, mu)


@njit(cache=True, nogil=True)
def level_qp(tasks, own, hard, state, k, stage, settings):
    """Level k's QP of ``stage`` for an external back-end: ``(H, g, rows, lo, hi, feasible)``
    on ``y = (z, σ)`` (module docstring)."""
    lv = _level(tasks, own, k)
    MZ, F, f = _objective(lv.M, lv.r, state, settings.eps, lv.mu)
    sq = _pose_stage(F, f, hard, lv.G, lv.h, lv.c, state, stage, settings.big)
    H, g = _normal_equations(F, f, sq.L.shape[0])
    return H, g, sq.rows, sq.lo, sq.hi, sq.feasible


@njit(cache=True, nogil=True)
def _lock_bound(h, s):
    """The lock ``G_i x ≤ h_i + s_i`` of an own row with slack ``s_i ≥ 0``, with the certificate's room.

    The level was certified to ``TOLERANCE (|G_i||x| + |h_i| + ‖G_i‖∞)`` on its row ``G_i x − s_i ≤ h_i``;
    the sum ``h_i + s_i`` of a row that could not hold cancels (a row bound −3.26 m/s² and a slack
    3.26 m/s² lock at 1e-16), and the levels below would hold the lock to a resolution the level above
    never had: a row with coefficients at rounding level (a distance Jacobian of 5e-11 that is 0 in exact
    kinematics) then pins the free directions in a half-space of rounding noise. So a row with slack
    keeps its room, ``h_i + s_i + TOLERANCE (|h_i| + s_i)``; a row without slack is locked at ``h_i``.
    """
    if s > 0.0:
        return h + s + TOLERANCE * (abs(h) + s)
    return h


@njit(cache=True, nogil=True)
def _apply(lv, MZ, own, state, k, stage, y, lock, settings, report):
    """Apply level k's certified stage solution y: ``x̂ + Z z``, the nullspace lock (of the level's rows on
    the free basis, MZ), the inequality locks."""
    Z = state.Z
    nz = Z.shape[1]
    ms = lv.G.shape[0]
    x_new = np.empty(state.x_hat.shape[0])
    for i in range(x_new.shape[0]):  # x̂ + Z y[:nz], summed as matvec sums
        s = 0.0
        for j in range(nz):
            s += Z[i, j] * y[j]
        x_new[i] = state.x_hat[i] + s
    Z_new = Z
    if lock and lv.M.shape[0] > 0:
        Z_new, _ = nullspace_basis(MZ, Z, settings.rank_tol * lv.mu)
    LG, Lh = state.LG, state.Lh
    if ms:
        h_locked = lv.h.copy()
        for i in range(ms):
            s = lv.c[i] * max(y[nz + i], 0.0) if stage == SLACK else 0.0
            report.slack[own.starts[k] + i] = s
            h_locked[i] = _lock_bound(lv.h[i], s)
        LG = np.concatenate((LG, lv.G))
        Lh = np.concatenate((Lh, h_locked))
    return State(x_new, Z_new, LG, Lh, True)


@njit(cache=True, nogil=True)
def _no_freedom(own, state, k, report):
    """Level k with nz = 0: its rows' violation at x̂ is its slack; they join the locks."""
    G = own.G[own.starts[k]:own.stops[k]]
    h = own.h[own.starts[k]:own.stops[k]]
    ms = G.shape[0]
    if not ms:
        return state
    viol = np.zeros(ms)
    Gx = matvec(G, state.x_hat)
    for i in range(ms):
        viol[i] = max(Gx[i] - h[i], 0.0)
        report.slack[own.starts[k] + i] = viol[i]
    h_locked = np.empty(ms)
    for i in range(ms):
        h_locked[i] = _lock_bound(h[i], viol[i])
    return State(state.x_hat, state.Z, np.concatenate((state.LG, G)), np.concatenate((state.Lh, h_locked)),
                 state.widen)


@njit(cache=True, nogil=True)
def finish_level(tasks, own, state, k, stage, y, lock, method, settings, report):
    """Apply level k's stage answer ``y`` from an external back-end, which certified it on exactly the QP
    :func:`level_qp` handed out (:meth:`taskstack.solvers.QPBackend.solve`); returns the new state."""
    lv = _level(tasks, own, k)
    MZ = matmul(lv.M, state.Z)
    report.code[k] = DONE
    report.method[k] = method
    return _apply(lv, MZ, own, state, k, stage, y, lock, settings, report)


# ----------------------------------------------------------------------------- row bookkeeping of a step
@njit(cache=True, nogil=True)
def one_sided_rows(C, lower, upper, big):
    """Rows ``G x ≤ h`` equivalent to ``lower ≤ C x ≤ upper``: ``C x ≤ upper`` for every finite upper side,
    then ``−C x ≤ −lower`` for every finite lower side (a side with ``|bound| ≥ big`` or ±inf is absent).

    Returns:
        ``(G, h, finite)``: ``finite`` is False if C has a non-finite entry or a bound is NaN (such a
        row would otherwise vanish silently).
    """
    m, n = C.shape
    finite = inequality_rows_finite(C, lower, upper)
    count = 0
    for i in range(m):
        if upper[i] < big:
            count += 1
        if lower[i] > -big:
            count += 1
    G = np.empty((count, n))
    h = np.empty(count)
    k = 0
    for i in range(m):
        if upper[i] < big:
            for j in range(n):
                G[k, j] = C[i, j]
            h[k] = upper[i]
            k += 1
    for i in range(m):
        if lower[i] > -big:
            for j in range(n):
                G[k, j] = -C[i, j]
            h[k] = -lower[i]
            k += 1
    return G, h, finite


@njit(cache=True, nogil=True)
def inequality_rows_finite(C, lower, upper):
    """True if every entry of C is finite and no bound is NaN (bounds may be ±inf)."""
    m, n = C.shape
    for i in range(m):
        if math.isnan(lower[i]) or math.isnan(upper[i]):
            return False
        for j in range(n):
            if not math.isfinite(C[i, j]):
                return False
    return True


@njit(cache=True, nogil=True)
def rows_finite(B, r):
    """True if every entry of ``B`` and ``r`` is finite (one scalar back: the common case's check)."""
    for i in range(B.shape[0]):
        if not math.isfinite(r[i]):
            return False
        for j in range(B.shape[1]):
            if not math.isfinite(B[i, j]):
                return False
    return True


@njit(cache=True, nogil=True)
def level_rows_finite(B, r, starts, stops):
    """Per level k: every entry of ``B[starts[k]:stops[k]]`` and ``r[starts[k]:stops[k]]`` is finite."""
    K = starts.shape[0]
    out = np.ones(K, dtype=np.bool_)
    n = B.shape[1]
    for k in range(K):
        for i in range(starts[k], stops[k]):
            bad = not math.isfinite(r[i])
            for j in range(n):
                if bad:
                    break
                bad = not math.isfinite(B[i, j])
            if bad:
                out[k] = False
                break
    return out


# ----------------------------------------------------------------------------- the entry from Python
#: Columns of the per-level ``layout`` matrix (int64, one row per level).
L_TASK_START, L_TASK_STOP, L_OWN_START, L_OWN_STOP, L_FINITE, L_ENTRY, L_LOCK = range(7)


@njit(cache=True, nogil=True)
def project_onto_box(x, lower, upper, n_box):
    """q̈ (rad/s²) projected onto the hard box rows ``lower ≤ q̈ ≤ upper``; returns ``(x, violation, rounding)``:
    the largest move (rad/s²) and whether every move is within the certificate's tolerance (relative to
    ``|x_i| + |bound| + 1``, as the certificate sizes a row). With two box terms or more (``n_box`` > 1), a
    joint whose bounds do not intersect is left as solved."""
    n = x.shape[0]
    out = x.copy()
    if lower.shape[0] == 0:
        return out, 0.0, True
    violation = 0.0
    rounding = True
    for i in range(n):
        lo, hi = lower[i], upper[i]
        if n_box > 1 and lo > hi:
            continue
        v = min(max(x[i], lo), hi)
        move = abs(v - x[i])
        if move > 0.0:
            violation = max(violation, move)
            if move > TOLERANCE * (abs(x[i]) + abs(v) + 1.0):
                rounding = False
        out[i] = v
    return out, violation, rounding


@njit(cache=True, nogil=True)
def run(B, r, G, h, w, C, lower, upper, layout, eps, rank_tol, big, max_iter, compiled,
        x_hat, Z, LG, Lh, widen, k_from, stage_from, report, slack, box_lower, box_upper, n_box, RB, Rr, level_rows,
        squared, own_level, level_slack):
    """Levels ``k_from, …`` (level ``k_from`` from stage ``stage_from``), each posed, solved by the compiled
    dual active set (if ``compiled``), certified and applied, until one needs another method; then, once every
    level is done, the projection onto the box rows and each level's squared residual.

    The arguments are flat arrays (numba types a namedtuple argument field by field on every call, about
    twice the cost of the same arrays passed flat); the structures are built here.

    Args:
        B, r: Every level's weighted task rows and targets (:class:`TaskRows` without the bounds).
        G, h, w: Every level's one-sided rows and their slack weights (:class:`OwnRows` without the bounds).
        C, lower, upper: The hard rows.
        layout: (K, 7) int64: per level its task-row and own-row bounds, finiteness, entry stage and lock
            flag (columns ``L_*``).
        eps, rank_tol, big, max_iter, compiled: :class:`Settings`.
        x_hat, Z, LG, Lh, widen: :class:`State` after the levels above ``k_from``.
        k_from, stage_from: Where to start.
        report: (3, K) int64, rows code, method, free dimension (written; zeroed first by the step's first
            call, ``k_from`` 0 at level 0's entry stage).
        slack: Per own row, its slack (written; zeroed with ``report``).
        box_lower, box_upper, n_box: The hard box rows' bounds (0 entries: none) and how many terms made them.
        RB, Rr, level_rows: The rows whose residuals are reported, per reported level k the row bounds
            ``level_rows[k]`` (the stack's levels: in soft mode they are not the one merged level).
        squared: (K',) written: ``‖RB_k q̈ − Rr_k‖²`` per reported level at the projected q̈ (once done).
        own_level, level_slack: Each own row's reported level, and (K',) written once done: per reported
            level the largest slack of its own rows (0 without rows).

    Returns:
        ``(k, stage, x, violation, rounding, state)``: the first level not finished and the stage whose QP it
        needs (``k`` = K if every level is done); if ``k`` = K, the projected q̈ with :func:`project_onto_box`'s
        violation and rounding flag, and ``state`` empty; otherwise ``x`` is x̂ and ``state`` the
        :class:`State` the levels before level k left, packed (:func:`pack_state`; every returned array costs
        the call about 0.7 µs to hand to Python, and the state is needed only when a level goes to another
        method).
    """
    if k_from == 0 and stage_from == layout[0, L_ENTRY]:  # the step's first call: a clean report
        report[:] = 0
        slack[:] = 0.0
    columns = np.ascontiguousarray(layout.T)  # one copy: each column of the layout a contiguous row
    tasks = TaskRows(B, r, columns[L_TASK_START], columns[L_TASK_STOP])
    own = OwnRows(G, h, w, columns[L_OWN_START], columns[L_OWN_STOP])
    hard = HardRows(C, lower, upper)
    state = State(x_hat, Z, LG, Lh, widen)
    settings = Settings(eps, rank_tol, big, max_iter, compiled)
    rep = Report(report[0], report[1], report[2], slack)
    finite = columns[L_FINITE]
    entry = columns[L_ENTRY]
    locks = columns[L_LOCK]
    report = rep
    K = tasks.starts.shape[0]
    stage = stage_from
    k = k_from
    while k < K:
        nz = state.Z.shape[1]
        report.free[k] = nz
        if finite[k] == 0:
            report.code[k] = SKIPPED
            k += 1
            stage = entry[k] if k < K else HARD
            continue
        if nz == 0:
            report.code[k] = DONE
            report.method[k] = M_NONE
            state = _no_freedom(own, state, k, report)
            k += 1
            stage = entry[k] if k < K else HARD
            continue
        lv = _level(tasks, own, k)
        MZ, F, f = _objective(lv.M, lv.r, state, settings.eps, lv.mu)
        sq = _pose_stage(F, f, hard, lv.G, lv.h, lv.c, state, stage, settings.big)
        if not sq.ok:
            break
        ms = lv.G.shape[0]
        if not sq.feasible:
            if stage == HARD and ms > 0:
                stage = SLACK  # a constant own row cannot hold: the slack QP decides
                continue
            break
        if _holds(sq.rows, sq.lo, sq.hi, sq.y0) and certified(sq, sq.y0, np.zeros(sq.rows.shape[0]), settings.big):
            y = sq.y0
            report.method[k] = M_CLOSED
        else:
            if not settings.compiled:
                break
            status, y, duals, _ = dual_active_set(sq.L, sq.y0, sq.rows, sq.lo, sq.hi, settings.big,
                                                  settings.max_iter, ADD_TOLERANCE)
            ok = status == QP_OPTIMAL and certified(sq, y, duals, settings.big)
            if status == QP_OPTIMAL and not ok:
                # A row left violated within the solver's tolerance, which is relative to the normalized rows,
                # can exceed the certificate's (relative to the row in x): a tight pass adds such rows too.
                status, y, duals, _ = dual_active_set(sq.L, sq.y0, sq.rows, sq.lo, sq.hi, settings.big,
                                                      settings.max_iter, TIGHT_ADD_TOLERANCE)
                ok = status == QP_OPTIMAL and certified(sq, y, duals, settings.big)
            if status == QP_INFEASIBLE and stage == HARD and ms > 0:
                stage = SLACK  # certified: the own rows cannot hold as hard rows
                continue
            if not ok:
                break
            report.method[k] = M_COMPILED
        report.code[k] = DONE
        state = _apply(lv, MZ, own, state, k, stage, y, locks[k] != 0, settings, report)
        k += 1
        stage = entry[k] if k < K else HARD
    s = state
    if k < layout.shape[0]:
        return k, stage, s.x_hat, 0.0, True, pack_state(s)
    x, violation, rounding = project_onto_box(s.x_hat, box_lower, box_upper, n_box)
    n = x.shape[0]
    for j in range(level_rows.shape[0]):
        total = 0.0
        for i in range(level_rows[j, 0], level_rows[j, 1]):
            e = -Rr[i]
            for c in range(n):
                e += RB[i, c] * x[c]
            total += e * e
        squared[j] = total
    for j in range(level_slack.shape[0]):
        level_slack[j] = 0.0
    for i in range(own_level.shape[0]):
        level_slack[own_level[i]] = max(level_slack[own_level[i]], slack[i])
    return k, stage, x, violation, rounding, np.empty((0, n + 1))


@njit(cache=True, nogil=True)
def pack_state(state):
    """A :class:`State` (x̂ of size n, Z of shape (n, nz), m lock rows) as one (1 + nz + m, n + 1) array: row 0 is
    ``[x̂, nz + ½·widen]`` (exact in a float), rows ``1 … nz`` the columns of Z (last entry 0), rows ``1 + nz …``
    the locks ``[LG_i, Lh_i]``. :func:`unpack_state` is its inverse."""
    n = state.x_hat.shape[0]
    nz = state.Z.shape[1]
    m = state.LG.shape[0]
    out = np.zeros((1 + nz + m, n + 1))
    out[0, :n] = state.x_hat
    out[0, n] = nz + (0.5 if state.widen else 0.0)
    for j in range(nz):
        for i in range(n):
            out[1 + j, i] = state.Z[i, j]
    for i in range(m):
        out[1 + nz + i, :n] = state.LG[i]
        out[1 + nz + i, n] = state.Lh[i]
    return out


def unpack_state(packed: np.ndarray) -> State:
    """The :class:`State` that :func:`pack_state` packed (C-contiguous copies)."""
    n = packed.shape[1] - 1
    code = float(packed[0, n])
    nz = int(code)
    Z = np.ascontiguousarray(packed[1:1 + nz, :n].T)
    LG = np.ascontiguousarray(packed[1 + nz:, :n])
    Lh = np.ascontiguousarray(packed[1 + nz:, n])
    return State(packed[0, :n].copy(), Z, LG, Lh, code - nz == 0.5)
