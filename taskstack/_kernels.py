"""Compiled kernels for the per-level linear algebra of the task stack (numba, cached on disk).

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
  rows, in one call; :func:`advance` applies a QP's solution.

They are written as explicit loops: numba's ``np.dot`` and ``np.linalg`` need
SciPy's BLAS/LAPACK, and on matrices of size 7 loops are as fast. Inputs are
float64 arrays; every kernel returns new C-contiguous arrays (never views).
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
def unconstrained_minimizer(H, g, C, lower, upper):
    """Minimizer of ``½ xᵀHx + gᵀx`` if H is positive definite; returns ``(ok, feasible, x)``.

    ``ok`` is False when the Cholesky factorization fails (H not positive
    definite) or the solution is not finite; ``feasible`` says whether
    ``lower ≤ C x ≤ upper`` holds exactly for every row (C may have 0 rows).
    A feasible unconstrained minimizer of a convex QP is its constrained
    optimum too.
    """
    n = H.shape[0]
    L = np.zeros((n, n))
    x = np.zeros(n)
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False, False, np.zeros(n)
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    # L y = −g, then Lᵀ x = y.
    for i in range(n):
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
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
