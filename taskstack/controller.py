"""The soft-weighted controller: a one-level :class:`~taskstack.stack.TaskStack` (eq. 1.10).

The decision variable is ``q̈`` (rad/s², acceleration-level control, thesis
section 2.2.1). :class:`SoftController` is a convenience over the one engine:
its tasks form one level, weighted against each other, with optional hard
inequality terms — the same compiled level step, certificate and reports
as every stack.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from .exceptions import InvalidParameterError
from .inequalities import InequalityTerm
from .solvers.backends import DEFAULT_SOLVER, QPBackend
from .stack import Level, TaskStack
from .stack.levels import level_weights
from .tasks.base import Task


class SoftController(TaskStack):
    """Soft-weighted task controller (eq. 1.10): ``min Σ_i w_i ½‖A_i q̈ − b_i‖²_{W_i} + ½εμ²‖q̈‖²`` s.t. hard rows.

    ``step(q, v)`` returns a :class:`~taskstack.stack.StackOutput` (``qdd`` in rad/s², ``status``,
    ``terms``, one :class:`~taskstack.stack.LevelReport`).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`; its kinematics buffer is updated once per step.
        tasks: Task terms; names must be unique.
        weights: Scalar weight per task: None (all 1), a sequence in task order, or a mapping
            name → weight (missing names get 1).
        hard: Inequality terms that hold in every solve (joint bounds, ...).
        solver: Back-end name (default ``DEFAULT_SOLVER``, the compiled dual active set) or a back-end.
        epsilon: Regularization ε on ‖q̈‖², relative to the scale μ of the weighted rows.
        **settings: Back-end settings.

    Raises:
        InvalidParameterError: no tasks, duplicate names, a task built for a different robot size,
            negative/non-finite weights, weights for unknown tasks.
        UnknownSolverError: an unknown back-end name.
    """

    def __init__(self, robot, tasks: Sequence[Task], weights: Sequence[float] | Mapping[str, float] | None = None, *,
                 hard: Iterable[InequalityTerm] = (), solver: str | QPBackend = DEFAULT_SOLVER,
                 epsilon: float = 1e-6, **settings):
        tasks = list(tasks)
        if not tasks:
            raise InvalidParameterError("a controller needs at least one task, got none")
        names = [t.name for t in tasks]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidParameterError(f"task names must be unique, duplicated: {dup}")
        level = Level(tasks, self._parse_weights(weights, names), name="soft")
        super().__init__(robot, [level], hard=hard, mode="soft", level_weights=[1.0], solver=solver,
                         epsilon=epsilon, **settings)

    @property
    def weights(self) -> list[float]:
        """The tasks' weights, in task order."""
        return list(level_weights(self.levels[0]))

    @staticmethod
    def _parse_weights(weights, names) -> list[float]:
        if weights is None:
            return [1.0] * len(names)
        if isinstance(weights, Mapping):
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
