"""Distance of two placed primitive shapes: the compiled closed form, and python-fcl as the independent reference.

* :func:`shape_distance`: the compiled narrow phase of the collision term
  (:mod:`taskstack.collision._kernels`) for one pair of sphere, capsule and box
  shapes — exact, also in penetration (a box pair's depth by the separating axis
  theorem; sphere/capsule pairs until their cores meet) — and python-fcl for a
  pair with a cylinder (the collision term uses a cylinder's enclosing capsule;
  here the cylinder itself is measured).
* :func:`fcl_distance`: python-fcl for any pair. For separated shapes fcl 0.7
  computes sphere–sphere, sphere–capsule (in that order), capsule–capsule and
  sphere–box/cylinder with dedicated exact algorithms; every other pair, the
  *swapped* orders and every *signed* (penetration) query go through GJK/EPA
  (libccd), whose tolerance leaves errors up to ~1e-4 m in ``d`` and ~1e-3 m in
  the witness points. Pairs are therefore passed to fcl in the order sphere <
  capsule < box < cylinder, and the signed query is only made for overlapping
  shapes (:func:`fcl_query`).

Both give the distance ``d`` (m), the witness points ``w_a``, ``w_b`` (world, m)
and the unit normal ``n`` (from b to a), with ``w_a − w_b = d n``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from . import _kernels
from ._kernels import O_D, O_N, O_WA, O_WB, S_FALLBACK
from .shapes import Shape
from .tables import pair_tables, world_cores

#: Order in which pairs are handed to fcl (fcl's dedicated algorithms take the lower rank first).
FCL_RANK = {"sphere": 0, "capsule": 1, "box": 2, "cylinder": 3}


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


def fcl_transform(pose: pin.SE3):
    """A python-fcl transform of a world pose."""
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
    back to the direction between the shapes' cores (``fallback=True``).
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
    if n is None:
        (ca, ua), (cb, ub) = world_cores((shape_a, shape_b), (pose_a, pose_b))[0]
        n = np.array(_kernels.core_direction(tuple(ca), tuple(ua), tuple(cb), tuple(ub)))
    return Proximity(float(d), wa, wb, n, fallback)


_NO_PREV = np.zeros((1, 4))
_ONE = np.zeros(1, dtype=np.intp)


def shape_distance(shape_a: Shape, pose_a: pin.SE3, shape_b: Shape, pose_b: pin.SE3) -> Proximity:
    """Distance of two shapes at world poses (shape placements included).

    Sphere, capsule and box pairs: the collision term's compiled narrow phase
    (:func:`taskstack.collision._kernels.narrow_phase`; ``fallback=True`` when
    sphere/capsule cores meet, the normal then being the direction between the
    cores). A pair with a cylinder: :func:`fcl_distance`.
    """
    if "cylinder" in (shape_a.kind, shape_b.kind):
        return fcl_distance(shape_a, pose_a, shape_b, pose_b)
    tables = pair_tables((shape_a, shape_b), np.array([0]), np.array([1]), np.zeros(2, dtype=np.intp),
                         np.array([-1]))
    CU, Rt = world_cores((shape_a, shape_b), (pose_a, pose_b))
    out, status = _kernels.narrow_phase(_ONE, tables.I, tables.K, CU, Rt, _NO_PREV)
    row = out[0]
    return Proximity(float(row[O_D]), row[O_WA:O_WA + 3].copy(), row[O_WB:O_WB + 3].copy(),
                     row[O_N:O_N + 3].copy(), bool(status[0] == S_FALLBACK))
