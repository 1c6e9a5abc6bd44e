"""SE(3) task of thesis eq. (3.1), derived in section 2.2.3 (docs/design.md#design-se3).

With ``B = ᴬH_B`` (robot frame), reference ``D = ᴬH_D``, spatial twists
``v_B``, ``v_D`` (``pin.WORLD``, eq. 2.12), the reference's spatial
acceleration ``v̇_D``, scalar gains ``k_p`` (1/s²), ``k_d`` (1/s) and a 6×6
weight W::

    ẍ*   = k_p ᴬX_B log(B⁻¹ D)^∨ + k_d (v_D − v_B) + v̇_D − v_B × v_D
    cost = ½ ‖ᴬJ_{A,B} q̈ + ᴬJ̇ v − ẍ*‖²_W

``log(B⁻¹D)^∨`` is ``pin.log6(B.actInv(D))`` (a body twist of B), mapped to a
spatial twist by ``ᴬX_B = B.toActionMatrix()`` (eq. 2.15); ``v_B × v_D`` is
the spatial motion cross product.

The term is a plain :class:`~taskstack.tasks.base.Task`, not a
:class:`~taskstack.tasks.base.KinematicTask`: the law acts on the spatial
screw error and adds the cross term, while the reported ``error`` is the
readable ``[o_B − o_D; log3(R_Dᵀ R_B)]``; it shares the weight and damping
helpers of :mod:`taskstack.tasks.base`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .._validation import as_scalar, as_vector
from ..kinematics import Kinematics
from .base import LeastSquaresTerm, Task, as_weight, critical_damping
from .reach import _as_se3
from .._fastmath import cross


def spatial_twist(origin, origin_velocity, angular_velocity) -> np.ndarray:
    """Spatial twist ``[ȯ − ω × o; ω]`` of a frame from its origin ``o`` (m), origin velocity ``ȯ`` (m/s) and ``ω`` (rad/s), all in A."""
    o = as_vector("origin", origin, 3)
    od = as_vector("origin_velocity", origin_velocity, 3)
    w = as_vector("angular_velocity", angular_velocity, 3)
    return np.concatenate([od - cross(w, o), w])


def spatial_acceleration(origin, origin_velocity, angular_velocity, origin_acceleration, angular_acceleration) -> np.ndarray:
    """Time derivative of :func:`spatial_twist`: ``[ö − ω̇ × o − ω × ȯ; ω̇]`` (m/s², rad/s²)."""
    o = as_vector("origin", origin, 3)
    od = as_vector("origin_velocity", origin_velocity, 3)
    w = as_vector("angular_velocity", angular_velocity, 3)
    odd = as_vector("origin_acceleration", origin_acceleration, 3)
    wd = as_vector("angular_acceleration", angular_acceleration, 3)
    return np.concatenate([odd - cross(wd, o) - cross(w, od), wd])


class SE3Task(Task):
    """A robot frame B tracks a reference pose D with the SE(3) control law of eq. (3.1).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        frame: Robot frame B.
        target: Reference pose ᴬH_D (``pin.SE3`` or 4×4 matrix).
        kp: Scalar stiffness ``k_p`` (1/s²).
        kd: Scalar damping ``k_d`` (1/s); default ``2 √k_p``.
        weight: 6×6 PSD weight (scalar, 6-vector or matrix) on the spatial
            acceleration ``[linear; angular]``.
        name: Task name for logs.

    ``error`` of the returned term is ``[o_B − o_D; log3(R_Dᵀ R_B)]`` (m, rad):
    the position error in A and the rotation vector from D to B (in D);
    ``error_rate`` is ``[ȯ_B − ȯ_D; ω_B − ω_D]`` (m/s, rad/s) in A.
    """

    def __init__(self, robot, frame: str, target, *, kp: float = 1.0, kd: float | None = None, weight=1.0, name=None):
        super().__init__(robot.nv, name)
        self.robot = robot
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.kp = as_scalar("kp", kp, minimum=0.0)
        self.kd = critical_damping(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self.W, self.sqrt_W = as_weight("weight", weight, 6)
        self.set_target(target)

    def set_target(self, target, twist=None, acceleration=None) -> None:
        """Reference pose ᴬH_D with its spatial twist ``v_D`` (m/s, rad/s) and spatial acceleration ``v̇_D``.

        Build ``v_D`` from an origin velocity with :func:`spatial_twist` and
        ``v̇_D`` with :func:`spatial_acceleration`.
        """
        pose = _as_se3("target", target)
        v_D = np.zeros(6) if twist is None else as_vector("twist", twist, 6)
        a_D = np.zeros(6) if acceleration is None else as_vector("acceleration", acceleration, 6)
        self.target, self.target_twist, self.target_acceleration = pose, v_D, a_D  # all or nothing

    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Least-squares term of eq. (3.1) from the frame's ``pin.WORLD`` kinematics."""
        st = kin.spatial_frame(self.frame_id)
        B, D = st.placement, self.target
        v_B, v_D = st.velocity, self.target_twist
        err_body = pin.log6(B.actInv(D)).vector
        motion_cross = pin.Motion(v_B).cross(pin.Motion(v_D)).vector
        desired = (
            self.kp * B.toActionMatrix().dot(err_body)
            + self.kd * (v_D - v_B)
            + self.target_acceleration
            - motion_cross
        )
        b = desired - st.drift
        # Interpretable errors: origin offset and rotation vector, and their rates.
        o_B, o_D = B.translation, D.translation
        w_B, w_D = v_B[3:], v_D[3:]
        error = np.concatenate([o_B - o_D, pin.log3(D.rotation.T @ B.rotation)])
        error_rate = np.concatenate(
            [(v_B[:3] + cross(w_B, o_B)) - (v_D[:3] + cross(w_D, o_D)), w_B - w_D]
        )
        return LeastSquaresTerm(st.jacobian, b, self.W, self.sqrt_W, error, error_rate)
