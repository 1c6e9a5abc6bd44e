"""A priority level, what it achieved (:class:`LevelReport`), and the result of a stack step (:class:`StackOutput`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..constraints import LinearInequality
from ..exceptions import InvalidParameterError
from ..inequalities import InequalityTerm
from ..solvers.backends import SolveStatus
from ..tasks.base import LeastSquaresTerm, Task


@dataclass
class Level:
    """One priority level: equality tasks with weights, and inequality terms (with slack).

    Attributes:
        tasks: Equality tasks of the level.
        weights: Scalar weight per task within the level (default 1); only their ratios matter to
            the level's solution (each level's QP is normalized to its own scale).
        inequalities: Inequality terms of the level; their violation is a slack penalized at this level.
        name: Label for reports (default ``"level k"``).

    Raises:
        InvalidParameterError: as many weights as tasks are needed, each finite and ≥ 0.
    """

    tasks: list[Task] = field(default_factory=list)
    weights: list[float] | None = None
    inequalities: list[InequalityTerm] = field(default_factory=list)
    name: str | None = None

    def __post_init__(self) -> None:
        self.tasks = list(self.tasks)
        self.inequalities = list(self.inequalities)
        if self.weights is None:
            self.weights = [1.0] * len(self.tasks)
        self.weights = [float(w) for w in self.weights]
        if len(self.weights) != len(self.tasks):
            raise InvalidParameterError(f"level {self.name!r}: {len(self.weights)} weights for {len(self.tasks)} tasks")
        bad = [w for w in self.weights if not np.isfinite(w) or w < 0]
        if bad:
            raise InvalidParameterError(f"level {self.name!r}: task weights must be finite and >= 0, got {bad}")


def level_name(lvl: Level) -> str:
    """The level's name: set by :func:`as_level` on every level of a stack (``"level k"`` unless given).

    Raises:
        InvalidParameterError: a level that never went through :func:`as_level` and has no name.
    """
    if lvl.name is None:
        raise InvalidParameterError("an unnamed level: a stack names its levels with as_level")
    return lvl.name


def level_weights(lvl: Level) -> list[float]:
    """The level's task weights (one per task, ≥ 0, unitless), as :class:`Level` stores them after its checks.

    Raises:
        InvalidParameterError: a level whose weights were set to None after construction.
    """
    if lvl.weights is None:
        raise InvalidParameterError(f"level {lvl.name!r} has no task weights (None after construction)")
    return lvl.weights


def as_level(item, index: int) -> Level:
    """``item`` as a :class:`Level` named ``"level {index}"`` unless it has a name: a Level, a task, an
    inequality term, or a sequence of tasks and terms.

    Raises:
        InvalidParameterError: an item that is neither a task nor an inequality term.
    """
    if isinstance(item, Level):
        if item.name is None:
            item.name = f"level {index}"
        return item
    if isinstance(item, (Task, InequalityTerm)):
        item = [item]
    items = list(item)
    tasks = [t for t in items if isinstance(t, Task)]
    ineqs = [t for t in items if isinstance(t, InequalityTerm)]
    other = [t for t in items if not isinstance(t, (Task, InequalityTerm))]
    if other:
        raise InvalidParameterError(f"level {index} holds objects that are neither tasks nor inequality terms: {other}")
    return Level(tasks, None, ineqs, f"level {index}")


class LevelReport(NamedTuple):
    """What one level achieved, and how.

    Attributes:
        name: Level label.
        status: ``optimal`` (certified), or why not (:class:`~taskstack.solvers.SolveStatus`).
        residual: ‖M_k q̈ − r_k‖ of the level's weighted task rows at the final q̈ (task acceleration
            units; 0 for a level without equality tasks).
        slack: Largest slack of the level's inequality rows (their units, e.g. m/s²; 0 if all hold).
        cost: ``Σ w_i ½‖A_i q̈ − b_i‖²_{W_i}`` of the level's tasks at the final q̈.
        free_dof: Dimension of the space the level could still move in (nv in soft mode).
        method: What settled the level: ``"closed_form"`` (its unconstrained minimizer holds every
            row), ``"dual_active_set"``, another back-end's name, ``"none"`` (nothing left to move,
            or skipped).
        fallbacks: How many methods failed before ``method`` answered (0: the first choice did).
    """

    name: str
    status: SolveStatus
    residual: float
    slack: float
    cost: float
    free_dof: int
    method: str = "none"
    fallbacks: int = 0

    @property
    def fallback(self) -> bool:
        """True if a fallback method settled (or tried to settle) the level."""
        return self.fallbacks > 0

    @property
    def feasible(self) -> bool:
        """True if every inequality row of the level holds (its slack is 0)."""
        return self.slack == 0.0


class StackOutput(NamedTuple):
    """Result of one stack step.

    Attributes:
        qdd: Joint accelerations (rad/s²), never NaN; if level k fails, the solution of the levels
            above it is kept (zeros if level 1 fails). Projected onto the hard box rows (joint
            bounds): ``box_violation`` says by how much q̈ missed them before.
        status: OPTIMAL if every level was (certified) and the projection only removed rounding;
            else the first level's non-optimal status, or ``uncertified`` for a projection larger
            than the certificate's tolerance.
        levels: One :class:`LevelReport` per level.
        terms: Every equality task's term at this step, by name.
        inequalities: Every inequality term's rows at this step, by name (hard ones included).
        mode: ``"strict"`` or ``"soft"``.
        box_violation: Largest violation of the hard box rows by q̈ before the projection (rad/s²).
    """

    qdd: np.ndarray
    status: SolveStatus
    levels: list[LevelReport]
    terms: dict[str, LeastSquaresTerm]
    inequalities: dict[str, LinearInequality]
    mode: str
    box_violation: float = 0.0

    @property
    def ok(self) -> bool:
        """True if every QP was solved to (certified) optimality."""
        return self.status is SolveStatus.OPTIMAL

    @property
    def fallbacks(self) -> int:
        """Fallback methods that ran in this step, over all levels."""
        return sum(lvl.fallbacks for lvl in self.levels)
