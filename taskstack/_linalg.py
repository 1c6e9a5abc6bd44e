"""Compiled dense linear algebra for the per-step problems (numba, cached on disk).

A control step works on tiny dense matrices (n ≤ nv, a few dozen rows). From
Python each numpy call costs about a microsecond whatever its size; these
explicit loops are as fast as BLAS at size 7 and need neither SciPy's BLAS
nor LAPACK (numba's ``np.dot`` and ``np.linalg`` do). Every kernel takes
float64 arrays and returns new C-contiguous arrays.

* :func:`matmul`, :func:`matvec`, :func:`rmatvec` — products;
* :func:`cholesky`, :func:`forward`, :func:`backward` — ``H = L Lᵀ`` and the
  two triangular solves;
* :func:`householder`, :func:`reflect_column` / :func:`reflect_columns`, :func:`accumulate_reflector` —
  one Householder reflector, applied to columns and accumulated into Q (every QR
  here, the dual active set's included, is built from these);
* :func:`least_squares_factor` — the triangular factor R and minimizer of a
  stacked least-squares problem ``min ‖F z − f‖`` by Householder QR, never
  forming ``FᵀF`` (the condition number is not squared);
* :func:`nullspace_basis` — an orthonormal basis of what a block of rows leaves
  free, by a column-pivoted Householder QR.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def matmul(A, B):
    """``A B`` for (n, m) and (m, p) arrays."""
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
def matvec(A, x):
    """``A x`` for an (n, m) array and an (m,) vector."""
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += A[i, k] * x[k]
        out[i] = s
    return out


@njit(cache=True, nogil=True)
def rmatvec(A, y):
    """``Aᵀ y`` for an (n, m) array and an (n,) vector."""
    n, m = A.shape
    out = np.zeros(m)
    for i in range(n):
        a = y[i]
        if a != 0.0:
            for k in range(m):
                out[k] += A[i, k] * a
    return out


@njit(cache=True, nogil=True)
def cholesky(H):
    """Lower-triangular L with ``L Lᵀ = H``; ``(False, ·)`` if H is not positive definite."""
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
def forward(L, b, out):
    """``out = L⁻¹ b`` for lower-triangular L (writes ``out`` in place)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def backward(L, b, out):
    """``out = L⁻ᵀ b`` for lower-triangular L (writes ``out`` in place)."""
    n = L.shape[0]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def householder(A, k, norm, v):
    """The reflector ``I − 2vvᵀ/vᵀv`` that maps ``A[k:, k]`` (of 2-norm ``norm``) to ``(α, 0, …)``, ``α = ∓norm``
    of the sign opposite to ``A[k, k]`` (no cancellation): writes ``v[k:]`` and returns ``vᵀv`` (0: nothing
    to reflect)."""
    alpha = -norm if A[k, k] >= 0.0 else norm
    for i in range(k, A.shape[0]):
        v[i] = A[i, k]
    v[k] -= alpha
    vv = 0.0
    for i in range(k, A.shape[0]):
        vv += v[i] * v[i]
    return vv


@njit(cache=True, nogil=True)
def reflect_column(A, k, j, v, vv):
    """``A[k:, j] ← (I − 2vvᵀ/vᵀv) A[k:, j]`` for one column j (in place)."""
    s = 0.0
    for i in range(k, A.shape[0]):
        s += v[i] * A[i, j]
    s *= 2.0 / vv
    for i in range(k, A.shape[0]):
        A[i, j] -= s * v[i]


@njit(cache=True, nogil=True)
def reflect_columns(A, k, start, v, vv):
    """:func:`reflect_column` for the columns ``j ≥ start`` (in place)."""
    for j in range(start, A.shape[1]):
        reflect_column(A, k, j, v, vv)


@njit(cache=True, nogil=True)
def accumulate_reflector(Q, k, v, vv):
    """``Q ← Q (I − 2vvᵀ/vᵀv)`` with v nonzero from index k on (in place)."""
    n = Q.shape[1]
    for i in range(Q.shape[0]):
        s = 0.0
        for j in range(k, n):
            s += Q[i, j] * v[j]
        s *= 2.0 / vv
        for j in range(k, n):
            Q[i, j] -= s * v[j]


@njit(cache=True, nogil=True)
def least_squares_factor(F, f):
    """Householder QR of a tall ``F`` (p, n), p ≥ n: returns ``(ok, L, z)``.

    ``L = Rᵀ`` is lower triangular with ``L Lᵀ = FᵀF`` and ``z`` minimizes
    ``‖F z − f‖``. ``ok`` is False if R has a zero (or non-finite) pivot —
    F does not have full column rank. Working on F rather than on ``FᵀF``
    keeps the condition number cond(F) instead of cond(F)².
    """
    p, n = F.shape
    A = F.copy()
    work = np.zeros(2 * p + n)  # b (Qᵀf as it forms), the reflector v, the solution z: one allocation
    b, v, z = work[:p], work[p:2 * p], work[2 * p:]
    for i in range(p):
        b[i] = f[i]
    for k in range(n):
        norm = 0.0
        for i in range(k, p):
            norm += A[i, k] * A[i, k]
        norm = math.sqrt(norm)
        if not norm > 0.0:
            return False, np.zeros((n, n)), np.zeros(n)
        vv = householder(A, k, norm, v)
        if vv > 0.0:
            reflect_columns(A, k, k, v, vv)
            s = 0.0
            for i in range(k, p):
                s += v[i] * b[i]
            s *= 2.0 / vv
            for i in range(k, p):
                b[i] -= s * v[i]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            L[j, i] = A[i, j]
    for i in range(n - 1, -1, -1):  # R z = (Qᵀ f)[:n]
        s = b[i]
        for k in range(i + 1, n):
            s -= A[i, k] * z[k]
        z[i] = s / A[i, i]
    total = 0.0
    for i in range(n):
        total += z[i]
    if not math.isfinite(total):
        return False, L, np.zeros(n)
    return True, L, z


@njit(cache=True, nogil=True)
def nullspace_basis(MZ, Z, threshold):
    """``Z N`` with N an orthonormal basis of the nullspace of the rows ``MZ`` (m, nz).

    Column-pivoted Householder QR of ``(MZ)ᵀ = Q R Pᵀ``: the first ``rank``
    columns of Q span the row space of MZ, the others its nullspace. The rank
    is the number of pivots with ``|R_kk| > threshold`` (pivoted R's diagonal
    tracks the singular values; the caller makes ``threshold`` relative to the
    scale of its rows). Working on MZ itself, not its Gram matrix, resolves
    directions down to ``σ ≈ 1e-16 σ_max``. Returns ``(Z N, rank)``; ``Z N``
    is (nv, nz − rank), possibly with 0 columns.
    """
    m, nz = MZ.shape
    T = MZ.T.copy()  # (nz, m): its columns are the rows of MZ
    Q = np.eye(nz)
    v = np.zeros(nz)
    rank = 0
    for k in range(min(nz, m)):
        best, best_j = -1.0, k
        for j in range(k, m):  # pivot: the remaining column of largest norm
            s = 0.0
            for i in range(k, nz):
                s += T[i, j] * T[i, j]
            if s > best:
                best, best_j = s, j
        norm = math.sqrt(best)
        if not norm > threshold:
            break
        if best_j != k:
            for i in range(nz):
                tmp = T[i, k]
                T[i, k] = T[i, best_j]
                T[i, best_j] = tmp
        vv = householder(T, k, norm, v)
        if vv > 0.0:
            reflect_columns(T, k, k, v, vv)
            accumulate_reflector(Q, k, v, vv)
        rank = k + 1
    n, left = Z.shape[0], nz - rank
    out = np.zeros((n, left))  # Z Q[:, rank:], summed as matmul sums (without copying the columns out)
    for i in range(n):
        for k in range(nz):
            a = Z[i, k]
            if a != 0.0:
                for j in range(left):
                    out[i, j] += a * Q[k, rank + j]
    return out, rank
