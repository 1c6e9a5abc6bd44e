"""Compiled kernels of the collision-distance term (numba, cached on disk).

One evaluation of :class:`~taskstack.collision.distance.CollisionDistance`
handles a few dozen pairs (the Panda with five obstacles and its
self-collision pairs: 68 pairs, about 20 past the broad phase, about 15 rows).
Vectorized numpy on arrays that small costs about a microsecond per call
whatever their size, and the numpy version of a step made well over a hundred
calls; here a step is one call of :func:`evaluate`:

* the world cores (centre, half axis) and world → shape rotations of the
  robot bodies from the joint placements;
* the broad phase (bounding spheres of the cores) over every pair;
* the closed-form narrow phase of the candidates: segment–segment for
  sphere/capsule pairs, segment–box for sphere/capsule–box pairs, with the
  contact fallback of the normal (:func:`contact_normal`);
* for the pairs inside the influence distance, the rows ``nᵀ(J_{w_a} − J_{w_b})``,
  ḋ, the drift ``nᵀ(a_a − a_b − a_obst)``, the second-order correction and
  the lower bounds (formulas in :mod:`taskstack.collision.distance`).

Pairs that need python-fcl (box–box, cylinders, a core inside a box) are only
marked: :func:`evaluate` then stops after the narrow phase, the term queries
fcl in Python and finishes with :func:`rows`.

Tables (built once by the term; the column indices are the ``I_*`` and ``K_*``
constants below):

* ``I`` (P, 9) int: per pair the bodies a and b, the segment and box sides of
  the box closed form, the joint slots of a and b (0: the world), the narrow
  phase method (``M_SEGMENTS``, ``M_BOX``, ``M_FCL``), the obstacle index of
  body b (−1 for self pairs) and 1 for sphere/capsule pairs (second order exact);
* ``K`` (P, 14) float: per pair constants (|u|², radii, box half extents, m);
* ``CU`` (nb, 2, 3): every body's world core, centre and half axis (m);
  ``Rt`` (nb, 3, 3): world → shape rotations; the obstacles' entries are
  written by the term, the robot bodies' by :func:`evaluate`;
* ``H`` (slots, 4, 4): world placements of the moving joints (slot 0: identity);
* ``masks`` (slots, nv): 1 where a column of ᴬJ moves the slot's joint;
* ``obs`` (n_obs, 15): per obstacle its origin ``o`` (m), ``ȯ`` (m/s), ``ω``
  (rad/s), ``ö`` (m/s²), ``ω̇`` (rad/s²), all in the world frame;
* ``prev`` (P, 4): the contact memory, per pair its unit normal of the last
  evaluation that had candidates and 1 if the pair was one of them
  (:func:`remember_normals`).

On the Panda scene above :func:`evaluate` takes about 5 µs: about 1.5 µs for
the candidates' narrow phase and rows, most of the rest for numba's argument
checks and the boxing of the returned arrays.

They are written as explicit loops and 3-vectors as tuples of floats
(``_dot``, ``_cross``, ...: registers, where array views would cost a
reference count each); numba's ``np.dot`` and ``@`` would need SciPy's BLAS,
which is not a dependency. The first call compiles (several seconds) and
caches the machine code next to this file, so later processes load it in
milliseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Columns of the per-pair index table I.
I_A, I_B, I_SEG, I_BOX, I_SLOT_A, I_SLOT_B, I_METHOD, I_OBST, I_EXACT = range(9)
N_I = 9
# Narrow-phase methods (column I_METHOD).
M_SEGMENTS, M_BOX, M_FCL = 0, 1, 2
# Columns of the per-pair constant table K: |u_b|², |u_a|²|u_b|², 1/|u_b|², 1/|u_a|², ρ_a + ρ_b, ρ_a, ρ_b,
# the segment side's radius and the box side's radius (box closed form), the box side's half extents,
# and each side's swept-sphere radius (0 for boxes and cylinders: w ± r n is its drift point).
K_E, K_AE, K_INV_E, K_INV_A, K_RHO_SUM, K_RHO_A, K_RHO_B, K_SEG_RHO, K_BOX_R = range(9)
K_BOX_H = 9  # three columns
K_DRIFT_A, K_DRIFT_B = 12, 13
N_K = 14
# Narrow-phase status of a pair.
S_OK, S_FALLBACK, S_FCL = 0, 1, 2

_TINY = 1e-300
_CONTACT = 1e-9  # core separation (m) below which the normal cannot be read from the closest points


# Small helpers are inlined at numba's IR level (a little faster than leaving it to LLVM, a little slower to compile).
_INLINE = dict(cache=True, nogil=True, inline="always")


# ---------------------------------------------------------------- 3-vectors (tuples)
@njit(**_INLINE)
def _clamp1(x):
    return min(max(x, -1.0), 1.0)


@njit(**_INLINE)
def _vec(A, i, j):
    """``A[i, j, :]`` of a (·, ·, 3) array as a tuple."""
    return A[i, j, 0], A[i, j, 1], A[i, j, 2]


@njit(**_INLINE)
def _row(A, i, k):
    """``A[i, k:k + 3]`` of a 2-D array as a tuple."""
    return A[i, k], A[i, k + 1], A[i, k + 2]


@njit(**_INLINE)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(**_INLINE)
def _cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


@njit(**_INLINE)
def _add(a, b):
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


@njit(**_INLINE)
def _sub(a, b):
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


@njit(**_INLINE)
def _scale(s, a):
    return s * a[0], s * a[1], s * a[2]


@njit(**_INLINE)
def _axpy(s, x, y):
    """``s x + y``."""
    return s * x[0] + y[0], s * x[1] + y[1], s * x[2] + y[2]


# ---------------------------------------------------------------- narrow phase
@njit(cache=True, nogil=True)
def core_direction(ca, ua, cb, ub):
    """Unit direction (tuple) from core b to core a (world): between the closest points of the segments
    ``ca + σ ua`` and ``cb + τ ub`` (σ, τ ∈ [−1, 1]; 3-tuples, m), else between the centres, else +z.

    The closest points follow Ericson (*Real-Time Collision Detection*, 5.1.9), as
    :func:`taskstack.collision.geometry.segment_closest_points`.
    """
    r = _sub(ca, cb)
    a = _dot(ua, ua)
    e = _dot(ub, ub)
    b = _dot(ua, ub)
    c = _dot(ua, r)
    f = _dot(ub, r)
    sig = _clamp1((b * f - c * e) / max(a * e - b * b, _TINY))
    tau = _clamp1((b * sig + f) / max(e, _TINY))
    sig = _clamp1((b * tau - c) / max(a, _TINY))
    x = _sub(_axpy(sig, ua, ca), _axpy(tau, ub, cb))
    norm = math.sqrt(_dot(x, x))
    if norm > _CONTACT:
        return x[0] / norm, x[1] / norm, x[2] / norm
    norm = math.sqrt(_dot(r, r))
    if norm > _CONTACT:
        return r[0] / norm, r[1] / norm, r[2] / norm
    return 0.0, 0.0, 1.0


@njit(cache=True, nogil=True)
def contact_normal(p, I, CU, prev):
    """Contact direction (tuple, from b to a) of pair ``p``: its normal of the previous evaluation (``prev``,
    see :func:`remember_normals`), else :func:`core_direction` of the two bodies' world cores ``CU``."""
    if prev[p, 3] != 0.0:
        return _row(prev, p, 0)
    a, b = I[p, I_A], I[p, I_B]
    return core_direction(_vec(CU, a, 0), _vec(CU, a, 1), _vec(CU, b, 0), _vec(CU, b, 1))


@njit(**_INLINE)
def _segment_box(c, u, bc, Rt, bx, h, work):
    """Closest points ``(p, q)`` of the segment ``c + σ u`` and of box ``bx`` (centre ``bc``, world → box
    rotation ``Rt[bx]``, half extents ``h``), world, m; ``work``: scratch (≥ 18).

    The algorithm of :func:`taskstack.collision.geometry.segment_box_closest_points`: the zero of
    the non-decreasing, piecewise linear ``f'(σ)`` over the sorted breakpoints ``x_k(σ) = ±h_k``.
    """
    rel = _sub(c, bc)
    x0 = (Rt[bx, 0, 0] * rel[0] + Rt[bx, 0, 1] * rel[1] + Rt[bx, 0, 2] * rel[2],
          Rt[bx, 1, 0] * rel[0] + Rt[bx, 1, 1] * rel[1] + Rt[bx, 1, 2] * rel[2],
          Rt[bx, 2, 0] * rel[0] + Rt[bx, 2, 1] * rel[1] + Rt[bx, 2, 2] * rel[2])
    e = (Rt[bx, 0, 0] * u[0] + Rt[bx, 0, 1] * u[1] + Rt[bx, 0, 2] * u[2],
         Rt[bx, 1, 0] * u[0] + Rt[bx, 1, 1] * u[1] + Rt[bx, 1, 2] * u[2],
         Rt[bx, 2, 0] * u[0] + Rt[bx, 2, 1] * u[1] + Rt[bx, 2, 2] * u[2])
    # work[0:9]: the breakpoints σ = (±h − x0)/e and the ends ±1, sorted; work[9:18]: f'/2 there.
    for k in range(3):
        inv = 1.0 / (e[k] + _TINY)
        work[k] = _clamp1((h[k] - x0[k]) * inv)
        work[3 + k] = _clamp1(-(h[k] + x0[k]) * inv)
    work[6] = -1.0
    work[7] = 1.0
    work[8] = 1.0
    for i in range(1, 9):  # insertion sort
        x = work[i]
        j = i - 1
        while j >= 0 and work[j] > x:
            work[j + 1] = work[j]
            j -= 1
        work[j + 1] = x
    first = -1
    for i in range(9):
        s = work[i]
        acc = 0.0
        for k in range(3):
            x = s * e[k] + x0[k]
            acc += (max(x - h[k], 0.0) + min(x + h[k], 0.0)) * e[k]
        work[9 + i] = acc
        if first < 0 and acc >= 0.0:
            first = i
    i = max(first, 1)
    s_lo, f_lo = work[i - 1], work[8 + i]
    span = work[9 + i] - f_lo
    sig = s_lo - (work[i] - s_lo) * f_lo / (span if span > 0.0 else 1.0)
    if work[9] >= 0.0:
        sig = -1.0
    if not work[17] >= 0.0:
        sig = 1.0
    xs = (min(max(e[0] * sig + x0[0], -h[0]), h[0]), min(max(e[1] * sig + x0[1], -h[1]), h[1]),
          min(max(e[2] * sig + x0[2], -h[2]), h[2]))
    q = (xs[0] * Rt[bx, 0, 0] + xs[1] * Rt[bx, 1, 0] + xs[2] * Rt[bx, 2, 0] + bc[0],
         xs[0] * Rt[bx, 0, 1] + xs[1] * Rt[bx, 1, 1] + xs[2] * Rt[bx, 2, 1] + bc[1],
         xs[0] * Rt[bx, 0, 2] + xs[1] * Rt[bx, 1, 2] + xs[2] * Rt[bx, 2, 2] + bc[2])
    return _axpy(sig, u, c), q


@njit(**_INLINE)
def _narrow_pair(p, I, K, CU, Rt, prev, out, r, work):
    """Closed-form narrow phase of pair ``p``: writes ``(d, n, w_a, w_b)`` to ``out[r]`` (10 columns) and
    returns the pair's status (``work``: scratch, ≥ 18).

    Sphere/capsule pairs: closest points of the cores (``S_FALLBACK`` when they meet: the
    normal comes from :func:`contact_normal`, the distance stays exact). Sphere/capsule–box
    pairs: the segment against the box; a core inside the box returns ``S_FCL`` (fcl gives
    the penetration depth). Other pairs return ``S_FCL`` untouched.
    """
    method = I[p, I_METHOD]
    if method == M_FCL:
        return S_FCL
    if method == M_SEGMENTS:
        a, b = I[p, I_A], I[p, I_B]
        ca, ua, cb, ub = _vec(CU, a, 0), _vec(CU, a, 1), _vec(CU, b, 0), _vec(CU, b, 1)
        r_ab = _sub(ca, cb)
        bb = _dot(ua, ub)
        c = _dot(ua, r_ab)
        f = _dot(ub, r_ab)
        # σ = clamp((b f − c e)/(a e − b²)), τ = clamp((b σ + f)/e), σ = clamp((b τ − c)/a)
        sig = _clamp1((bb * f - c * K[p, K_E]) / max(K[p, K_AE] - bb * bb, _TINY))
        tau = _clamp1((bb * sig + f) * K[p, K_INV_E])
        sig = _clamp1((bb * tau - c) * K[p, K_INV_A])
        pa, pb = _axpy(sig, ua, ca), _axpy(tau, ub, cb)
        rho_a, rho_b, flip = K[p, K_RHO_A], K[p, K_RHO_B], False
    else:  # pa on the segment side, pb on the box side
        s, bx = I[p, I_SEG], I[p, I_BOX]
        pa, pb = _segment_box(_vec(CU, s, 0), _vec(CU, s, 1), _vec(CU, bx, 0), Rt, bx,
                              _row(K, p, K_BOX_H), work)
        rho_a, rho_b, flip = K[p, K_SEG_RHO], K[p, K_BOX_R], s != I[p, I_A]
    delta = _sub(pa, pb)
    norm = math.sqrt(_dot(delta, delta))
    status = S_OK
    if norm > _CONTACT:
        n = (delta[0] / norm, delta[1] / norm, delta[2] / norm)
    elif method == M_BOX:
        return S_FCL
    else:
        n = contact_normal(p, I, CU, prev)
        status = S_FALLBACK
    w_a = _sub(pa, _scale(rho_a, n))
    w_b = _axpy(rho_b, n, pb)
    if flip:  # the segment side is body b
        n = (-n[0], -n[1], -n[2])
        w_a, w_b = w_b, w_a
    out[r, 0] = norm - K[p, K_RHO_SUM] if method == M_SEGMENTS else norm - rho_a - rho_b
    for k in range(3):
        out[r, 1 + k] = n[k]
        out[r, 4 + k] = w_a[k]
        out[r, 7 + k] = w_b[k]
    return status


@njit(cache=True, nogil=True)
def narrow_phase(idx, I, K, CU, Rt, prev):
    """Closed-form narrow phase of the pairs ``idx``: ``(d, n, w_a, w_b, status)`` in ``idx`` order.

    ``d`` (m), unit normal ``n`` from b to a, witness points ``w_a``, ``w_b`` (world, m); rows with
    status ``S_FCL`` are left for python-fcl (their values are meaningless).
    """
    m = idx.shape[0]
    out = np.zeros((m, 10))
    status = np.zeros(m, dtype=np.int8)
    work = np.empty(18)
    for r in range(m):
        status[r] = _narrow_pair(idx[r], I, K, CU, Rt, prev, out, r, work)
    return out[:, 0].copy(), out[:, 1:4].copy(), out[:, 4:7].copy(), out[:, 7:10].copy(), status


@njit(cache=True, nogil=True)
def remember_normals(prev, ids, n):
    """The contact memory for the next evaluation: ``prev`` (P, 4) gets the normals ``n`` of the pairs ``ids``
    (columns 0–2) and 1 in column 3; every other pair's column 3 is set to 0."""
    for p in range(prev.shape[0]):
        prev[p, 3] = 0.0
    for r in range(ids.shape[0]):
        p = ids[r]
        for k in range(3):
            prev[p, k] = n[r, k]
        prev[p, 3] = 1.0


# ---------------------------------------------------------------- rows
@njit(**_INLINE)
def _side(n, P, t, T):
    """``(s, nᵀ a_p)`` of one side: ``s = [n; p × n]`` (the second half as a tuple) and
    ``sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)`` with slot ``t``'s twist and drift in ``T``."""
    x = _cross(P, n)  # p × n
    v_s, om = _row(T, t, 0), _row(T, t, 3)
    acc = _dot(n, _row(T, t, 6))
    acc += _dot(x, _row(T, t, 9))
    acc += _dot(v_s, _cross(n, om))
    acc += _dot(om, n) * _dot(om, P)
    acc -= _dot(om, om) * _dot(n, P)
    return x, acc


@njit(**_INLINE)
def _free_side(n, P, c, u, udot, dd, ndd, inv_delta):
    """One side of :func:`_curvature`: ``(n·u, |u⊥|²/δ, ṅ·u + n·u̇, free)``, with ``(1, 0)`` in place of the
    middle two for a parameter clamped at a segment end (or a point core)."""
    nu = _dot(n, u)
    uu = _dot(u, u)
    h = (uu - nu * nu) * inv_delta
    if abs(_dot(u, _sub(P, c))) < uu * (1.0 - 1e-9) and h > 1e-12:
        return nu, h, (_dot(u, dd) - ndd * nu) * inv_delta + _dot(n, udot), True
    return nu, 1.0, 0.0, False


@njit(**_INLINE)
def _curvature(p, d, n, Pa, Pb, ta, tb, I, K, CU, T, obs):
    """Second-order part of d̈ of sphere/capsule pair ``p`` that ``nᵀ(a_{p_a} − a_{p_b})`` misses (m/s²).

    With the core distance δ = d + ρ_a + ρ_b between the cores' closest points p_a(σ), p_b(τ)
    (the drift points ``Pa``, ``Pb``), their relative velocity Δ̇ (as material points),
    ``ṅ = Δ̇⊥/δ`` and the half axes u_a, u_b (``u̇ = ω × u``), the envelope theorem on
    δ(t) = min_{σ,τ} |p_a(σ) − p_b(τ)| gives::

        δ̈ = nᵀ(p̈_a − p̈_b) + |Δ̇⊥|²/δ − gᵀ H⁻¹ g          (over the unclamped parameters)
        g = [ṅ·u_a + n·u̇_a;  −(ṅ·u_b + n·u̇_b)],   H = [[|u_a⊥|², −u_a⊥·u_b⊥], [·, |u_b⊥|²]]/δ

    The middle term is the normal's rotation (≥ 0), the last the witness points' sliding (≤ 0);
    the 2×2 solve is regularized (near-parallel free segments have no unique closest points).
    ``ta``, ``tb``: the sides' joint slots (twists and drifts in ``T``).
    """
    a, b = I[p, I_A], I[p, I_B]
    ua, ub = _vec(CU, a, 1), _vec(CU, b, 1)
    om_a = _row(T, ta, 3)
    pdot_a = _add(_cross(om_a, Pa), _row(T, ta, 0))  # ṗ = v_s + ω × p
    udot_a = _cross(om_a, ua)
    o = I[p, I_OBST]
    if o >= 0:  # an obstacle: ṗ = ȯ + ω × (p − o), u̇ = ω × u
        om_b = _row(obs, o, 6)
        pdot_b = _add(_row(obs, o, 3), _cross(om_b, _sub(Pb, _row(obs, o, 0))))
    else:
        om_b = _row(T, tb, 3)
        pdot_b = _add(_cross(om_b, Pb), _row(T, tb, 0))
    udot_b = _cross(om_b, ub)
    dd = _sub(pdot_a, pdot_b)  # Δ̇
    inv_delta = 1.0 / max(d + K[p, K_RHO_SUM], 1e-9)
    ndd = _dot(n, dd)
    tangential = (_dot(dd, dd) - ndd * ndd) * inv_delta  # |Δ̇⊥|²/δ
    nu_a, h11, g1, free_a = _free_side(n, Pa, _vec(CU, a, 0), ua, udot_a, dd, ndd, inv_delta)
    nu_b, h22, g2, free_b = _free_side(n, Pb, _vec(CU, b, 0), ub, udot_b, dd, ndd, inv_delta)
    # (the sign of g_b cancels in the quadratic form with h12's sign: h12 = −H₁₂ δ)
    h12 = (_dot(ua, ub) - nu_a * nu_b) * inv_delta if free_a and free_b else 0.0
    det = h11 * h22 - h12 * h12 + 1e-9 * h11 * h22
    return tangential - (h22 * g1 * g1 - 2.0 * h12 * g1 * g2 + h11 * g2 * g2) / det


@njit(cache=True, nogil=True)
def rows(ids, d, n, wa, wb, I, K, CU, J, dJ, v, masks, obs, safety, kp, kd, second):
    """Rows, lower bounds and ḋ of the pairs ``ids`` (distances ``d``, normals ``n``, witness points).

    Returns ``(C, R)``: ``C = nᵀ(J_{w_a} − J_{w_b})`` (M, nv) in m/rad and the rows of ``R`` (4, M):
    ``d`` (m), ``lower`` (m/s², for ``C q̈ ≥ lower``), ``ḋ`` (m/s) and ``upper = +inf``. ``J``, ``dJ``: ᴬJ and ᴬJ̇ (6, nv); ``v``
    (nv,) rad/s; ``safety`` d_s (m), ``kp`` (1/s²), ``kd`` (1/s); ``second``: add the
    second-order correction for sphere/capsule pairs (:func:`_curvature`).

    Per side (joint slot k, spatial twist (v_s, ω) = ᴬJ_k v, drift A = ᴬJ̇_k v, drift point p):
    ``s = [n; p × n]`` gives the row ``sᵀ ᴬJ_k`` and
    ``nᵀ a_p = sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)``; an obstacle on side b adds
    ``−nᵀẇ_obst`` to ḋ and ``−nᵀa_obst`` to the drift.
    """
    M = ids.shape[0]
    nv = J.shape[1]
    n_slots = masks.shape[0]
    # Twist (v_s, ω) and drift A = ᴬJ̇ v of every slot's joint, (slots, 12).
    T = np.zeros((n_slots, 12))
    for k in range(n_slots):
        for i in range(nv):
            if masks[k, i] != 0.0:
                vi = v[i]
                for j in range(6):
                    T[k, j] += J[j, i] * vi
                    T[k, 6 + j] += dJ[j, i] * vi
    C = np.empty((M, nv))
    R = np.empty((4, M))
    for m in range(M):
        p = ids[m]
        nm = _row(n, m, 0)
        ta, tb = I[p, I_SLOT_A], I[p, I_SLOT_B]
        # Drift points: the core points p_a = w_a + ρ_a n, p_b = w_b − ρ_b n of swept-sphere shapes (the
        # witness points themselves for boxes and cylinders). A surface point's own centripetal
        # acceleration along n (ρ|ω × n|²) is no change of d.
        Pa = _axpy(K[p, K_DRIFT_A], nm, _row(wa, m, 0))
        Pb = _sub(_row(wb, m, 0), _scale(K[p, K_DRIFT_B], nm))
        xa, side_a = _side(nm, Pa, ta, T)
        xb, side_b = _side(nm, Pb, tb, T)
        drift = side_a - side_b
        rate = 0.0
        for i in range(nv):
            lin = nm[0] * J[0, i] + nm[1] * J[1, i] + nm[2] * J[2, i]
            ra = lin + xa[0] * J[3, i] + xa[1] * J[4, i] + xa[2] * J[5, i]  # sᵀ ᴬJ, column i
            rb = lin + xb[0] * J[3, i] + xb[1] * J[4, i] + xb[2] * J[5, i]
            c_i = ra * masks[ta, i] - rb * masks[tb, i]
            C[m, i] = c_i
            rate += c_i * v[i]
        o = I[p, I_OBST]
        if o >= 0:  # body b is an obstacle: ẇ = ȯ + ω × (w − o), ẅ = ö + ω̇ × (w − o) + ω × (ω × (w − o))
            rel = _sub(Pb, _row(obs, o, 0))
            om = _row(obs, o, 6)
            wxr = _cross(om, rel)
            rate -= _dot(nm, _add(_row(obs, o, 3), wxr))
            drift -= _dot(nm, _add(_add(_row(obs, o, 9), _cross(_row(obs, o, 12), rel)), _cross(om, wxr)))
        if second and I[p, I_EXACT]:
            drift += _curvature(p, d[m], nm, Pa, Pb, ta, tb, I, K, CU, T, obs)
        R[0, m] = d[m]
        R[1, m] = -kp * (d[m] - safety) - drift - kd * rate
        R[2, m] = rate
        R[3, m] = np.inf
    return C, R


# ---------------------------------------------------------------- one evaluation
@njit(cache=True, nogil=True)
def evaluate(H, core_local, Rt_local, robot_slot, CU, Rt, I, K, broad_sq, prev,
             J, dJ, v, masks, obs, influence, safety, kp, kd, second, dsq, narrow, status):
    """One evaluation of the term: world cores, broad phase, closed-form narrow phase, rows.

    Writes the robot bodies' world cores and rotations into ``CU`` and ``Rt`` (from the joint
    placements ``H``, the cores ``core_local`` (n_robot, 4, 2: homogeneous centre and half axis
    in the joint frame) and the shape rotations ``Rt_local`` (joint → shape)), every pair's
    squared core-centre distance into ``dsq`` (P,), and for the broad-phase candidates (pairs
    with ``dsq < broad_sq``) the narrow phase ``(d, n, w_a, w_b)`` into ``narrow`` (P, 10) and
    the status into ``status`` (P,), candidate by candidate.

    Returns ``(n_fcl, cand, rows_ids, C, R)``: the number of candidates that need python-fcl,
    the candidates and, only when ``n_fcl == 0``, the rows of :func:`rows` for the candidates
    with ``d < influence`` (else empty); then the candidates' normals are also the contact
    memory ``prev`` of the next evaluation (:func:`remember_normals`, kept when there is no
    candidate).
    """
    for i in range(robot_slot.shape[0]):
        k = robot_slot[i]
        for r in range(3):
            CU[i, 0, r] = H[k, r, 0] * core_local[i, 0, 0] + H[k, r, 1] * core_local[i, 1, 0] + \
                H[k, r, 2] * core_local[i, 2, 0] + H[k, r, 3]
            CU[i, 1, r] = H[k, r, 0] * core_local[i, 0, 1] + H[k, r, 1] * core_local[i, 1, 1] + \
                H[k, r, 2] * core_local[i, 2, 1]
            for c in range(3):
                Rt[i, r, c] = Rt_local[i, r, 0] * H[k, c, 0] + Rt_local[i, r, 1] * H[k, c, 1] + \
                    Rt_local[i, r, 2] * H[k, c, 2]
    n_pairs = I.shape[0]
    cand = np.empty(n_pairs, dtype=np.intp)
    m = 0
    for p in range(n_pairs):
        x = _sub(_vec(CU, I[p, I_A], 0), _vec(CU, I[p, I_B], 0))
        s = _dot(x, x)
        dsq[p] = s
        if s < broad_sq[p]:
            cand[m] = p
            m += 1
    n_fcl = 0
    n_rows = 0
    work = np.empty(18)
    for r in range(m):
        st = _narrow_pair(cand[r], I, K, CU, Rt, prev, narrow, r, work)
        status[r] = st
        if st == S_FCL:
            n_fcl += 1
        elif narrow[r, 0] < influence:
            n_rows += 1
    cand = cand[:m].copy()
    if n_fcl:
        return n_fcl, cand, np.zeros(0, dtype=np.intp), np.zeros((0, J.shape[1])), np.zeros((4, 0))
    if m:
        remember_normals(prev, cand, narrow[:, 1:4])
    ids = np.empty(n_rows, dtype=np.intp)
    d = np.empty(n_rows)
    n = np.empty((n_rows, 3))
    wa = np.empty((n_rows, 3))
    wb = np.empty((n_rows, 3))
    k = 0
    for r in range(m):
        if narrow[r, 0] < influence:
            ids[k] = cand[r]
            d[k] = narrow[r, 0]
            for j in range(3):
                n[k, j] = narrow[r, 1 + j]
                wa[k, j] = narrow[r, 4 + j]
                wb[k, j] = narrow[r, 7 + j]
            k += 1
    C, R = rows(ids, d, n, wa, wb, I, K, CU, J, dJ, v, masks, obs, safety, kp, kd, second)
    return n_fcl, cand, ids, C, R
