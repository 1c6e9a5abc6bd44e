"""A soft-weighted controller: one control step = kinematics once, every task's term, one QP.

The decision variable is ``q̈`` (rad/s², acceleration-level control, thesis
section 2.2.1). This is the soft mode of DESIGN.md section 3 (eq. 1.10).
"""

from __future__ import annotations

from typing import Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from .constraints import LinearEquality, LinearInequality
from .exceptions import InvalidParameterError
from .solvers.backends import DEFAULT_SOLVER, QPBackend, QPResult, SolveStatus
from .solvers.soft import SoftWeightedSolver
from .tasks.base import LeastSquaresTerm, Task

ConstraintFn = Callable[..., tuple[Iterable[LinearEquality], Iterable[LinearInequality]]]


class ControlOutput(NamedTuple):
    """Result of one control step.

    Attributes:
        qdd: Joint accelerations to apply (rad/s²), shape (nv,); zeros on a
            failed solve, never NaN.
        status: Solve status (see :class:`~taskstack.solvers.SolveStatus`).
        terms: Each task's least-squares term at this step, by task name.
        result: The raw :class:`~taskstack.solvers.QPResult`.
    """

    qdd: np.ndarray
    status: SolveStatus
    terms: dict[str, LeastSquaresTerm]
    result: QPResult

    @property
    def ok(self) -> bool:
        """True if the QP was solved to optimality."""
        return self.status is SolveStatus.OPTIMAL


class SoftController:
    """Soft-weighted task controller (eq. 1.10) over a set of tasks.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`; its kinematics
            buffer is updated once per :meth:`step`.
        tasks: Task terms; names must be unique.
        weights: Scalar weight per task: None (all 1), a sequence in task
            order, or a mapping name → weight (missing names get 1).
        solver: back-end name (default ``DEFAULT_SOLVER``, the compiled dual active set) or a back-end.
        epsilon: Regularization ε on ‖q̈‖².
        constraints: Optional ``f(kinematics) -> (equalities, inequalities)``
            evaluated each step (hard constraints).
        **settings: Back-end settings.

    Raises:
        InvalidParameterError: no tasks, duplicate names, a task built for a
            different robot size, or negative/non-finite weights.
    """

    def __init__(
        self,
        robot,
        tasks: Sequence[Task],
        weights: Sequence[float] | Mapping[str, float] | None = None,
        *,
        solver: str | QPBackend = DEFAULT_SOLVER,
        epsilon: float = 1e-6,
        constraints: ConstraintFn | None = None,
        **settings,
    ):
        tasks = list(tasks)
        if not tasks:
            raise InvalidParameterError("a controller needs at least one task, got none")
        names = [t.name for t in tasks]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidParameterError(f"task names must be unique, duplicated: {dup}")
        for t in tasks:
            if t.nv != robot.nv:
                raise InvalidParameterError(f"task {t.name!r} has nv={t.nv}, robot {robot.name!r} has nv={robot.nv}")
        self.robot = robot
        self.tasks = tasks
        self.weights = self._parse_weights(weights, names)
        self.constraints = constraints
        self.solver = SoftWeightedSolver(robot.nv, solver=solver, epsilon=epsilon, **settings)

    @staticmethod
    def _parse_weights(weights, names) -> list[float]:
        if weights is None:
            out = [1.0] * len(names)
        elif isinstance(weights, Mapping):
            unknown = sorted(set(weights) - set(names))
            if unknown:
                raise InvalidParameterError(f"weights name unknown tasks {unknown}; tasks are {names}")
            out = [float(weights.get(n, 1.0)) for n in names]
        else:
            out = [float(w) for w in weights]
            if len(out) != len(names):
                raise InvalidParameterError(f"got {len(out)} weights for {len(names)} tasks {names}")
        bad = [(n, w) for n, w in zip(names, out) if not np.isfinite(w) or w < 0]
        if bad:
            raise InvalidParameterError(f"task weights must be finite and >= 0, got {bad}")
        return out

    def step(self, q, v) -> ControlOutput:
        """Compute q̈ at the measured state (q, v): one kinematics update, all terms, one QP."""
        kin = self.robot.kinematics
        kin.update(q, v)
        terms = {t.name: t.compute(kin) for t in self.tasks}
        eqs, ineqs = self.constraints(kin) if self.constraints is not None else ((), ())
        result = self.solver.solve(list(terms.values()), self.weights, eqs, ineqs)
        return ControlOutput(result.x, result.status, terms, result)
