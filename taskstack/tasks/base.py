"""Common interface of equality-type task terms (docs/design.md#design-task-terms).

Every task evaluates, from the step's :class:`~taskstack.kinematics.Kinematics`,
a weighted least-squares term on the joint accelerations ``x = q̈``::

    ½ ‖A x − b‖²_W,    A = J (task Jacobian),   b = ẍ* − J̇ v

(desired task acceleration minus drift). A tracking term's desired
acceleration is the PD law with feed-forward

    ẍ* = ẍ_ref − K_p e − K_d ė,      e = x ⊖ x_ref,   ė = ẋ − ẋ_ref,

so that a fully achieved term makes its error the linear system
``ë + K_d ė + K_p e = 0`` (critically damped with the default ``K_d = 2 √K_p``).

A new term subclasses :class:`KinematicTask` and states only what is its own —
error, error rate, Jacobian, drift and reference acceleration, as a
:class:`TaskKinematics` — and the base class builds ``b``, the weight ``W``, its
factor ``√W`` and the gains, validated once in the constructor::

    class JointCentreTask(KinematicTask):    # a user's term: joints toward mid-range (nq = nv arms)
        def __init__(self, robot, **gains):
            super().__init__(robot.nv, robot.nv, **gains)
            self.centre = 0.5 * (robot.lower_position_limit + robot.upper_position_limit)
            self.eye = np.eye(robot.nv)

        def task_kinematics(self, kin):
            return TaskKinematics(kin.q - self.centre, kin.v, self.eye)   # flat: no drift

The task points (:class:`~taskstack.tasks.task_points.TaskPoints`) keep their
compiled per-step kernel but share the gain and weight helpers of this module
(:func:`critical_damping`, :func:`with_shared_identity`).
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from .._validation import _short, as_psd_matrix, psd_sqrt
from ..exceptions import InvalidParameterError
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


# ----------------------------------------------------------------------------- weights and gains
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


def with_shared_identity(W: np.ndarray, sqrt_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(W, √W)``, both replaced by the shared :func:`identity_weight` when ``W`` is exactly the identity
    (then ``I`` is a factor of ``W`` whatever ``sqrt_W`` was)."""
    m = W.shape[0]
    if np.array_equal(W, np.eye(m)):
        eye = identity_weight(m)
        return eye, eye
    return W, sqrt_W


def as_weight(name: str, value, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Parse the weight of an m-row term into ``(W, √W)`` with ``√Wᵀ √W = W`` (dimensionless).

    Args:
        name: Parameter name for error messages.
        value: A scalar ``s`` (``W = s I``), an m-vector of diagonal entries, or a symmetric
            PSD m×m matrix. Zero entries free the corresponding rows.
        m: Number of rows of the term.

    Returns:
        ``(W, √W)``: diagonal input gives ``√W = diag(√w)``, a full matrix its factor from
        :func:`~taskstack._validation.psd_sqrt`; the identity is the shared
        :func:`identity_weight` (solvers skip its products).

    Raises:
        InvalidParameterError: wrong shape, non-finite, negative, non-symmetric or not PSD.
    """
    if np.ndim(value) == 2:
        W = as_psd_matrix(name, value, m)
        return with_shared_identity(W, psd_sqrt(W))
    w = _nonnegative_vector(name, value, m)
    return with_shared_identity(np.diag(w), np.diag(np.sqrt(w)))


def as_gain(name: str, value, m: int) -> np.ndarray:
    """Parse a gain of an m-row term: per-row (shape (m,)) or a full matrix (shape (m, m)).

    Args:
        name: Parameter name for error messages (``"kp"``, ``"kd"``).
        value: A scalar (the same gain on every row), an m-vector (one gain per row: a diagonal
            matrix, applied element-wise), or a symmetric PSD m×m matrix. Units: 1/s² for
            stiffness, 1/s for damping.
        m: Number of rows of the term.

    Raises:
        InvalidParameterError: wrong shape, non-finite or negative entries, a matrix that is
            not symmetric PSD.
    """
    if np.ndim(value) == 2:
        return as_psd_matrix(name, value, m)
    return _nonnegative_vector(name, value, m)


def critical_damping(kp):
    """``K_d = 2 √K_p`` (1/s): element-wise for per-row gains and scalars, the symmetric matrix
    square root for a matrix gain; makes ``ë + K_d ė + K_p e = 0`` critically damped."""
    kp_arr = np.asarray(kp, dtype=float)
    if kp_arr.ndim == 2:
        w, u = np.linalg.eigh(kp_arr)
        return 2.0 * ((u * np.sqrt(np.clip(w, 0.0, None))) @ u.T)
    return 2.0 * np.sqrt(kp)


def apply_gain(gain: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``K x`` for a gain from :func:`as_gain`: element-wise (per-row) or a matrix product."""
    return gain * x if gain.ndim == 1 else gain.dot(x)


def _nonnegative_vector(name: str, value, m: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"{name} must be a scalar, a {m}-vector or a {m}x{m} matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise InvalidParameterError(
            f"{name} must be a scalar, a {m}-vector or a {m}x{m} matrix, got shape {arr.shape}: {_short(arr)}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise InvalidParameterError(f"{name} must be finite and >= 0, got {_short(arr)}")
    return arr


# ----------------------------------------------------------------------------- task terms
class Task(ABC):
    """Base class of equality-type task terms.

    Subclasses implement :meth:`compute` (or, through :class:`KinematicTask`, only
    their error, Jacobian and drift). A task reads kinematics, never recomputes
    it: the caller updates :class:`Kinematics` once per step.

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


class TaskKinematics(NamedTuple):
    """What a :class:`KinematicTask` states at the current state (m task rows, all in task units).

    Attributes:
        error: ``e = x ⊖ x_ref``, shape (m,) (m, rad, ...).
        error_rate: ``ė = ẋ − ẋ_ref``, shape (m,) (per s).
        jacobian: ``J`` with ``ẋ = J v`` and ``ẍ = J q̈ + J̇ v``, shape (m, nv).
        drift: ``J̇ v``, the task acceleration at q̈ = 0, shape (m,) (per s²); ``0.0`` for a
            flat task space (joint space).
        reference_acceleration: ``ẍ_ref`` fed forward, shape (m,) (per s²); ``0.0`` for none.
    """

    error: np.ndarray
    error_rate: np.ndarray
    jacobian: np.ndarray
    drift: np.ndarray | float = 0.0
    reference_acceleration: np.ndarray | float = 0.0


class KinematicTask(Task):
    """A task term stated by its :class:`TaskKinematics`; the least-squares term is derived here.

    With the subclass's ``e``, ``ė``, ``J``, ``J̇ v`` and ``ẍ_ref``::

        A = J,    b = ẍ_ref − K_p e − K_d ė − J̇ v,    cost ½ ‖A q̈ − b‖²_W

    (the module docstring's PD law). Subclasses implement :meth:`task_kinematics`.

    Args:
        nv: Velocity DoF of the robot.
        dim: Number m of task rows.
        kp: Stiffness ``K_p`` (1/s²): scalar, m-vector (per row) or symmetric PSD m×m matrix.
        kd: Damping ``K_d`` (1/s), same forms; default :func:`critical_damping` of ``kp``.
        weight: ``W``: scalar, m-vector (diagonal) or symmetric PSD m×m matrix.
        name: Task name for logs.

    Attributes:
        kp, kd: The gains, shape (m,) (per row) or (m, m).
        W, sqrt_W: The weight and its factor (the shared identity when ``W = I``).

    Raises:
        InvalidParameterError: a negative, non-finite or wrongly shaped gain or weight (named in
            the message); at the first :meth:`compute`, a :class:`TaskKinematics` whose shapes
            do not match ``(dim, nv)``.
    """

    def __init__(self, nv: int, dim: int, *, kp=1.0, kd=None, weight=1.0, name: str | None = None):
        super().__init__(nv, name)
        self.dim = int(dim)
        if self.dim < 1:
            raise InvalidParameterError(f"a task needs at least one row, got dim={dim!r}")
        self.kp = as_gain("kp", kp, self.dim)
        self.kd = critical_damping(self.kp) if kd is None else as_gain("kd", kd, self.dim)
        self.W, self.sqrt_W = as_weight("weight", weight, self.dim)
        self._checked = False

    @abstractmethod
    def task_kinematics(self, kin: Kinematics) -> TaskKinematics:
        """Error, error rate, Jacobian, drift and reference acceleration from the step's kinematics."""

    def compute(self, kin: Kinematics) -> LeastSquaresTerm:
        """Least-squares term ``A = J``, ``b = ẍ_ref − K_p e − K_d ė − J̇ v`` with the task's ``W``."""
        tk = self.task_kinematics(kin)
        if not self._checked:
            self._check_shapes(tk)
        error, error_rate, jacobian, drift, reference_acceleration = tk
        kp, kd = self.kp, self.kd
        if kp.ndim == 1 and kd.ndim == 1:
            b = reference_acceleration - (kp * error + kd * error_rate)
        else:
            b = reference_acceleration - (apply_gain(kp, error) + apply_gain(kd, error_rate))
        if type(drift) is not float or drift != 0.0:  # a flat task (drift 0.0) skips one array operation
            b = b - drift
        return LeastSquaresTerm(jacobian, b, self.W, self.sqrt_W, error, error_rate)

    def _check_shapes(self, tk: TaskKinematics) -> None:
        m = self.dim
        expected = {"error": (m,), "error_rate": (m,), "jacobian": (m, self.nv)}
        for field, shape in expected.items():
            if np.shape(getattr(tk, field)) != shape:
                raise InvalidParameterError(
                    f"{type(self).__name__}.task_kinematics: {field} must have shape {shape}, "
                    f"got {np.shape(getattr(tk, field))}")
        for field in ("drift", "reference_acceleration"):
            if np.shape(getattr(tk, field)) not in ((), (m,)):
                raise InvalidParameterError(
                    f"{type(self).__name__}.task_kinematics: {field} must be 0.0 or have shape ({m},), "
                    f"got {np.shape(getattr(tk, field))}")
        self._checked = True


__all__ = [
    "LeastSquaresTerm",
    "Task",
    "TaskKinematics",
    "KinematicTask",
    "identity_weight",
    "is_identity_weight",
    "with_shared_identity",
    "as_weight",
    "as_gain",
    "critical_damping",
    "apply_gain",
]
