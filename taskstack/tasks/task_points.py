"""Task points: the unified reach formulation of thesis eq. (3.2) (docs/design.md#design-task-points).

N points ``p_i`` rigidly attached to a robot frame F at body coordinates
``r_i`` follow references ``d_i(t)`` (with ``ḋ_i``, ``d̈_i``) in the world
frame A. With F's body (``pin.LOCAL``) Jacobian ``[J^F_lin; J^F_ang]``,
twist ``(v_lin, ω)`` and drift ``(a_lin, α)`` (q̈ = 0)::

    p_i  = o_F + R_F r_i
    J_i  = R_F (J^F_lin − [r_i]× J^F_ang)                          (eq. 3.2)
    ṗ_i  = R_F (v_lin + ω × r_i)
    a_i  = R_F (a_lin + α × r_i + ω × (v_lin + ω × r_i))           (p̈_i = J_i q̈ + a_i)
    d̈*_i = −K_p,i (p_i − d_i) − K_d,i (ṗ_i − ḋ_i) + d̈_i
    cost = ½ Σ_i ‖J_i q̈ + a_i − d̈*_i‖²_{W_i}

All three use the constant lever ``P_i = [I, −[r_i]×]`` (3×6): ``J_i = R_F P_i J^F``,
``ṗ_i = R_F P_i v^F`` and, with F's classical drift ``c = [a_lin + ω × v_lin; α]``,
``a_i = R_F (P_i c + ω × (ω × r_i))``; the centripetal part is linear in the
products ``m(ω)`` of ω's components, so one pass over ``[P_i | Q_i]`` gives
every point's Jacobian, velocity and drift (compiled:
:func:`taskstack.tasks._task_point_kernels.task_point_kinematics`).

Relative references (eqs. 3.4–3.6): the reference is an offset ``δ_i`` from
F's own origin, ``d_i = o_F + δ_i``. Substituting ``ö_F = J_o q̈ + a_o``
removes every ``o_F`` term, so a relative point's row is::

    (J_i − J_o) q̈ + (a_i − a_o) + K_p (p_i − o_F − δ_i) + K_d (ṗ_i − ȯ_F − δ̇_i) − δ̈_i

which is the same computation with ``P_i^rel = [0, −[r_i]×]``: the frame's
translation is exactly free and only orientation (or a direction) is
controlled.

Weights: ``W_i`` is a PSD 3×3 matrix expressed in a *mask frame* M (the world
by default, a fixed rotation, or a robot frame): ``W_i^A = R_M W_i R_Mᵀ``.
Zeroed diagonal entries free the corresponding directions (line, plane
targets).

The term computes its rows in one compiled kernel per step rather than through
:class:`~taskstack.tasks.base.KinematicTask` (whose numpy PD law would cost a
few numpy calls more per point); it shares the base module's damping and
weight helpers.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .._validation import as_array, as_psd_matrix, as_rotation, psd_sqrt
from ..exceptions import InvalidParameterError, TaskPointSingularityError
from ..kinematics import Kinematics
from .base import LeastSquaresTerm, Task, critical_damping, with_shared_identity
from .._fastmath import cross
from ._task_point_kernels import task_point_kinematics, task_point_terms

# Row-major cross-product matrix as a linear map of s: [s]× = (s @ _SKEW_T).reshape(3, 3).
_SKEW_T = np.zeros((3, 9))
_SKEW_T[2, 1] = -1.0  # [0,1] = -s_z
_SKEW_T[1, 2] = 1.0  # [0,2] =  s_y
_SKEW_T[2, 3] = 1.0  # [1,0] =  s_z
_SKEW_T[0, 5] = -1.0  # [1,2] = -s_x
_SKEW_T[1, 6] = -1.0  # [2,0] = -s_y
_SKEW_T[0, 7] = 1.0  # [2,1] =  s_x


def stacked_skew(s: np.ndarray) -> np.ndarray:
    """Stack the cross-product matrices of the rows of ``s`` (N, 3) into a (3N, 3) array."""
    return s.dot(_SKEW_T).reshape(-1, 3)


def per_point_matrices(name: str, value, n_points: int) -> np.ndarray:
    """Parse a gain or weight into shape (N, 3, 3): scalar, 3-vector, 3×3 (shared by all points) or (N, 3, 3)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be numeric, got {value!r}") from exc
    if arr.ndim == 3:
        if arr.shape != (n_points, 3, 3):
            raise InvalidParameterError(
                f"{name} per point must have shape ({n_points}, 3, 3), got {arr.shape}"
            )
        return np.stack([as_psd_matrix(f"{name}[{i}]", arr[i], 3) for i in range(n_points)])
    mat = as_psd_matrix(name, arr, 3)
    return np.repeat(mat[None], n_points, axis=0)


def _block_diag(blocks: np.ndarray) -> np.ndarray:
    n = blocks.shape[0]
    out = np.zeros((3 * n, 3 * n))
    for i in range(n):
        out[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = blocks[i]
    return out


def collinear(points: np.ndarray, tol: float = 1e-6) -> bool:
    """True if the (N, 3) points (N ≥ 2) lie on one line (or coincide), within ``tol`` m.

    Such points cannot specify a rotation about that line: the task-point
    singularity of thesis section 3.5.
    """
    pts = np.asarray(points, dtype=float)
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    return bool(len(sv) < 2 or sv[1] <= tol)


class TaskPoints(Task):
    """N points on one robot frame tracking world references (eq. 3.2).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel` the task runs on.
        frame: Name of the robot frame F the points are attached to.
        points: Body coordinates ``r_i`` of the points in F (m), shape (N, 3).
        relative: Whether each point's reference is relative to F's origin
            (eqs. 3.4–3.6): one bool for all points, or a sequence of N bools.
        kp: Stiffness ``K_p`` (1/s²): scalar, 3-vector (diagonal), 3×3 matrix
            shared by all points, or shape (N, 3, 3) per point. Expressed in A.
        kd: Damping ``K_d`` (1/s), same forms; default ``2 √K_p`` (critically
            damped per point).
        weight: ``W_i`` (dimensionless), same forms as ``kp``, expressed in
            ``mask_frame``.
        mask_frame: Frame the weights are expressed in: None (world A), a 3×3
            rotation ᴬR_M of a fixed frame, or the name of a robot frame.
        name: Task name for logs.

    The references start at the points' current positions if not set; call
    :meth:`set_reference` before the first :meth:`compute` to give them.

    Raises:
        UnknownFrameError: ``frame`` or ``mask_frame`` not in the robot.
        InvalidParameterError: bad shapes, non-finite or non-PSD gains/weights.
    """

    def __init__(
        self,
        robot,
        frame: str,
        points,
        *,
        relative: bool | Sequence[bool] = False,
        kp=1.0,
        kd=None,
        weight=1.0,
        mask_frame=None,
        name: str | None = None,
    ):
        super().__init__(robot.nv, name)
        self.robot = robot
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidParameterError(f"points must be numeric with shape (N, 3), got {points!r}") from exc
        if pts.shape == (3,):
            pts = pts[None]
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise InvalidParameterError(f"points must have shape (N, 3) with N >= 1, got shape {pts.shape}")
        self.points = as_array("points", pts, (pts.shape[0], 3))
        n = self.points.shape[0]
        self.n_points = n
        rel = np.broadcast_to(np.asarray(relative, dtype=bool), (n,)) if np.ndim(relative) == 0 else np.asarray(relative, dtype=bool)
        if rel.shape != (n,):
            raise InvalidParameterError(f"relative must be a bool or {n} bools, got {relative!r}")
        self.relative = rel.copy()
        # Lever P_i = [I, −[r_i]×] (relative points: [0, −[r_i]×]), stacked (3N, 6), extended by the
        # centripetal map Q_i: ω × (ω × r_i) = (ω ωᵀ − |ω|² I) r_i = Q_i m(ω) with
        # m = (ωx², ωy², ωz², ωxωy, ωxωz, ωyωz), so one product also gives that part of the drift.
        lever = np.zeros((3 * n, 12))
        for i in range(n):
            rx, ry, rz = self.points[i]
            lever[3 * i : 3 * i + 3, :3] = 0.0 if self.relative[i] else np.eye(3)
            lever[3 * i : 3 * i + 3, 3:6] = -(self.points[i] @ _SKEW_T).reshape(3, 3)
            lever[3 * i : 3 * i + 3, 6:] = [[0.0, -rx, -rx, ry, rz, 0.0],
                                            [-ry, 0.0, -ry, rx, 0.0, rz],
                                            [-rz, -rz, 0.0, 0.0, rx, ry]]
        self._lever = lever
        self._absolute = (~self.relative).astype(float)  # 1 adds F's origin to the point's position

        self.kp = per_point_matrices("kp", kp, n)
        self.kd = (
            np.stack([critical_damping(k) for k in self.kp]) if kd is None else per_point_matrices("kd", kd, n)
        )
        self._kp_big = _block_diag(self.kp)
        self._kd_big = _block_diag(self.kd)

        self.weight = per_point_matrices("weight", weight, n)
        self._mask_frame_id: int | None = None
        self._mask_rotation: np.ndarray | None = None
        if mask_frame is None:
            pass
        elif isinstance(mask_frame, str):
            self._mask_frame_id = robot.frame_id(mask_frame)
        else:
            self._mask_rotation = as_rotation("mask_frame", mask_frame)
        # L_i with L_iᵀ L_i = W_i (mask frame); in A: (L_i R_Mᵀ)ᵀ (L_i R_Mᵀ) = R_M W_i R_Mᵀ.
        self._sqrt_w_local = np.stack([psd_sqrt(w) for w in self.weight])
        self._sqrt_W_big = self._sqrt_w_in_world(None if self._mask_rotation is None else self._mask_rotation)
        self._W_big = self._sqrt_W_big.T @ self._sqrt_W_big
        if self._mask_frame_id is None:  # a weight in a moving robot frame is rebuilt every step
            self._W_big, self._sqrt_W_big = with_shared_identity(self._W_big, self._sqrt_W_big)

        self._ref_pos: np.ndarray | None = None
        self._ref_vel = np.zeros((n, 3))
        self._ref_acc = np.zeros((n, 3))

    # ------------------------------------------------------------ references
    def set_reference(self, positions, velocities=None, accelerations=None) -> None:
        """Set the point references in the world frame A.

        Args:
            positions: ``d_i`` (m), shape (N, 3); for relative points the
                offsets ``δ_i`` from F's origin.
            velocities: ``ḋ_i`` (``δ̇_i``) (m/s), shape (N, 3); default zero.
            accelerations: ``d̈_i`` (``δ̈_i``) (m/s²), shape (N, 3); default zero.

        Raises:
            InvalidParameterError: wrong shape or non-finite values.
        """
        n = self.n_points
        pos = np.asarray(positions, dtype=float)
        if n == 1 and pos.shape == (3,):
            pos = pos[None]
        ref_pos = as_array("reference positions", pos, (n, 3))
        ref_vel = self._as_points("reference velocities", velocities)
        ref_acc = self._as_points("reference accelerations", accelerations)
        self._ref_pos, self._ref_vel, self._ref_acc = ref_pos, ref_vel, ref_acc  # all or nothing

    def _as_points(self, name: str, value) -> np.ndarray:
        n = self.n_points
        if value is None:
            return np.zeros((n, 3))
        arr = np.asarray(value, dtype=float)
        if n == 1 and arr.shape == (3,):
            arr = arr[None]
        return as_array(name, arr, (n, 3))

    @property
    def reference(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """Current (d, ḋ, d̈) references, each shape (N, 3); d is None until set."""
        return self._ref_pos, self._ref_vel, self._ref_acc

    @property
    def is_collinear(self) -> bool:
        """True if the points are collinear (or a single point): a rotation about their line is unspecified."""
        return self.n_points < 2 or collinear(self.points)

    # ---------------------------------------------------------------- weights
    def _sqrt_w_in_world(self, mask_rotation: np.ndarray | None) -> np.ndarray:
        if mask_rotation is None:
            blocks = self._sqrt_w_local
        else:
            blocks = self._sqrt_w_local @ mask_rotation.T
        return _block_diag(blocks)

    # ------------------------------------------------------------- kinematics
    def point_kinematics(self, kin: Kinematics):
        """Return the task quantities and their derivatives at the current state.

        Returns:
            (x, xd, A, a): the task positions (N, 3) — ``p_i`` for absolute
            points, ``p_i − o_F`` for relative ones — their velocities (N, 3),
            the Jacobian (3N, nv) and the drift (N, 3), all in A.
        """
        fs = kin.frame(self.frame_id)
        return task_point_kinematics(fs.jacobian, fs.velocity, fs.classical_drift, fs.rotation, fs.position,
                                     self._lever, self.points, self._absolute)

    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Least-squares term of eq. (3.2) (relative rows per eqs. 3.4–3.6).

        ``error`` is ``x − d`` stacked per point (m, shape (3N,)), ``error_rate``
        is ``ẋ − ḋ`` (m/s).
        """
        if self._ref_pos is None:  # hold the current positions
            self.set_reference(self.point_kinematics(kin)[0])
        fs = kin.frame(self.frame_id)
        A, b, e, ed = task_point_terms(fs.jacobian, fs.velocity, fs.classical_drift, fs.rotation, fs.position,
                                       self._lever, self.points, self._absolute, self._ref_pos, self._ref_vel,
                                       self._ref_acc, self._kp_big, self._kd_big)
        if self._mask_frame_id is not None:
            sqrt_W = self._sqrt_w_in_world(kin.frame(self._mask_frame_id).rotation)
            W = sqrt_W.T @ sqrt_W
        else:
            sqrt_W, W = self._sqrt_W_big, self._W_big
        return LeastSquaresTerm(A, b, W, sqrt_W, e, ed)


def rigid_point_references(
    offsets: np.ndarray,
    rotation: np.ndarray,
    origin: np.ndarray | None = None,
    linear_velocity=None,
    angular_velocity=None,
    linear_acceleration=None,
    angular_acceleration=None,
):
    """References of points rigidly attached to a (moving) target frame D.

    With ``u_i = R_D t_i`` for offsets ``t_i`` in D and D's origin velocity
    ``ȯ_D`` (m/s), angular velocity ``ω_D`` (rad/s) and their derivatives,
    all in the world frame A::

        d_i = o_D + u_i,   ḋ_i = ȯ_D + ω_D × u_i,
        d̈_i = ö_D + ω̇_D × u_i + ω_D × (ω_D × u_i)

    With ``origin=None`` the origin terms are dropped, giving the relative
    offsets ``δ_i`` of eqs. (3.4–3.6).

    Returns:
        (d, ḋ, d̈), each of shape (N, 3).
    """
    zero = np.zeros(3)
    w = zero if angular_velocity is None else np.asarray(angular_velocity, dtype=float)
    dw = zero if angular_acceleration is None else np.asarray(angular_acceleration, dtype=float)
    u = np.asarray(offsets, dtype=float) @ np.asarray(rotation, dtype=float).T
    d = u.copy()
    dd = cross(w, u)
    ddd = cross(dw, u) + cross(w, dd)
    if origin is not None:
        d += origin
        if linear_velocity is not None:
            dd += linear_velocity
        if linear_acceleration is not None:
            ddd += linear_acceleration
    return d, dd, ddd


def check_not_collinear(points: np.ndarray, what: str) -> None:
    """Raise :class:`TaskPointSingularityError` if ``points`` cannot fix a full orientation."""
    if len(points) < 3 or collinear(points):
        raise TaskPointSingularityError(
            f"{what} needs at least 3 non-collinear points, got {np.array2string(np.asarray(points), precision=4)}: "
            "collinear task points leave the rotation about their line free (task-point singularity, thesis 3.5)"
        )
