"""Compiled kernels for the per-step linear algebra of the task stack (numba, cached on disk).

A control step solves a handful of tiny dense problems (n ≤ nv, a few dozen
rows). From Python each numpy call costs about a microsecond whatever its
size, and the strict hierarchy (DESIGN.md section 3, eq. 1.9) makes dozens of
them per level; these kernels do one level's work in one call instead.

* :func:`level_normal_equations` — a level's QP in the free directions
  ``x = x̂ + Z z``: ``H = (MZ)ᵀ(MZ) + εI`` and ``g = (MZ)ᵀ(M x̂ − r) + ε Zᵀx̂``
  (the ε term of ``½ε‖x̂ + Zz‖²``, ``ZᵀZ = I``);
* :func:`rows_in_free_space` — the hard rows ``l ≤ C x ≤ u`` as rows on z,
  widened so that ``z = 0`` stays feasible, constant rows dropped;
* :func:`unconstrained_minimizer` — the Cholesky solve of ``H z = −g`` and the
  check that it satisfies every inequality row (then it is the QP's optimum);
* :func:`nullspace_update` — the orthonormal basis ``Z N`` of what a level's
  rows leave free (column-pivoted Householder QR of the rows);
* :func:`equality_level` — all of the above for a level without inequality
  rows, in one call; :func:`advance` applies a QP's solution;
  :func:`inequality_level_qp` builds a level's QP with slacks and locks;
  :func:`compiled_level` sets up, solves and applies a level in one call, and
  :func:`compiled_hierarchy` runs the levels one after the other;
* :func:`dual_active_set_qp` — the default QP back-end (Goldfarb–Idnani), and
  :func:`equilibrate_rows`, the row scaling the other back-ends get;
* :func:`one_sided_rows`, :func:`inequality_rows_finite`,
  :func:`level_rows_finite`, :func:`level_squared_residuals` — the stack's
  bookkeeping of rows, their finiteness and each level's residual;
* :func:`task_point_kinematics`, :func:`task_point_terms`,
  :func:`joint_acceleration_bounds` — the per-step terms of the common tasks.

They are written as explicit loops: numba's ``np.dot`` and ``np.linalg`` need
SciPy's BLAS/LAPACK, and on matrices of size 7 loops are as fast. Inputs are
float64 arrays; kernels return new C-contiguous arrays, except that an input
left unchanged (``advance`` without ``lock``, an unsolved ``equality_level``)
is returned as the same object — callers must not modify results in place.
The first call compiles (about a second per kernel) and caches the machine
code next to this file, so later processes load it in milliseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_CONSTANT_ROW = 1e-12  # max |C Z| at or below which a row no longer depends on z


@njit(cache=True, nogil=True)
def _matmul(A, B):
    n, m = A.shape
    p = B.shape[1]
    out = np.zeros((n, p))
    for i in range(n):
        for k in range(m):
            a = A[i, k]
            if a != 0.0:
                for j in range(p):
                    out[i, j] += a * B[k, j]
    return out


@njit(cache=True, nogil=True)
def _matvec(A, x):
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += A[i, k] * x[k]
        out[i] = s
    return out


@njit(cache=True, nogil=True)
def level_normal_equations(M, r, x_hat, Z, eps, first):
    """One level's QP on the free directions: returns ``(MZ, H, g)``.

    Args:
        M: The level's weighted task rows (m, nv), task-acceleration units per rad/s².
        r: Their weighted targets (m,).
        x_hat: Accelerations fixed by the levels above (nv,), rad/s².
        Z: Orthonormal basis of the free directions (nv, nz).
        eps: Regularization ε on ‖q̈‖².
        first: True when ``x̂ = 0`` and ``Z = I`` (level 1): skips the products with x̂.

    Returns:
        ``MZ`` (m, nz), ``H = (MZ)ᵀMZ + εI`` (nz, nz) and
        ``g = (MZ)ᵀ(M x̂ − r) + ε Zᵀ x̂`` (nz,), so that the level minimizes
        ``½ zᵀHz + gᵀz`` up to a constant.
    """
    m = M.shape[0]
    nz = Z.shape[1]
    MZ = M.copy() if first else _matmul(M, Z)
    res = -r if first else _matvec(M, x_hat) - r
    H = np.zeros((nz, nz))
    g = np.zeros(nz)
    for i in range(nz):
        for j in range(i, nz):
            s = 0.0
            for k in range(m):
                s += MZ[k, i] * MZ[k, j]
            H[i, j] = s
            H[j, i] = s
        H[i, i] += eps
        s = 0.0
        for k in range(m):
            s += MZ[k, i] * res[k]
        g[i] = s
    if not first:
        for i in range(nz):
            s = 0.0
            for k in range(x_hat.shape[0]):
                s += Z[k, i] * x_hat[k]
            g[i] += eps * s
    return MZ, H, g


@njit(cache=True, nogil=True)
def rows_in_free_space(C, lower, upper, Z, x_hat, widen):
    """Rows ``lower ≤ C x ≤ upper`` rewritten on z with ``x = x̂ + Z z``: returns ``(CZ, lo, hi)``.

    ``lo = lower − C x̂``, ``hi = upper − C x̂``. With ``widen`` the bounds are
    stretched to include 0 (the levels above may sit on a bound up to their
    solver's tolerance; ``z = 0``, "change nothing", must stay feasible) and
    rows with ``max |CZ| ≤ 1e-12`` are dropped: the locks made them constant,
    and once widened they hold for every z (solvers' infeasibility tests
    misread such rows). Infinite bounds stay infinite.
    """
    m = C.shape[0]
    nz = Z.shape[1]
    CZ = _matmul(C, Z)
    base = _matvec(C, x_hat)
    keep = np.ones(m, dtype=np.bool_)
    n_keep = m
    if widen:
        for i in range(m):
            big = 0.0
            for j in range(nz):
                a = abs(CZ[i, j])
                if a > big:
                    big = a
            if not big > _CONSTANT_ROW:
                keep[i] = False
                n_keep -= 1
    out = np.zeros((n_keep, nz))
    lo = np.zeros(n_keep)
    hi = np.zeros(n_keep)
    row = 0
    for i in range(m):
        if not keep[i]:
            continue
        for j in range(nz):
            out[row, j] = CZ[i, j]
        lo[row] = lower[i] - base[i]
        hi[row] = upper[i] - base[i]
        if widen:
            lo[row] = min(lo[row], 0.0)
            hi[row] = max(hi[row], 0.0)
        row += 1
    return out, lo, hi


@njit(cache=True, nogil=True)
def _cholesky(H):
    """Lower-triangular L with L Lᵀ = H; (False, ·) if H is not positive definite."""
    n = H.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False, L
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True, L


@njit(cache=True, nogil=True)
def _forward(L, b, out):
    """out = L⁻¹ b (L lower triangular)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def _backward(L, b, out):
    """out = L⁻ᵀ b (L lower triangular)."""
    n = L.shape[0]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def unconstrained_minimizer(H, g, C, lower, upper):
    """Minimizer of ``½ xᵀHx + gᵀx`` if H is positive definite; returns ``(ok, feasible, x)``.

    ``ok`` is False when the Cholesky factorization fails (H not positive
    definite) or the solution is not finite; ``feasible`` says whether
    ``lower ≤ C x ≤ upper`` holds exactly for every row (C may have 0 rows).
    A feasible unconstrained minimizer of a convex QP is its constrained
    optimum too.
    """
    n = H.shape[0]
    ok, L = _cholesky(H)
    if not ok:
        return False, False, np.zeros(n)
    y = np.zeros(n)
    x = np.zeros(n)
    _forward(L, -g, y)  # L y = −g, then Lᵀ x = y
    _backward(L, y, x)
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


@njit(cache=True, nogil=True)
def nullspace_update(MZ, Z, rank_tol):
    """``Z N``: N an orthonormal basis of the nullspace of the level's rows ``MZ`` (m, nz).

    Column-pivoted Householder QR of ``(MZ)ᵀ = Q R Pᵀ``: the first ``rank``
    columns of Q span the row space of MZ, the others its nullspace. The rank
    is the number of pivots with ``|R_kk| > rank_tol · max(1, |R_11|)``
    (``|R_11|`` is the largest row norm, within √nz of σ_max; pivoted R's
    diagonal tracks the singular values). Working on MZ itself, not on its
    Gram matrix, resolves directions down to ``σ ≈ 1e-16 σ_max``. Returns an
    (nv, n_free) array, possibly with 0 columns.
    """
    m, nz = MZ.shape
    T = MZ.T.copy()  # (nz, m): its columns are the rows of MZ
    Q = np.eye(nz)
    v = np.zeros(nz)
    rank = 0
    r11 = 0.0
    for k in range(min(nz, m)):
        best, best_j = -1.0, k
        for j in range(k, m):  # pivot: the remaining column of largest norm
            s = 0.0
            for i in range(k, nz):
                s += T[i, j] * T[i, j]
            if s > best:
                best, best_j = s, j
        norm = math.sqrt(best)
        if k == 0:
            r11 = norm
        if not norm > rank_tol * max(1.0, r11):
            break
        if best_j != k:
            for i in range(nz):
                tmp = T[i, k]
                T[i, k] = T[i, best_j]
                T[i, best_j] = tmp
        # Householder reflector I − 2vvᵀ/(vᵀv) mapping T[k:, k] to (α, 0, ...).
        alpha = -norm if T[k, k] >= 0.0 else norm
        vv = 0.0
        for i in range(k, nz):
            v[i] = T[i, k]
        v[k] -= alpha
        for i in range(k, nz):
            vv += v[i] * v[i]
        if vv > 0.0:
            for j in range(k, m):
                s = 0.0
                for i in range(k, nz):
                    s += v[i] * T[i, j]
                s *= 2.0 / vv
                for i in range(k, nz):
                    T[i, j] -= s * v[i]
            for i in range(nz):  # Q ← Q (I − 2vvᵀ/vᵀv)
                s = 0.0
                for j in range(k, nz):
                    s += Q[i, j] * v[j]
                s *= 2.0 / vv
                for j in range(k, nz):
                    Q[i, j] -= s * v[j]
        rank = k + 1
    return _matmul(Z, np.ascontiguousarray(Q[:, rank:]))


@njit(cache=True, nogil=True)
def equality_level(M, r, x_hat, Z, eps, first, C, lower, upper, rank_tol, lock):
    """One strict level without inequality rows of its own, in a single call.

    Builds the level's QP on z (:func:`level_normal_equations`), the hard
    rows on z (:func:`rows_in_free_space`, widened unless ``first``), and
    tries the unconstrained minimizer (:func:`unconstrained_minimizer`). If it
    is feasible the level is solved: ``x̂ ← x̂ + Z z`` and, with ``lock``,
    ``Z ← Z N`` (:func:`nullspace_update`).

    Returns:
        ``(solved, x_hat, Z, H, g, CZ, lo, hi, MZ)``: with ``solved`` False
        the caller solves the QP ``min ½zᵀHz + gᵀz s.t. lo ≤ CZ z ≤ hi`` and
        applies its z with :func:`advance`; ``x_hat`` and ``Z`` are then the
        inputs unchanged.
    """
    MZ, H, g = level_normal_equations(M, r, x_hat, Z, eps, first)
    CZ, lo, hi = rows_in_free_space(C, lower, upper, Z, x_hat, not first)
    ok, feasible, z = unconstrained_minimizer(H, g, CZ, lo, hi)
    if not (ok and feasible):
        return False, x_hat, Z, H, g, CZ, lo, hi, MZ
    x_new, Z_new = advance(x_hat, Z, z, MZ, rank_tol, lock)
    return True, x_new, Z_new, H, g, CZ, lo, hi, MZ


@njit(cache=True, nogil=True)
def advance(x_hat, Z, z, MZ, rank_tol, lock):
    """After a level's solve: ``x̂ + Z z`` (rad/s²) and, with ``lock``, the free basis ``Z N``
    left by the level's rows ``MZ`` (:func:`nullspace_update`); else Z unchanged."""
    x_new = x_hat + _matvec(Z, z[:Z.shape[1]])
    if lock and MZ.shape[0] > 0:
        return x_new, nullspace_update(MZ, Z, rank_tol)
    return x_new, Z


@njit(cache=True, nogil=True)
def task_point_kinematics(J, twist, classical_drift, rotation, position, lever, points, absolute):
    """Positions, velocities, Jacobian and drift of N task points on a frame F (thesis eq. 3.2).

    Args:
        J: F's body (``pin.LOCAL``) Jacobian ``[J_lin; J_ang]`` (6, nv), m/rad and rad/rad.
        twist: F's body twist ``(v_lin, ω)`` (6,), m/s and rad/s.
        classical_drift: F's classical drift ``[a_lin + ω × v_lin; α]`` (6,) at q̈ = 0, m/s² and rad/s².
        rotation: ``R_F`` (3, 3), F to world A.
        position: ``o_F`` (3,) in A, m.
        lever: ``[P_i | Q_i]`` stacked (3N, 12): ``P_i = [I, −[r_i]×]`` (``[0, −[r_i]×]`` for
            relative points) and the centripetal map ``Q_i`` with ``ω × (ω × r_i) = Q_i m(ω)``,
            ``m = (ωx², ωy², ωz², ωxωy, ωxωz, ωyωz)``.
        points: Body coordinates ``r_i`` (N, 3), m.
        absolute: 1.0 for absolute points, 0.0 for relative ones (N,).

    Returns:
        ``(x, xd, A, drift)`` in A: positions (N, 3) — ``o_F + R_F r_i``, or ``R_F r_i`` for
        relative points — velocities (N, 3), the Jacobian (3N, nv) and the drift ``a_i`` (N, 3)
        with ``p̈_i = J_i q̈ + a_i``.
    """
    n = points.shape[0]
    nv = J.shape[1]
    w0, w1, w2 = twist[3], twist[4], twist[5]
    m = np.array([w0 * w0, w1 * w1, w2 * w2, w0 * w1, w0 * w2, w1 * w2])
    A = np.zeros((3 * n, nv))
    x = np.zeros((n, 3))
    xd = np.zeros((n, 3))
    drift = np.zeros((n, 3))
    local_J = np.zeros((3, nv))
    local_v = np.zeros(3)
    local_a = np.zeros(3)
    for i in range(n):
        for a in range(3):
            row = 3 * i + a
            for c in range(nv):
                s = 0.0
                for k in range(6):
                    s += lever[row, k] * J[k, c]
                local_J[a, c] = s
            sv = 0.0
            sa = 0.0
            for k in range(6):
                sv += lever[row, k] * twist[k]
                sa += lever[row, k] * classical_drift[k] + lever[row, 6 + k] * m[k]
            local_v[a] = sv
            local_a[a] = sa
        for a in range(3):
            row = 3 * i + a
            for c in range(nv):
                A[row, c] = rotation[a, 0] * local_J[0, c] + rotation[a, 1] * local_J[1, c] + rotation[a, 2] * local_J[2, c]
            xd[i, a] = rotation[a, 0] * local_v[0] + rotation[a, 1] * local_v[1] + rotation[a, 2] * local_v[2]
            drift[i, a] = rotation[a, 0] * local_a[0] + rotation[a, 1] * local_a[1] + rotation[a, 2] * local_a[2]
            x[i, a] = (rotation[a, 0] * points[i, 0] + rotation[a, 1] * points[i, 1] + rotation[a, 2] * points[i, 2]
                       + absolute[i] * position[a])
    return x, xd, A, drift


@njit(cache=True, nogil=True)
def task_point_terms(J, twist, classical_drift, rotation, position, lever, points, absolute,
                     ref_pos, ref_vel, ref_acc, kp, kd):
    """Task points' least-squares rows: :func:`task_point_kinematics` plus errors and targets.

    With the references ``d, ḋ, d̈`` (N, 3) in A and the block-diagonal gains ``K_p``, ``K_d``
    (3N, 3N; 1/s², 1/s): ``e = x − d`` (m), ``ė = ẋ − ḋ`` (m/s) and the row target
    ``b = d̈ − a − K_p e − K_d ė`` (m/s²), so the term is ``‖A q̈ − b‖²``.

    Returns:
        ``(A, b, e, ed)``: (3N, nv), (3N,), (3N,), (3N,).
    """
    x, xd, A, drift = task_point_kinematics(J, twist, classical_drift, rotation, position, lever, points, absolute)
    n3 = 3 * points.shape[0]
    e = np.empty(n3)
    ed = np.empty(n3)
    b = np.empty(n3)
    for i in range(points.shape[0]):
        for a in range(3):
            e[3 * i + a] = x[i, a] - ref_pos[i, a]
            ed[3 * i + a] = xd[i, a] - ref_vel[i, a]
            b[3 * i + a] = ref_acc[i, a] - drift[i, a]
    for r in range(n3):
        s = 0.0
        for c in range(n3):
            s += kp[r, c] * e[c] + kd[r, c] * ed[c]
        b[r] -= s
    return A, b, e, ed


@njit(cache=True, nogil=True)
def joint_acceleration_bounds(qj, v, q_min, q_max, v_max, a_max, dt):
    """Bounds ``lower ≤ q̈ ≤ upper`` (rad/s²) for semi-implicit Euler with braking (DESIGN.md 2.5).

    Per joint, with ``v⁺ = v + δt q̈`` and ``q⁺ = q + δt v⁺``: ``|q̈| ≤ a``,
    ``|v⁺| ≤ v_max`` and the viability bound
    ``v⁺ ≤ √(a²δt² + 2a (q_max − q)) − aδt`` (symmetric from below). A joint
    past a position bound may return in one step (``v⁺ = (q_max − q)/δt``).
    If the rows cross (not viable), both sides collapse to the most braking
    admissible value: ``−a`` if even ``−a`` is above the upper side, ``+a``
    if ``+a`` is below the lower side, else their midpoint.

    Args:
        qj: Joint positions (nv,), rad; ±inf bounds make the position rows inactive.
        v: Joint velocities (nv,), rad/s.
        q_min, q_max, v_max, a_max: Per-joint limits (rad, rad/s, rad/s²).
        dt: Control period δt (s).
    """
    nv = qj.shape[0]
    lower = np.empty(nv)
    upper = np.empty(nv)
    inv_dt = 1.0 / dt
    for i in range(nv):
        a = a_max[i]
        a_dt = a * dt
        ad2 = a_dt * a_dt
        room_hi = q_max[i] - qj[i]
        room_lo = qj[i] - q_min[i]
        v_hi = math.sqrt(2.0 * a * room_hi + ad2) - a_dt if room_hi >= 0.0 else room_hi * inv_dt
        v_lo = a_dt - math.sqrt(2.0 * a * room_lo + ad2) if room_lo >= 0.0 else -room_lo * inv_dt
        hi = (min(min(v_max[i], v_hi) - v[i], a_dt)) * inv_dt
        lo = (max(max(-v_max[i], v_lo) - v[i], -a_dt)) * inv_dt
        if lo > hi:
            if hi < -a:
                fix = -a
            elif lo > a:
                fix = a
            else:
                fix = 0.5 * (lo + hi)
            lo = fix
            hi = fix
        lower[i] = lo
        upper[i] = hi
    return lower, upper


@njit(cache=True, nogil=True)
def equilibrate_rows(C, lower, upper, big):
    """Exact row equilibration of ``lower ≤ C x ≤ upper``: every row scaled to unit max-norm.

    Rows that a nullspace projection scaled down to ~1e-5 otherwise fool QP
    solvers' infeasibility tests. All-zero rows keep scale 1. Bounds are then
    clipped to ``±big`` (proxqp and daqp take large finite values for
    infinity).

    Returns:
        ``(C_scaled, lower_scaled, upper_scaled, bad)``: ``bad`` is the index of
        the first row with ``lower > upper`` (the set is empty: the QP is
        infeasible), or −1.
    """
    m, n = C.shape
    out = np.empty((m, n))
    lo = np.empty(m)
    hi = np.empty(m)
    for i in range(m):
        if lower[i] > upper[i]:
            return out, lo, hi, i
        scale = 0.0
        for j in range(n):
            a = abs(C[i, j])
            if a > scale:
                scale = a
        inv = 1.0 / scale if scale > 0.0 else 1.0
        for j in range(n):
            out[i, j] = C[i, j] * inv
        lo[i] = min(max(lower[i] * inv, -big), big)
        hi[i] = min(max(upper[i] * inv, -big), big)
    return out, lo, hi, -1


@njit(cache=True, nogil=True)
def inequality_level_qp(M, r, x_hat, Z, eps, first, C, lower, upper, G, h, LG, Lh, with_slack):
    """One strict level's QP on ``y = (z, s)`` when it has inequality rows or inherits inequality locks.

    Variables: ``z`` (nz) in ``x = x̂ + Z z`` and one slack per row of the
    level's own inequalities ``G x ≤ h`` (ms rows, possibly 0)::

        min ½ zᵀH_z z + g_zᵀz + ½‖s‖²                      (H_z, g_z: level_normal_equations)
        s.t. lower ≤ C x ≤ upper           (hard rows, rows_in_free_space)
             LG x ≤ Lh                     (inequality locks of the levels above, LG x ≤ h_j + s_j*)
             G Z z − s ≤ h − G x̂

    Hard rows and locks are widened to keep ``z = 0`` feasible and lose their
    constant rows unless ``first`` (see :func:`rows_in_free_space`). Without
    ``with_slack`` there are no slack variables: the level's rows are hard,
    ``G Z z ≤ h − G x̂`` (``y = z``).

    Returns:
        ``(MZ, H, g, rows, lo, hi, feasible)`` for ``min ½yᵀHy + gᵀy s.t. lo ≤ rows·y ≤ hi``;
        ``feasible`` is False when, without slack, a constant row cannot hold.
    """
    MZ, Hz, gz = level_normal_equations(M, r, x_hat, Z, eps, first)
    nz = Z.shape[1]
    ms = G.shape[0]
    n = nz + ms if with_slack else nz
    widen = not first
    Cz, clo, chi = rows_in_free_space(C, lower, upper, Z, x_hat, widen)
    no_lower = np.full(LG.shape[0], -np.inf)
    Lz, llo, lhi = rows_in_free_space(LG, no_lower, Lh, Z, x_hat, widen)
    GZ = _matmul(G, Z)
    Gx = _matvec(G, x_hat)
    n_hard = Cz.shape[0]
    n_lock = Lz.shape[0]
    # Without slack, a row of the level's own that the locks made constant (max |G Z| ≤ 1e-12) either
    # holds for every z (dropped) or for none (the hard QP is infeasible: feasible = False).
    keep = np.ones(ms, dtype=np.bool_)
    feasible = True
    n_own = ms
    if not with_slack:
        for i in range(ms):
            big_entry = 0.0
            for j in range(nz):
                big_entry = max(big_entry, abs(GZ[i, j]))
            if not big_entry > _CONSTANT_ROW:
                keep[i] = False
                n_own -= 1
                if h[i] - Gx[i] < -1e-12 * max(1.0, abs(h[i])):
                    feasible = False
    total = n_hard + n_lock + n_own
    H = np.zeros((n, n))
    g = np.zeros(n)
    for i in range(nz):
        for j in range(nz):
            H[i, j] = Hz[i, j]
        g[i] = gz[i]
    for i in range(nz, n):
        H[i, i] = 1.0
    rows = np.zeros((total, n))
    lo = np.empty(total)
    hi = np.empty(total)
    for i in range(n_hard):
        for j in range(nz):
            rows[i, j] = Cz[i, j]
        lo[i] = clo[i]
        hi[i] = chi[i]
    for i in range(n_lock):
        for j in range(nz):
            rows[n_hard + i, j] = Lz[i, j]
        lo[n_hard + i] = -np.inf
        hi[n_hard + i] = lhi[i]
    row = n_hard + n_lock
    for i in range(ms):
        if not keep[i]:
            continue
        for j in range(nz):
            rows[row, j] = GZ[i, j]
        if with_slack:
            rows[row, nz + i] = -1.0
        lo[row] = -np.inf
        hi[row] = h[i] - Gx[i]
        row += 1
    return MZ, H, g, rows, lo, hi, feasible


#: Relative size of a Farkas gap ``h_q − Σ r_a h_a`` (against the sum of its terms' magnitudes) below
#: which it is rounding, not a certificate of infeasibility.
_CERTIFICATE_TOL = 1e-9

# Status codes of dual_active_set_qp.
QP_OPTIMAL = 0
QP_INFEASIBLE = 1
QP_MAX_ITERATIONS = 2
QP_NOT_CONVEX = 3


@njit(cache=True, nogil=True)
def _active_gram(G, active, na, K):
    """K[:na, :na] = G_A G_Aᵀ for the active rows ``active[:na]`` of G."""
    n = G.shape[1]
    for a in range(na):
        ga = active[a]
        for b in range(a, na):
            gb = active[b]
            s = 0.0
            for j in range(n):
                s += G[ga, j] * G[gb, j]
            K[a, b] = s
            K[b, a] = s


@njit(cache=True, nogil=True)
def dual_active_set_qp(H, g, C, lower, upper, big, max_iter):
    """Strictly convex dense QP ``min ½xᵀHx + gᵀx s.t. lower ≤ C x ≤ upper`` by a dual active set.

    The method of Goldfarb & Idnani (Math. Prog. 27, 1983), in least-distance
    form: with ``H = L Lᵀ`` and the unconstrained minimizer ``x₀ = −H⁻¹g``,
    ``x = x₀ + L⁻ᵀ u`` turns the QP into ``min ½‖u‖²`` subject to one-sided
    rows ``G u ≥ h`` (``G = A L⁻ᵀ``, ``h = b − A x₀`` for the rows ``A x ≥ b``
    taken from each finite side of ``lower ≤ C x ≤ upper``; rows normalized
    to ‖G_k‖ = 1). Starting from ``u = 0`` (dual feasible), it adds the most
    violated row, moves along the part of that row orthogonal to the active
    rows, and drops an active row whose multiplier would turn negative
    (partial step) — each step exact, so the result is the QP's optimum to
    rounding, not to an iteration tolerance.

    A row is violated when ``h_k − G_k u > tol_k`` with
    ``tol_k = 1e-12 · max(1, |h_k|)``, so satisfied rows may be off by that
    much (m/s² or rad/s² scale: 1e-12). A row that is linearly dependent on
    the active ones and cannot be satisfied by dropping any of them
    certifies infeasibility (Farkas: ``G_q = Σ r_a G_a`` with ``r ≤ 0`` and
    ``h_q > Σ r_a h_a``) — unless that gap is below ``1e-9`` of the sum of
    its terms' magnitudes: at a degenerate vertex (more rows through the
    point than dimensions, as the widened locks of a strict level make) it is
    the rounding of rows that hold exactly, and the row is set aside (and
    checked again at the end).

    Args:
        H: Positive definite (n, n).
        g: (n,).
        C: (m, n), possibly 0 rows.
        lower, upper: (m,); a side with ``|bound| ≥ big`` (or ±inf) is absent.
        big: Magnitude from which a bound counts as infinite.
        max_iter: Cap on active-set changes.

    Returns:
        ``(status, x, iterations)`` with status one of ``QP_OPTIMAL``,
        ``QP_INFEASIBLE``, ``QP_MAX_ITERATIONS``, ``QP_NOT_CONVEX``; x is zeros
        unless optimal.
    """
    n = H.shape[0]
    m = C.shape[0]
    ok, L = _cholesky(H)
    if not ok:
        return QP_NOT_CONVEX, np.zeros(n), 0
    x0 = np.zeros(n)
    tmp = np.zeros(n)
    _forward(L, -g, tmp)
    _backward(L, tmp, x0)
    # One-sided rows a x ≥ b, mapped to G u ≥ h.
    p = 0
    for i in range(m):
        if lower[i] > -big:
            p += 1
        if upper[i] < big:
            p += 1
    G = np.zeros((p, n))
    h = np.zeros(p)
    src = np.zeros(p, dtype=np.int64)  # row of C, sign and bound of each one-sided row, for the refinement
    sgn = np.zeros(p)
    bnd = np.zeros(p)
    scl = np.zeros(p)
    row = np.zeros(n)
    k = 0
    for i in range(m):
        for side in range(2):
            if side == 0:
                if not lower[i] > -big:
                    continue
                sign, bound = 1.0, lower[i]
            else:
                if not upper[i] < big:
                    continue
                sign, bound = -1.0, -upper[i]
            for j in range(n):
                row[j] = sign * C[i, j]
            ax0 = 0.0
            for j in range(n):
                ax0 += row[j] * x0[j]
            _forward(L, row, tmp)  # G_k = (L⁻¹ a_kᵀ)ᵀ
            norm = 0.0
            for j in range(n):
                norm += tmp[j] * tmp[j]
            norm = math.sqrt(norm)
            hk = bound - ax0
            if norm == 0.0:
                if hk > 1e-12 * max(1.0, abs(bound)):
                    return QP_INFEASIBLE, np.zeros(n), 0  # 0 ≥ positive
                continue  # 0 ≥ non-positive: always holds
            for j in range(n):
                G[k, j] = tmp[j] / norm
            h[k] = hk / norm
            src[k], sgn[k], bnd[k], scl[k] = i, sign, bound, norm
            k += 1
    p = k
    u = np.zeros(n)
    lam = np.zeros(p)
    active = np.zeros(n, dtype=np.int64)  # at most n linearly independent active rows
    is_active = np.zeros(p, dtype=np.bool_)
    ignored = np.zeros(p, dtype=np.bool_)  # dependent rows "violated" only by rounding (see below)
    na = 0
    r = np.zeros(n)
    z = np.zeros(n)
    K = np.zeros((n, n))
    rhs = np.zeros(n)
    iterations = 0
    while True:
        # Most violated inactive row.
        worst = 0.0
        q = -1
        for k in range(p):
            if is_active[k] or ignored[k]:
                continue
            s = h[k]
            for j in range(n):
                s -= G[k, j] * u[j]
            if s > 1e-12 * max(1.0, abs(h[k])) and s > worst:
                worst, q = s, k
        if q < 0:
            break
        while True:
            iterations += 1
            if iterations > max_iter:
                return QP_MAX_ITERATIONS, np.zeros(n), iterations
            # r = (G_A G_Aᵀ)⁻¹ G_A G_qᵀ, z = G_qᵀ − G_Aᵀ r (part of row q orthogonal to the active rows).
            _active_gram(G, active, na, K)
            for a in range(na):
                s = 0.0
                for j in range(n):
                    s += G[active[a], j] * G[q, j]
                rhs[a] = s
            if na:
                okK, LK = _cholesky(K[:na, :na].copy())
                if not okK:
                    return QP_MAX_ITERATIONS, np.zeros(n), iterations  # active rows lost independence
                _forward(LK, rhs[:na].copy(), tmp)
                _backward(LK, tmp[:na].copy(), r)
            for j in range(n):
                s = G[q, j]
                for a in range(na):
                    s -= G[active[a], j] * r[a]
                z[j] = s
            zz = 0.0
            for j in range(n):
                zz += z[j] * z[j]
            if na == n:
                zz = 0.0  # n independent active rows span every direction: z is rounding noise
            # Largest dual step before an active multiplier reaches 0.
            t2 = np.inf
            block = -1
            for a in range(na):
                if r[a] > 1e-14:
                    ratio = lam[active[a]] / r[a]
                    if ratio < t2:
                        t2, block = ratio, a
            if zz <= 1e-14:
                # Row q depends on the active rows: only the dual can move.
                if block < 0:
                    # Farkas: G_q = Σ r_a G_a with r ≤ 0, and the active rows hold, so row q can hold
                    # only if h_q ≤ Σ r_a h_a. If that gap is rounding of its own terms (a degenerate
                    # vertex: more rows through the point than dimensions), row q is consistent.
                    gap = h[q]
                    scale = abs(h[q])
                    for a in range(na):
                        term = r[a] * h[active[a]]
                        gap -= term
                        scale += abs(term)
                    if gap > _CERTIFICATE_TOL * scale:
                        return QP_INFEASIBLE, np.zeros(n), iterations
                    ignored[q] = True
                    break
                t = t2
            else:
                viol = h[q]
                for j in range(n):
                    viol -= G[q, j] * u[j]
                t1 = viol / zz
                t = min(t1, t2)
                for j in range(n):
                    u[j] += t * z[j]
            for a in range(na):
                lam[active[a]] -= t * r[a]
            lam[q] += t
            if zz > 1e-14 and t == t1:
                active[na] = q
                is_active[q] = True
                na += 1
                break
            # Partial step: drop the blocking row, then try row q again.
            gone = active[block]
            lam[gone] = 0.0
            is_active[gone] = False
            for a in range(block, na - 1):
                active[a] = active[a + 1]
            na -= 1
    _backward(L, u, tmp)
    x = x0 + tmp
    if na:
        # Iterative refinement on the active rows: x₀ = −H⁻¹g carries the conditioning of H (ε = 1e-6
        # directions make it ~1e8), so the active rows, exact in u, may miss in x by ~1e-8. Measure
        # their residuals on the original rows and take the least-norm u-step that closes them.
        _active_gram(G, active, na, K)
        okK, LK = _cholesky(K[:na, :na].copy())
        if okK:
            for _refine in range(2):
                for a in range(na):
                    ka = active[a]
                    s = 0.0
                    for j in range(n):
                        s += C[src[ka], j] * x[j]
                    rhs[a] = (bnd[ka] - sgn[ka] * s) / scl[ka]
                _forward(LK, rhs[:na].copy(), tmp)
                _backward(LK, tmp[:na].copy(), r)
                for j in range(n):
                    s = 0.0
                    for a in range(na):
                        s += G[active[a], j] * r[a]
                    z[j] = s
                _backward(L, z, tmp)
                for j in range(n):
                    x[j] += tmp[j]
    for k in range(p):
        if ignored[k]:
            # A set-aside row must hold in x, to rounding of its own terms; else this is not a solution
            # (the u-space gap can hide a real miss when H is ill-conditioned): let the fallback decide.
            s = 0.0
            mag = abs(bnd[k])
            for j in range(n):
                term = sgn[k] * C[src[k], j] * x[j]
                s += term
                mag += abs(term)
            if bnd[k] - s > _CERTIFICATE_TOL * mag:
                return QP_MAX_ITERATIONS, np.zeros(n), iterations
    return QP_OPTIMAL, x, iterations


@njit(cache=True, nogil=True)
def level_squared_residuals(B, r, x, starts, stops):
    """``‖B_k x − r_k‖²`` for each level's block of rows ``starts[k]:stops[k]`` (task units², per level)."""
    K = starts.shape[0]
    out = np.zeros(K)
    n = x.shape[0]
    for k in range(K):
        s = 0.0
        for i in range(starts[k], stops[k]):
            e = -r[i]
            for j in range(n):
                e += B[i, j] * x[j]
            s += e * e
        out[k] = s
    return out


@njit(cache=True, nogil=True)
def compiled_level(M, r, x_hat, Z, eps, first, C, lower, upper, G, h, LG, Lh, rank_tol, lock, big, max_iter):
    """One level of the strict hierarchy (eq. 1.9), set up, solved and applied in a single compiled call.

    * A level without inequality rows (``G``) or inherited inequality locks
      (``LG``): :func:`equality_level` (its unconstrained minimizer), else its
      QP with the hard rows.
    * A level with inequality rows and no equality task rows (M has 0 rows):
      first its rows as hard rows — if they can hold, the slack is exactly 0
      and x is the least-norm point that satisfies them, the lexicographic
      optimum (min ‖s‖, then ε‖x‖²) that the slack QP only approaches to O(ε);
      only if that QP is infeasible, the slack QP.
    * Otherwise the slack QP (:func:`inequality_level_qp`): the level's cost and
      its slack ½‖s‖² are traded in one QP, as DESIGN.md section 3 defines.

    QPs go to :func:`dual_active_set_qp`.

    Returns:
        ``(solved, x_hat, Z, slack)``: the new x̂ (rad/s²), free basis Z and the level's
        slacks ``max(s, 0)`` (ms,) — or ``solved`` False (the QP failed; x̂, Z unchanged) and
        the caller solves the level through its back-end's fallback.
    """
    ms = G.shape[0]
    nz = Z.shape[1]
    if ms == 0 and LG.shape[0] == 0:
        solved, x1, Z1, H, g, rows, lo, hi, MZ = equality_level(M, r, x_hat, Z, eps, first, C, lower, upper,
                                                                rank_tol, lock)
        if solved:
            return True, x1, Z1, np.zeros(0)
        status, y, _ = dual_active_set_qp(H, g, rows, lo, hi, big, max_iter)
        if status == QP_OPTIMAL:
            x1, Z1 = advance(x_hat, Z, y, MZ, rank_tol, lock)
            return True, x1, Z1, np.zeros(0)
        return False, x_hat, Z, np.zeros(0)
    if ms > 0 and M.shape[0] == 0:
        MZ, H, g, rows, lo, hi, feasible = inequality_level_qp(M, r, x_hat, Z, eps, first, C, lower, upper, G, h,
                                                               LG, Lh, False)
        if feasible:
            status, y, _ = dual_active_set_qp(H, g, rows, lo, hi, big, max_iter)
            if status == QP_OPTIMAL:
                x1, Z1 = advance(x_hat, Z, y, MZ, rank_tol, lock)
                return True, x1, Z1, np.zeros(ms)
    MZ, H, g, rows, lo, hi, _ = inequality_level_qp(M, r, x_hat, Z, eps, first, C, lower, upper, G, h, LG, Lh,
                                                    True)
    status, y, _ = dual_active_set_qp(H, g, rows, lo, hi, big, max_iter)
    if status == QP_OPTIMAL:
        x1, Z1 = advance(x_hat, Z, y, MZ, rank_tol, lock)
        slack = np.zeros(ms)
        for i in range(ms):
            slack[i] = max(y[nz + i], 0.0)
        return True, x1, Z1, slack
    return False, x_hat, Z, np.zeros(ms)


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
def level_rows_finite(B, r, starts, stops):
    """Per level k: every entry of ``B[starts[k]:stops[k]]`` and ``r[starts[k]:stops[k]]`` is finite."""
    K = starts.shape[0]
    out = np.ones(K, dtype=np.bool_)
    n = B.shape[1]
    for k in range(K):
        for i in range(starts[k], stops[k]):
            if not math.isfinite(r[i]):
                out[k] = False
                break
            bad = False
            for j in range(n):
                if not math.isfinite(B[i, j]):
                    bad = True
                    break
            if bad:
                out[k] = False
                break
    return out


@njit(cache=True, nogil=True)
def compiled_hierarchy(B, r, starts, stops, G_all, h_all, g_sizes, finite, k_from, x_hat, Z, LG, Lh,
                       C, lower, upper, eps, rank_tol, big, max_iter):
    """Levels ``k_from, k_from+1, …`` of the strict hierarchy, each by :func:`compiled_level`, until one fails.

    Level k's weighted task rows are ``B[starts[k]:stops[k]]``, ``r[…]``; its one-sided inequality rows
    the next ``g_sizes[k]`` rows of ``G_all``, ``h_all`` (levels in order). A level with ``finite[k]`` False is skipped (the levels
    above keep what they achieved); a level left with no free direction gets what the levels above left
    it, its slack being its rows' violation. After a level with inequality rows, they join the locks
    ``LG x ≤ Lh`` with the level's slack.

    Returns:
        ``(k_stop, x_hat, Z, LG, Lh, code, slack, free)``: ``k_stop`` is the first level not solved
        (``len(starts)`` if all were), with x̂, Z and the locks as the levels before it left them;
        per level, ``code`` (0 solved, 1 skipped as non-finite), the largest slack and the free
        dimension it started from (only levels before ``k_stop`` are filled in).
    """
    K = starts.shape[0]
    code = np.zeros(K, dtype=np.int64)
    slack_max = np.zeros(K)
    free = np.zeros(K, dtype=np.int64)
    last = K - 1
    g_starts = np.zeros(K, dtype=np.int64)
    for k in range(1, K):
        g_starts[k] = g_starts[k - 1] + g_sizes[k - 1]
    for k in range(k_from, K):
        nz = Z.shape[1]
        free[k] = nz
        if not finite[k]:
            code[k] = 1
            continue
        G = G_all[g_starts[k]:g_starts[k] + g_sizes[k]]
        h = h_all[g_starts[k]:g_starts[k] + g_sizes[k]]
        ms = G.shape[0]
        if nz == 0:
            viol = np.zeros(ms)
            for i in range(ms):
                s = -h[i]
                for j in range(x_hat.shape[0]):
                    s += G[i, j] * x_hat[j]
                viol[i] = max(s, 0.0)
                slack_max[k] = max(slack_max[k], viol[i])
            if ms:
                LG = np.concatenate((LG, G))
                Lh = np.concatenate((Lh, h + viol))
            continue
        M = B[starts[k]:stops[k]]
        rk = r[starts[k]:stops[k]]
        solved, x_new, Z_new, slack = compiled_level(M, rk, x_hat, Z, eps, k == 0, C, lower, upper, G, h, LG, Lh,
                                                     rank_tol, k < last, big, max_iter)
        if not solved:
            return k, x_hat, Z, LG, Lh, code, slack_max, free
        x_hat, Z = x_new, Z_new
        if ms:
            for i in range(ms):
                slack_max[k] = max(slack_max[k], slack[i])
            LG = np.concatenate((LG, G))
            Lh = np.concatenate((Lh, h + slack))
    return K, x_hat, Z, LG, Lh, code, slack_max, free
