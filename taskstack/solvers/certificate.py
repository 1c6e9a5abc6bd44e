"""KKT certificate of a QP solution: a result is ``optimal`` only if it passes (the guarantees' first line).

For ``min ½xᵀHx + gᵀx s.t. lower ≤ C x ≤ upper`` and multipliers ``z`` in
the convention ``H x + g + Cᵀ z = 0`` (``z_i > 0`` where the upper side is
active, ``< 0`` at the lower side), a point is optimal (convexity) iff

* **primal feasibility** — every row holds;
* **stationarity** — ``H x + g + Cᵀ z = 0``;
* **dual feasibility and complementarity** — a non-zero ``z_i`` has the sign of
  a finite, active side.

Each residual is measured relative to the magnitude of the terms it is
made of, so the test means the same for a task weighted 1e-3 and 1e7:

* primal: ``max_i viol_i / (Σ_j |C_ij x_j| + |bound_i| + ‖C_i‖∞)`` — the
  violation against the row's own size, with the bound of the side the row
  is nearer to (the last term is the row's size at ``‖x‖ = 1``, a floor for
  rows evaluated near 0);
* stationarity: ``‖H x + g + Cᵀz‖∞ / S`` with S the largest sum of magnitudes
  ``Σ_j |H_ij x_j| + |g_i| + Σ_k |C_ki z_k|`` over the components, and at least
  the normwise size ``‖H‖max ‖x‖₁ + ‖g‖∞`` (the residual a backward-stable
  solve leaves is of that size, whatever the components);
* complementarity: ``max_i w_i · gap_i / size_i``: the distance of row i from
  the side its multiplier claims (relative as in the primal test), weighted by
  that multiplier's share ``w_i = |z_i| ‖C_i‖∞ / S`` of the stationarity sum —
  a multiplier that is rounding cannot fail it, one that matters must sit on
  its bound. A multiplier on an absent side counts as a gap of 1.

:data:`TOLERANCE` (1e-9) bounds the primal residual. The other two are
bounded by ``dual_tolerance(κ) = min(1e-6, max(1e-9, 100 u κ))`` (u the unit
roundoff, κ an estimate of cond(H) from its triangular factor: the ratio of its
diagonal, and where the residuals exceed that bound, the 1-norm estimate of
:func:`condition_estimate`): an exact
solution of a QP with cond(H) = κ, rounded, has a stationarity residual near
``u κ`` — a fixed bound would reject correct answers of ill-conditioned QPs,
while a wrong active set leaves residuals of order 1e-3 to 1. The hierarchy
poses its levels' QPs in normalized form (:mod:`taskstack.stack`), where κ
stays near 1/ε and the bound is 1e-9 or close to it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .._linalg import backward, cholesky, forward

#: Bound on the relative primal residual of a certified solution (and the least bound of the other two).
TOLERANCE = 1e-9
#: Largest bound of the relative stationarity and complementarity residuals, whatever cond(H).
DUAL_TOLERANCE_CAP = 1e-6
_UNIT_ROUNDOFF = 2.220446049250313e-16


@njit(cache=True, nogil=True)
def dual_tolerance(L):
    """``min(1e-6, max(1e-9, 100 u κ))`` with ``κ = (max L_ii / min L_ii)²`` from a triangular factor of H
    (a lower bound of cond(H)); the cap if L has a zero pivot."""
    big, small = 0.0, np.inf
    for i in range(L.shape[0]):
        d = abs(L[i, i])
        big = max(big, d)
        small = min(small, d)
    if L.shape[0] == 0:
        return TOLERANCE
    if not small > 0.0:
        return DUAL_TOLERANCE_CAP
    return _tolerance_of((big / small) ** 2)


@njit(cache=True, nogil=True)
def _tolerance_of(kappa):
    """``min(1e-6, max(1e-9, 100 u κ))``: the dual tolerance of a QP whose cond(H) is at least κ."""
    return min(DUAL_TOLERANCE_CAP, max(TOLERANCE, 100.0 * _UNIT_ROUNDOFF * kappa))


@njit(cache=True, nogil=True)
def _solve_factored(L, b):
    """``H⁻¹ b`` with ``H = L Lᵀ``."""
    y = np.empty(b.shape[0])
    forward(L, b, y)
    x = np.empty(b.shape[0])
    backward(L, y, x)
    return x


@njit(cache=True, nogil=True)
def condition_estimate(L):
    """An estimate of ``κ₁(H) = ‖H‖₁ ‖H⁻¹‖₁`` for ``H = L Lᵀ`` (L lower-triangular with a nonzero diagonal).

    ``‖H‖₁`` is exact. ``‖H⁻¹‖₁`` comes from Hager's estimator as refined by Higham (the method of LAPACK's
    condition estimators): at most five pairs of solves with H, then the alternating-sign test vector
    ``b_i = (−1)^i (1 + i/(n − 1))``. It costs O(n²) per solve and is exact or nearly so in practice. Like
    every estimate of ‖H⁻¹‖₁ it is a lower bound, but a far closer one than the diagonal ratio of
    :func:`dual_tolerance`: that ratio saw 1e5 on a QP with cond(H) 1e8.
    """
    n = L.shape[0]
    norm_h = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            h = 0.0
            for k in range(min(i, j) + 1):
                h += L[i, k] * L[j, k]
            col += abs(h)
        norm_h = max(norm_h, col)
    x = np.full(n, 1.0 / n)
    est = 0.0
    for it in range(5):
        y = _solve_factored(L, x)
        new = 0.0
        for i in range(n):
            new += abs(y[i])
        if it > 0 and new <= est:
            break
        est = new
        xi = np.empty(n)
        for i in range(n):
            xi[i] = 1.0 if y[i] >= 0.0 else -1.0
        z = _solve_factored(L, xi)  # H is symmetric: H⁻ᵀ ξ = H⁻¹ ξ
        j_max, z_max, zx = 0, 0.0, 0.0
        for i in range(n):
            zx += z[i] * x[i]
            if abs(z[i]) > z_max:
                j_max, z_max = i, abs(z[i])
        if it > 0 and z_max <= zx:
            break
        x = np.zeros(n)
        x[j_max] = 1.0
    alt = np.empty(n)
    for i in range(n):
        alt[i] = (-1.0) ** i * (1.0 + (i / (n - 1) if n > 1 else 0.0))
    y = _solve_factored(L, alt)
    alt_est = 0.0
    for i in range(n):
        alt_est += abs(y[i])
    est = max(est, 2.0 * alt_est / (3.0 * n))
    return norm_h * est


@njit(cache=True, nogil=True)
def dual_holds(L, stationarity, complementarity):
    """``(held, tolerance)``: the dual residuals against :func:`dual_tolerance`; where they exceed it, against
    the tolerance of :func:`condition_estimate`'s κ (a closer lower bound of cond(H), computed only then)."""
    tol = dual_tolerance(L)
    if (stationarity <= tol and complementarity <= tol) or tol >= DUAL_TOLERANCE_CAP or L.shape[0] == 0:
        return stationarity <= tol and complementarity <= tol, tol
    tol = max(tol, _tolerance_of(condition_estimate(L)))
    return stationarity <= tol and complementarity <= tol, tol


class Certificate(NamedTuple):
    """Relative KKT residuals of a QP solution (module docstring); all ≤ :data:`TOLERANCE` ⇔ certified.

    Attributes:
        primal: Largest relative row violation (0 if every row holds).
        stationarity: Relative residual of ``H x + g + Cᵀ z = 0``.
        complementarity: Largest weighted relative distance of a multiplier's row from its side.
        dual_tolerance: The bound the last two are held to (module docstring).
    """

    primal: float
    stationarity: float
    complementarity: float
    dual_tolerance: float = TOLERANCE

    @property
    def ok(self) -> bool:
        """True if the primal residual is at most :data:`TOLERANCE` and the others at most ``dual_tolerance``."""
        return (self.primal <= TOLERANCE and self.stationarity <= self.dual_tolerance
                and self.complementarity <= self.dual_tolerance)

    @property
    def worst(self) -> float:
        """The largest of the three residuals."""
        return max(self.primal, self.stationarity, self.complementarity)


@njit(cache=True, nogil=True)
def row_violations(C, lower, upper, x, big):
    """Per row: ``(violation, size)`` of ``lower ≤ C x ≤ upper`` (module docstring); a side with
    ``|bound| ≥ big`` is absent."""
    m, n = C.shape
    out = np.zeros((2, m))
    viol, size = out[0], out[1]
    for i in range(m):
        s = 0.0
        mag = 0.0
        rmax = 0.0
        for j in range(n):
            c = C[i, j]
            s += c * x[j]
            mag += abs(c * x[j])
            rmax = max(rmax, abs(c))
        v = 0.0
        bound = 0.0  # the side the row is nearer to (the one violated, or the one it may be active on)
        if lower[i] > -big and (upper[i] >= big or s - lower[i] <= upper[i] - s):
            v = max(v, lower[i] - s)
            bound = abs(lower[i])
        elif upper[i] < big:
            v = max(v, s - upper[i])
            bound = abs(upper[i])
        viol[i] = v
        size[i] = mag + bound + rmax
    return viol, size


@njit(cache=True, nogil=True)
def kkt_residuals(grad, grad_magnitude, floor, C, lower, upper, x, duals, big):
    """The three relative residuals of the module docstring.

    Args:
        grad: ``H x + g`` (n,), computed by the caller in its most accurate form.
        grad_magnitude: Per component, ``Σ_j |H_ij x_j| + |g_i|`` (n,).
        floor: Lower bound of the stationarity scale S.
        C, lower, upper: The rows; sides with ``|bound| ≥ big`` are absent.
        x: The point (n,).
        duals: Multipliers (m,), ``H x + g + Cᵀ z = 0``.
        big: Magnitude from which a bound counts as infinite.

    Returns:
        ``(primal, stationarity, complementarity)``; ``inf`` for a non-finite x or duals.
    """
    m, n = C.shape
    for j in range(n):
        if not math.isfinite(x[j]):
            return np.inf, np.inf, np.inf
    for i in range(m):
        if not math.isfinite(duals[i]):
            return np.inf, np.inf, np.inf
    viol, size = row_violations(C, lower, upper, x, big)
    primal = 0.0
    for i in range(m):
        primal = max(primal, viol[i] / size[i])
    work = np.empty((2, n))  # the residual and its magnitude with the rows' terms added
    res, mag = work[0], work[1]
    for j in range(n):
        res[j] = grad[j]
        mag[j] = grad_magnitude[j]
    for i in range(m):
        zi = duals[i]
        if zi != 0.0:
            for j in range(n):
                res[j] += C[i, j] * zi
                mag[j] += abs(C[i, j] * zi)
    scale = floor
    worst = 0.0
    for j in range(n):
        scale = max(scale, mag[j])
        worst = max(worst, abs(res[j]))
    stationarity = worst / scale if scale > 0.0 else worst
    complementarity = 0.0
    for i in range(m):
        zi = duals[i]
        if zi == 0.0:
            continue
        rmax = 0.0
        s = 0.0
        for j in range(n):
            rmax = max(rmax, abs(C[i, j]))
            s += C[i, j] * x[j]
        weight = min(1.0, abs(zi) * rmax / scale) if scale > 0.0 else 1.0
        if zi > 0.0:
            gap = abs(upper[i] - s) / size[i] if upper[i] < big else 1.0
        else:
            gap = abs(s - lower[i]) / size[i] if lower[i] > -big else 1.0
        complementarity = max(complementarity, weight * gap)
    return primal, stationarity, complementarity


@njit(cache=True, nogil=True)
def _hessian_terms(H, g, x):
    n = H.shape[0]
    grad = np.zeros(n)
    mag = np.zeros(n)
    hmax = 0.0
    gmax = 0.0
    for i in range(n):
        s = g[i]
        a = abs(g[i])
        for j in range(n):
            t = H[i, j] * x[j]
            s += t
            a += abs(t)
            hmax = max(hmax, abs(H[i, j]))
        grad[i] = s
        mag[i] = a
        gmax = max(gmax, abs(g[i]))
    xsum = 0.0
    for i in range(n):
        xsum += abs(x[i])
    return grad, mag, hmax * xsum + gmax


def certify(H, g, C, lower, upper, x, duals, big: float = 1e20) -> Certificate:
    """The :class:`Certificate` of ``x`` with multipliers ``duals`` for ``min ½xᵀHx + gᵀx s.t. lower ≤ C x ≤ upper``.

    Args:
        H, g: Objective (n, n), (n,).
        C, lower, upper: Rows (m, n), (m,), (m,); None or 0 rows for none. ±inf or ``|bound| ≥ big``: absent side.
        x: Candidate solution (n,).
        duals: Multipliers (m,) with ``H x + g + Cᵀ z = 0``; None for a QP without rows.
    """
    x = np.ascontiguousarray(x, dtype=float)
    n = x.shape[0]
    if C is None or C.shape[0] == 0:
        C, lower, upper, duals = np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0)
    H = np.ascontiguousarray(H, dtype=float)
    grad, mag, floor = _hessian_terms(H, np.asarray(g, dtype=float), x)
    p, s, c = kkt_residuals(grad, mag, floor, np.ascontiguousarray(C, dtype=float), np.asarray(lower, dtype=float),
                            np.asarray(upper, dtype=float), x, np.asarray(duals, dtype=float), big)
    ok, L = cholesky(H)
    tol = float(dual_holds(L, s, c)[1]) if ok else DUAL_TOLERANCE_CAP
    return Certificate(float(p), float(s), float(c), tol)
