"""Posture task (docs/design.md#design-posture): joint-space PD toward a reference configuration.

    q̈* = −K_p (q ⊖ q_ref) − K_d (v − v_ref) + a_ref,    cost ½ ‖S q̈ − S q̈*‖²_W

``⊖`` is ``pin.difference`` (correct for continuous joints too) and S selects
the velocity coordinates of the chosen joints. Joint space is flat: ``J = S``
and no drift, so the term is a :class:`~taskstack.tasks.base.KinematicTask`
that states ``e``, ``ė``, ``S`` and ``S a_ref`` only.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from .._validation import as_vector
from ..exceptions import InvalidParameterError
from ..kinematics import Kinematics
from .base import KinematicTask, TaskKinematics


class PostureTask(KinematicTask):
    """Joint PD toward ``q_ref`` on a selection of joints.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        q_ref: Reference configuration (rad or m), shape (nq,); default the
            configuration seen at the first :meth:`compute`.
        kp: Stiffness (1/s²): scalar, one per selected velocity coordinate, or a symmetric PSD
            matrix on the selected coordinates.
        kd: Damping (1/s), same forms; default ``2 √kp``.
        weight: Weight: scalar, one per selected coordinate (diagonal), or a symmetric PSD matrix.
        joints: Names of the joints to regulate; default all controlled joints.
        name: Task name for logs.

    ``error`` is ``S (q ⊖ q_ref)`` (rad) and ``error_rate`` is ``S (v − v_ref)`` (rad/s).

    Raises:
        UnknownJointError: a joint name that is not controlled.
        InvalidParameterError: repeated joints, a bad gain, weight or reference (named).
    """

    def __init__(self, robot, q_ref=None, *, kp=1.0, kd=None, weight=1.0, joints: Sequence[str] | None = None, name=None):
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
        super().__init__(robot.nv, len(idx), kp=kp, kd=kd, weight=weight, name=name)
        self.indices = idx
        self._every_joint = np.array_equal(idx, np.arange(robot.nv))  # the step then skips two selections
        self.S = np.eye(robot.nv)[idx]
        self.q_ref = None if q_ref is None else as_vector("q_ref", q_ref, robot.nq)
        self.v_ref = np.zeros(robot.nv)
        self.a_ref = np.zeros(robot.nv)

    def set_target(self, q_ref, v_ref=None, a_ref=None) -> None:
        """Reference configuration (nq,), velocity (nv,) (rad/s) and acceleration (nv,) (rad/s²)."""
        nq, nv = self.robot.nq, self.robot.nv
        q = as_vector("q_ref", q_ref, nq)
        v = np.zeros(nv) if v_ref is None else as_vector("v_ref", v_ref, nv)
        a = np.zeros(nv) if a_ref is None else as_vector("a_ref", a_ref, nv)
        self.q_ref, self.v_ref, self.a_ref = q, v, a  # a bad argument leaves the previous reference

    def task_kinematics(self, kin: Kinematics) -> TaskKinematics:
        """``e = S (q ⊖ q_ref)``, ``ė = S (v − v_ref)``, ``J = S``, no drift, ``ẍ_ref = S a_ref``."""
        if self.q_ref is None:
            self.q_ref = kin.q.copy()
        e = pin.difference(self.robot.model, self.q_ref, kin.q)
        e_dot, a_ref = kin.v - self.v_ref, self.a_ref
        if not self._every_joint:
            idx = self.indices
            e, e_dot, a_ref = e[idx], e_dot[idx], a_ref[idx]
        return TaskKinematics(e, e_dot, self.S, 0.0, a_ref)
