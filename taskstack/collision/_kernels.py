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
* the closed-form narrow phase of the candidates, exact, with the closest
  features: segment–segment for core–core pairs (spheres, capsules, cylinders
  as their enclosing capsules), segment–box for core–box pairs, 24 edge–box
  queries for box–box pairs, the separating axis theorem for penetration into a
  box, and the contact fallback of the normal (:func:`contact_normal`);
* the other witnesses of the pairs in range (:func:`_witnesses`);
* the rows ``nᵀ(J_{w_a} − J_{w_b})``, ḋ, the drift ``nᵀ(a_a − a_b − a_obst)``, the
  exact second-order term (:func:`second_order`) and the lower bounds
  (formulas in :mod:`taskstack.collision.distance`).

Tables (built once by :func:`taskstack.collision.tables.pair_tables`; the column
indices are the ``I_*`` and ``K_*`` constants below):

* ``I`` (P, ``N_I``) int: per pair the bodies a and b, the segment and box sides
  of the core–box method, the joint slots of a and b (0: the world), the narrow
  phase method (``M_SEGMENTS``, ``M_BOX``, ``M_BOXES``) and the obstacle index of
  body b (−1 for self pairs);
* ``K`` (P, ``N_K``) float: per pair constants (|u|², radii, box half extents, m);
* ``CU`` (nb, 2, 3): every body's world core, centre and half axis (m);
  ``Rt`` (nb, 3, 3): world → shape rotations; the obstacles' entries are
  written by the term, the robot bodies' by :func:`evaluate`;
* ``H`` (njoints, 3, 4): world placements ``[R_j | o_j]`` of the model's joints (joint 0 the universe:
  identity; :meth:`taskstack.kinematics.Kinematics.joint_placements`);
* ``masks`` (slots, nv): 1 where a column of ᴬJ moves the slot's joint;
* ``obs`` (n_obs, 15): per obstacle its origin ``o`` (m), ``ȯ`` (m/s), ``ω``
  (rad/s), ``ö`` (m/s²), ``ω̇`` (rad/s²), all in the world frame;
* ``prev`` (P, 4): the contact memory, per pair its unit normal of the last
  evaluation that had candidates and 1 if the pair was one of them
  (:func:`remember_normals`);
* narrow-phase results (m, ``N_OUT``), one row per pair or witness: ``d``, ``n``,
  ``w_a``, ``w_b`` and the closest features (columns ``O_*``).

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
from typing import Any

import numpy as np
from numba import njit

# Columns of the per-pair index table I.
I_A, I_B, I_SEG, I_BOX, I_SLOT_A, I_SLOT_B, I_METHOD, I_OBST = range(8)
N_I = 8
# Narrow-phase methods (column I_METHOD): core–core pairs, core–box, box–box.
M_SEGMENTS, M_BOX, M_BOXES = 0, 1, 2
# Columns of the per-pair constant table K: |u_b|², |u_a|²|u_b|², 1/|u_b|², 1/|u_a|², ρ_a + ρ_b, ρ_a, ρ_b,
# the segment side's radius and the box side's radius (box closed form), the box side's half extents
# (body b's for box–box pairs), each side's swept-sphere radius (0 for boxes and cylinders: w ± r n is its
# drift point) and, for box–box pairs, body a's half extents.
K_E, K_AE, K_INV_E, K_INV_A, K_RHO_SUM, K_RHO_A, K_RHO_B, K_SEG_RHO, K_BOX_R = range(9)
K_BOX_H = 9  # three columns
K_DRIFT_A, K_DRIFT_B = 12, 13
K_BOX_HA = 14  # three columns
N_K = 17
# Narrow-phase status of a pair.
S_OK, S_FALLBACK = 0, 1
# Columns of a narrow-phase result (one row per pair): d, n, w_a, w_b, then the closest features
# (the free parameters of the envelope formula, see :func:`second_order`): per side the number of
# free directions (−1: no second-order term), up to two free directions per side (world, material
# directions of that side's body) and their normal curvatures (1/m).
O_D, O_N, O_WA, O_WB = 0, 1, 4, 7
O_NFREE = 10  # two columns: side a, side b
O_DIR = 12  # four directions (a1, a2, b1, b2), three columns each
O_KAPPA = 24  # four columns
N_OUT = 28

_TINY = 1e-300
_CONTACT = 1e-9  # core separation (m) below which the normal cannot be read from the closest points
_PRUNE_MARGIN = 1e-9  # m: a witness whose separation bound exceeds the limit by this much is not computed


# Sides of a pair as int64 values, not literals: a literal 0 or 1 argument makes numba type the callee once per
# literal as well.
_A_SIDE = np.int64(0)
_B_SIDE = np.int64(1)

# The 3-vector helpers are inlined at numba's IR level (a little faster than leaving it to LLVM). The larger steps are
# not: inlined at the IR level into the evaluation's several call sites they made its compilation take ~3 minutes.
_INLINE: dict[str, Any] = dict(cache=True, nogil=True, inline="always")  # numba.njit keyword arguments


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

    The closest points follow Ericson (*Real-Time Collision Detection*, 5.1.9), as in
    :func:`_segments_pair`.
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
def _norm(a):
    return math.sqrt(_dot(a, a))


@njit(**_INLINE)
def _sign(x):
    return 1.0 if x >= 0.0 else -1.0


@njit(**_INLINE)
def _axis(Rt, bx, k):
    """World direction of axis ``k`` of body ``bx``'s shape (row ``k`` of its world → shape rotation)."""
    return Rt[bx, k, 0], Rt[bx, k, 1], Rt[bx, k, 2]


@njit(cache=True, nogil=True)
def _segment_box(c, u, bc, Rt, bx, h, work):
    """Closest points of the segment ``c + σ u`` (σ ∈ [−1, 1]) and box ``bx`` (centre ``bc``, world → box
    rotation ``Rt[bx]``, half extents ``h``): ``(p, q, σ, x)`` with ``p`` on the segment and ``q`` on the box
    (world, m), σ of ``p``, and ``x`` = ``p`` in box coordinates (m, not clamped to the box); ``work``:
    scratch (≥ 18). Exact, no iteration.

    In box coordinates the segment is ``x(σ) = x₀ + σ e``; its squared distance to the box
    ``f(σ) = Σ_k (x_k − clamp(x_k, −h_k, h_k))²`` is convex and piecewise quadratic with
    breakpoints where ``x_k(σ) = ±h_k``. Its derivative ``f'(σ) = 2 Σ_k e_k (x_k − clamp(x_k))``
    is continuous, non-decreasing and linear between breakpoints: the minimizer is the sign
    change of ``f'`` over the sorted breakpoints, then linear interpolation. A segment that
    meets the box gives coincident points (then :func:`_segment_box_sat` gives the depth).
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
    x = (e[0] * sig + x0[0], e[1] * sig + x0[1], e[2] * sig + x0[2])
    xs = (min(max(x[0], -h[0]), h[0]), min(max(x[1], -h[1]), h[1]), min(max(x[2], -h[2]), h[2]))
    q = (xs[0] * Rt[bx, 0, 0] + xs[1] * Rt[bx, 1, 0] + xs[2] * Rt[bx, 2, 0] + bc[0],
         xs[0] * Rt[bx, 0, 1] + xs[1] * Rt[bx, 1, 1] + xs[2] * Rt[bx, 2, 1] + bc[1],
         xs[0] * Rt[bx, 0, 2] + xs[1] * Rt[bx, 1, 2] + xs[2] * Rt[bx, 2, 2] + bc[2])
    return _axpy(sig, u, c), q, sig, x


@njit(cache=True, nogil=True)
def _line_line(p0, u, q0, w):
    """Closest points ``(p0 + σ u, q0 + τ w)`` of two non-parallel lines (world, m)."""
    r = _sub(p0, q0)
    a, b, e = _dot(u, u), _dot(u, w), _dot(w, w)
    c, f = _dot(u, r), _dot(w, r)
    den = max(a * e - b * b, _TINY)
    sig = (b * f - c * e) / den
    tau = (a * f - b * c) / den
    return _axpy(sig, u, p0), _axpy(tau, w, q0)


@njit(cache=True, nogil=True)
def _segment_box_sat(c, u, bc, Rt, bx, h):
    """Signed distance of the segment ``c + σ u`` (σ ∈ [−1, 1]) and box ``bx`` when they meet (≤ 0, m): the
    separating axis theorem over the box's face normals ``b_k`` and the edge axes ``b_k × u``.

    For convex shapes ``sd = max_N [min_{s,b} N·(s − b)]`` over unit N; when they overlap the
    maximum is attained at a facet normal of the Minkowski difference box ⊕ (−segment), whose
    facets are the box faces and the parallelograms spanned by an edge direction and u, so the
    six candidates give the exact penetration depth. Returns ``(sd, N, s, b, kind)``: N from the
    box to the segment, the witness points (``s − b = sd N``) and the feature pair, ``kind = k`` for
    the segment's deepest end against face k, ``3 + k`` for the segment's interior against an
    edge along ``b_k``.
    """
    r = _sub(c, bc)
    best = -np.inf
    best_n = (0.0, 0.0, 1.0)
    kind = 0
    for cand in range(6):
        k = cand % 3
        bk = _axis(Rt, bx, k)
        if cand < 3:
            nn = bk
        else:
            x = _cross(bk, u)
            norm = _norm(x)
            if norm <= 1e-9 * _norm(u) or norm <= 1e-12:
                continue
            nn = _scale(1.0 / norm, x)
        nn = _scale(_sign(_dot(nn, r)), nn)
        gap = _dot(nn, r) - abs(_dot(nn, u))
        for j in range(3):
            gap -= h[j] * abs(_dot(nn, _axis(Rt, bx, j)))
        if gap > best:
            best, best_n, kind = gap, nn, cand
    if kind < 3:
        s = _axpy(-_sign(_dot(best_n, u)), u, c)  # the deepest end
        return best, best_n, s, _axpy(-best, best_n, s), kind
    k = kind - 3
    q0 = bc
    for j in range(3):
        if j != k:
            bj = _axis(Rt, bx, j)
            q0 = _axpy(_sign(_dot(best_n, bj)) * h[j], bj, q0)
    s, b = _line_line(c, u, q0, _axis(Rt, bx, k))
    return best, best_n, s, b, kind


@njit(cache=True, nogil=True)
def _box_box_sat(A, B, Rt, ha, hb, ca, cb):
    """Signed distance of two overlapping boxes (≤ 0, m) by the separating axis theorem over the 15 axes
    (3 + 3 face normals, 9 edge cross products): exact for overlapping boxes, as in
    :func:`_segment_box_sat`. Returns ``(sd, N, w_a, w_b, kind)``, N from B to A, ``w_a − w_b = sd N``;
    ``kind`` < 3: a face of A against B's deepest vertex, < 6: a face of B against A's deepest vertex,
    else ``6 + 3 i + j``: A's edge along axis i against B's edge along axis j."""
    r = _sub(ca, cb)
    best = -np.inf
    best_n = (0.0, 0.0, 1.0)
    kind = 0
    for cand in range(15):
        if cand < 3:
            nn = _axis(Rt, A, cand)
        elif cand < 6:
            nn = _axis(Rt, B, cand - 3)
        else:
            x = _cross(_axis(Rt, A, (cand - 6) // 3), _axis(Rt, B, (cand - 6) % 3))
            norm = _norm(x)
            if norm <= 1e-9:
                continue
            nn = _scale(1.0 / norm, x)
        nn = _scale(_sign(_dot(nn, r)), nn)
        gap = _dot(nn, r)
        for j in range(3):
            gap -= ha[j] * abs(_dot(nn, _axis(Rt, A, j))) + hb[j] * abs(_dot(nn, _axis(Rt, B, j)))
        if gap > best:
            best, best_n, kind = gap, nn, cand
    if kind < 6:
        # The deepest vertex of the other box: B's support along +N, or A's along −N.
        other, sgn, centre, hh = (B, 1.0, cb, hb) if kind < 3 else (A, -1.0, ca, ha)
        vert = centre
        for j in range(3):
            bj = _axis(Rt, other, j)
            vert = _axpy(_sign(sgn * _dot(best_n, bj)) * hh[j], bj, vert)  # support along sgn N
        if kind < 3:
            return best, best_n, _axpy(best, best_n, vert), vert, kind
        return best, best_n, vert, _axpy(-best, best_n, vert), kind
    i, jj = (kind - 6) // 3, (kind - 6) % 3
    qa, qb = ca, cb
    for m in range(3):
        if m != i:
            bm = _axis(Rt, A, m)
            qa = _axpy(-_sign(_dot(best_n, bm)) * ha[m], bm, qa)
        if m != jj:
            bm = _axis(Rt, B, m)
            qb = _axpy(_sign(_dot(best_n, bm)) * hb[m], bm, qb)
    wa, wb = _line_line(qa, _axis(Rt, A, i), qb, _axis(Rt, B, jj))
    return best, best_n, wa, wb, kind


# ------------------------------------------------------- narrow-phase results (columns O_*)
@njit(cache=True, nogil=True)
def _put_pair(out, r, d, n, wa, wb):
    out[r, O_D] = d
    for k in range(3):
        out[r, O_N + k] = n[k]
        out[r, O_WA + k] = wa[k]
        out[r, O_WB + k] = wb[k]


@njit(cache=True, nogil=True)
def _put_dir(out, r, side, j, t, kappa):
    """Free direction ``j`` (0, 1) of side ``side`` (0: a, 1: b): a material direction of that side's body."""
    slot = 2 * side + j
    for k in range(3):
        out[r, O_DIR + 3 * slot + k] = t[k]
    out[r, O_KAPPA + slot] = kappa


@njit(cache=True, nogil=True)
def _put_segment(out, r, side, u, sig):
    """The segment parameter of ``side`` is free (direction u) when σ is inside (−1, 1) and u ≠ 0."""
    if abs(sig) < 1.0 and _dot(u, u) > 0.0:
        _put_dir(out, r, side, 0, u, 0.0)
        out[r, O_NFREE + side] = 1.0
    else:
        out[r, O_NFREE + side] = 0.0


@njit(cache=True, nogil=True)
def _put_box_point(out, r, side, Rt, bx, x, h):
    """The box axes along which the box's closest point is free (``|x_k| < h_k``: a face gives two, an edge
    one, a vertex none; ``x``: the other side's closest point in box coordinates)."""
    cnt = 0
    for k in range(3):
        if abs(x[k]) < h[k] and cnt < 2:
            _put_dir(out, r, side, cnt, _axis(Rt, bx, k), 0.0)
            cnt += 1
    out[r, O_NFREE + side] = cnt


@njit(cache=True, nogil=True)
def _put_face(out, r, side, Rt, bx, k):
    """Box ``bx``'s face normal to axis k: free along the other two axes."""
    _put_dir(out, r, side, 0, _axis(Rt, bx, (k + 1) % 3), 0.0)
    _put_dir(out, r, side, 1, _axis(Rt, bx, (k + 2) % 3), 0.0)
    out[r, O_NFREE + side] = 2.0


# ---------------------------------------------------------------- narrow phase per method
@njit(cache=True, nogil=True)
def _segments_pair(p, I, K, CU, prev, out, r):
    """Sphere/capsule pair: closest points of the core segments (Ericson 5.1.9); ``S_FALLBACK`` when the
    cores meet (the normal from :func:`contact_normal`, the distance stays exact, no second-order term)."""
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
    delta = _sub(pa, pb)
    norm = _norm(delta)
    if norm > _CONTACT:
        n = _scale(1.0 / norm, delta)
        status = S_OK
        _put_segment(out, r, _A_SIDE, ua, sig)
        _put_segment(out, r, _B_SIDE, ub, tau)
    else:
        n = contact_normal(p, I, CU, prev)
        status = S_FALLBACK
        out[r, O_NFREE] = -1.0
        out[r, O_NFREE + 1] = -1.0
    _put_pair(out, r, norm - K[p, K_RHO_SUM], n, _sub(pa, _scale(K[p, K_RHO_A], n)), _axpy(K[p, K_RHO_B], n, pb))
    return status


@njit(cache=True, nogil=True)
def _segment_box_pair(p, I, K, CU, Rt, out, r, work):
    """Sphere/capsule–box pair: :func:`_segment_box`, or :func:`_segment_box_sat` when the core meets the box."""
    s, bx = I[p, I_SEG], I[p, I_BOX]
    c, u = _vec(CU, s, 0), _vec(CU, s, 1)
    h = _row(K, p, K_BOX_H)
    rho = K[p, K_SEG_RHO]
    seg_side = 0 if s == I[p, I_A] else 1
    ps, pb, sig, x = _segment_box(c, u, _vec(CU, bx, 0), Rt, bx, h, work)
    delta = _sub(ps, pb)
    norm = _norm(delta)
    if norm > _CONTACT:
        n = _scale(1.0 / norm, delta)
        sd = norm
        _put_segment(out, r, seg_side, u, sig)
        _put_box_point(out, r, 1 - seg_side, Rt, bx, x, h)
    else:
        sd, n, ps, pb, kind = _segment_box_sat(c, u, _vec(CU, bx, 0), Rt, bx, h)
        if kind < 3:
            out[r, O_NFREE + seg_side] = 0.0
            _put_face(out, r, 1 - seg_side, Rt, bx, kind)
        else:
            _put_dir(out, r, seg_side, 0, u, 0.0)
            out[r, O_NFREE + seg_side] = 1.0
            _put_dir(out, r, 1 - seg_side, 0, _axis(Rt, bx, kind - 3), 0.0)
            out[r, O_NFREE + 1 - seg_side] = 1.0
    w_s = _sub(ps, _scale(rho, n))
    if seg_side == 0:
        _put_pair(out, r, sd - rho, n, w_s, pb)
    else:  # the segment side is body b: n from b to a
        _put_pair(out, r, sd - rho, _scale(-1.0, n), pb, w_s)
    return S_OK


@njit(**_INLINE)
def _box_edge(e):
    """Edge ``e`` (0–11) of a box: ``(k, j1, j2, s1, s2)``, it runs along axis ``k = e // 4``, offset by
    ``s1 h_{j1}`` and ``s2 h_{j2}`` on the next two axes (signs ``(−,−), (−,+), (+,−), (+,+)`` for ``e % 4``)."""
    k = e // 4
    return k, (k + 1) % 3, (k + 2) % 3, -1.0 if e % 4 < 2 else 1.0, -1.0 if e % 2 == 0 else 1.0


@njit(**_INLINE)
def _box_along(n, centre, Rt, bx, h):
    """Box ``bx`` (centre, half extents h) on the unit direction n: ``(n·centre, (n·a_0, n·a_1, n·a_2), max n·y)``
    with a_k its axes and the max over the box (m)."""
    na = (_dot(n, _axis(Rt, bx, 0)), _dot(n, _axis(Rt, bx, 1)), _dot(n, _axis(Rt, bx, 2)))
    nc = _dot(n, centre)
    return nc, na, nc + h[0] * abs(na[0]) + h[1] * abs(na[1]) + h[2] * abs(na[2])


@njit(**_INLINE)
def _edge_along(nc, na, h, e):
    """Edge ``e`` of the box of :func:`_box_along` on the same direction: ``(n·(edge centre), half its extent)``
    (m); the edge spans ``mid ± half``."""
    ax, j1, j2, s1, s2 = _box_edge(e)
    return nc + s1 * h[j1] * na[j1] + s2 * h[j2] * na[j2], h[ax] * abs(na[ax])


@njit(cache=True, nogil=True)
def _box_edge_to_box(A, B, side, e, ha, hb, CU, Rt, work):
    """Edge ``e`` (0–11) of box X = (A, B)[side] against the other box Y: :func:`_segment_box`'s closest points
    (on the edge, on Y), the edge parameter and Y's local point. Edge ``e`` runs along X's axis ``e // 4``,
    offset by ∓ the half extents on the next two axes (signs ``(−,−), (−,+), (+,−), (+,+)`` for ``e % 4``)."""
    X, Y = (A, B) if side == 0 else (B, A)
    hx, hy = (ha, hb) if side == 0 else (hb, ha)
    k, j1, j2, s1, s2 = _box_edge(e)
    u = _scale(hx[k], _axis(Rt, X, k))
    ce = _axpy(s2 * hx[j2], _axis(Rt, X, j2), _axpy(s1 * hx[j1], _axis(Rt, X, j1), _vec(CU, X, 0)))
    return _segment_box(ce, u, _vec(CU, Y, 0), Rt, Y, hy, work)


@njit(cache=True, nogil=True)
def _box_box_pair(p, I, K, CU, Rt, out, r, work):
    """Box–box pair: the smallest of the 24 edge–box distances (12 edges of each box against the other:
    the closest points of two separated boxes are a vertex or an edge point of one of them), or
    :func:`_box_box_sat` when they overlap."""
    A, B = I[p, I_A], I[p, I_B]
    ha, hb = _row(K, p, K_BOX_HA), _row(K, p, K_BOX_H)
    best = np.inf
    best_side, best_k, best_sig = 0, 0, 0.0
    best_x = (0.0, 0.0, 0.0)
    best_p = best_q = (0.0, 0.0, 0.0)
    for side in range(2):
        for e in range(12):
            pe, qe, sig, x = _box_edge_to_box(A, B, side, e, ha, hb, CU, Rt, work)
            dist = _norm(_sub(pe, qe))
            if dist < best:
                best, best_side, best_k, best_sig, best_x, best_p, best_q = dist, side, e // 4, sig, x, pe, qe
    if best > _CONTACT:
        X, Y = (A, B) if best_side == 0 else (B, A)
        if abs(best_sig) < 1.0:
            _put_dir(out, r, best_side, 0, _axis(Rt, X, best_k), 0.0)
            out[r, O_NFREE + best_side] = 1.0
        else:
            out[r, O_NFREE + best_side] = 0.0
        _put_box_point(out, r, 1 - best_side, Rt, Y, best_x, hb if best_side == 0 else ha)
        if best_side == 0:
            _put_pair(out, r, best, _scale(1.0 / best, _sub(best_p, best_q)), best_p, best_q)
        else:
            _put_pair(out, r, best, _scale(1.0 / best, _sub(best_q, best_p)), best_q, best_p)
        return S_OK
    sd, n, wa, wb, kind = _box_box_sat(A, B, Rt, ha, hb, _vec(CU, A, 0), _vec(CU, B, 0))
    if kind < 3:
        _put_face(out, r, _A_SIDE, Rt, A, kind)
        out[r, O_NFREE + 1] = 0.0
    elif kind < 6:
        out[r, O_NFREE] = 0.0
        _put_face(out, r, _B_SIDE, Rt, B, kind - 3)
    else:
        _put_dir(out, r, 0, 0, _axis(Rt, A, (kind - 6) // 3), 0.0)
        _put_dir(out, r, 1, 0, _axis(Rt, B, (kind - 6) % 3), 0.0)
        out[r, O_NFREE] = 1.0
        out[r, O_NFREE + 1] = 1.0
    _put_pair(out, r, sd, n, wa, wb)
    return S_OK


@njit(cache=True, nogil=True)
def _narrow_pair(p, I, K, CU, Rt, prev, out, r, work):
    """Closed-form narrow phase of pair ``p``: writes ``(d, n, w_a, w_b)`` and the closest features to
    ``out[r]`` (``N_OUT`` columns) and returns the pair's status (``work``: scratch, ≥ 18).

    Exact for core–core pairs (also in penetration until the cores meet: then ``S_FALLBACK``),
    core–box and box–box pairs (penetration depth by the separating axis theorem).
    """
    method = I[p, I_METHOD]
    if method == M_SEGMENTS:
        return _segments_pair(p, I, K, CU, prev, out, r)
    if method == M_BOX:
        return _segment_box_pair(p, I, K, CU, Rt, out, r, work)
    return _box_box_pair(p, I, K, CU, Rt, out, r, work)


@njit(cache=True, nogil=True)
def narrow_phase(idx, I, K, CU, Rt, prev):
    """Closed-form narrow phase of the pairs ``idx``: ``(out, status)`` in ``idx`` order.

    ``out`` (m, ``N_OUT``): ``d`` (m), unit normal ``n`` from b to a, witness points ``w_a``, ``w_b``
    (world, m) and the closest features (columns ``O_*``).
    """
    m = idx.shape[0]
    out = np.zeros((m, N_OUT))
    status = np.zeros(m, dtype=np.int8)
    work = np.empty(18)
    for r in range(m):
        status[r] = _narrow_pair(idx[r], I, K, CU, Rt, prev, out, r, work)
    return out, status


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


# ---------------------------------------------------------------- the other witnesses of a pair
@njit(cache=True, nogil=True)
def _closest_segments(ca, ua, cb, ub):
    """``(σ, τ, p_a, p_b)``: closest points of the segments ``ca + σ ua`` and ``cb + τ ub`` (σ, τ ∈ [−1, 1];
    Ericson 5.1.9, as in :func:`_segments_pair`; a zero half axis is a point)."""
    r = _sub(ca, cb)
    a, e, b = _dot(ua, ua), _dot(ub, ub), _dot(ua, ub)
    c, f = _dot(ua, r), _dot(ub, r)
    sig = _clamp1((b * f - c * e) / max(a * e - b * b, _TINY))
    tau = _clamp1((b * sig + f) / max(e, _TINY))
    sig = _clamp1((b * tau - c) / max(a, _TINY))
    return sig, tau, _axpy(sig, ua, ca), _axpy(tau, ub, cb)


@njit(cache=True, nogil=True)
def _is_new(buf, k, k0, main, r):
    """True if the witness points of ``buf[k]`` differ (by more than 1e-7 m) from the pair's closest points
    ``main[r]`` and from the witnesses ``buf[k0:k]`` already kept for the pair."""
    wa, wb = _row(buf, k, O_WA), _row(buf, k, O_WB)
    if _norm(_sub(wa, _row(main, r, O_WA))) + _norm(_sub(wb, _row(main, r, O_WB))) < 1e-7:
        return False
    for j in range(k0, k):
        if _norm(_sub(wa, _row(buf, j, O_WA))) + _norm(_sub(wb, _row(buf, j, O_WB))) < 1e-7:
            return False
    return True


@njit(cache=True, nogil=True)
def _put_oriented(buf, k, dist, n, ps, pb, rho, seg_side):
    """A segment–box result ``n`` (from the box to the segment), the core point ``ps`` and box point ``pb``,
    written with the pair's orientation (n from body b to body a)."""
    w_s = _sub(ps, _scale(rho, n))
    if seg_side == 0:
        _put_pair(buf, k, dist, n, w_s, pb)
    else:
        _put_pair(buf, k, dist, _scale(-1.0, n), pb, w_s)


@njit(cache=True, nogil=True)
def _segment_box_witnesses(p, I, K, CU, Rt, main, r, limit, buf, k, work):
    """Sphere/capsule–box pair: the segment's two ends against the box and the segment against the 12 edges."""
    s, bx = I[p, I_SEG], I[p, I_BOX]
    c, u, bc = _vec(CU, s, 0), _vec(CU, s, 1), _vec(CU, bx, 0)
    h = _row(K, p, K_BOX_H)
    rho = K[p, K_SEG_RHO]
    seg_side = 0 if s == I[p, I_A] else 1
    k0 = k
    zero = (0.0, 0.0, 0.0)
    if _dot(u, u) == 0.0:
        return k  # a point's distance to a convex set is C¹: no kinks, no other witnesses
    # A sub-distance is at least its features' separation along the pair's normal n (box → segment): the least
    # n·x over the segment's part minus the largest n·y over the box's part. A feature whose separation minus ρ
    # reaches the limit (plus far more than the rounding of either side) cannot give a row: it is not computed.
    n = _row(main, r, O_N) if seg_side == 0 else _scale(-1.0, _row(main, r, O_N))
    n_bc, nb, box_top = _box_along(n, bc, Rt, bx, h)
    cut = limit + rho + _PRUNE_MARGIN
    n_c, n_u = _dot(n, c), _dot(n, u)
    for end in (-1.0, 1.0):
        if n_c + end * n_u - box_top >= cut:
            continue
        ps, pb, _, x = _segment_box(_axpy(end, u, c), zero, bc, Rt, bx, h, work)
        gap = _norm(_sub(ps, pb))
        if gap > _CONTACT and gap - rho < limit:
            _put_oriented(buf, k, gap - rho, _scale(1.0 / gap, _sub(ps, pb)), ps, pb, rho, seg_side)
            buf[k, O_NFREE + seg_side] = 0.0
            _put_box_point(buf, k, 1 - seg_side, Rt, bx, x, h)
            if _is_new(buf, k, k0, main, r):
                k += 1
    for e in range(12):
        mid, half = _edge_along(n_bc, nb, h, e)
        if n_c - abs(n_u) - (mid + half) >= cut:
            continue
        ax, j1, j2, s1, s2 = _box_edge(e)
        ce = _axpy(s2 * h[j2], _axis(Rt, bx, j2), _axpy(s1 * h[j1], _axis(Rt, bx, j1), bc))
        sig, tau, ps, pe = _closest_segments(c, u, ce, _scale(h[ax], _axis(Rt, bx, ax)))
        gap = _norm(_sub(ps, pe))
        if gap > _CONTACT and gap - rho < limit:
            _put_oriented(buf, k, gap - rho, _scale(1.0 / gap, _sub(ps, pe)), ps, pe, rho, seg_side)
            _put_segment(buf, k, seg_side, u, sig)
            _put_segment(buf, k, 1 - seg_side, _axis(Rt, bx, ax), tau)
            if _is_new(buf, k, k0, main, r):
                k += 1
    return k


@njit(cache=True, nogil=True)
def _box_box_witnesses(p, I, K, CU, Rt, main, r, limit, buf, k, work):
    """Box–box pair: each of the 24 edge–box distances (the edges of each box against the other box)."""
    A, B = I[p, I_A], I[p, I_B]
    ha, hb = _row(K, p, K_BOX_HA), _row(K, p, K_BOX_H)
    k0 = k
    cut = limit + _PRUNE_MARGIN  # as in _segment_box_witnesses: a bound along the normal skips far edges
    for side in range(2):
        X, Y = (A, B) if side == 0 else (B, A)
        hx, hy = (ha, hb) if side == 0 else (hb, ha)
        n = _row(main, r, O_N) if side == 0 else _scale(-1.0, _row(main, r, O_N))  # Y → X
        n_cx, nx, _ = _box_along(n, _vec(CU, X, 0), Rt, X, hx)
        top_y = _box_along(n, _vec(CU, Y, 0), Rt, Y, hy)[2]
        for e in range(12):
            mid, half = _edge_along(n_cx, nx, hx, e)
            if mid - half - top_y >= cut:
                continue
            pe, qe, sig, x = _box_edge_to_box(A, B, side, e, ha, hb, CU, Rt, work)
            gap = _norm(_sub(pe, qe))
            if gap > _CONTACT and gap < limit:
                _put_oriented(buf, k, gap, _scale(1.0 / gap, _sub(pe, qe)), pe, qe, 0.0, side)
                _put_segment(buf, k, side, _axis(Rt, X, e // 4), sig)
                _put_box_point(buf, k, 1 - side, Rt, Y, x, hy)
                if _is_new(buf, k, k0, main, r):
                    k += 1
    return k


@njit(cache=True, nogil=True)
def _segments_witnesses(p, I, K, CU, main, r, limit, buf, k):
    """Sphere/capsule pair: each end of each core segment against the other core."""
    a, b = I[p, I_A], I[p, I_B]
    if _dot(_vec(CU, a, 1), _vec(CU, a, 1)) == 0.0 or _dot(_vec(CU, b, 1), _vec(CU, b, 1)) == 0.0:
        return k  # a point's distance to a convex set is C¹: no kinks, no other witnesses
    rho_a, rho_b, rho = K[p, K_RHO_A], K[p, K_RHO_B], K[p, K_RHO_SUM]
    k0 = k
    for side in range(2):
        X, Y = (a, b) if side == 0 else (b, a)
        cx, ux, cy, uy = _vec(CU, X, 0), _vec(CU, X, 1), _vec(CU, Y, 0), _vec(CU, Y, 1)
        for end in (-1.0, 1.0):
            P = _axpy(end, ux, cx)
            tau = _clamp1(_dot(uy, _sub(P, cy)) / max(_dot(uy, uy), _TINY))
            q = _axpy(tau, uy, cy)
            pa, pb = (P, q) if side == 0 else (q, P)
            delta = _sub(pa, pb)
            gap = _norm(delta)
            if gap > _CONTACT and gap - rho < limit:
                n = _scale(1.0 / gap, delta)
                _put_pair(buf, k, gap - rho, n, _sub(pa, _scale(rho_a, n)), _axpy(rho_b, n, pb))
                buf[k, O_NFREE + side] = 0.0
                _put_segment(buf, k, 1 - side, uy, tau)
                if _is_new(buf, k, k0, main, r):
                    k += 1
    return k


@njit(cache=True, nogil=True)
def _witnesses(p, I, K, CU, Rt, main, r, limit, buf, k, work):
    """The other local witnesses of pair ``p`` closer than ``limit`` (m), appended to ``buf`` from row ``k``;
    returns the next free row.

    The distance of a pair is the smallest of a few *sub-distances*, each the distance between
    two sub-shapes (points and segments of the cores, the boxes' edges) and so never below it:
    for sphere/capsule pairs the core segment against the other core and each end against it;
    for sphere/capsule–box pairs the segment against the box, each end against the box, and the
    segment against each edge; for box–box pairs each edge of each box against the other box.
    Where the closest points jump (a segment turning through parallel to a face or an edge,
    the closest edge of a box switching) d has a kink: ḋ drops at once, and a row on d alone
    meets the new branch too late. Each sub-distance that comes within ``limit`` gets its own row
    (exact, with its own closest features); a barrier on every branch keeps their minimum, d,
    safe through the kinks. Witnesses that coincide with the closest points are left out, and
    a sphere (a point core) has none: the distance of a point to a convex set is C¹ (its
    gradient, the unit normal, is continuous), so it has no kinks.
    """
    method = I[p, I_METHOD]
    if method == M_SEGMENTS:
        return _segments_witnesses(p, I, K, CU, main, r, limit, buf, k)
    if method == M_BOX:
        return _segment_box_witnesses(p, I, K, CU, Rt, main, r, limit, buf, k, work)
    if method == M_BOXES:
        return _box_box_witnesses(p, I, K, CU, Rt, main, r, limit, buf, k, work)
    return k


# ---------------------------------------------------------------- rows
@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def second_order(delta, n, dd, out, m, om_a, om_b, work):
    """The part of d̈ that the drift of the fixed closest points misses (m/s²): ``c = |Δ̇⊥|²/δ − gᵀ H⁻¹ g``.

    Envelope theorem. Near the current closest points, the (signed) core distance is
    ``δ(t) = f(x*(t), t)`` with ``f(x, t) = ±|Δ(x, t)|``, ``Δ = p_a(x_a, t) − p_b(x_b, t)`` the vector
    between a point of core a and a point of core b, and ``x`` the free parameters of the two
    closest features: along a segment's axis (direction u: σ, dimensionless; a segment's end
    has none), along a box's face (two axes, m), edge (one) or vertex (none). Each free
    parameter moves its point along a material direction ``t`` of its body (``∂Δ/∂x = ±t``; the
    pair's features are in ``out[m]``, columns ``O_NFREE``, ``O_DIR``, ``O_KAPPA``). Stationarity
    ``f_x = 0`` gives ``ẋ* = −f_xx⁻¹ f_xt`` and::

        δ̈ = f_tt − f_txᵀ f_xx⁻¹ f_xt
        f_tt = nᵀΔ_tt + |Δ̇⊥|²/δ,   Δ_tt: material accelerations (the rows' drift terms)
        g = f_xt = n·Δ_xt + Δ̇⊥·Δ_x/δ,   Δ_xt = ±ω × t                       (ω: that side's body)
        H = f_xx = Δ_x⊥ᵀ Δ_x⊥/δ + κ                                         (κ = nᵀΔ_xx, curvature)

    with ``Δ̇`` the relative velocity of the closest points as material points (``dd``),
    ``⊥`` the part normal to n and ``δ`` the core distance (``d`` plus the swept-sphere radii;
    signed: for overlapping boxes the same formula holds with δ < 0 at the saddle point of the
    separating axis theorem). The normal's rotation ``|Δ̇⊥|²/δ`` is ≥ 0, the sliding ``gᵀH⁻¹g``
    ≥ 0 for separated shapes. Computed as ``(|Δ̇⊥|² − g'ᵀ H'⁻¹ g')/δ`` with ``g' = δ g``,
    ``H' = δ H`` (a Cholesky solve of ≤ 4 × 4, regularized by 1e-9 of its diagonal: a singular
    ``H`` — parallel free features, where d has a kink — gives a large negative value, on the
    safe side). No free parameters left (a vertex or a sphere against a vertex or a sphere):
    ``c = |Δ̇⊥|²/δ``. ``out[m, O_NFREE] < 0``: no second-order term (sphere/capsule cores meeting).
    ``om_a``, ``om_b``: the bodies' angular velocities (rad/s); ``work``: scratch (≥ 40).
    """
    na = int(out[m, O_NFREE])
    nb = int(out[m, O_NFREE + 1])
    if na < 0 or nb < 0:
        return 0.0
    if abs(delta) < 1e-9:
        delta = 1e-9 if delta >= 0.0 else -1e-9
    ndd = _dot(n, dd)
    ddp = _sub(dd, _scale(ndd, n))  # Δ̇⊥
    num = _dot(ddp, ddp)
    k = 0
    for side in range(2):
        cnt = na if side == 0 else nb
        sgn = 1.0 if side == 0 else -1.0
        om = om_a if side == 0 else om_b
        for j in range(cnt):
            slot = 2 * side + j
            t = _row(out, m, O_DIR + 3 * slot)
            x = _scale(sgn, t)
            xp = _sub(x, _scale(_dot(n, x), n))  # Δ_x⊥
            for c in range(3):
                work[3 * k + c] = xp[c]
            work[12 + k] = delta * _dot(n, _scale(sgn, _cross(om, t))) + _dot(ddp, xp)  # g' = δ g
            work[16 + k] = delta * out[m, O_KAPPA + slot]
            k += 1
    if k == 0:
        return num / delta
    # H' (k × k, lower triangle in work[20 + 4 i + j]) and its Cholesky factor in place.
    for i in range(k):
        xi = (work[3 * i], work[3 * i + 1], work[3 * i + 2])
        for j in range(i + 1):
            hij = xi[0] * work[3 * j] + xi[1] * work[3 * j + 1] + xi[2] * work[3 * j + 2]
            if i == j:
                hij = (hij + work[16 + i]) * (1.0 + 1e-9) + 1e-30
            work[20 + 4 * i + j] = hij
    for j in range(k):
        piv = work[20 + 5 * j]
        for l in range(j):
            piv -= work[20 + 4 * j + l] ** 2
        piv = math.sqrt(max(piv, 1e-12 * work[20 + 5 * j] + 1e-30))
        work[20 + 5 * j] = piv
        for i in range(j + 1, k):
            acc = work[20 + 4 * i + j]
            for l in range(j):
                acc -= work[20 + 4 * i + l] * work[20 + 4 * j + l]
            work[20 + 4 * i + j] = acc / piv
    quad = 0.0
    for i in range(k):  # y = L⁻¹ g' (in work[36:40]), quad = |y|²
        acc = work[12 + i]
        for l in range(i):
            acc -= work[20 + 4 * i + l] * work[36 + l]
        y = acc / work[20 + 5 * i]
        work[36 + i] = y
        quad += y * y
    return (num - quad) / delta


@njit(cache=True, nogil=True)
def braking_deceleration(e, rate, kp, kd):
    """The deceleration d̈ (m/s²) that stops a pair at ``e = d − d_s`` (m) closing at ``ḋ = rate`` (m/s) exactly
    at ``d_s`` — where the damper row cannot; ``−inf`` where it can.

    The damper ``d̈ ≥ −k_d ḋ − k_p e`` keeps ``e ≥ 0`` only from approach speeds its comparison system
    ``ë + k_d ė + k_p e = 0`` stops in time: ``−ė < s e`` with ``s`` its fast root's magnitude
    ``(k_d + √(k_d² − 4k_p))/2`` (``√k_p`` when critically damped; an underdamped one, ``k_d < 2√k_p``,
    stops none). Faster than that, the row also asks for the constant deceleration ``ḋ²/(2e)``: with
    ``d̈ ≥ ḋ²/(2e)`` while closing, ``ḋ²/e`` never grows, so ``e`` reaches 0 at most with zero speed. Where
    no q̈ gives that deceleration the level's slack says so.
    """
    if rate < 0.0 and e > 0.0:
        disc = kd * kd - 4.0 * kp
        s = 0.5 * (kd + math.sqrt(disc)) if disc >= 0.0 else 0.0
        if -rate > s * e:
            return rate * rate / (2.0 * e)
    return -np.inf


@njit(cache=True, nogil=True)
def one_step_bound(e, rate, drift, dt):
    """The least ``u = C q̈`` (m/s²) that keeps ``e = d − d_s`` (m) from crossing 0 within one control period
    ``dt`` (s) of constant q̈, for a pair closing at ``ḋ = rate`` (m/s) with ``d̈ = u + drift``; a pair already
    inside (e < 0) may not go deeper.

    Over one period, to second order in δt (``drift``, ``J̇ v`` with the second-order terms, is the
    distance's curvature along v; its change with q̈ enters e⁺ at order δt³, see below), with
    ``a = max(e, 0) + δt ḋ``:

    * constant q̈ integrated exactly (a zero-order hold: a simulator, a robot):
      ``e⁺ = e + δt ḋ + ½δt² (u + drift)``, so ``u ≥ −2a/δt² − min(drift, 0)``;
    * semi-implicit Euler (:func:`taskstack.simulation.integrate`, ``q⁺ = q + δt (v + δt q̈)``):
      ``e⁺ = e + δt ḋ + δt² u + ½δt² drift``, so ``u ≥ −a/δt² − min(drift, 0)/2``.

    The curvature is taken along v, but the period moves the joints at ``v + θ δt q̈``. A controller using its
    period's authority has ``δt q̈`` of the order of v, so the curvature the step meets can differ from
    ``drift`` by as much as ``drift`` itself. A curvature that bends the pair apart (``drift > 0``) therefore
    gets no credit; one that bends it together is kept. On 600 random states next to a sphere (Panda, UR5;
    δt 0.01–0.1 s, 1.5 rad/s, 0.02 rad from q̈ per step) the worst crossing is then 0.02 mm; with the
    credit it is 6 mm, and 17 mm without this bound.

    Returns the larger of the two bounds, so ``e⁺ ≥ min(e, 0)`` under either integrator. The
    continuous-time damper and braking bounds do not see δt. With ``k_d δt > 1`` (δt > 0.05 s at the
    default k_p = 100) the damper alone lets a receding pair be pulled back through d_s within one step.
    """
    a = max(e, 0.0) + dt * rate
    bend = min(drift, 0.0)  # no credit for curvature that bends the pair apart (see above)
    hold = -2.0 * a / (dt * dt) - bend
    euler = -a / (dt * dt) - 0.5 * bend
    return hold if hold > euler else euler


@njit(cache=True, nogil=True)
def rows(ids, out, I, K, CU, J, dJ, v, masks, obs, safety, kp, kd, dt, second):
    """Rows, lower bounds and ḋ of the pairs ``ids`` with narrow-phase results ``out`` (M, ``N_OUT``).

    Returns ``(C, R)``: ``C = nᵀ(J_{w_a} − J_{w_b})`` (M, nv) in m/rad and the rows of ``R`` (4, M):
    ``d`` (m), ``lower`` (m/s², for ``C q̈ ≥ lower``), ``ḋ`` (m/s) and ``upper = +inf``. ``J``, ``dJ``: ᴬJ and ᴬJ̇ (6, nv); ``v``
    (nv,) rad/s; ``safety`` d_s (m), ``kp`` (1/s²), ``kd`` (1/s); ``dt`` the control period (s) of
    :func:`one_step_bound`, 0 for none; ``second``: add the second-order term of :func:`second_order`.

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
    work = np.empty(40)
    for m in range(M):
        p = ids[m]
        d = out[m, O_D]
        nm = _row(out, m, O_N)
        ta, tb = I[p, I_SLOT_A], I[p, I_SLOT_B]
        # Drift points: the core points p_a = w_a + ρ_a n, p_b = w_b − ρ_b n of swept-sphere shapes (the
        # witness points themselves for boxes and cylinders). A surface point's own centripetal
        # acceleration along n (ρ|ω × n|²) is no change of d.
        Pa = _axpy(K[p, K_DRIFT_A], nm, _row(out, m, O_WA))
        Pb = _sub(_row(out, m, O_WB), _scale(K[p, K_DRIFT_B], nm))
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
        om_a = _row(T, ta, 3)
        if o >= 0:  # body b is an obstacle: ẇ = ȯ + ω × (w − o), ẅ = ö + ω̇ × (w − o) + ω × (ω × (w − o))
            rel = _sub(Pb, _row(obs, o, 0))
            om_b = _row(obs, o, 6)
            wxr = _cross(om_b, rel)
            pdot_b = _add(_row(obs, o, 3), wxr)
            rate -= _dot(nm, pdot_b)
            drift -= _dot(nm, _add(_add(_row(obs, o, 9), _cross(_row(obs, o, 12), rel)), _cross(om_b, wxr)))
        else:
            om_b = _row(T, tb, 3)
            pdot_b = _add(_cross(om_b, Pb), _row(T, tb, 0))  # ṗ = v_s + ω × p
        if second:
            dd = _sub(_add(_cross(om_a, Pa), _row(T, ta, 0)), pdot_b)  # Δ̇
            drift += second_order(d + K[p, K_DRIFT_A] + K[p, K_DRIFT_B], nm, dd, out, m, om_a, om_b, work)
        R[0, m] = d
        lower = -kp * (d - safety) - drift - kd * rate  # the damper
        brake = braking_deceleration(d - safety, rate, kp, kd) - drift  # closing too fast for it
        if brake > lower:
            lower = brake
        if dt > 0.0:  # a discrete-time controller: no crossing within its period
            step = one_step_bound(d - safety, rate, drift, dt)
            if step > lower:
                lower = step
        R[1, m] = lower
        R[2, m] = rate
        R[3, m] = np.inf
    return C, R


# ---------------------------------------------------------------- one evaluation
#: Most witnesses one pair can add (box–box: 24 edge–box distances).
MAX_WITNESSES = 24


@njit(cache=True, nogil=True)
def evaluate(H, core_local, Rt_local, robot_joint, CU, Rt, I, K, broad_sq, prev,
             J, dJ, v, masks, obs, influence, safety, kp, kd, dt, second, gap, dsq, narrow, status):
    """One evaluation of the term: world cores, broad phase, closed-form narrow phase, witnesses, rows.

    Writes the robot bodies' world cores and rotations into ``CU`` and ``Rt`` (from the joint
    placements ``H``, each robot body's joint ``robot_joint`` (n_robot,), the cores ``core_local``
    (n_robot, 4, 2: homogeneous centre and half axis in the joint frame) and the shape rotations ``Rt_local`` (joint → shape)), every pair's
    squared core-centre distance into ``dsq`` (P,), and for the broad-phase candidates (pairs
    with ``dsq < broad_sq``) the narrow phase into ``narrow`` (P, ``N_OUT``) and the status into
    ``status`` (P,), candidate by candidate; the candidates' normals become the contact memory
    ``prev`` of the next evaluation (:func:`remember_normals`, kept when there is no candidate).

    Returns ``(cand, ids, n_closest, C, R)``: the candidates, then the pair of every row: first
    the ``n_closest`` rows of the pairs' closest points (the candidates with ``d < influence``),
    then those of the other witnesses (:func:`_witnesses`) closer than ``min(d + gap,
    influence)`` (m); ``C`` and ``R`` as :func:`rows` gives them.
    """
    for i in range(robot_joint.shape[0]):
        k = robot_joint[i]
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
    n_rows = 0
    work = np.empty(18)
    for r in range(m):
        status[r] = _narrow_pair(cand[r], I, K, CU, Rt, prev, narrow, r, work)
        if narrow[r, O_D] < influence:
            n_rows += 1
    cand = cand[:m].copy()
    if m:
        remember_normals(prev, cand, narrow[:, O_N:O_N + 3])
    # The pairs' closest points first, then the other witnesses.
    n_max = n_rows * (1 + MAX_WITNESSES) if gap > 0.0 else n_rows
    sel = np.empty((n_max, N_OUT))
    ids = np.empty(n_max, dtype=np.intp)
    k = np.int64(0)  # not a literal 0 (numba would type _witnesses for Literal[int](0) as well)
    for r in range(m):
        if narrow[r, O_D] < influence:
            ids[k] = cand[r]
            for j in range(N_OUT):
                sel[k, j] = narrow[r, j]
            k += 1
    n_closest = k
    if gap > 0.0:
        for r in range(m):
            if narrow[r, O_D] < influence and status[r] == S_OK:
                k_next = _witnesses(cand[r], I, K, CU, Rt, narrow, r, min(narrow[r, O_D] + gap, influence),
                                    sel, k, work)
                for j in range(k, k_next):
                    ids[j] = cand[r]
                k = k_next
    C, R = rows(ids[:k], sel[:k], I, K, CU, J, dJ, v, masks, obs, safety, kp, kd, dt, second)
    return cand, ids[:k].copy(), n_closest, C, R
