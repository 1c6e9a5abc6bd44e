"""Named reach tasks as choices of task points, references and weights (docs/design.md#design-reach-tasks, the table).

=====================  =======================  ===========================  ===
task                   points                   references                   DoF
=====================  =======================  ===========================  ===
position               1                        absolute                     3
line                   1                        absolute, W = I − a aᵀ       2
plane                  1                        absolute, W = n nᵀ           1
position + direction   2                        absolute                     5
pose                   3 non-collinear          absolute                     6
orientation            3                        relative (3.4–3.6)           3
direction              2                        relative                     2
pose, split            3 relative + 1 absolute                               3+3
=====================  =======================  ===========================  ===

Every class is a :class:`~taskstack.tasks.task_points.TaskPoints` with a
``set_target`` that turns a target (a point, a direction, a pose) and its
velocity and acceleration into the point references. Velocities are in m/s
and rad/s, accelerations in m/s² and rad/s², all in the world frame A.

Tuning (thesis section 3.5): ``length`` (m), the distance of the orientation
points from the frame origin, scales an orientation error (rad) into a point
error (m) and hence sets the weight of orientation against position.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .._validation import as_rotation, as_scalar, as_vector
from ..exceptions import InvalidParameterError
from .base import critical_damping
from .task_points import TaskPoints, check_not_collinear, per_point_matrices, rigid_point_references


def _unit(name: str, value) -> np.ndarray:
    vec = as_vector(name, value, 3)
    norm = np.linalg.norm(vec)
    if norm < 1e-9:
        raise InvalidParameterError(f"{name} must be a non-zero 3-vector, got {vec}")
    return vec / norm


def _optional3(name: str, value) -> np.ndarray | None:
    return None if value is None else as_vector(name, value, 3)


def _as_se3(name: str, target) -> pin.SE3:
    if isinstance(target, pin.SE3):
        if not (np.all(np.isfinite(target.homogeneous))):
            raise InvalidParameterError(f"{name} must be finite, got {target}")
        as_rotation(f"{name}.rotation", target.rotation)
        return pin.SE3(target)
    arr = np.asarray(target, dtype=float)
    if arr.shape != (4, 4):
        raise InvalidParameterError(f"{name} must be a pin.SE3 or a 4x4 homogeneous matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"{name} must be finite, got {arr}")
    return pin.SE3(as_rotation(f"{name} rotation", arr[:3, :3]), arr[:3, 3].copy())


def _default_axis_points(length: float) -> np.ndarray:
    """Three points ``length`` m along the frame's x, y and z axes (thesis section 4.2.2)."""
    return length * np.eye(3)


class PositionTask(TaskPoints):
    """One point ``r`` on ``frame`` reaches a world position (3 DoF).

    Args:
        robot, frame: see :class:`TaskPoints`.
        target: Target position in A (m), shape (3,).
        point: Body coordinates ``r`` of the controlled point in F (m).
        kp, kd, weight, mask_frame, name: see :class:`TaskPoints`.
    """

    def __init__(self, robot, frame, target, *, point=(0.0, 0.0, 0.0), kp=1.0, kd=None, weight=1.0, mask_frame=None, name=None):
        super().__init__(robot, frame, as_vector("point", point, 3)[None], kp=kp, kd=kd, weight=weight, mask_frame=mask_frame, name=name)
        self.set_target(target)

    def set_target(self, position, velocity=None, acceleration=None) -> None:
        """Target position (m), velocity (m/s) and acceleration (m/s²) in A."""
        pos = as_vector("target position", position, 3)
        self.set_reference(pos[None], _row(_optional3("target velocity", velocity)), _row(_optional3("target acceleration", acceleration)))


def _row(vec):
    return None if vec is None else vec[None]


class LineTask(PositionTask):
    """A point stays on a line: 2 DoF, motion along the line free.

    The line passes through ``target`` with direction ``axis``; ``axis`` is
    expressed in ``mask_frame`` (world by default). The weight is
    ``weight · (I − a aᵀ)`` in that frame, zero along the line.
    """

    def __init__(self, robot, frame, target, axis, *, point=(0.0, 0.0, 0.0), kp=1.0, kd=None, weight=1.0, mask_frame=None, name=None):
        a = _unit("axis", axis)
        w = as_scalar("weight", weight, minimum=0.0)
        self.axis = a
        super().__init__(robot, frame, target, point=point, kp=kp, kd=kd, weight=w * (np.eye(3) - np.outer(a, a)), mask_frame=mask_frame, name=name)


class PlaneTask(PositionTask):
    """A point stays on a plane: 1 DoF, motion in the plane free.

    The plane passes through ``target`` with normal ``normal`` (in
    ``mask_frame``, world by default); weight ``weight · n nᵀ``.
    """

    def __init__(self, robot, frame, target, normal, *, point=(0.0, 0.0, 0.0), kp=1.0, kd=None, weight=1.0, mask_frame=None, name=None):
        n = _unit("normal", normal)
        w = as_scalar("weight", weight, minimum=0.0)
        self.normal = n
        super().__init__(robot, frame, target, point=point, kp=kp, kd=kd, weight=w * np.outer(n, n), mask_frame=mask_frame, name=name)


class PositionDirectionTask(TaskPoints):
    """Position of a point plus the direction of a body axis: 2 absolute points, 5 DoF.

    Points ``r_1 = point`` and ``r_2 = point + length · axis`` (axis in F)
    reach ``d_1 = position`` and ``d_2 = position + length · direction``.
    Rotation about the axis stays free.
    """

    def __init__(self, robot, frame, position, direction, *, point=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), length=0.1, kp=1.0, kd=None, weight=1.0, name=None):
        self.length = as_scalar("length", length, minimum=0.0, strict=True)
        r1 = as_vector("point", point, 3)
        self.axis = _unit("axis", axis)
        super().__init__(robot, frame, np.stack([r1, r1 + self.length * self.axis]), kp=kp, kd=kd, weight=weight, name=name)
        self.set_target(position, direction)

    def set_target(self, position, direction, velocity=None, angular_velocity=None, acceleration=None, angular_acceleration=None) -> None:
        """Target point position (m) and unit direction in A, with optional rates.

        ``angular_velocity`` (rad/s) and ``angular_acceleration`` (rad/s²) are
        those of the direction vector; the rates of the position point follow
        ``velocity`` (m/s) and ``acceleration`` (m/s²).
        """
        pos = as_vector("target position", position, 3)
        u = _unit("target direction", direction)
        offsets = np.array([np.zeros(3), self.length * u])
        d, dd, ddd = rigid_point_references(
            offsets, np.eye(3), pos, _optional3("velocity", velocity), _optional3("angular_velocity", angular_velocity),
            _optional3("acceleration", acceleration), _optional3("angular_acceleration", angular_acceleration),
        )
        self.set_reference(d, dd, ddd)


class _FrameTargetMixin(TaskPoints):
    """Target given as a frame D (pose, orientation): references from :func:`rigid_point_references`.

    A :class:`TaskPoints` itself (its points and references are what :meth:`set_target` writes); the tasks
    below list it before TaskPoints, so their method order is the one of a plain mixin.
    """

    target_offsets: np.ndarray
    #: Whether a bare 3×3 rotation is a complete target (orientation-only tasks).
    accepts_rotation = False

    def set_target(self, target, linear_velocity=None, angular_velocity=None, linear_acceleration=None, angular_acceleration=None) -> None:
        """Target frame ᴬH_D (``pin.SE3`` or 4×4) and its motion in A.

        Args:
            target: Target pose (``pin.SE3`` or 4×4); orientation-only tasks also accept a 3×3 rotation.
            linear_velocity: ȯ_D, velocity of D's origin (m/s).
            angular_velocity: ω_D (rad/s).
            linear_acceleration: ö_D (m/s²).
            angular_acceleration: ω̇_D (rad/s²).
        """
        if not isinstance(target, pin.SE3) and np.shape(target) == (3, 3):
            if not self.accepts_rotation:
                raise InvalidParameterError(
                    f"{type(self).__name__} needs a full pose target (pin.SE3 or 4x4); a 3x3 rotation has no position"
                )
            target = pin.SE3(as_rotation("target rotation", target), np.zeros(3))
        pose = _as_se3("target", target)
        args = (
            _optional3("linear_velocity", linear_velocity), _optional3("angular_velocity", angular_velocity),
            _optional3("linear_acceleration", linear_acceleration), _optional3("angular_acceleration", angular_acceleration),
        )
        d = np.zeros((self.n_points, 3))
        dd = np.zeros_like(d)
        ddd = np.zeros_like(d)
        rel = self.relative
        if np.any(~rel):
            d[~rel], dd[~rel], ddd[~rel] = rigid_point_references(self.target_offsets[~rel], pose.rotation, pose.translation, *args)
        if np.any(rel):
            d[rel], dd[rel], ddd[rel] = rigid_point_references(self.target_offsets[rel], pose.rotation, None, *args)
        self.set_reference(d, dd, ddd)
        self.target = pose  # after every check: a bad argument leaves the previous target


class PoseTask(_FrameTargetMixin, TaskPoints):
    """Full pose with 3 non-collinear absolute points (6 DoF).

    Args:
        target: Target pose ᴬH_D; point i reaches ``H_D r_i``.
        points: Body coordinates of the points (m), shape (3, 3) or more rows;
            default ``length`` m along F's x, y and z axes.
        length: Distance of the default points from the origin (m).

    Raises:
        TaskPointSingularityError: collinear points.
    """

    def __init__(self, robot, frame, target, *, points=None, length=0.1, kp=1.0, kd=None, weight=1.0, name=None):
        pts = _default_axis_points(as_scalar("length", length, minimum=0.0, strict=True)) if points is None else np.asarray(points, dtype=float)
        check_not_collinear(pts, "a pose task")
        super().__init__(robot, frame, pts, kp=kp, kd=kd, weight=weight, name=name)
        self.target_offsets = self.points.copy()
        self.set_target(target)


class OrientationTask(_FrameTargetMixin, TaskPoints):
    """Orientation only: 3 relative points (eqs. 3.4–3.6), the frame's translation exactly free (3 DoF).

    Args:
        target: Target rotation ᴬR_D (3×3) or pose (its translation is ignored).
        points, length: as in :class:`PoseTask`.
    """

    accepts_rotation = True

    def __init__(self, robot, frame, target, *, points=None, length=0.1, kp=1.0, kd=None, weight=1.0, name=None):
        pts = _default_axis_points(as_scalar("length", length, minimum=0.0, strict=True)) if points is None else np.asarray(points, dtype=float)
        check_not_collinear(np.vstack([np.zeros(3), pts]), "an orientation task")
        super().__init__(robot, frame, pts, relative=True, kp=kp, kd=kd, weight=weight, name=name)
        self.target_offsets = self.points.copy()
        self.set_target(target)


class PoseSplitTask(_FrameTargetMixin, TaskPoints):
    """Pose split into orientation (3 relative points) and position (1 absolute point): 3 + 3 DoF.

    Orientation and position get separate gains and weights, and the
    position no longer depends on the orientation points' lever arm.

    Args:
        target: Target pose ᴬH_D.
        points, length: Orientation points as in :class:`PoseTask`.
        position_point: Body coordinates of the absolute point (m), default F's origin.
        kp, kd, weight: for the orientation points; ``position_kp``,
            ``position_kd``, ``position_weight`` for the position point
            (default: the same).
    """

    def __init__(self, robot, frame, target, *, points=None, length=0.1, position_point=(0.0, 0.0, 0.0),
                 kp=1.0, kd=None, weight=1.0, position_kp=None, position_kd=None, position_weight=None, name=None):
        pts = _default_axis_points(as_scalar("length", length, minimum=0.0, strict=True)) if points is None else np.asarray(points, dtype=float)
        check_not_collinear(np.vstack([np.zeros(3), pts]), "the orientation part of a split pose task")
        all_pts = np.vstack([pts, as_vector("position_point", position_point, 3)[None]])
        n_orient = all_pts.shape[0] - 1

        def stack(orient, pos):
            """(N, 3, 3) per-point matrices: orientation points first, the position point last."""
            return np.concatenate([per_point_matrices("orientation gain/weight", orient, n_orient),
                                   per_point_matrices("position gain/weight", pos, 1)])

        kp_all = stack(kp, kp if position_kp is None else position_kp)
        kd_all = None  # critically damped per point
        if kd is not None or position_kd is not None:
            kd_o = kd if kd is not None else critical_damping(kp_all[0])
            kd_p = position_kd if position_kd is not None else critical_damping(kp_all[-1])
            kd_all = stack(kd_o, kd_p)
        w_all = stack(weight, weight if position_weight is None else position_weight)
        n = n_orient + 1
        rel = [True] * (n - 1) + [False]
        super().__init__(robot, frame, all_pts, relative=rel, kp=kp_all, kd=kd_all, weight=w_all, name=name)
        self.target_offsets = self.points.copy()
        self.set_target(target)


class DirectionTask(TaskPoints):
    """A body axis points along a world direction: 2 relative points on the axis (2 DoF).

    Points ``r_1 = 0`` and ``r_2 = length · axis`` in F with relative
    references ``δ_1 = 0`` and ``δ_2 = length · u`` (point 1's relative row
    vanishes identically). Rotation about the axis and the frame's position
    stay free (docs/design.md#design-gaze).

    Args:
        axis: Body axis in F (unit-normalised), default z.
        direction: Target direction ``u`` in A (unit-normalised).
        length: ``L`` (m), scales the task's weight against others.
    """

    def __init__(self, robot, frame, direction, *, axis=(0.0, 0.0, 1.0), length=0.1, kp=1.0, kd=None, weight=1.0, name=None):
        self.length = as_scalar("length", length, minimum=0.0, strict=True)
        self.axis = _unit("axis", axis)
        super().__init__(robot, frame, np.stack([np.zeros(3), self.length * self.axis]), relative=True, kp=kp, kd=kd, weight=weight, name=name)
        self.set_target(direction)

    def set_target(self, direction, angular_velocity=None, angular_acceleration=None) -> None:
        """Target direction ``u`` in A and, for a moving direction, its angular velocity (rad/s) and acceleration (rad/s²)."""
        u = _unit("target direction", direction)
        d, dd, ddd = rigid_point_references(
            np.array([np.zeros(3), self.length * u]), np.eye(3), None, None,
            _optional3("angular_velocity", angular_velocity), None, _optional3("angular_acceleration", angular_acceleration),
        )
        self.set_reference(d, dd, ddd)
        self.direction = u


__all__ = [
    "PositionTask",
    "LineTask",
    "PlaneTask",
    "PositionDirectionTask",
    "PoseTask",
    "OrientationTask",
    "PoseSplitTask",
    "DirectionTask",
]
