"""The pair tables of the compiled narrow phase (:mod:`taskstack.collision._kernels`), built once per term.

Every body (a robot link's shape or an obstacle) takes part through its *core*:
spheres, capsules and cylinders as a segment ``c ± u`` with radius ρ (a cylinder
as its enclosing capsule), boxes as themselves. A pair is one of three narrow-
phase methods: core–core (``M_SEGMENTS``), core–box (``M_BOX``) or box–box
(``M_BOXES``). The column meanings of ``I`` and ``K`` are the ``I_*`` and ``K_*``
constants of the kernels module.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from ._kernels import (K_AE, K_BOX_H, K_BOX_HA, K_BOX_R, K_DRIFT_A, K_DRIFT_B, K_E, K_INV_A, K_INV_E, K_RHO_A,
                       K_RHO_B, K_RHO_SUM, K_SEG_RHO, M_BOX, M_BOXES, M_SEGMENTS, N_I, N_K)
from .shapes import Shape

__all__ = ["PairTables", "pair_tables", "world_cores"]


class PairTables(NamedTuple):
    """Constant per-pair tables of the kernels.

    Attributes:
        I: (P, ``N_I``) int: bodies a and b, the segment and box sides of the core–box method,
            the joint slots of a and b, the method, the obstacle index of body b (−1: none).
        K: (P, ``N_K``) float: per-pair constants (``|u|²``, radii, box half extents, m).
        bound_sum: (P,) m: the sum of the two bodies' bounding radii about their core centres
            (the broad phase's ``d ≥ ‖c_a − c_b‖ − bound_sum``).
    """

    I: np.ndarray
    K: np.ndarray
    bound_sum: np.ndarray


def pair_tables(shapes: Sequence[Shape], pa: np.ndarray, pb: np.ndarray, body_slot: np.ndarray,
                obstacle_of_pair: np.ndarray) -> PairTables:
    """The tables of pairs ``(pa[i], pb[i])`` of ``shapes`` (indices), with the bodies' joint slots
    ``body_slot`` (0: the world) and the obstacle index of each pair's body b (−1 for self pairs)."""
    P = len(pa)
    is_box = np.array([s.kind == "box" for s in shapes], dtype=bool)
    core = ~is_box  # spheres, capsules and cylinders take part as their cores
    rho = np.array([s.core_radius for s in shapes])
    half = np.array([s.half_length for s in shapes])
    bound = rho + half  # bounding-sphere radius about the core centre
    ea, eb = core[pa], core[pb]
    method = np.full(P, M_SEGMENTS, dtype=np.intp)  # core–core
    method[(ea & is_box[pb]) | (is_box[pa] & eb)] = M_BOX  # core–box
    method[is_box[pa] & is_box[pb]] = M_BOXES
    seg = np.where(ea, pa, pb)  # core–box: the segment side (body b when a is the box)
    box = np.where(ea, pb, pa)
    # Every body as a box (half extents) and the radius around it: a core is a box of half extents (0, 0, |u|).
    hbox = np.zeros((len(shapes), 3))
    rbox = np.zeros(len(shapes))
    for i, s in enumerate(shapes):
        if s.kind == "box":
            hbox[i] = 0.5 * np.asarray(s.size)
        else:
            hbox[i, 2] = s.half_length
            rbox[i] = s.radius
    a2, e2 = half[pa] ** 2, half[pb] ** 2  # |u_a|², |u_b|²: half axes have a fixed length
    K = np.zeros((P, N_K))
    K[:, K_E] = e2
    K[:, K_AE] = a2 * e2
    K[:, K_INV_E] = 1.0 / np.maximum(e2, 1e-300)
    K[:, K_INV_A] = 1.0 / np.maximum(a2, 1e-300)
    K[:, K_RHO_SUM] = rho[pa] + rho[pb]
    K[:, K_RHO_A] = rho[pa]
    K[:, K_RHO_B] = rho[pb]
    K[:, K_SEG_RHO] = rho[seg]
    K[:, K_BOX_R] = rbox[box]
    K[:, K_BOX_H:K_BOX_H + 3] = hbox[np.where(method == M_BOXES, pb, box)]
    K[:, K_BOX_HA:K_BOX_HA + 3] = hbox[pa]  # box–box pairs: body a's half extents (K_BOX_H: body b's)
    K[:, K_DRIFT_A] = rbox[pa]
    K[:, K_DRIFT_B] = rbox[pb]
    I = (np.stack([pa, pb, seg, box, body_slot[pa], body_slot[pb], method, obstacle_of_pair], axis=1).astype(np.intp)
         if P else np.zeros((0, N_I), np.intp))
    return PairTables(I, K, bound[pa] + bound[pb])


def world_cores(shapes: Sequence[Shape], poses: Sequence[pin.SE3]) -> tuple[np.ndarray, np.ndarray]:
    """``(CU, Rt)`` of shapes at world poses (shape placements included): per body the core centre and half
    axis (world, m; (n, 2, 3)) and the world → shape rotation ((n, 3, 3))."""
    CU = np.zeros((len(shapes), 2, 3))
    Rt = np.zeros((len(shapes), 3, 3))
    for i, (s, pose) in enumerate(zip(shapes, poses)):
        CU[i, 0] = pose.translation
        CU[i, 1] = pose.rotation[:, 2] * s.half_length
        Rt[i] = np.array(pose.rotation).T
    return CU, Rt
