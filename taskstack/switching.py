"""Switching between phases of a task stack (docs/design.md#design-stack, "Switching"; thesis 1.2.3).

A *phase* is a :class:`~taskstack.stack.TaskStack`: its active tasks, their
levels and weights, and its mode. *Transitions* move from one phase to
another when a condition holds:

* :class:`ErrorBelow` — a task's error norm below ε (reach task 1, then task 2);
* :class:`DistanceBelow` / :class:`DistanceAbove` — a distance (of an
  inequality term, or any function of the kinematics) crosses a threshold
  (avoidance takes full priority while an obstacle is near);
* :class:`TimeElapsed` — time spent in the current phase;
* :class:`Command` — an external command, e.g. from a high-level policy.

Conditions are evaluated at the start of each control step on the measured
state, before q̈ is computed, so a transition acts at the step its condition
first holds. At most one transition fires per step (the first that holds, in
the order given). A transition may *blend* over τ seconds: during the blend
both phases are solved on the same kinematics and

    q̈ = (1 − α) q̈_from + α q̈_to,   α = (t − t_switch) / τ ∈ [0, 1)

so q̈ changes by at most ``(δt/τ) ‖q̈_to − q̈_from‖`` per step on top of each
phase's own variation. Convex combinations of two solutions of the same hard
constraints satisfy them too (joint bounds stay respected while blending) —
provided both phases use the same hard constraint terms.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np

from ._validation import as_scalar
from .exceptions import InvalidParameterError, UnknownCommandError, UnknownPhaseError
from .kinematics import Kinematics
from .solvers.backends import SolveStatus
from .stack import StackOutput, TaskStack
from .tasks.base import LeastSquaresTerm, Task


class SwitchContext(NamedTuple):
    """What a condition may look at.

    Attributes:
        kinematics: This step's kinematics (already updated at the measured state).
        time: Controller time (s).
        phase_time: Time spent in the current phase (s).
        commands: External commands posted since the last step.
    """

    kinematics: Kinematics
    time: float
    phase_time: float
    commands: frozenset[str]


class Condition(ABC):
    """A transition condition; ``describe`` gives the cause written to the event log."""

    @abstractmethod
    def __call__(self, ctx: SwitchContext) -> bool:
        """True if the transition should fire now."""

    @abstractmethod
    def describe(self, ctx: SwitchContext) -> str:
        """Human-readable cause, with the measured value."""


class ErrorBelow(Condition):
    """The 2-norm of a task's error (``LeastSquaresTerm.error``, task units) is below ``epsilon``.

    The task need not be active in the current phase; its error is evaluated
    from the step's kinematics.
    """

    def __init__(self, task: Task, epsilon: float):
        self.task = task
        self.epsilon = as_scalar("epsilon", epsilon, minimum=0.0, strict=True)
        self._last = np.inf

    def __call__(self, ctx: SwitchContext) -> bool:
        self._last = float(np.linalg.norm(self.task.compute(ctx.kinematics).error))
        return self._last < self.epsilon

    def describe(self, ctx: SwitchContext) -> str:
        return f"‖e({self.task.name})‖ = {self._last:.3g} < {self.epsilon:g}"


class _DistanceCondition(Condition):
    def __init__(self, source, threshold: float):
        if callable(getattr(source, "distance", None)):
            self._fn: Callable[[Kinematics], float] = source.distance
            self.label = getattr(source, "name", repr(source))
        elif callable(source):
            self._fn = source
            self.label = getattr(source, "__name__", "distance")
        else:
            raise InvalidParameterError(f"distance source must have .distance(kin) or be callable, got {source!r}")
        self.threshold = as_scalar("threshold", threshold)
        self._last = np.nan

    def _measure(self, ctx: SwitchContext) -> float:
        self._last = float(self._fn(ctx.kinematics))
        return self._last


class DistanceBelow(_DistanceCondition):
    """A distance (m) — ``source.distance(kin)`` or ``source(kin)`` — is below ``threshold``."""

    def __call__(self, ctx: SwitchContext) -> bool:
        return self._measure(ctx) < self.threshold

    def describe(self, ctx: SwitchContext) -> str:
        return f"distance({self.label}) = {self._last:.4g} m < {self.threshold:g} m"


class DistanceAbove(_DistanceCondition):
    """A distance (m) is above ``threshold`` (use a larger threshold than DistanceBelow's for hysteresis)."""

    def __call__(self, ctx: SwitchContext) -> bool:
        return self._measure(ctx) > self.threshold

    def describe(self, ctx: SwitchContext) -> str:
        return f"distance({self.label}) = {self._last:.4g} m > {self.threshold:g} m"


class TimeElapsed(Condition):
    """At least ``seconds`` s have passed in the current phase."""

    def __init__(self, seconds: float):
        self.seconds = as_scalar("seconds", seconds, minimum=0.0)

    def __call__(self, ctx: SwitchContext) -> bool:
        return ctx.phase_time >= self.seconds - 1e-12

    def describe(self, ctx: SwitchContext) -> str:
        return f"{ctx.phase_time:.3f} s in phase >= {self.seconds:g} s"


class Command(Condition):
    """An external command ``name`` was posted with :meth:`SwitchingController.command`."""

    def __init__(self, name: str):
        self.name = str(name)

    def __call__(self, ctx: SwitchContext) -> bool:
        return self.name in ctx.commands

    def describe(self, ctx: SwitchContext) -> str:
        return f"command {self.name!r}"


@dataclass
class Transition:
    """Move from phase ``source`` (``"*"``: any phase) to ``target`` when ``condition`` holds.

    Attributes:
        blend: Blend duration τ (s); 0 switches q̈ at once.
    """

    source: str
    target: str
    condition: Condition
    blend: float = 0.0


class SwitchEvent(NamedTuple):
    """One entry of the event log: at ``time`` (s) the controller went ``source`` → ``target`` because ``cause``."""

    time: float
    source: str
    target: str
    cause: str


class SwitchOutput(NamedTuple):
    """Result of one switching-controller step.

    Attributes:
        qdd: Joint accelerations (rad/s²), blended during a transition, never NaN.
        status: Worst status of the stacks solved this step.
        phase: Active phase after this step's transition check.
        alpha: Blend factor toward ``phase`` (1 outside a blend).
        stack: The active phase's :class:`StackOutput`.
        terms: Terms of every task solved this step, by name.
        events: Transitions fired at this step (zero or one).
    """

    qdd: np.ndarray
    status: SolveStatus
    phase: str
    alpha: float
    stack: StackOutput
    terms: dict[str, LeastSquaresTerm]
    events: tuple[SwitchEvent, ...]

    @property
    def ok(self) -> bool:
        """True if every stack solved this step was optimal."""
        return self.status is SolveStatus.OPTIMAL


class SwitchingController:
    """Runs one phase's stack per step and switches phases on conditions.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel` shared by every phase.
        phases: Mapping or sequence of (name, :class:`TaskStack`) pairs.
        transitions: Checked in order each step; the first that holds fires.
        initial: Name of the starting phase.
        dt: Control period (s); the controller's clock advances by ``dt`` per :meth:`step`.

    Attributes:
        events: The event log, a list of :class:`SwitchEvent`.
        phase: Name of the active phase.
        time: Controller time of the next step (s).

    Raises:
        InvalidParameterError: no phases, a stack on another robot, negative blend.
        UnknownPhaseError: a transition or ``initial`` naming an unknown phase.
    """

    def __init__(self, robot, phases, transitions: Sequence[Transition], initial: str, dt: float):
        items = list(phases.items()) if isinstance(phases, dict) else list(phases)
        if not items:
            raise InvalidParameterError("a switching controller needs at least one phase, got none")
        self.phases: dict[str, TaskStack] = {}
        for name, stack in items:
            if not isinstance(stack, TaskStack):
                raise InvalidParameterError(f"phase {name!r} must be a TaskStack, got {stack!r}")
            if stack.robot is not robot:
                raise InvalidParameterError(f"phase {name!r} is built on another robot model than the controller's")
            if name in self.phases:
                raise InvalidParameterError(f"phase {name!r} is given twice")
            self.phases[name] = stack
        self.robot = robot
        self.dt = as_scalar("dt", dt, minimum=0.0, strict=True)
        self.transitions = list(transitions)
        for tr in self.transitions:
            for ph in (tr.source, tr.target):
                if ph != "*" and ph not in self.phases:
                    raise UnknownPhaseError(ph, self.phases, hint="in a transition")
            if tr.target == "*":
                raise InvalidParameterError("a transition target must be a phase name, not '*'")
            tr.blend = as_scalar("blend", tr.blend, minimum=0.0)
            if not isinstance(tr.condition, Condition):
                raise InvalidParameterError(f"transition condition must be a Condition, got {tr.condition!r}")
        if initial not in self.phases:
            raise UnknownPhaseError(initial, self.phases, hint="initial phase")
        #: The commands :meth:`command` accepts: the names of the transitions' Command conditions.
        self.command_names = sorted({tr.condition.name for tr in self.transitions if isinstance(tr.condition, Command)})
        self.initial = initial
        self.reset()

    def reset(self, time: float = 0.0) -> None:
        """Back to the initial phase at ``time`` (s), with an empty event log."""
        self.phase = self.initial
        self._t0 = float(time)
        self._steps = 0  # time = t0 + steps·dt, free of accumulated rounding
        self.time = self._t0
        self._phase_start = self.time
        self._blend_from: str | None = None
        self._blend_start = 0.0
        self._blend_tau = 0.0
        self._commands: set[str] = set()
        self.events: list[SwitchEvent] = []

    def command(self, name: str) -> None:
        """Post an external command; :class:`Command` conditions see it at the next step.

        Raises:
            UnknownCommandError: no :class:`Command` condition of the transitions listens to ``name``
                (the message lists those that do).
        """
        if name not in self.command_names:
            raise UnknownCommandError(name, self.command_names,
                                      hint="a command is the name of a Command condition of a transition")
        self._commands.add(str(name))

    def _check_transitions(self, kin: Kinematics) -> tuple[SwitchEvent, ...]:
        ctx = SwitchContext(kin, self.time, self.time - self._phase_start, frozenset(self._commands))
        self._commands.clear()
        for tr in self.transitions:
            if tr.source not in ("*", self.phase) or tr.target == self.phase:
                continue
            if tr.condition(ctx):
                event = SwitchEvent(self.time, self.phase, tr.target, tr.condition.describe(ctx))
                self.events.append(event)
                if tr.blend > 0:
                    self._blend_from, self._blend_start, self._blend_tau = self.phase, self.time, tr.blend
                else:
                    self._blend_from = None
                self.phase = tr.target
                self._phase_start = self.time
                return (event,)
        return ()

    def step(self, q, v) -> SwitchOutput:
        """One control step at the measured (q, v): kinematics once, transitions, solve (and blend)."""
        kin = self.robot.kinematics
        kin.update(q, v)
        events = self._check_transitions(kin)
        cache: dict = {}  # a blend solves two stacks at one state: each shared term is computed once
        out = self.phases[self.phase].solve(kin, term_cache=cache)
        terms = dict(out.terms)
        qdd, status, alpha = out.qdd, out.status, 1.0
        if self._blend_from is not None:
            alpha = (self.time - self._blend_start) / self._blend_tau
            if alpha >= 1.0 - 1e-12:
                self._blend_from = None
                alpha = 1.0
            else:
                old = self.phases[self._blend_from].solve(kin, term_cache=cache)
                for name, term in old.terms.items():
                    terms.setdefault(name, term)
                qdd = (1.0 - alpha) * old.qdd + alpha * out.qdd
                if old.status is not SolveStatus.OPTIMAL:
                    status = old.status if status is SolveStatus.OPTIMAL else status
        self._steps += 1
        self.time = self._t0 + self._steps * self.dt
        return SwitchOutput(qdd, status, self.phase, alpha, out, terms, events)
