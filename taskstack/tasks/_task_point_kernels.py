"""Compiled per-step math of the task points (thesis eq. 3.2): one call per term instead of ~20 numpy calls.

Explicit loops (numba, cached on disk): on 3N × nv blocks with nv ≈ 7 they are as
fast as BLAS and need neither SciPy nor LAPACK.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
