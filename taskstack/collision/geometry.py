"""Distance queries between primitive shapes: python-fcl, and the closed form on shape cores.

Two ways to get the distance ``d`` (m), the witness points ``w_a``, ``w_b``
(world, m) and the unit normal ``n`` (pointing from b to a) of a pair:

* **python-fcl** (:func:`fcl_distance`) for any pair of primitives. For
  separated shapes fcl 0.7 computes sphere–sphere, sphere–capsule (in that
  order), capsule–capsule and sphere–box/cylinder with dedicated exact
  algorithms; every other pair, the *swapped* orders and every *signed*
  (penetration) query go through GJK/EPA (libccd), whose tolerance leaves
  errors up to ~1e-4 m in ``d`` and ~1e-3 m in the witness points. Pairs are
  therefore passed to fcl in the order sphere < capsule < box < cylinder, and
  the signed query is only made for overlapping shapes (:func:`fcl_query`).
* **closed form on cores** (:func:`segment_closest_points`,
  :func:`segment_box_closest_points`), exact for sphere/capsule pairs and for
  sphere/capsule–box pairs. With core segments ``c ± u`` and radii ``ρ`` (a
  box takes part as itself, ``ρ = 0``), the closest points ``p_a``, ``p_b``
  give ``d = ‖p_a − p_b‖ − ρ_a − ρ_b``, ``n = (p_a − p_b)/‖p_a − p_b‖``,
  ``w_a = p_a − ρ_a n``, ``w_b = p_b + ρ_b n``; for sphere/capsule pairs also in
  penetration (d < 0) as long as the cores do not intersect. Vectorized over
  pairs (numpy); the collision term runs the same algorithms compiled, pair by
  pair, in :mod:`taskstack.collision._kernels` (the tests check that both agree).

Both conventions agree: ``w_a − w_b = d n`` (so ``n = (w_a − w_b)/d`` when ``d ≠ 0``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ._kernels import core_direction
from .shapes import Shape

#: Order in which pairs are handed to fcl (fcl's dedicated algorithms take the lower rank first).
FCL_RANK = {"sphere": 0, "capsule": 1, "box": 2, "cylinder": 3}
_TINY = 1e-300
_END = np.array([-1.0, 1.0, 1.0])


class Proximity(NamedTuple):
    """Distance query result of one pair.

    Attributes:
        distance: ``d`` (m); negative is the penetration depth.
        witness_a: ``w_a`` on shape a (world, m), shape (3,).
        witness_b: ``w_b`` on shape b (world, m), shape (3,).
        normal: unit ``n`` from b to a (world), shape (3,): moving a along ``n`` increases ``d``.
        fallback: True if ``n`` could not be read from the witness points (contact,
            penetration with coincident points) and came from the shapes' cores or centres.
    """

    distance: float
    witness_a: np.ndarray
    witness_b: np.ndarray
    normal: np.ndarray
    fallback: bool = False


_ONES3 = np.ones(3)


def segment_closest_points(ca: np.ndarray, ua: np.ndarray, cb: np.ndarray, ub: np.ndarray):
    """Closest points of segments ``ca + σ ua`` and ``cb + τ ub`` (σ, τ ∈ [−1, 1]), vectorized over rows (K, 3).

    A zero half axis is a point. For parallel segments one of the closest pairs is
    returned. With ``r = ca − cb``, ``a = ua·ua``, ``e = ub·ub``, ``b = ua·ub``,
    ``c = ua·r``, ``f = ub·r``: the unconstrained minimizer ``σ = (b f − c e)/(a e − b²)``
    is clamped, ``τ = clamp((b σ + f)/e)``, then ``σ = clamp((b τ − c)/a)``
    (Ericson, *Real-Time Collision Detection*, 5.1.9; the last step is a no-op
    when ``τ`` was not clamped).

    Returns:
        (p_a, p_b): the closest points, each (K, 3).
    """
    one = _ONES3
    r = ca - cb
    a = (ua * ua).dot(one)
    e = (ub * ub).dot(one)
    b = (ua * ub).dot(one)
    c = (ua * r).dot(one)
    f = (ub * r).dot(one)
    denom = a * e
    denom -= b * b
    np.maximum(denom, _TINY, out=denom)
    sig = b * f
    sig -= c * e
    sig /= denom
    np.maximum(sig, -1.0, out=sig)
    np.minimum(sig, 1.0, out=sig)
    tau = b * sig
    tau += f
    tau /= np.maximum(e, _TINY)
    np.maximum(tau, -1.0, out=tau)
    np.minimum(tau, 1.0, out=tau)
    sig = b * tau
    sig -= c
    sig /= np.maximum(a, _TINY)
    np.maximum(sig, -1.0, out=sig)
    np.minimum(sig, 1.0, out=sig)
    pa = ua * sig[:, None]
    pa += ca
    pb = ub * tau[:, None]
    pb += cb
    return pa, pb


def segment_box_closest_points(c: np.ndarray, u: np.ndarray, box_centre: np.ndarray, box_rot_t: np.ndarray,
                               half_extents: np.ndarray):
    """Closest points of segments ``c + σ u`` (σ ∈ [−1, 1]) and boxes, vectorized over rows (exact, no iteration).

    Args:
        c, u: Segment centres and half axes (K, 3), world.
        box_centre: Box centres (K, 3), world.
        box_rot_t: Transposed box rotations ``R_bᵀ`` (K, 3, 3) (world → box coordinates).
        half_extents: Box half side lengths ``h`` (K, 3).

    In box coordinates the segment is ``x(σ) = x₀ + σ e``; its squared distance
    to the box ``f(σ) = Σ_k (x_k − clamp(x_k, −h_k, h_k))²`` is convex and piecewise
    quadratic with breakpoints where ``x_k(σ) = ±h_k``. Its derivative
    ``f'(σ) = 2 Σ_k e_k (x_k − clamp(x_k))`` is continuous, non-decreasing and linear
    between breakpoints, so the minimizer is found exactly: the sign change of ``f'``
    over the sorted breakpoints, then linear interpolation. A segment that meets the
    box gives coincident points (distance 0; no penetration depth).

    Returns:
        (p, q): closest point on each segment and on each box (K, 3), world.
    """
    K = c.shape[0]
    rel = np.empty((K, 3, 2))
    np.subtract(c, box_centre, out=rel[:, :, 0])
    rel[:, :, 1] = u
    loc = np.matmul(box_rot_t, rel)  # (K, 3, 2): x0 and e in box coordinates
    x0 = loc[:, :, 0]
    e = loc[:, :, 1]
    h = half_extents
    # Breakpoints σ = (±h − x0)/e (with the endpoints ±1); e_k = 0 puts them far outside and they clip to ±1.
    inv = e + 1e-300
    np.divide(1.0, inv, out=inv)
    cand = np.empty((K, 3, 3))
    cand[:, 2] = _END
    np.subtract(h, x0, out=cand[:, 0])
    np.add(h, x0, out=cand[:, 1])
    cand[:, 1] *= -1.0
    cand[:, :2] *= inv[:, None, :]
    cand = cand.reshape(K, 9)
    np.maximum(cand, -1.0, out=cand)
    np.minimum(cand, 1.0, out=cand)
    cand.sort(axis=1)
    x = cand[:, :, None] * e[:, None, :]
    x += x0[:, None, :]  # (K, 9, 3)
    hb = h[:, None, :]
    excess = np.maximum(x - hb, 0.0)
    excess += np.minimum(x + hb, 0.0)
    fp = np.matmul(excess, e[:, :, None]).reshape(K, 9)  # f'/2 at the candidates, non-decreasing
    up = fp >= 0.0
    i = up.argmax(axis=1)  # first candidate with f' >= 0 (cases i = 0 are set below)
    np.maximum(i, 1, out=i)
    i += np.arange(0, 9 * K, 9)
    flat_c, flat_f = cand.reshape(-1), fp.reshape(-1)
    s_lo, f_lo = flat_c.take(i - 1), flat_f.take(i - 1)
    ds = flat_c.take(i) - s_lo
    span = flat_f.take(i) - f_lo
    pos = span > 0.0
    # f' is linear on [s_lo, s_hi]: its zero is s_lo − f_lo (s_hi − s_lo)/span.
    sig = ds * f_lo
    sig /= np.where(pos, span, 1.0)
    np.subtract(s_lo, sig, out=sig)
    sig[up[:, 0]] = -1.0  # f' >= 0 at σ = −1
    sig[~up[:, 8]] = 1.0  # f' < 0 everywhere
    xs = e * sig[:, None]
    xs += x0
    np.maximum(xs, -h, out=xs)
    np.minimum(xs, h, out=xs)
    p = u * sig[:, None]
    p += c
    q = np.matmul(xs[:, None, :], box_rot_t).reshape(K, 3)  # R_b x
    q += box_centre
    return p, q


def core_of(shape: Shape, pose: pin.SE3) -> tuple[np.ndarray, np.ndarray, float]:
    """Core centre, half axis (world, m) and core radius (m) of ``shape`` at world ``pose`` (shape placement included)."""
    return np.array(pose.translation), np.array(pose.rotation[:, 2]) * shape.half_length, shape.core_radius


def fallback_normal(ca, ua, cb, ub) -> np.ndarray:
    """A direction from b to a for shapes in contact: between the closest points of the cores, else the centres, else +z.

    (The compiled :func:`taskstack.collision._kernels.core_direction`, which the collision term uses too.)
    """
    return np.array(core_direction(_triple(ca), _triple(ua), _triple(cb), _triple(ub)))


def _triple(x) -> tuple[float, float, float]:
    return float(x[0]), float(x[1]), float(x[2])


def core_distance(shape_a: Shape, pose_a: pin.SE3, shape_b: Shape, pose_b: pin.SE3) -> Proximity:
    """Closed-form distance of sphere/capsule shapes to spheres, capsules or boxes at world poses.

    Exact while the cores do not meet the other shape (else ``fallback=True`` and, for
    boxes, ``d`` is not the penetration depth: use :func:`fcl_distance` then).

    Raises:
        ValueError: a pair that has no closed form here (cylinders, box–box).
    """
    if shape_a.kind == "box" and shape_b.exact_core:
        p = core_distance(shape_b, pose_b, shape_a, pose_a)
        return Proximity(p.distance, p.witness_b, p.witness_a, -p.normal, p.fallback)
    if not shape_a.exact_core or not (shape_b.exact_core or shape_b.kind == "box"):
        raise ValueError(f"no closed-form distance for {shape_a.kind} and {shape_b.kind}")
    ca, ua, ra = core_of(shape_a, pose_a)
    cb, ub, rb = core_of(shape_b, pose_b)
    if shape_b.kind == "box":
        rb = 0.0
        pa, pb = segment_box_closest_points(ca[None], ua[None], cb[None], np.array(pose_b.rotation).T[None],
                                            0.5 * np.asarray(shape_b.size)[None])
    else:
        pa, pb = segment_closest_points(ca[None], ua[None], cb[None], ub[None])
    delta = pa[0] - pb[0]
    norm = float(np.linalg.norm(delta))
    fallback = norm <= 1e-9
    n = fallback_normal(ca, ua, cb, ub) if fallback else delta / norm
    return Proximity(norm - ra - rb, pa[0] - ra * n, pb[0] + rb * n, n, fallback)


def fcl_transform(pose: pin.SE3):
    import fcl

    return fcl.Transform(np.array(pose.rotation), np.array(pose.translation))


_REQUESTS: dict[bool, object] = {}


def fcl_request(signed: bool = False):
    """The shared ``fcl.DistanceRequest`` with nearest points, unsigned (default) or signed.

    fcl 0.7 answers a *signed* request with GJK/EPA for every pair, even
    sphere–sphere (errors ~1e-5 m in ``d``, ~1e-3 m in the witness points); an
    unsigned request uses the dedicated exact algorithms but returns −1 for
    overlapping shapes. :func:`fcl_query` therefore asks unsigned first and
    signed only for overlapping shapes.
    """
    req = _REQUESTS.get(signed)
    if req is None:
        import fcl

        req = _REQUESTS[signed] = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=signed)
    return req


def fcl_query(obj_a, obj_b, result) -> tuple[float, np.ndarray, np.ndarray]:
    """python-fcl distance between two collision objects: (d, w_a, w_b), world frame; d < 0 in penetration.

    ``result`` is reused: python-fcl only overwrites a result whose ``min_distance``
    is larger than the new one, so it is reset before each call.
    """
    import fcl

    result.min_distance = 1e300
    d = fcl.distance(obj_a, obj_b, fcl_request(False), result)
    if d <= 0.0:  # overlapping: unsigned queries give -1, ask for the penetration depth
        result.min_distance = 1e300
        d = fcl.distance(obj_a, obj_b, fcl_request(True), result)
    return d, result.nearest_points[0], result.nearest_points[1]


def normal_from_witness(d: float, wa: np.ndarray, wb: np.ndarray, tol: float = 1e-6) -> np.ndarray | None:
    """``n = (w_a − w_b)/d`` normalized, or None at contact (``|d| ≤ tol``) or for coincident witness points."""
    if abs(d) <= tol:
        return None
    delta = np.asarray(wa) - np.asarray(wb)
    norm = float(np.linalg.norm(delta))
    if norm <= tol:
        return None
    return delta * (np.sign(d) / norm)


def fcl_distance(shape_a: Shape, pose_a: pin.SE3, shape_b: Shape, pose_b: pin.SE3, tol: float = 1e-6) -> Proximity:
    """Distance of two primitive shapes at world poses (shape placements included) with python-fcl.

    At contact or penetration with coincident witness points the normal falls
    back to :func:`fallback_normal` (``fallback=True``).
    """
    import fcl

    swap = FCL_RANK[shape_a.kind] > FCL_RANK[shape_b.kind]
    first, second = ((shape_b, pose_b), (shape_a, pose_a)) if swap else ((shape_a, pose_a), (shape_b, pose_b))
    oa = fcl.CollisionObject(first[0].fcl_geometry(), fcl_transform(first[1]))
    ob = fcl.CollisionObject(second[0].fcl_geometry(), fcl_transform(second[1]))
    d, w1, w2 = fcl_query(oa, ob, fcl.DistanceResult())
    wa, wb = (np.array(w2), np.array(w1)) if swap else (np.array(w1), np.array(w2))
    n = normal_from_witness(d, wa, wb, tol)
    fallback = n is None
    if fallback:
        ca, ua, _ = core_of(shape_a, pose_a)
        cb, ub, _ = core_of(shape_b, pose_b)
        n = fallback_normal(ca, ua, cb, ub)
    return Proximity(float(d), wa, wb, n, fallback)


def has_closed_form(shape_a: Shape, shape_b: Shape) -> bool:
    """True for sphere/capsule pairs and sphere/capsule–box pairs (handled by :func:`core_distance`)."""
    return (shape_a.exact_core and (shape_b.exact_core or shape_b.kind == "box")) or (
        shape_a.kind == "box" and shape_b.exact_core)


def shape_distance(shape_a: Shape, pose_a: pin.SE3, shape_b: Shape, pose_b: pin.SE3, method: str = "auto") -> Proximity:
    """Distance of two shapes at world poses (shape placements included).

    ``method="auto"``: closed form (:func:`core_distance`) where it exists and the
    shapes do not touch, else python-fcl; ``"fcl"``: always python-fcl;
    ``"core"``: always the closed form.
    """
    if method not in ("auto", "fcl", "core"):
        raise ValueError(f"unknown method {method!r}; valid: auto, fcl, core")
    if method == "core" or (method == "auto" and has_closed_form(shape_a, shape_b)):
        prox = core_distance(shape_a, pose_a, shape_b, pose_b)
        if method == "core" or not prox.fallback or (shape_a.exact_core and shape_b.exact_core):
            return prox
    return fcl_distance(shape_a, pose_a, shape_b, pose_b)
