"""Gaze task (docs/design.md#design-gaze): a camera's optical axis points at a (moving) target point.

A camera frame C is mounted on a robot frame F at a fixed offset ᶠH_C; its
optical axis is C's z axis. The gaze task is a direction task (eqs. 3.4–3.6)
with two points on the optical axis, ``r_1`` at C's origin and
``r_2 = r_1 + L a`` (``a`` the axis in F), and the relative reference
``δ_2 − δ_1 = L u``, ``u = (t − o_C) / ‖t − o_C‖``. Both points lie on the same
rigid body, so ``p_2 − p_1 = L R_F a`` depends on the orientation only: the
task is the direction task of :class:`~taskstack.tasks.reach.DirectionTask`
on F with axis ``a`` — rotation about the optical axis and the camera's
position stay exactly free.

Moving camera or target: ``u`` is recomputed every step from the measured
camera origin; its rate ``u̇ = (I − u uᵀ)(ṫ − ȯ_C) / ‖t − o_C‖`` (1/s) is fed
forward as the reference's angular velocity ``ω_u = u × u̇`` (rad/s). The
reference acceleration is not fed forward (first order), so a fast relative
motion leaves a small lag. ``L`` (m) sets the task's weight against others.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .._validation import as_rotation, as_vector
from ..exceptions import InvalidParameterError, UnknownRobotError
from ..kinematics import Kinematics
from ..robots import KNOWN_ROBOTS
from .base import LeastSquaresTerm
from .reach import DirectionTask
from .._fastmath import cross


class CameraMount(NamedTuple):
    """Where a camera sits: parent robot frame and the fixed placement ᶠH_C (optical axis = C's z)."""

    frame: str
    placement: pin.SE3


def camera_mount(spec) -> CameraMount:
    """The :class:`CameraMount` of a :class:`taskstack.robots.CameraSpec` (frame, origin in m, roll-pitch-yaw in rad)."""
    rotation = np.eye(3) if not any(spec.rpy) else pin.rpy.rpyToMatrix(*(float(a) for a in spec.rpy))
    return CameraMount(spec.frame, pin.SE3(rotation, np.array(spec.position, dtype=float)))


#: Default wrist cameras, one per robot with a setup (:data:`taskstack.robots.KNOWN_ROBOTS`, its ``camera``):
#: e.g. the Panda's on the hand, looking along the gripper's approach axis; the UR5's on the flange (tool0),
#: looking along its normal.
DEFAULT_CAMERAS: dict[str, CameraMount] = {name: camera_mount(spec.setup.camera)
                                           for name, spec in KNOWN_ROBOTS.items() if spec.setup is not None}


def default_camera(robot) -> CameraMount:
    """The default camera of ``robot`` (by its name): the ``camera`` of its :class:`taskstack.robots.RobotSetup`.

    Raises:
        UnknownRobotError: the robot has no default camera; give a CameraMount.
    """
    if robot.name not in DEFAULT_CAMERAS:
        raise UnknownRobotError(robot.name, DEFAULT_CAMERAS,
                                hint="no default camera for this robot; pass camera=CameraMount(frame, placement)")
    return DEFAULT_CAMERAS[robot.name]


class GazeTask(DirectionTask):
    """The optical axis of a camera on the robot points at a target point (2 DoF).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        target: Point to look at, in the world frame A (m).
        camera: A :class:`CameraMount`; default :func:`default_camera` (the robots with a setup).
        length: ``L`` (m), distance of the second axis point; scales the weight.
        kp, kd, weight, name: as in :class:`~taskstack.tasks.task_points.TaskPoints`.

    ``error`` of the term is that of the two axis points (m); :meth:`gaze_angle`
    gives the angle between the optical axis and the line of sight (rad).

    Raises:
        InvalidParameterError: non-finite target, or the target at the camera origin.
    """

    def __init__(self, robot, target, *, camera: CameraMount | None = None, length: float = 0.1,
                 kp=1.0, kd=None, weight=1.0, name=None):
        self.camera = default_camera(robot) if camera is None else camera
        if not isinstance(self.camera, CameraMount):
            raise InvalidParameterError(f"camera must be a CameraMount(frame, placement), got {camera!r}")
        placement = self.camera.placement
        as_rotation("camera placement rotation", placement.rotation)
        self._camera_origin_in_f = as_vector("camera placement translation", placement.translation, 3)
        axis = placement.rotation[:, 2]
        self._target = as_vector("gaze target", target, 3)
        self._target_velocity = np.zeros(3)
        super().__init__(robot, self.camera.frame, axis, axis=axis, length=length, kp=kp, kd=kd,
                         weight=weight, name=name)

    def set_target(self, direction, angular_velocity=None, angular_acceleration=None) -> None:
        """Direction-task setter (used internally each step); use :meth:`set_gaze_target` to aim."""
        super().set_target(direction, angular_velocity, angular_acceleration)

    def set_gaze_target(self, point, velocity=None) -> None:
        """Point to look at (m) and its velocity (m/s), in A."""
        self._target = as_vector("gaze target", point, 3)
        self._target_velocity = np.zeros(3) if velocity is None else as_vector("gaze target velocity", velocity, 3)

    @property
    def target(self) -> np.ndarray:
        """The point looked at (m, in A)."""
        return self._target.copy()

    @property
    def target_velocity(self) -> np.ndarray:
        """Velocity of the point looked at (m/s, in A)."""
        return self._target_velocity.copy()

    def camera_pose(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(o_C (m), optical axis in A, ȯ_C (m/s)) at the current state."""
        fs = kin.frame(self.frame_id)
        rot = fs.rotation
        offset = rot.dot(self._camera_origin_in_f)
        origin = fs.position + offset
        omega_w = rot.dot(fs.velocity[3:])
        origin_velocity = rot.dot(fs.velocity[:3]) + cross(omega_w, offset)
        return origin, rot.dot(self.axis), origin_velocity

    def line_of_sight(self, kin: Kinematics, point=None) -> tuple[np.ndarray, float]:
        """Unit vector from the camera origin to ``point`` (m, in A; default the target), and the distance (m)."""
        target = self._target if point is None else as_vector("gaze point", point, 3)
        origin, _, _ = self.camera_pose(kin)
        delta = target - origin
        dist = float(np.linalg.norm(delta))
        if dist < 1e-6:
            raise InvalidParameterError(f"gaze point {target} coincides with the camera origin {origin}")
        return delta / dist, dist

    def gaze_angle(self, kin: Kinematics, point=None) -> float:
        """Angle (rad) between the optical axis and the line of sight to ``point`` (m, in A; default
        the target): how far the camera looks off a point, whatever it is currently aimed at."""
        u, _ = self.line_of_sight(kin, point)
        _, axis, _ = self.camera_pose(kin)
        return float(np.arccos(np.clip(axis.dot(u), -1.0, 1.0)))

    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Re-aim the direction reference at the target from the measured camera pose, then eq. (3.2)."""
        origin, _, origin_velocity = self.camera_pose(kin)
        delta = self._target - origin
        dist = float(np.linalg.norm(delta))
        if dist < 1e-6:
            raise InvalidParameterError(f"gaze target {self._target} coincides with the camera origin {origin}")
        u = delta / dist
        u_dot = (self._target_velocity - origin_velocity - u * u.dot(self._target_velocity - origin_velocity)) / dist
        # What set_target(u, angular_velocity=u × u̇) computes for the relative points [0, L u], written
        # directly (this runs every step): with ω = u × u̇ and u·u̇ = 0, ω × u = u̇ and
        # ω × (ω × u) = −‖u̇‖² u, so ḋ = [0, L u̇] and d̈ = [0, −L ‖u̇‖² u].
        L = self.length
        self.direction = u
        ref_pos = np.zeros((2, 3))
        ref_vel = np.zeros((2, 3))
        ref_acc = np.zeros((2, 3))
        ref_pos[1] = L * u
        ref_vel[1] = L * u_dot
        ref_acc[1] = (-L * u_dot.dot(u_dot)) * u
        self._ref_pos, self._ref_vel, self._ref_acc = ref_pos, ref_vel, ref_acc
        return super().compute(kin)
