"""Compiled dual active-set QP (Goldfarb & Idnani, Math. Prog. 27, 1983), in least-distance form.

The kernel behind the ``dual_active_set`` back-end and the strict hierarchy's
levels. It takes the problem already factored, ``H = L Lᵀ`` with L lower
triangular and the unconstrained minimizer ``x₀ = −H⁻¹g``: the hierarchy
builds L by a QR of its stacked least-squares rows (the condition number of
H is never squared), the back-end by a Cholesky factorization of a given H.
Results are not trusted here: every caller certifies them
(:mod:`taskstack.solvers.certificate`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._linalg import accumulate_reflector, backward, cholesky, forward, householder, reflect_column

#: Violation (in the normalized rows, relative to ``max(1, |h_k|)``) above which an inactive row is added.
ADD_TOLERANCE = 1e-12
#: The same for a second, tight pass: rows the first pass left violated within its tolerance are added too
#: (the stack retries with it when the first pass's answer fails the certificate by such a row).
TIGHT_ADD_TOLERANCE = 1e-15

#: Relative size of a Farkas gap ``h_q − Σ r_a h_a`` (against the sum of its terms' magnitudes) below
#: which it is rounding, not a certificate of infeasibility.
CERTIFICATE_GAP = 1e-9

# Status codes of :func:`dual_active_set`.
QP_OPTIMAL = 0
QP_INFEASIBLE = 1
QP_MAX_ITERATIONS = 2
QP_NOT_CONVEX = 3
QP_NUMERICAL = 4  # no certified answer: active rows lost independence, or a Farkas vector that does not verify


@njit(cache=True, nogil=True)
def _farkas_holds(C, src, sgn, bnd, scl, active, na, r, q):
    """Verify in x the Farkas vector of a dependent row q: ``y_q = 1/scl_q``, ``y_a = −r_a/scl_a`` on the
    active rows (all ≥ 0) must give ``Σ y_k a_k ≈ 0`` and ``Σ y_k b_k > 0`` (then no x satisfies the rows),
    both relative to the magnitudes of their terms."""
    n = C.shape[1]
    v = np.zeros(n)
    vmag = 0.0
    beta = 0.0
    bmag = 0.0
    for t in range(na + 1):
        if t < na:
            k = active[t]
            y = max(-r[t], 0.0) / scl[k]  # r_a ≤ 1e-14 here (no blocking row): a positive r_a is rounding
        else:
            k = q
            y = 1.0 / scl[q]
        rmax = 0.0
        for j in range(n):
            a = sgn[k] * C[src[k], j]
            v[j] += y * a
            rmax = max(rmax, abs(a))
        vmag += y * rmax
        beta += y * bnd[k]
        bmag += abs(y * bnd[k])
    vmax = 0.0
    for j in range(n):
        vmax = max(vmax, abs(v[j]))
    return vmax <= 1e-9 * vmag and beta > CERTIFICATE_GAP * bmag


@njit(cache=True, nogil=True)
def _active_qr(G, active, na, Q, R, A, V, vvs, done):
    """Householder QR of the active rows as columns, ``G_Aᵀ = Q [R; 0]``: Q (n, n) orthogonal, R (na, na)
    upper triangular, both written in place.

    The first ``done`` active rows were factored by an earlier call with the same leading rows (their
    reflected columns in ``A``, reflectors in ``V`` and ``vvs``, Q their product): only the rows from
    ``done`` on are factored now, each reflected by the stored reflectors in order and then by its own —
    the operations, in the order, of a factorization from scratch, so the result is the same to the bit.
    ``done = 0`` starts from scratch. Returns ``(ok, na)``: ok False if R has a pivot below 1e-12 (the
    active rows lost independence), and how many rows are factored now."""
    n = G.shape[1]
    if done == 0:
        for i in range(n):
            for j in range(n):
                Q[i, j] = 1.0 if i == j else 0.0
    for c in range(done, na):
        for j in range(n):
            A[j, c] = G[active[c], j]
        for k in range(c):
            if vvs[k] > 0.0:
                reflect_column(A, k, c, V[k], vvs[k])
        norm = 0.0
        for i in range(c, n):
            norm += A[i, c] * A[i, c]
        norm = math.sqrt(norm)
        if not norm > 1e-12:
            return False, 0
        v = V[c]
        vv = householder(A, c, norm, v)
        vvs[c] = vv
        if vv > 0.0:
            reflect_column(A, c, c, v, vv)
            accumulate_reflector(Q, c, v, vv)
    for i in range(na):
        for j in range(na):
            R[i, j] = A[i, j] if j >= i else 0.0
    return True, na


@njit(cache=True, nogil=True)
def _split(Q, R, na, gq, r, z, w):
    """Row q against the active rows: ``r = R⁻¹ (Qᵀ g_q)[:na]`` (its coefficients on them) and
    ``z = Q[:, na:] (Qᵀ g_q)[na:]`` (its part orthogonal to them), with ``w`` (n,) as workspace; returns ``‖z‖²``."""
    n = Q.shape[0]
    for j in range(n):
        s = 0.0
        for i in range(n):
            s += Q[i, j] * gq[i]
        w[j] = s
    for a in range(na - 1, -1, -1):
        s = w[a]
        for b in range(a + 1, na):
            s -= R[a, b] * r[b]
        r[a] = s / R[a, a]
    zz = 0.0
    for j in range(na, n):
        zz += w[j] * w[j]
    for i in range(n):
        s = 0.0
        for j in range(na, n):
            s += Q[i, j] * w[j]
        z[i] = s
    return zz


@njit(cache=True, nogil=True)
def dual_active_set(L, x0, C, lower, upper, big, max_iter, add_tol):
    """Strictly convex QP ``min ½(x − x₀)ᵀ L Lᵀ (x − x₀) s.t. lower ≤ C x ≤ upper`` by a dual active set.

    With ``u = Lᵀ(x − x₀)`` the QP becomes the least-distance problem
    ``min ½‖u‖²`` over one-sided rows ``G u ≥ h`` (``G = A L⁻ᵀ``,
    ``h = b − A x₀`` for the rows ``A x ≥ b`` taken from each finite side;
    rows normalized to ‖G_k‖ = 1). Starting from ``u = 0`` (dual feasible)
    it adds the most violated row, moves along the part of that row
    orthogonal to the active rows and drops an active row whose multiplier
    would turn negative — each step exact. A row violated by more than
    ``add_tol · max(1, |h_k|)`` is added.

    A row linearly dependent on the active ones that no drop can satisfy is
    a Farkas certificate of infeasibility (``G_q = Σ r_a G_a``, ``r ≤ 0``,
    ``h_q > Σ r_a h_a``) — unless that gap is below :data:`CERTIFICATE_GAP`
    of its terms' magnitudes: at a degenerate vertex it is the rounding of
    rows that hold, and the row is set aside (the caller's certificate
    checks every row at the end). After the active set settles, two steps of
    iterative refinement close the active rows' residuals in x (x₀ carries
    the conditioning of H).

    Args:
        L: Lower-triangular factor of H (n, n), non-singular.
        x0: Unconstrained minimizer (n,).
        C: Rows (m, n), possibly 0 rows.
        lower, upper: Bounds (m,); a side with ``|bound| ≥ big`` (or ±inf) is absent.
        big: Magnitude from which a bound counts as infinite.
        max_iter: Cap on active-set changes.
        add_tol: A row violated by more than ``add_tol · max(1, |h_k|)`` is added (:data:`ADD_TOLERANCE`;
            :data:`TIGHT_ADD_TOLERANCE` for the tight pass).

    Returns:
        ``(status, x, duals, iterations)``: status one of ``QP_OPTIMAL``, ``QP_INFEASIBLE`` (a
        Farkas vector verified in x), ``QP_MAX_ITERATIONS``, ``QP_NUMERICAL``; ``duals`` (m,) are the rows' multipliers in the convention
        ``H x + g + Cᵀ duals = 0`` (> 0 where the upper side is active, < 0 at the lower side).
        x and duals are zeros unless the status is optimal.
    """
    n = L.shape[0]
    m = C.shape[0]
    p = 0
    for i in range(m):
        if lower[i] > -big:
            p += 1
        if upper[i] < big:
            p += 1
    # Few allocations, many views (an allocation costs about as much as a pass over a small row set):
    # per one-sided row its h, sign, bound, scale and multiplier; per coordinate nine work vectors;
    # four (n, n) matrices (Q, R and the QR's workspace).
    G = np.zeros((p, n))
    per_row = np.zeros((5, p))
    h, sgn, bnd, scl, lam = per_row[0], per_row[1], per_row[2], per_row[3], per_row[4]
    src = np.zeros(p, dtype=np.int64)  # row of C of each one-sided row
    flags = np.zeros((2, p), dtype=np.bool_)
    is_active, ignored = flags[0], flags[1]  # ignored: dependent rows "violated" only by rounding
    vectors = np.zeros((9, n))
    tmp, row, u, r, z, vvs, rhs, gq, w = (vectors[0], vectors[1], vectors[2], vectors[3], vectors[4], vectors[5],
                                          vectors[6], vectors[7], vectors[8])
    square = np.zeros((4, n, n))
    Q, R, A, V = square[0], square[1], square[2], square[3]  # A, V, vvs: the QR's workspace (_active_qr)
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
            forward(L, row, tmp)  # G_k = (L⁻¹ a_kᵀ)ᵀ
            norm = 0.0
            for j in range(n):
                norm += tmp[j] * tmp[j]
            norm = math.sqrt(norm)
            hk = bound - ax0
            if norm == 0.0:
                if hk > 1e-12 * max(1.0, abs(bound)):
                    return QP_INFEASIBLE, np.zeros(n), np.zeros(m), 0  # 0 ≥ positive
                continue  # 0 ≥ non-positive: always holds
            for j in range(n):
                G[k, j] = tmp[j] / norm
            h[k] = hk / norm
            src[k], sgn[k], bnd[k], scl[k] = i, sign, bound, norm
            k += 1
    p = k
    active = np.zeros(n, dtype=np.int64)  # at most n linearly independent active rows
    na = np.int64(0)  # not a literal 0: numba would type the calls below once for Literal[int](0) too
    done = np.int64(0)  # active rows factored in A, V, Q (a drop starts the factorization again)
    iterations = 0
    while True:
        worst = 0.0
        q = -1
        for k in range(p):  # most violated inactive row
            if is_active[k] or ignored[k]:
                continue
            s = h[k]
            for j in range(n):
                s -= G[k, j] * u[j]
            if s > add_tol * max(1.0, abs(h[k])) and s > worst:
                worst, q = s, k
        if q < 0:
            break
        while True:
            iterations += 1
            if iterations > max_iter:
                return QP_MAX_ITERATIONS, np.zeros(n), np.zeros(m), iterations
            # Row q split on the active rows by a QR of them (never their Gram matrix: cond is not squared):
            # G_qᵀ = G_Aᵀ r + z with z orthogonal to every active row.
            ok, done = _active_qr(G, active, na, Q, R, A, V, vvs, done)
            if not ok:
                return QP_NUMERICAL, np.zeros(n), np.zeros(m), iterations  # active rows lost independence
            for j in range(n):
                gq[j] = G[q, j]
            zz = _split(Q, R, na, gq, r, z, w)
            if na == n:
                zz = 0.0  # n independent active rows span every direction: z is rounding noise
            t2 = np.inf  # largest dual step before an active multiplier reaches 0
            block = -1
            for a in range(na):
                if r[a] > 1e-14:
                    ratio = lam[active[a]] / r[a]
                    if ratio < t2:
                        t2, block = ratio, a
            t1 = np.inf
            if zz <= 1e-14:
                if block < 0:
                    # Farkas: row q can hold only if h_q ≤ Σ r_a h_a; a gap that is rounding of its terms
                    # (a degenerate vertex) sets the row aside instead.
                    gap = h[q]
                    scale = abs(h[q])
                    for a in range(na):
                        term = r[a] * h[active[a]]
                        gap -= term
                        scale += abs(term)
                    if gap > CERTIFICATE_GAP * scale:
                        if _farkas_holds(C, src, sgn, bnd, scl, active, na, r, q):
                            return QP_INFEASIBLE, np.zeros(n), np.zeros(m), iterations
                        return QP_NUMERICAL, np.zeros(n), np.zeros(m), iterations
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
            gone = active[block]  # partial step: drop the blocking row, then try row q again
            lam[gone] = 0.0
            is_active[gone] = False
            for a in range(block, na - 1):
                active[a] = active[a + 1]
            na -= 1
            done = np.int64(0)
    backward(L, u, tmp)
    x = x0 + tmp
    if na:
        # Iterative refinement on the active rows, measured on the original rows: the least-norm u-step
        # Δu = G_Aᵀ (G_A G_Aᵀ)⁻¹ res = Q₁ R⁻ᵀ res that closes their residuals res.
        if _active_qr(G, active, na, Q, R, A, V, vvs, done)[0]:
            for _refine in range(2):
                for a in range(na):
                    ka = active[a]
                    s = 0.0
                    for j in range(n):
                        s += C[src[ka], j] * x[j]
                    rhs[a] = (bnd[ka] - sgn[ka] * s) / scl[ka]
                for a in range(na):  # w = R⁻ᵀ res
                    s = rhs[a]
                    for b in range(a):
                        s -= R[b, a] * r[b]
                    r[a] = s / R[a, a]
                for j in range(n):
                    s = 0.0
                    for a in range(na):
                        s += Q[j, a] * r[a]
                    z[j] = s
                backward(L, z, tmp)
                for j in range(n):
                    x[j] += tmp[j]
    duals = np.zeros(m)
    for a in range(na):  # λ_k = lam_k / scl_k in x, on the row a_k = sgn·C_i: H x + g = Σ λ_k a_k
        ka = active[a]
        duals[src[ka]] -= sgn[ka] * lam[ka] / scl[ka]
    return QP_OPTIMAL, x, duals, iterations


@njit(cache=True, nogil=True)
def dual_active_set_qp(H, g, C, lower, upper, big, max_iter):
    """:func:`dual_active_set` for ``min ½xᵀHx + gᵀx``: Cholesky of H, then the factored solve.

    Returns:
        ``(status, x, duals, iterations)``; status ``QP_NOT_CONVEX`` if H is not positive definite.
    """
    n = H.shape[0]
    ok, L = cholesky(H)
    if not ok:
        return QP_NOT_CONVEX, np.zeros(n), np.zeros(C.shape[0]), 0
    x0 = np.zeros(n)
    tmp = np.zeros(n)
    forward(L, -g, tmp)
    backward(L, tmp, x0)
    return dual_active_set(L, x0, C, lower, upper, big, max_iter, ADD_TOLERANCE)
