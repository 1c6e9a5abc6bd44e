"""Compiled joint-acceleration bounds of :class:`~taskstack.inequalities.JointBounds` (design document 2.5)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def joint_acceleration_bounds(qj, v, q_min, q_max, v_max, a_max, dt):
    """Bounds ``lower ≤ q̈ ≤ upper`` (rad/s²) for semi-implicit Euler with braking (docs/design.md#design-joint-bounds).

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
