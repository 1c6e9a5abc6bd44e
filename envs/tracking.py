"""Low-level loop: the QP's q̈ executed in PyBullet by computed torque.

Each control step reads the *measured* PyBullet state (q, v), asks the
taskstack controller for q̈, and holds q̈ over the control step's ``n``
physics substeps of ``h`` s. The joint references are the trajectory that
constant q̈ produces from the measured state under PyBullet's own
semi-implicit Euler substeps, after k substeps::

    v_ref,k = v + k h q̈,      q_ref,k = q ⊕ (k h v + ½ k (k + 1) h² q̈)        (rad/s, rad)

where ``⊕`` is ``pin.integrate``: a 1-DoF joint's coordinate moves by the
displacement itself (``q + Δ``), a continuous joint's ``(cos θ, sin θ)`` pair
turns by it (PyBullet integrates the joint's angle θ the same way, so the
reference is still exactly the simulated motion). On a robot without
continuous joints q is a vector space and the references are computed as the
plain sums (:meth:`TrackedExecution.references`). At every substep the
torque is computed from the current measured state (q_m, v_m) and the
reference at the same instant::

    τ = RNEA(q_m, v_m, q̈ + K_p (q_ref,k ⊖ q_m) + K_d (v_ref,k − v_m))        (N·m)

i.e. inverse dynamics of the commanded acceleration on the same URDF as
PyBullet's model, plus a joint PD that only corrects what the model misses
(with an exact model it is zero: the reference *is* the simulated motion).

Why from the measured state: the QP's joint bounds (the design document, section 2.5,
:class:`taskstack.JointBounds`) are computed at the measured state, so they
bound the motion that starts there. References integrated from the previous
*reference* instead drift from the measured state (a contact, a saturated
torque, a phase switch); the PD then pulls the arm towards a reference the
bounds never saw, and the measured joint speeds exceeded their limits by up
to 3.6× without any contact (and positions their limits). A reference
restarted at the measured state cannot wind up against a joint stop either.

The joint tracking error ``‖q_ref,n ⊖ q‖∞`` (rad), read at the start of the
next control step, is how far one control period ended from where its q̈
should have taken the arm. With ``control="position"`` PyBullet's position motors
get the references instead (no feed-forward): the position of the substep's
start and the velocity of its end (see :meth:`TrackedExecution.control_step`).

Every substep ends with a reading of the measured state; :class:`LimitExcess`
records the largest joint speed ratio ``max_i |v_i| / v_max,i`` and the
largest excess of a joint position beyond its URDF limits over the control
step's substeps.

:class:`JointTargetController` is the QP-free controller of the joint action
mode: a critically damped joint PD towards a target, its q̈ kept inside the
same joint bounds as the QP's, executed the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from taskstack._validation import as_scalar, as_vector
from taskstack.exceptions import InvalidParameterError
from taskstack.solvers.backends import SolveStatus

#: How references are executed: computed torque, or PyBullet's position motors.
CONTROL_MODES = ("torque", "position")


def substep_position_gap(control_dt: float, physics_dt: float, acceleration: float) -> float:
    """Largest gap (rad) between where the QP's integrator and the physics put a joint after one control period.

    The QP's joint bounds (the design document, section 2.5) model a period as one semi-implicit Euler step,
    ``q⁺ = q + δt v + δt² q̈``; ``n = δt / h`` physics substeps of constant q̈ give
    ``q_n = q + δt v + c δt² q̈`` with ``c = (n + 1) / (2n)`` (module docstring), so the two differ
    by ``(1 − c) δt² |q̈| ≤ (1 − c) δt² a``. While braking towards a limit the physics travels that much
    further than the QP planned: a joint bounded that far inside its URDF limits stays inside them.

    Args:
        control_dt: Control period δt (s), a multiple of ``physics_dt``.
        physics_dt: Physics step h (s).
        acceleration: The joint bounds' acceleration limit a (rad/s²).
    """
    n = int(round(control_dt / physics_dt))
    return (1.0 - (n + 1) / (2.0 * n)) * control_dt ** 2 * acceleration


class LimitExcess(NamedTuple):
    """How far measured joint states went beyond the URDF limits (the largest over the states seen).

    Attributes:
        speed_ratio: ``max_i |v_i| / v_max,i`` (unitless; ≤ 1 within the velocity limits).
        position_excess_rad: ``max_i max(q_i − q_upper,i, q_lower,i − q_i, 0)`` (rad; 0 within the limits).
    """

    speed_ratio: float
    position_excess_rad: float

    def worst(self, other: "LimitExcess") -> "LimitExcess":
        """The entry-wise larger of two excesses."""
        return LimitExcess(max(self.speed_ratio, other.speed_ratio),
                           max(self.position_excess_rad, other.position_excess_rad))


class JointLimits:
    """URDF joint limits of a robot and the :class:`LimitExcess` of measured states against them.

    Position limits bound the coordinates of 1-DoF joints
    (:meth:`taskstack.robots.RobotModel.bounded_coordinates`); a continuous joint has none (its URDF ``limit``
    gives only effort and velocity), so its ``(cos θ, sin θ)`` pair gets the bounds (−∞, ∞).

    Args:
        robot: The taskstack robot.

    Raises:
        InvalidParameterError: a velocity limit that is not finite and > 0 (no ratio to report).
    """

    def __init__(self, robot):
        self.lower = robot.lower_position_limit
        self.upper = robot.upper_position_limit
        if robot.nq != robot.nv:
            bounded = robot.bounded_coordinates()
            self.lower[~bounded], self.upper[~bounded] = -np.inf, np.inf
        self.velocity = robot.velocity_limit
        if not np.all(np.isfinite(self.velocity) & (self.velocity > 0)):
            raise InvalidParameterError(f"robot {robot.name!r} needs finite velocity limits > 0 (rad/s), "
                                        f"its URDF has {self.velocity}")

    def excess(self, q, v) -> LimitExcess:
        """:class:`LimitExcess` of measured states: q of shape (nq,) (taskstack's coordinates, rad or m), v (rad/s)
        of shape (nv,), or (k, nq) and (k, nv) for k states."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        beyond = max(float(np.max(q - self.upper)), float(np.max(self.lower - q)), 0.0)
        return LimitExcess(float(np.max(np.abs(v) / self.velocity)), beyond)


class ComputedTorque:
    """Inverse dynamics of a commanded q̈ with a joint PD on references.

    Args:
        robot: The taskstack robot (its reduced model gives M(q) and h(q, v)).
        kp: PD stiffness (1/s²); default 400.
        kd: PD damping (1/s); default ``2 √kp``.
    """

    def __init__(self, robot, kp: float = 400.0, kd: float | None = None):
        self.robot = robot
        self.kp = as_scalar("kp", kp, minimum=0.0)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self._data = robot.model.createData()

    def torque(self, q, v, q_ref, v_ref, qdd) -> np.ndarray:
        """τ (N·m) for measured (q, v), references (q_ref, v_ref) and commanded q̈ (rad/s²)."""
        model = self.robot.model
        a = qdd + self.kp * pin.difference(model, q, q_ref) + self.kd * (v_ref - v)
        return pin.rnea(model, self._data, q, v, a)


class JointTargetOutput(NamedTuple):
    """What :meth:`JointTargetController.step` returns: q̈ (rad/s²) and an always-optimal status."""

    qdd: np.ndarray
    status: SolveStatus


class JointTargetController:
    """QP-free joint controller: ``q̈ = clip(k_p (q_target ⊖ q) − k_d v, l, u)`` at the measured (q, v).

    The baseline of the joint action mode: no task terms. The PD's q̈ is
    clipped into the box ``l ≤ q̈ ≤ u`` of ``bounds`` (a
    :class:`taskstack.JointBounds`: acceleration, velocity and braking
    position bounds, the design document, section 2.5) at the measured state: the solution of
    ``min ‖q̈ − q̈_PD‖²`` subject to that box (its rows are independent), i.e.
    the same hard joint bounds as the QP of the references mode. Without
    them a PD pressed against the floor by a target beyond it winds up
    torque and whips the arm off at several times its speed limits.

    Args:
        robot: The taskstack robot.
        target: Initial joint target (rad).
        kp: Stiffness (1/s²), default 25 (5 rad/s bandwidth, as the reach task's gain).
        kd: Damping (1/s), default ``2 √kp`` (critically damped).
        bounds: The joint bounds (its ``dt`` the control period); ``None``: none (the PD alone).
    """

    def __init__(self, robot, target, kp: float = 25.0, kd: float | None = None, bounds=None):
        self.robot = robot
        self.kp = as_scalar("kp", kp, minimum=0.0)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self.bounds = bounds
        self.set_target(target)

    def set_target(self, target) -> None:
        """Joint target (rad), shape (nq,)."""
        self.target = as_vector("joint target", target, self.robot.nq).copy()

    def step(self, q, v) -> JointTargetOutput:
        """q̈ (rad/s²) at the measured (q, v)."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        qdd = self.kp * pin.difference(self.robot.model, q, self.target) - self.kd * v
        if self.bounds is not None:
            lower, upper = self.bounds.bounds(q, v)
            qdd = np.minimum(np.maximum(qdd, lower), upper)
        return JointTargetOutput(qdd, SolveStatus.OPTIMAL)


@dataclass
class PyBulletRun:
    """Log of a PyBullet run, one row per control step (state measured before the step)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    tracking_error: np.ndarray
    status: list = field(default_factory=list)
    #: Per control step, the largest ``max_i |v_i| / v_max,i`` over its substeps (unitless).
    speed_ratio: np.ndarray | None = None
    #: Per control step, the largest excess of a joint position beyond its URDF limits over its substeps (rad).
    position_excess: np.ndarray | None = None

    @property
    def solver_failures(self) -> int:
        """Control steps whose solve was not optimal."""
        return sum(s is not SolveStatus.OPTIMAL for s in self.status)


class TrackedExecution:
    """Executes controller steps in a :class:`taskstack.envs.world.PyBulletWorld` by computed torque (module docstring).

    :meth:`control_step` runs one control period from the measured state; afterwards ``q_ref``,
    ``v_ref`` hold the references of the period's end and :attr:`last_excess` the
    :class:`LimitExcess` of the measured states after each of its substeps.

    Args:
        controller: A taskstack controller on ``world.robot`` (``step(q, v)`` → output with ``qdd``).
        world: The PyBullet world; its ``time_step`` must divide ``control_dt``.
        control_dt: Control period (s).
        tracker: A :class:`ComputedTorque`; default one with its default gains.
        control: ``"torque"`` (computed torque, default) or ``"position"`` (PyBullet position motors
            on the references).

    Raises:
        InvalidParameterError: an unknown ``control``, or a robot without finite velocity limits.
        ValueError: a ``control_dt`` that is not a multiple of the physics step.
    """

    def __init__(self, controller, world, control_dt: float = 0.01, tracker: ComputedTorque | None = None,
                 control: str = "torque"):
        if control not in CONTROL_MODES:
            raise InvalidParameterError(f"unknown control {control!r}; valid: {', '.join(CONTROL_MODES)}")
        self.control = control
        self.controller = controller
        self.world = world
        self.control_dt = as_scalar("control_dt", control_dt, minimum=0.0, strict=True)
        self.substeps = int(round(self.control_dt / world.time_step))
        if self.substeps < 1 or abs(self.substeps * world.time_step - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt={control_dt} s must be a multiple of the physics step {world.time_step} s")
        self.tracker = ComputedTorque(world.robot) if tracker is None else tracker
        self.limits = JointLimits(world.robot)
        #: No continuous joint: q is a vector space, the references are plain sums (same values as pin.integrate).
        self._vector_space = world.robot.nq == world.robot.nv
        # Substep k = 0..n of a period: time k h (s) and the position weight ½ k (k + 1) h² (s²) of q̈.
        h = world.time_step
        k = np.arange(self.substeps + 1, dtype=float)
        self._t = k * h
        self._t2 = 0.5 * k * (k + 1.0) * h * h
        self.reset(world.measured_state()[0])

    def reset(self, q0) -> None:
        """Put the robot at rest at ``q0`` (shape (nq,), taskstack's coordinates) and the references on it."""
        self.world.reset(q0)
        self.q_ref = np.asarray(q0, dtype=float).copy()
        self.v_ref = np.zeros(self.world.robot.nv)
        #: :class:`LimitExcess` of the last control period's substeps (of the reset state after a reset).
        self.last_excess = self.limits.excess(*self.world.measured_state())

    def tracking_error(self, q) -> float:
        """‖q_ref ⊖ q‖∞ (rad)."""
        return float(np.abs(pin.difference(self.world.robot.model, q, self.q_ref)).max())

    def references(self, q, v, qdd, k) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref,k, v_ref,k): where constant ``qdd`` takes the state (q, v) in k physics substeps.

        ``q_ref,k = q ⊕ (t_k v + t2_k q̈)`` (module docstring; ``pin.integrate``, the plain sum when the robot
        has no continuous joint), ``v_ref,k = v + t_k q̈``; q in taskstack's coordinates, v (rad/s), q̈ (rad/s²).
        ``k`` is an int (shapes (nq,), (nv,)) or an int array (shapes (len(k), nq), (len(k), nv)).
        """
        t, t2 = self._t[k], self._t2[k]
        if np.ndim(k):
            t, t2 = t[:, None], t2[:, None]
        if self._vector_space:
            return q + t * v + t2 * qdd, v + t * qdd
        model, step = self.world.robot.model, t * v + t2 * qdd  # tangent displacement(s), shape (nv,) or (len(k), nv)
        if np.ndim(k):
            return np.array([pin.integrate(model, q, d) for d in step]), v + t * qdd
        return pin.integrate(model, q, step), v + t * qdd

    def control_step(self, q, v):
        """One control period from the measured (q, v): solve, then run the substeps on the references."""
        world, torque, n = self.world, self.control == "torque", self.substeps
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        out = self.controller.step(q, v)
        qdd = out.qdd
        q_ref, v_ref = self.references(q, v, qdd, np.arange(n + 1))  # row k: after k substeps
        measured_q, measured_v = np.empty((n, q.size)), np.empty((n, v.size))
        qm, vm = world.measured_state()
        for k in range(n):
            if torque:
                world.apply_torques(self.tracker.torque(qm, vm, q_ref[k], v_ref[k], qdd))
            else:
                # PyBullet's position motor asks the step for Δv = K_p (q* − q)/h + K_d (v* − v) (defaults
                # K_p = 0.1, K_d = 1): v* is the velocity the substep must end with, q* where the joint should
                # be now, so that the position term corrects only the tracking error. With q* one substep
                # ahead it added 0.1 v: 14 % over the speed limits.
                world.apply_position_targets(q_ref[k], v_ref[k + 1])
            world.step()
            qm, vm = world.measured_state()
            measured_q[k], measured_v[k] = qm, vm
        self.q_ref, self.v_ref = q_ref[n], v_ref[n]
        self.last_excess = self.limits.excess(measured_q, measured_v)
        return out


def run_in_pybullet(controller, world, q0, *, duration: float, control_dt: float = 0.01, tracker=None,
                    before_step=None) -> PyBulletRun:
    """Run ``controller`` (``step(q, v)`` → output with ``qdd``, ``status``) on ``world`` for ``duration`` s.

    Args:
        controller: A taskstack controller on ``world.robot``.
        world: An :class:`taskstack.envs.world.PyBulletWorld`; its ``time_step`` must divide ``control_dt``.
        q0: Start configuration (rad); the robot starts at rest.
        control_dt: Control period (s); ``control_dt / world.time_step`` physics substeps per step.
        tracker: A :class:`ComputedTorque`; default one with its default gains.
        before_step: Called as ``before_step(t, q, v)`` with the measured state before each step.
    """
    robot = world.robot
    execution = TrackedExecution(controller, world, control_dt, tracker)
    execution.reset(q0)
    n = int(round(duration / execution.control_dt))
    log = PyBulletRun(np.arange(n) * execution.control_dt, np.empty((n, robot.nq)), np.empty((n, robot.nv)),
                      np.empty((n, robot.nv)), np.empty(n), speed_ratio=np.empty(n), position_excess=np.empty(n))
    for k in range(n):
        q, v = world.measured_state()
        if before_step is not None:
            before_step(log.t[k], q, v)
        log.tracking_error[k] = execution.tracking_error(q)
        out = execution.control_step(q, v)
        log.q[k], log.v[k], log.qdd[k] = q, v, out.qdd
        assert log.speed_ratio is not None and log.position_excess is not None  # allocated above
        log.speed_ratio[k], log.position_excess[k] = execution.last_excess
        log.status.append(out.status)
    return log
