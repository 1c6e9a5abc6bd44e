"""Common interface of equality-type task terms (DESIGN.md section 2).

Every task evaluates, from the step's :class:`~taskstack.kinematics.Kinematics`,
a weighted least-squares term on the joint accelerations ``x = q̈``::

    ½ ‖A x − b‖²_W,    A = J (task Jacobian),   b = ẍ* − J̇ v

(desired task acceleration minus drift).
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from ..kinematics import Kinematics


class LeastSquaresTerm(NamedTuple):
    """One task's objective ``½ ‖A q̈ − b‖²_W`` at the current state.

    Attributes:
        A: Task Jacobian, shape (m, nv); maps q̈ (rad/s²) to task acceleration
            (m/s² for points, rad/s² for angles and joints).
        b: Desired task acceleration minus drift, ``ẍ* − J̇ v``, shape (m,).
        W: Symmetric PSD weight, shape (m, m).
        sqrt_W: A factor ``L`` with ``Lᵀ L = W``, shape (m, m); the weighted
            rows ``L A``, ``L b`` are what a solver stacks.
        error: Task-space position error ``x − x_ref`` (task units), shape (m,)
            or task-specific (see the task's docstring).
        error_rate: Task-space velocity error ``ẋ − ẋ_ref``, same shape as ``error``.
    """

    A: np.ndarray
    b: np.ndarray
    W: np.ndarray
    sqrt_W: np.ndarray
    error: np.ndarray
    error_rate: np.ndarray

    def residual(self, qdd: np.ndarray) -> np.ndarray:
        """Unweighted residual ``A q̈ − b`` (task acceleration units)."""
        return self.A.dot(qdd) - self.b

    def cost(self, qdd: np.ndarray) -> float:
        """Value of ``½ ‖A q̈ − b‖²_W`` at ``qdd``."""
        r = self.sqrt_W.dot(self.A.dot(qdd) - self.b)
        return 0.5 * float(r.dot(r))


_counter = itertools.count()
_IDENTITY: dict[int, np.ndarray] = {}


def identity_weight(m: int) -> np.ndarray:
    """The shared, read-only m×m identity used as weight (and its square root) by unweighted tasks.

    Solvers recognise it with :func:`is_identity_weight` and skip the weight
    products on the hot path.
    """
    eye = _IDENTITY.get(m)
    if eye is None:
        eye = np.eye(m)
        eye.setflags(write=False)
        _IDENTITY[m] = eye
    return eye


def is_identity_weight(mat: np.ndarray) -> bool:
    """True if ``mat`` is the shared identity of :func:`identity_weight`."""
    return _IDENTITY.get(mat.shape[0]) is mat


class Task(ABC):
    """Base class of equality-type task terms.

    Subclasses implement :meth:`compute`. A task reads kinematics, never
    recomputes it: the caller updates :class:`Kinematics` once per step.

    Attributes:
        name: Identifier used in logs and by stacks (unique within a controller).
        nv: Number of velocity DoF of the robot the task was built for.
    """

    def __init__(self, nv: int, name: str | None = None):
        self.nv = nv
        self.name = name if name is not None else f"{type(self).__name__}_{next(_counter)}"

    @abstractmethod
    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Evaluate the task's least-squares term from the step's kinematics."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"
