"""Posture task (DESIGN.md 2.3): joint-space PD toward a reference configuration.

    q̈* = −K_p (q ⊖ q_ref) − K_d (v − v_ref) + a_ref,    cost ½ ‖S q̈ − S q̈*‖²_W

``⊖`` is ``pin.difference`` (correct for continuous joints too) and S selects
the velocity coordinates of the chosen joints.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from .._validation import as_vector
from ..exceptions import InvalidParameterError
from ..kinematics import Kinematics
from .base import LeastSquaresTerm, Task, identity_weight


def _per_joint(name: str, value, size: int, *, nonnegative: bool = True) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a scalar or a {size}-vector, got {value!r}") from exc
    arr = np.full(size, float(arr)) if arr.ndim == 0 else as_vector(name, arr, size)
    if not np.all(np.isfinite(arr)) or (nonnegative and np.any(arr < 0)):
        raise InvalidParameterError(f"{name} must be finite and >= 0, got {arr}")
    return arr


class PostureTask(Task):
    """Joint PD toward ``q_ref`` on a selection of joints.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        q_ref: Reference configuration (rad or m), shape (nq,); default the
            configuration seen at the first :meth:`compute`.
        kp: Stiffness (1/s²), scalar or one per selected velocity coordinate.
        kd: Damping (1/s), same forms; default ``2 √kp``.
        weight: Diagonal weight, scalar or one per selected coordinate.
        joints: Names of the joints to regulate; default all controlled joints.
        name: Task name for logs.

    ``error`` is ``S (q ⊖ q_ref)`` (rad) and ``error_rate`` is ``S (v − v_ref)`` (rad/s).

    Raises:
        UnknownJointError: a joint name that is not controlled.
    """

    def __init__(self, robot, q_ref=None, *, kp=1.0, kd=None, weight=1.0, joints: Sequence[str] | None = None, name=None):
        super().__init__(robot.nv, name)
        self.robot = robot
        if joints is None:
            idx = np.arange(robot.nv)
        else:
            idx_list: list[int] = []
            for j in joints:
                start = robot.joint_index_v(j)
                nv_j = robot.model.joints[robot.model.getJointId(j)].nv
                idx_list.extend(range(start, start + nv_j))
            if len(set(idx_list)) != len(idx_list) or not idx_list:
                raise InvalidParameterError(f"joints must name distinct controlled joints, got {list(joints)}")
            idx = np.array(idx_list)
        self.indices = idx
        m = len(idx)
        self.S = np.eye(robot.nv)[idx]
        self.kp = _per_joint("kp", kp, m)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else _per_joint("kd", kd, m)
        w = _per_joint("weight", weight, m)
        self.W = np.diag(w)
        self.sqrt_W = np.diag(np.sqrt(w))
        if np.all(w == 1.0):
            self.W = self.sqrt_W = identity_weight(m)
        self.q_ref = None if q_ref is None else as_vector("q_ref", q_ref, robot.nq)
        self.v_ref = np.zeros(robot.nv)
        self.a_ref = np.zeros(robot.nv)

    def set_target(self, q_ref, v_ref=None, a_ref=None) -> None:
        """Reference configuration (nq,), velocity (nv,) (rad/s) and acceleration (nv,) (rad/s²)."""
        self.q_ref = as_vector("q_ref", q_ref, self.robot.nq)
        self.v_ref = np.zeros(self.robot.nv) if v_ref is None else as_vector("v_ref", v_ref, self.robot.nv)
        self.a_ref = np.zeros(self.robot.nv) if a_ref is None else as_vector("a_ref", a_ref, self.robot.nv)

    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Least-squares term of DESIGN.md 2.3 (no drift: joint space is flat)."""
        if self.q_ref is None:
            self.q_ref = kin.q.copy()
        idx = self.indices
        e = pin.difference(self.robot.model, self.q_ref, kin.q)[idx]
        ed = (kin.v - self.v_ref)[idx]
        b = -self.kp * e - self.kd * ed + self.a_ref[idx]
        return LeastSquaresTerm(self.S, b, self.W, self.sqrt_W, e, ed)
