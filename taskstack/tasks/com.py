"""Centre-of-mass position task: the CoM ``c`` tracks a reference in the world frame A.

With the CoM of the moving bodies ``c(q)`` (m, in A), its Jacobian
``J_c = ∂c/∂q`` (``pin.jacobianCenterOfMass``) and its drift ``J̇_c v`` (the CoM
acceleration at q̈ = 0, ``data.acom`` of ``pin.centerOfMass`` at the
acceleration level), the reference ``c_ref(t)`` with ``ċ_ref``, ``c̈_ref`` and a
selection S of world axes::

    e  = S (c − c_ref),    ė = S (J_c v − ċ_ref)
    c̈* = S c̈_ref − K_p e − K_d ė
    cost = ½ ‖S J_c q̈ + S J̇_c v − c̈*‖²_W

the PD law of every tracking term (docs/design.md#design-task-terms); the
base class :class:`~taskstack.tasks.base.KinematicTask` builds ``b``, ``W``,
``√W`` and the gains, this module only reads ``c``, ``J_c`` and the drift from
the step's :meth:`~taskstack.kinematics.Kinematics.center_of_mass` (computed
once per kinematics update, shared by every CoM task).

The model is the reduced, fixed-base arm of :class:`~taskstack.robots.RobotModel`:
``c`` is the CoM of the arm's moving links (locked joints' bodies, e.g. the
Panda's fingers, included; the fixed base link left out, Pinocchio's
convention), not the CoM of a whole robot standing on feet. Typical uses:
keep the arm's CoM over a mobile base's support (``axes="xy"``), or lower it
while carrying (``axes="z"``).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_vector
from ..exceptions import InvalidParameterError
from ..kinematics import Kinematics
from .base import KinematicTask, TaskKinematics

_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def _axes(axes) -> np.ndarray:
    if not isinstance(axes, str) or not axes or len(set(axes)) != len(axes) or not set(axes) <= set(_AXIS_INDEX):
        raise InvalidParameterError(
            f"axes must be distinct world axes among 'x', 'y', 'z' (e.g. 'xyz', 'xy'), got {axes!r}")
    return np.array([_AXIS_INDEX[a] for a in axes])


class CoMTask(KinematicTask):
    """The centre of mass of the arm tracks a world position on the chosen axes (1–3 DoF).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        target: Reference CoM position ``c_ref`` in A (m), shape (3,); default the CoM at
            the first :meth:`compute` (hold it). Components of unselected axes are ignored.
        axes: World axes to control, rows in this order: ``"xyz"`` (default), ``"xy"``
            (horizontal only, z free), ``"z"``, ...
        kp: Stiffness ``K_p`` (1/s²): scalar, one per selected axis, or a symmetric PSD matrix.
        kd: Damping ``K_d`` (1/s), same forms; default ``2 √K_p``.
        weight: ``W`` on the selected rows: scalar, per axis, or a symmetric PSD matrix.
        name: Task name for logs.

    ``error`` of the term is ``S (c − c_ref)`` (m) and ``error_rate`` ``S (ċ − ċ_ref)`` (m/s).

    Raises:
        InvalidParameterError: bad axes, gains, weight or reference (the message names it).
    """

    def __init__(self, robot, target=None, *, axes: str = "xyz", kp=1.0, kd=None, weight=1.0, name=None):
        self.axes = axes
        self._rows = _axes(axes)
        super().__init__(robot.nv, len(self._rows), kp=kp, kd=kd, weight=weight, name=name)
        self.robot = robot
        self._target: np.ndarray | None = None
        self._target_velocity = np.zeros(3)
        self._target_acceleration = np.zeros(3)
        if target is not None:
            self.set_target(target)

    def set_target(self, position, velocity=None, acceleration=None) -> None:
        """Reference ``c_ref`` (m), ``ċ_ref`` (m/s) and ``c̈_ref`` (m/s²) in A, each shape (3,)."""
        pos = as_vector("CoM target position", position, 3)
        vel = np.zeros(3) if velocity is None else as_vector("CoM target velocity", velocity, 3)
        acc = np.zeros(3) if acceleration is None else as_vector("CoM target acceleration", acceleration, 3)
        self._target, self._target_velocity, self._target_acceleration = pos, vel, acc  # all or nothing

    @property
    def target(self) -> np.ndarray | None:
        """The reference CoM position ``c_ref`` (m, in A), None until set or first computed."""
        return None if self._target is None else self._target.copy()

    def task_kinematics(self, kin: Kinematics) -> TaskKinematics:
        """``e = S (c − c_ref)``, ``ė = S (ċ − ċ_ref)``, ``J = S J_c``, drift ``S J̇_c v``, ``S c̈_ref``."""
        com = kin.center_of_mass()
        if self._target is None:
            self._target = com.position.copy()
        rows = self._rows
        return TaskKinematics((com.position - self._target)[rows], (com.velocity - self._target_velocity)[rows],
                              com.jacobian[rows], com.drift[rows], self._target_acceleration[rows])


__all__ = ["CoMTask"]
