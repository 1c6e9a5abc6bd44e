"""Inequality-type terms: rows ``lower ≤ C q̈ ≤ upper`` evaluated from the step's kinematics.

An inequality term is a hard constraint (level 0, holds in every QP) or an
inequality task at a level of the strict hierarchy, where it gets a slack
(docs/design.md#design-stack). Terms here:

* :class:`JointBounds` — position (with braking/viability), velocity and
  acceleration bounds for the semi-implicit Euler integrator (docs/design.md#design-joint-bounds);
* :class:`PointHalfSpace` — a point on a robot frame stays on one side of a
  plane (keep the hand above a table), an acceleration-level distance row.
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod

import numpy as np

from ._joint_bound_kernels import joint_acceleration_bounds
from ._validation import as_scalar, as_vector
from .constraints import LinearInequality
from .exceptions import InvalidParameterError
from .kinematics import Kinematics
from .tasks.task_points import TaskPoints

_counter = itertools.count()


class InequalityTerm(ABC):
    """Base class of inequality terms on q̈.

    Attributes:
        name: Identifier used in logs and by stacks.
        nv: Number of velocity DoF.
        is_box: True if ``C`` is the identity (bounds on each q̈_i), which
            lets a stack project its solution onto the box exactly.
    """

    is_box = False

    def __init__(self, nv: int, name: str | None = None):
        self.nv = nv
        self.name = name if name is not None else f"{type(self).__name__}_{next(_counter)}"

    @abstractmethod
    def compute(self, kin: Kinematics) -> LinearInequality:
        """Rows ``lower ≤ C q̈ ≤ upper`` at the current state."""

    def distance(self, kin: Kinematics) -> float:
        """Signed margin of the constraint at the current state (units of the term), for switching conditions.

        The base class has none and raises :class:`TypeError`; terms with a
        scalar distance override it.
        """
        raise TypeError(f"{type(self).__name__} has no scalar distance")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def _bound_vector(name: str, value, size: int) -> np.ndarray:
    """A per-joint bound vector: finite values or ±inf (unbounded), never NaN."""
    arr = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    if np.isnan(arr).any():
        raise InvalidParameterError(f"{name} must not contain NaN, got {arr}")
    return arr


class JointBounds(InequalityTerm):
    """Joint position, velocity and acceleration bounds for semi-implicit Euler (docs/design.md#design-joint-bounds).

    With ``v⁺ = v + δt q̈`` and ``q⁺ = q + δt v⁺``, every row bounds q̈ (rad/s²):

    * acceleration: ``a_min ≤ q̈ ≤ a_max``;
    * velocity: ``v_min ≤ v⁺ ≤ v_max``;
    * position with braking (viability, Del Prete, RA-L 3(1) 2018): the next
      state must still be able to stop before ``q_max`` with deceleration
      ``a_max``: ``(v⁺)² ≤ 2 a_max (q_max − q⁺)``. Substituting
      ``q⁺ = q + δt v⁺`` gives ``v⁺² + 2 a δt v⁺ − 2 a (q_max − q) ≤ 0``, i.e.
      ``v⁺ ≤ −a δt + √(a² δt² + 2 a (q_max − q))`` — linear in q̈. It implies
      ``q⁺ ≤ q_max``, and it stays feasible with ``q̈ = −a_max`` whenever the
      current state satisfies it (the continuous stopping distance ``v²/2a``
      bounds the discrete one from above), so the bounds never make the QP
      infeasible from a viable state. The lower bound is symmetric.

    If the state is not viable (started outside the bounds, or the robot was
    pushed), the rows for that joint collapse to the most braking admissible
    acceleration, so the QP stays feasible and the joint returns.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel` (joints with nq = nv = 1;
            continuous joints get no position bound).
        dt: Control period δt (s) of the integrator in use.
        position_lower, position_upper: q bounds (rad or m), default URDF limits.
        velocity_limit: ``|v|`` bound (rad/s), default URDF velocity limits.
        acceleration_limit: ``|q̈|`` bound (rad/s²), scalar or per joint; URDFs
            carry none, default 10 rad/s².
        position_margin: Distance kept from the URDF position limits (rad).
        name: Term name.

    Raises:
        InvalidParameterError: non-positive dt or limits, lower ≥ upper.
    """

    is_box = True

    def __init__(self, robot, dt: float, *, position_lower=None, position_upper=None, velocity_limit=None,
                 acceleration_limit=10.0, position_margin: float = 0.0, name: str | None = None):
        super().__init__(robot.nv, name)
        model = robot.model
        self.robot = robot
        self.dt = as_scalar("dt", dt, minimum=0.0, strict=True)
        nv = robot.nv
        # q index of each velocity coordinate for 1-DoF joints; continuous joints (nq=2) are unbounded.
        self._q_index = robot.bounded_q_index()
        bounded = self._q_index >= 0
        lo_urdf = np.full(nv, -np.inf)
        hi_urdf = np.full(nv, np.inf)
        lo_urdf[bounded] = model.lowerPositionLimit[self._q_index[bounded]]
        hi_urdf[bounded] = model.upperPositionLimit[self._q_index[bounded]]
        margin = as_scalar("position_margin", position_margin, minimum=0.0)
        self.q_min = (lo_urdf + margin) if position_lower is None else _bound_vector("position_lower", position_lower, nv)
        self.q_max = (hi_urdf - margin) if position_upper is None else _bound_vector("position_upper", position_upper, nv)
        if np.any(self.q_min >= self.q_max):
            bad = np.flatnonzero(self.q_min >= self.q_max)
            raise InvalidParameterError(f"position bounds need lower < upper; joints {bad.tolist()} have "
                                        f"lower={self.q_min[bad]} upper={self.q_max[bad]}")
        v_lim = model.velocityLimit.copy() if velocity_limit is None else np.broadcast_to(np.asarray(velocity_limit, dtype=float), (nv,)).copy()
        a_lim = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (nv,)).copy()
        for label, arr in (("velocity_limit", v_lim), ("acceleration_limit", a_lim)):
            if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise InvalidParameterError(f"{label} must be finite and > 0 per joint, got {arr}")
        self.v_max = v_lim
        self.a_max = a_lim
        self._q_is_v = model.nq == nv and bool(np.all(self._q_index == np.arange(nv)))
        self._eye = np.eye(nv)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Positions of the velocity coordinates (rad), NaN-free: continuous joints give 0."""
        out = np.zeros(self.nv)
        b = self._q_index >= 0
        out[b] = q[self._q_index[b]]
        return out

    def bounds(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds on q̈ (rad/s²) at state (q, v), each shape (nv,)."""
        qj = q if self._q_is_v else self.joint_positions(q)
        return joint_acceleration_bounds(qj, v, self.q_min, self.q_max, self.v_max, self.a_max, self.dt)

    def compute(self, kin: Kinematics) -> LinearInequality:
        """Box rows ``lower ≤ I q̈ ≤ upper`` at the kinematics' (q, v)."""
        lower, upper = self.bounds(kin.q, kin.v)
        return LinearInequality(self._eye, lower, upper)

    def distance(self, kin: Kinematics) -> float:
        """Smallest distance to a position bound over the joints (rad)."""
        qj = self.joint_positions(kin.q)
        return float(np.min(np.minimum(qj - self.q_min, self.q_max - qj)))


class PointHalfSpace(InequalityTerm):
    """A point on a robot frame stays on the positive side of a plane, at distance ≥ ``d_s``.

    The signed distance of point ``p`` (on ``frame`` at body coordinates
    ``r``) to the plane through ``origin`` with unit normal ``n`` is
    ``d = nᵀ (p − origin)`` (m), with ``ḋ = nᵀ J v`` and ``d̈ = nᵀ (J q̈ + a)``
    (J, a: the point Jacobian and drift of eq. 3.2). The row keeps the
    second-order barrier of docs/design.md#design-collision::

        d̈ + k_d ḋ + k_p (d − d_s) ≥ 0   ⇔   nᵀJ q̈ ≥ −nᵀa − k_d ḋ − k_p (d − d_s)

    (units: m/s² on both sides; k_p in 1/s², k_d in 1/s). With ``k_d = 2√k_p``
    the distance approaches ``d_s`` critically damped and does not cross it.
    """

    def __init__(self, robot, frame: str, origin, normal, *, point=(0.0, 0.0, 0.0), safety_distance: float = 0.0,
                 kp: float = 100.0, kd: float | None = None, name: str | None = None):
        super().__init__(robot.nv, name)
        self.origin = as_vector("origin", origin, 3)
        n = as_vector("normal", normal, 3)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            raise InvalidParameterError(f"normal must be non-zero, got {n}")
        self.normal = n / norm
        self.safety_distance = as_scalar("safety_distance", safety_distance, minimum=0.0)
        self.kp = as_scalar("kp", kp, minimum=0.0, strict=True)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self._point = TaskPoints(robot, frame, as_vector("point", point, 3)[None], name=f"{self.name}/point")

    def signed_distance(self, kin: Kinematics) -> tuple[float, float, np.ndarray, float]:
        """(d, ḋ, nᵀJ, nᵀa): distance (m), its rate (m/s), its Jacobian (1/rad·m) and drift (m/s²)."""
        x, xd, A, drift = self._point.point_kinematics(kin)
        n = self.normal
        return float(n @ (x[0] - self.origin)), float(n @ xd[0]), n @ A, float(n @ drift[0])

    def compute(self, kin: Kinematics) -> LinearInequality:
        """One row ``nᵀJ q̈ ≥ −nᵀa − k_d ḋ − k_p (d − d_s)``."""
        d, dd, row, drift = self.signed_distance(kin)
        lower = -drift - self.kd * dd - self.kp * (d - self.safety_distance)
        return LinearInequality(row[None], np.array([lower]), np.array([np.inf]))

    def distance(self, kin: Kinematics) -> float:
        """Signed distance ``d`` of the point to the plane (m)."""
        return self.signed_distance(kin)[0]
