"""Trajectory analysis: scalar metrics of logged errors, paths and rotations.

Pure functions on arrays (and on a :class:`~taskstack.simulation.Trajectory`
for :func:`error_norms`); no simulator, no plotting. They are the metrics of the
thesis reproductions (:mod:`taskstack.reproductions`): how fast an error
settles, whether it overshoots, how straight a path is, how large a rotation
is.

Conventions: times in s; a *signal* is a sampled scalar, shape (T,), in the
units of the quantity it samples (m for a point error, rad for an angle); a
*path* is a sequence of points, shape (T, d), in one fixed frame (the world
frame A for the paths of the reproductions). The logs of a switching
controller hold NaN where a task was inactive (:class:`~taskstack.simulation.Trajectory`);
:func:`error_norms`, :func:`first_below` and :func:`final_value` accept that,
every other metric refuses non-finite input. A metric that is undefined for its
input (a signal that has not settled within the record, a threshold never
crossed) returns None, never NaN.
"""

from __future__ import annotations

import math

import numpy as np

from ._validation import as_scalar
from .exceptions import InvalidParameterError, UnknownTaskError

__all__ = [
    "ROTATION_TOLERANCE",
    "SETTLE_FRACTION",
    "ZERO_START",
    "distance_from_chord",
    "error_norms",
    "final_value",
    "first_below",
    "max_step_change",
    "overshoot",
    "path_length_ratio",
    "rotation_angle",
    "settle_time",
]

#: Default settling criterion of :func:`settle_time`: 2 % of the initial value.
SETTLE_FRACTION = 0.02
#: ``|e₀|`` below this (signal units) counts as "starts at zero" in :func:`overshoot`.
ZERO_START = 1e-9

#: Largest ``max |RᵀR − I|`` (and ``|det R − 1|``) accepted as a rotation matrix by :func:`rotation_angle`.
ROTATION_TOLERANCE = 1e-6


def _finite(name: str, value, ndim: int | tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array with ``ndim`` dimensions (one of them) and finite entries."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a numeric array, got {value!r}") from exc
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in allowed:
        raise InvalidParameterError(f"{name} must have {' or '.join(map(str, allowed))} dimension(s), "
                                    f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"{name} must be finite, got non-finite entries at indices "
                                    f"{np.argwhere(~np.isfinite(arr))[:5].tolist()}")
    return arr


def _times(t, length: int | None = None) -> np.ndarray:
    """Sample times (s): finite, strictly increasing, shape (T,) with T = ``length`` if given."""
    t = _finite("t", t, 1)
    if t.size == 0:
        raise InvalidParameterError("t must hold at least one sample time, got none")
    if length is not None and t.size != length:
        raise InvalidParameterError(f"t has {t.size} samples but the signal has {length}")
    if np.any(np.diff(t) <= 0.0):
        k = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise InvalidParameterError(f"t must be strictly increasing, got t[{k}] = {t[k]!r} >= t[{k + 1}] = {t[k + 1]!r}")
    return t


def settle_time(t, signals, fraction: float = SETTLE_FRACTION) -> float | None:
    """First time after which every signal stays below ``fraction`` of its own initial magnitude.

    For one signal ``e`` with threshold ``θ = fraction·|e(t₀)|``, let ``k`` be
    the last sample with ``|e_k| ≥ θ``; the settling time is the linear
    interpolation of the crossing between samples ``k`` and ``k + 1``::

        t_s = t_k + (|e_k| − θ) / (|e_k| − |e_{k+1}|) · (t_{k+1} − t_k)

    For a critically damped error ``e(t) = e₀ (1 + ωt) e^{−ωt}`` (``ω = √k_p``,
    ``k_d = 2√k_p``) the 2 % time solves ``(1 + ωt_s) e^{−ωt_s} = 0.02``:
    ``ω t_s ≈ 5.834`` (3.37 s for ``k_p = 3`` 1/s², the reference case of
    thesis section 4.2.2).

    Args:
        t: Sample times (s), shape (T,), strictly increasing.
        signals: Finite signals, shape (T,) or (T, k), any units (their
            magnitude is used). With several columns the criterion is combined:
            all must have settled, so the result is the latest per-column time.
        fraction: Threshold as a fraction of each signal's initial magnitude, in (0, 1].

    Returns:
        The settling time (s), in ``[t[0], t[-1])`` (for a signal that is
        below its threshold from the second sample on, the crossing between
        ``t[0]`` and ``t[1]``); None if a signal is still at or above its
        threshold at the last sample (it has not settled within the record).
        Columns that start at exactly zero have no relative threshold and are
        ignored.

    Raises:
        InvalidParameterError: shapes disagree, non-finite samples, ``t`` not
            increasing, ``fraction`` not in (0, 1], or every signal starts at zero.
    """
    s = _finite("signals", signals, (1, 2))
    if s.ndim == 1:
        s = s[:, None]
    t = _times(t, s.shape[0])
    fraction = as_scalar("fraction", fraction, minimum=0.0, strict=True)
    if fraction > 1.0:
        raise InvalidParameterError(f"fraction must be in (0, 1], got {fraction!r}")
    times = []
    for col in s.T:
        if col[0] == 0.0:
            continue
        thr = fraction * abs(col[0])
        last = np.flatnonzero(np.abs(col) >= thr)[-1]  # index 0 always qualifies (fraction <= 1)
        if last == t.size - 1:
            return None
        a, b = abs(col[last]), abs(col[last + 1])  # a >= thr > b
        times.append(float(t[last] + (a - thr) / (a - b) * (t[last + 1] - t[last])))
    if not times:
        raise InvalidParameterError("every signal starts at zero: the relative settling criterion is undefined")
    return max(times)


def overshoot(signal, zero_tol: float = ZERO_START) -> float:
    """Overshoot of one error component (signal units, e.g. m), ≥ 0.

    For a component that starts non-zero (``|e₀| ≥ zero_tol``): the largest
    excursion past zero on the side opposite to ``e₀``,
    ``max(0, max_k −sign(e₀) e_k)`` (0 if it never crosses zero). For a
    component that starts at zero, "overshoot" means any motion at all: its
    largest absolute excursion ``max_k |e_k|``.

    Args:
        signal: Samples of the component, shape (T,), T ≥ 1, finite.
        zero_tol: ``|e₀|`` below this counts as a zero start (signal units, ≥ 0).

    Raises:
        InvalidParameterError: an empty, non-finite or multi-dimensional signal, or a negative ``zero_tol``.
    """
    e = _finite("signal", signal, 1)
    zero_tol = as_scalar("zero_tol", zero_tol, minimum=0.0)
    if e.size == 0:
        raise InvalidParameterError("overshoot of an empty signal")
    e0 = e[0]
    if abs(e0) < zero_tol:
        return float(np.max(np.abs(e)))
    return float(max(0.0, np.max(-np.sign(e0) * e)))


def _path(path) -> tuple[np.ndarray, float]:
    """A finite path (T ≥ 2, d) and the length of its chord (its end minus its start), which must be > 0."""
    p = _finite("path", path, 2)
    if p.shape[0] < 2:
        raise InvalidParameterError(f"path must have shape (T >= 2, d), got {p.shape}")
    chord = float(np.linalg.norm(p[-1] - p[0]))
    if chord == 0.0:
        raise InvalidParameterError("path starts and ends at the same point: its chord (start-end line) is undefined")
    return p, chord


def path_length_ratio(path) -> float:
    """Length of a polyline over the straight-line distance between its first and last point.

    ``Σ_k ‖p_{k+1} − p_k‖ / ‖p_{T−1} − p_0‖`` — dimensionless, ≥ 1, = 1 for a
    straight path traversed once (the sampling does not matter), π/2 for a
    half circle, √2 for two equal legs at a right angle.

    Args:
        path: Points, shape (T, d), T ≥ 2 (e.g. (T, 3) positions in the world frame, m).

    Raises:
        InvalidParameterError: fewer than two points, non-finite points, or start and end coincide.
    """
    p, chord = _path(path)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) / chord)


def distance_from_chord(path) -> np.ndarray:
    """Distance of each point of a path from the straight line through its first and last point.

    With ``u = (p_{T−1} − p_0) / ‖p_{T−1} − p_0‖`` and ``d_k = p_k − p_0``:
    ``‖d_k − (d_k · u) u‖`` (the path's units, e.g. m), shape (T,); 0 at both ends.

    Args:
        path: Points, shape (T, d), T ≥ 2, in one frame.

    Raises:
        InvalidParameterError: fewer than two points, non-finite points, or start and end coincide.
    """
    p, chord = _path(path)
    u = (p[-1] - p[0]) / chord
    d = p - p[0]
    return np.linalg.norm(d - np.outer(d @ u, u), axis=1)


def rotation_angle(R) -> np.ndarray:
    """Angle of rotation matrices (rad), ``θ = ‖log3(R)‖ ∈ [0, π]``; shape (..., 3, 3) → (...).

    From Rodrigues' formula ``R = I + sin θ [u]× + (1 − cos θ) [u]×²``:
    ``cos θ = (tr R − 1) / 2`` and ``sin θ = ‖(R − Rᵀ)^∨‖ / 2``, so
    ``θ = atan2(‖(R − Rᵀ)^∨‖ / 2, (tr R − 1) / 2)`` — accurate to rounding over
    the whole range, where ``arccos`` of the trace alone loses half the digits
    near 0 and π (an error of 1e-9 rad at θ = 1e-7 rad). For the orientation
    error of a frame B against a target D (both in the world frame A) pass
    ``R_Dᵀ R_B``: the angle of the SE(3) task's rotational error
    ``log3(R_Dᵀ R_B)`` (thesis eq. 3.1).

    Args:
        R: Rotation matrices, shape (..., 3, 3): finite, orthonormal and
            with determinant +1 to :data:`ROTATION_TOLERANCE`.

    Raises:
        InvalidParameterError: a wrong shape, non-finite entries, or a matrix that is not a rotation.
    """
    R = _finite("R", R, tuple(range(2, 8)))
    if R.shape[-2:] != (3, 3):
        raise InvalidParameterError(f"R must have shape (..., 3, 3), got {R.shape}")
    orth = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-2, -1), initial=0.0)
    det = np.abs(np.linalg.det(R) - 1.0)
    bad = np.maximum(orth, det) > ROTATION_TOLERANCE
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0]) if bad.ndim else ()
        raise InvalidParameterError(f"R{list(idx) if idx else ''} is not a rotation matrix: max |RᵀR − I| = "
                                    f"{np.max(orth):.3g}, |det R − 1| = {np.max(det):.3g} (tolerance {ROTATION_TOLERANCE:g})")
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    axial = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.arctan2(np.linalg.norm(axial, axis=-1) / 2.0, cos)


def error_norms(traj, task: str) -> np.ndarray:
    """Euclidean norm of a task's logged error per step, shape (T,); NaN where the task was inactive.

    ``‖e_k‖`` of ``traj.tasks[task].error`` (task units: m for point tasks —
    for a task-points task the norm over all its points —, rad for posture).

    Args:
        traj: A :class:`~taskstack.simulation.Trajectory`.
        task: The task's name.

    Raises:
        UnknownTaskError: ``traj`` has no log of ``task``.
    """
    if task not in traj.tasks:
        raise UnknownTaskError(task, traj.tasks, hint="tasks logged in the trajectory")
    return np.linalg.norm(traj.tasks[task].error, axis=1)


def final_value(signal) -> float | None:
    """The last sample of a signal (its units); None if it is NaN there (a task inactive at the last step).

    Raises:
        InvalidParameterError: an empty or multi-dimensional signal.
    """
    s = np.asarray(signal, dtype=float)
    if s.ndim != 1 or s.size == 0:
        raise InvalidParameterError(f"signal must have shape (T >= 1,), got {s.shape}")
    value = float(s[-1])
    return None if math.isnan(value) else value


def first_below(t, signal, threshold: float) -> float | None:
    """First sample time ``t_k`` (s) with ``signal_k < threshold``; None if there is none.

    No interpolation: this is the step at which a condition such as
    :class:`~taskstack.switching.ErrorBelow` evaluated on the logged state first
    holds. NaN samples (a task inactive at that step) never count.

    Args:
        t: Sample times (s), shape (T,), strictly increasing.
        signal: Samples, shape (T,), finite or NaN.
        threshold: In the signal's units.

    Raises:
        InvalidParameterError: shapes disagree, ``t`` not increasing, or a non-finite threshold.
    """
    s = np.asarray(signal, dtype=float)
    if s.ndim != 1:
        raise InvalidParameterError(f"signal must have shape (T,), got {s.shape}")
    t = _times(t, s.size)
    threshold = as_scalar("threshold", threshold)
    idx = np.flatnonzero(s < threshold)
    return float(t[idx[0]]) if idx.size else None


def max_step_change(qdd) -> float:
    """Largest change between consecutive samples, ``max_k ‖q̈_{k+1} − q̈_k‖`` (e.g. rad/s²); 0 for T ≤ 1.

    The jump a phase switch puts into the commanded joint accelerations (what a
    blended transition of :class:`~taskstack.switching.Transition` keeps small).

    Args:
        qdd: Samples, shape (T, n), finite (e.g. ``Trajectory.qdd``).

    Raises:
        InvalidParameterError: a wrong shape or non-finite samples.
    """
    qdd = _finite("qdd", qdd, 2)
    return float(np.max(np.linalg.norm(np.diff(qdd, axis=0), axis=1))) if len(qdd) > 1 else 0.0
