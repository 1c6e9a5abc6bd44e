"""Kinematic simulation: the joints as double integrators (docs/design.md#design-conventions).

Semi-implicit Euler, the integrator every bound in taskstack is derived for::

    v⁺ = v + δt q̈,     q⁺ = q ⊕ δt v⁺     (pin.integrate)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from ._validation import as_scalar
from .solvers.backends import SolveStatus


def integrate(model: pin.Model, q: np.ndarray, v: np.ndarray, qdd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One semi-implicit Euler step of the double integrator; returns (q⁺, v⁺). ``dt`` in s."""
    v_next = v + dt * qdd
    return pin.integrate(model, q, dt * v_next), v_next


@dataclass
class TaskLog:
    """Per-step log of one task: errors at the step's state and the achieved cost.

    Attributes:
        error: Task error ``x − x_ref`` at each step (task units), shape (T, m).
        error_rate: Task velocity error, shape (T, m).
        cost: ``½‖A q̈ − b‖²_W`` at the applied q̈, shape (T,).
    """

    error: np.ndarray
    error_rate: np.ndarray
    cost: np.ndarray


@dataclass
class Trajectory:
    """Log of a kinematic simulation, one row per control step (state before the step).

    Attributes:
        t: Time of each step (s), shape (T,).
        q: Configuration (rad or m), shape (T, nq).
        v: Joint velocity (rad/s), shape (T, nv).
        qdd: Applied joint acceleration (rad/s²), shape (T, nv).
        status: Solve status of each step, length T.
        tasks: Per-task logs by task name.
        q_final, v_final: State after the last step.
        dt: Control period (s).
        extra: ``{"phase": [...]}`` with the active phase per step for a
            switching controller; empty otherwise.

    A task's log holds NaN at steps where the task was not active.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    status: list[SolveStatus]
    tasks: dict[str, TaskLog]
    q_final: np.ndarray
    v_final: np.ndarray
    dt: float
    extra: dict = field(default_factory=dict)

    @property
    def solver_failures(self) -> int:
        """Number of steps whose solve was not optimal."""
        return sum(s is not SolveStatus.OPTIMAL for s in self.status)

    def point_errors(self, task: str) -> np.ndarray:
        """Error of a task-points task reshaped per point: (T, N, 3) (m)."""
        err = self.tasks[task].error
        return err.reshape(err.shape[0], -1, 3)


def frame_poses(robot, frame, Q) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of one frame along a logged trajectory.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        frame: Frame name or index.
        Q: Configurations, shape (T, nq) (e.g. ``Trajectory.q``).

    Returns:
        Origins (T, 3) (m) and rotations (T, 3, 3) in the world frame. Uses a
        private ``pin.Data``: the robot's per-step kinematics buffer is untouched.
    """
    frame_id = robot.frame_id(frame) if isinstance(frame, str) else int(frame)
    model = robot.model
    data = model.createData()
    Q = np.asarray(Q, dtype=float)
    origins = np.empty((len(Q), 3))
    rotations = np.empty((len(Q), 3, 3))
    for k, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[frame_id]
        origins[k], rotations[k] = M.translation, M.rotation
    return origins, rotations


def simulate(
    controller,
    q0,
    v0=None,
    *,
    dt: float = 0.01,
    duration: float,
    before_step: Callable[[float, np.ndarray, np.ndarray], None] | None = None,
    progress: bool = False,
) -> Trajectory:
    """Run ``controller`` on the double integrator for ``duration`` s at period ``dt`` s.

    Args:
        controller: Anything with ``robot`` and ``step(q, v)`` returning an output
            with ``qdd``, ``status`` and ``terms`` (:class:`~taskstack.SoftController`,
            :class:`~taskstack.TaskStack`, :class:`~taskstack.SwitchingController`).
        q0, v0: Initial state (v0 defaults to zero).
        dt: Control period (s); 0.01 is 100 Hz.
        duration: Simulated time (s).
        before_step: Called as ``before_step(t, q, v)`` before each step, e.g.
            to update time-varying references.
        progress: Show a tqdm progress bar.
    """
    robot = controller.robot
    dt = as_scalar("dt", dt, minimum=0.0, strict=True)
    duration = as_scalar("duration", duration, minimum=0.0, strict=True)
    q, v = robot.check_configuration(q0, v0)
    n_steps = int(round(duration / dt))
    T = np.arange(n_steps) * dt
    Q = np.empty((n_steps, robot.nq))
    V = np.empty((n_steps, robot.nv))
    QDD = np.empty((n_steps, robot.nv))
    status: list[SolveStatus] = []
    logs: dict[str, TaskLog] = {}
    phases: list[str] = []
    steps = range(n_steps)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="simulate", unit="step", leave=False)
    for k in steps:
        t = T[k]
        if before_step is not None:
            before_step(t, q, v)
        out = controller.step(q, v)
        Q[k], V[k], QDD[k] = q, v, out.qdd
        status.append(out.status)
        phase = getattr(out, "phase", None)
        if phase is not None:
            phases.append(phase)
        for name, term in out.terms.items():
            log = logs.get(name)
            if log is None:  # NaN marks the steps where a task was not active (switching)
                m = term.error.shape[0]
                log = logs[name] = TaskLog(np.full((n_steps, m), np.nan), np.full((n_steps, m), np.nan),
                                           np.full(n_steps, np.nan))
            log.error[k] = term.error
            log.error_rate[k] = term.error_rate
            log.cost[k] = term.cost(out.qdd)
        q, v = integrate(robot.model, q, v, out.qdd, dt)
    extra = {"phase": phases} if phases else {}
    return Trajectory(T, Q, V, QDD, status, logs, q, v, dt, extra)
