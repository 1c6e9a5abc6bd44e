"""Joint torque limits as rows on q̈: the QP only commands accelerations the motors can deliver.

The computed-torque execution (:mod:`taskstack.envs.tracking`, for instance) applies
``τ = M(q) q̈ + h(q, v)`` (N·m; M the joint-space inertia, h the Coriolis,
centrifugal and gravity torques, from the same URDF as PyBullet's model), and
PyBullet's world clips τ to the URDF effort limits. A q̈ inside the joint
bounds' acceleration box can still ask for more: the Panda's second joint
needs up to 1.4× its 87 N·m for ``|q̈_i| ≤ 10`` rad/s² on every joint in some
configurations (gravity alone takes up to 65 % of it). The clipped torque
then leaves the commanded q̈ unrealized, the other joints get the inertial
coupling of the missing torque, and the measured speeds overshoot the
velocity bounds the QP computed (up to 1.8× the limits measured under
adversarial actions). :class:`TorqueLimits` hands the QP the rows::

    −s τ_max − h(q, v) ≤ M(q) q̈ ≤ s τ_max − h(q, v)         (N·m; q̈ in rad/s²)

with ``s < 1`` the share of each limit the QP may use; the rest is left for
the execution's joint PD, which corrects what the model misses.

The environments (:mod:`taskstack.envs`) make it a hard term of every stack, because their simulated
world clips torques the way a real drive does.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ._validation import as_scalar
from .constraints import LinearInequality
from .exceptions import InvalidParameterError
from .inequalities import InequalityTerm

__all__ = ["TorqueLimits"]


class TorqueLimits(InequalityTerm):
    """Rows ``−s τ_max − h ≤ M(q) q̈ ≤ s τ_max − h`` (N·m) at the step's (q, v) (module docstring).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`; its URDF effort limits are τ_max.
        share: The share ``s`` of each effort limit the QP may command, in (0, 1]; default 0.9.
        name: Term name.

    Raises:
        InvalidParameterError: a share outside (0, 1], or effort limits that are not finite and > 0.
    """

    def __init__(self, robot, *, share: float = 0.9, name: str | None = None):
        super().__init__(robot.nv, name)
        share = as_scalar("share", share, minimum=0.0, strict=True)
        if share > 1.0:
            raise InvalidParameterError(f"share must be in (0, 1], got {share}")
        effort = robot.effort_limit
        if not np.all(np.isfinite(effort) & (effort > 0)):
            raise InvalidParameterError(f"robot {robot.name!r} needs finite effort limits > 0 (N·m), "
                                        f"its URDF has {effort}")
        self.robot = robot
        self.share = share
        self.tau_max = share * effort
        self._data = robot.model.createData()

    def compute(self, kin) -> LinearInequality:
        """The rows at the kinematics' (q, v): C = M(q) (kg·m²), bounds ``±s τ_max − h(q, v)`` (N·m)."""
        model, data = self.robot.model, self._data
        M = pin.crba(model, data, kin.q)
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        h = pin.nonLinearEffects(model, data, kin.q, kin.v)
        return LinearInequality(M, -self.tau_max - h, self.tau_max - h)
