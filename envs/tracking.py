"""Low-level loop: the QP's q̈ executed in PyBullet by computed torque (environment issue, item 2).

Each control step reads the *measured* PyBullet state, asks the taskstack
controller for q̈, and integrates joint references with the same
semi-implicit Euler the QP bounds assume (``v_ref⁺ = v_ref + δt q̈``,
``q_ref⁺ = q_ref ⊕ δt v_ref⁺``). During the control step's physics substeps
the torque is computed from the current measured state::

    τ = RNEA(q, v, q̈ + K_p (q_ref ⊖ q) + K_d (v_ref − v))        (N·m)

i.e. inverse dynamics of the commanded acceleration plus a joint PD on the
integrated references, on the same URDF as PyBullet's model. References are
held inside the URDF position limits (at rest there), so that a reference
cannot wind up against a joint stop. The joint
tracking error ``‖q_ref − q‖∞`` (rad) is logged. With ``control="position"``
the references go to PyBullet's position motors instead (no feed-forward).

:class:`JointTargetController` is the QP-free controller of the joint action
mode: a critically damped joint PD towards a target, executed the same way.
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
    """QP-free joint controller: ``q̈ = k_p (q_target ⊖ q) − k_d v`` from the measured state.

    The baseline of the joint action mode: no task terms, no constraints but
    the target's own bounds (the caller keeps targets inside the limits).

    Args:
        robot: The taskstack robot.
        target: Initial joint target (rad).
        kp: Stiffness (1/s²), default 25 (5 rad/s bandwidth, as the reach task's gain).
        kd: Damping (1/s), default ``2 √kp`` (critically damped).
    """

    def __init__(self, robot, target, kp: float = 25.0, kd: float | None = None):
        self.robot = robot
        self.kp = as_scalar("kp", kp, minimum=0.0)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self.set_target(target)

    def set_target(self, target) -> None:
        """Joint target (rad), shape (nq,)."""
        self.target = as_vector("joint target", target, self.robot.nq).copy()

    def step(self, q, v) -> JointTargetOutput:
        """q̈ (rad/s²) at the measured (q, v)."""
        err = pin.difference(self.robot.model, np.asarray(q, dtype=float), self.target)
        return JointTargetOutput(self.kp * err - self.kd * np.asarray(v, dtype=float), SolveStatus.OPTIMAL)


@dataclass
class PyBulletRun:
    """Log of a PyBullet run, one row per control step (state measured before the step)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    tracking_error: np.ndarray
    status: list = field(default_factory=list)

    @property
    def solver_failures(self) -> int:
        """Control steps whose solve was not optimal."""
        return sum(s is not SolveStatus.OPTIMAL for s in self.status)


class TrackedExecution:
    """Executes controller steps in a :class:`envs.world.PyBulletWorld` by computed torque.

    Holds the integrated joint references; :meth:`control_step` runs one control period.

    Args:
        controller: A taskstack controller on ``world.robot`` (``step(q, v)`` → output with ``qdd``).
        world: The PyBullet world; its ``time_step`` must divide ``control_dt``.
        control_dt: Control period (s).
        tracker: A :class:`ComputedTorque`; default one with its default gains.
        control: ``"torque"`` (computed torque, default) or ``"position"`` (PyBullet position motors
            on the references).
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
        self._lower = world.robot.lower_position_limit
        self._upper = world.robot.upper_position_limit
        self.reset(world.measured_state()[0])

    def reset(self, q0) -> None:
        """Put the robot at rest at ``q0`` (rad) and the references on it."""
        self.world.reset(q0)
        self.q_ref = np.asarray(q0, dtype=float).copy()
        self.v_ref = np.zeros(self.world.robot.nv)

    def tracking_error(self, q) -> float:
        """‖q_ref ⊖ q‖∞ (rad)."""
        return float(np.abs(pin.difference(self.world.robot.model, q, self.q_ref)).max())

    def control_step(self, q, v):
        """One control period from the measured (q, v): solve, integrate references, run the substeps."""
        model, world, dt = self.world.robot.model, self.world, self.control_dt
        out = self.controller.step(q, v)
        v_next = self.v_ref + dt * out.qdd
        q_next = pin.integrate(model, self.q_ref, dt * v_next)
        # Anti-windup: PyBullet stops a joint at its URDF limit; a reference integrated past it would make
        # the PD push ever harder into the stop. Hold the reference at the limit, at rest there.
        over = (q_next > self._upper) | (q_next < self._lower)
        if over.any():
            q_next = np.clip(q_next, self._lower, self._upper)
            v_next = np.where(over, 0.0, v_next)
        dq, dv = q_next - self.q_ref, v_next - self.v_ref  # the world's joints are 1-DoF: q is a vector space
        for i in range(self.substeps):
            s = (i + 1) / self.substeps
            q_i, v_i = self.q_ref + s * dq, self.v_ref + s * dv
            if self.control == "torque":
                qm, vm = world.measured_state()
                world.apply_torques(self.tracker.torque(qm, vm, q_i, v_i, out.qdd))
            else:
                world.apply_position_targets(q_i, v_i)
            world.step()
        self.q_ref, self.v_ref = q_next, v_next
        return out


def run_in_pybullet(controller, world, q0, *, duration: float, control_dt: float = 0.01, tracker=None,
                    before_step=None) -> PyBulletRun:
    """Run ``controller`` (``step(q, v)`` → output with ``qdd``, ``status``) on ``world`` for ``duration`` s.

    Args:
        controller: A taskstack controller on ``world.robot``.
        world: An :class:`envs.world.PyBulletWorld`; its ``time_step`` must divide ``control_dt``.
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
                      np.empty((n, robot.nv)), np.empty(n))
    for k in range(n):
        q, v = world.measured_state()
        if before_step is not None:
            before_step(log.t[k], q, v)
        log.tracking_error[k] = execution.tracking_error(q)
        out = execution.control_step(q, v)
        log.q[k], log.v[k], log.qdd[k] = q, v, out.qdd
        log.status.append(out.status)
    return log
