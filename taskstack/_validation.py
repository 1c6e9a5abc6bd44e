"""Small helpers that turn user input into validated float arrays.

Each helper raises :class:`~taskstack.exceptions.InvalidParameterError` naming
the parameter, the value it got and what it expected.
"""

from __future__ import annotations

import math

import numpy as np

from .exceptions import InvalidParameterError


def _short(value) -> str:
    text = np.array2string(np.asarray(value), precision=4, threshold=12) if _is_array_like(value) else repr(value)
    return text if len(text) < 200 else text[:197] + "..."


def _is_array_like(value) -> bool:
    try:
        np.asarray(value, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


_FLOAT64 = np.dtype(np.float64)  # NumPy's one native float64 dtype object (a byte-swapped one is another)
_ONES: dict[int, np.ndarray] = {}


def _ones(n: int) -> np.ndarray:
    ones = _ONES.get(n)
    if ones is None:
        ones = _ONES[n] = np.ones(n)
    return ones


def as_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a finite float array of exactly ``shape`` (always a copy)."""
    # Fast path for the hot loop: a native float64 array of the right shape whose sum is finite (a NaN or inf
    # anywhere makes the sum non-finite; a finite array whose sum overflows takes the full check below). A short
    # vector's sum is Python's sum of its list (half the cost of a dot with ones, a sixth of ndarray.sum's), a
    # longer one's that dot.
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == shape and math.isfinite(
            (sum(value.tolist()) if shape[0] <= 32 else value.dot(_ones(shape[0]))) if len(shape) == 1
            else value.sum()):
        return value.copy()
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be numeric with shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise InvalidParameterError(f"{name} must have shape {shape}, got shape {arr.shape}: {_short(arr)}")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"{name} must be finite, got {_short(arr)}")
    return arr


def as_vector(name: str, value, size: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size``."""
    return as_array(name, value, (size,))


def as_scalar(name: str, value, *, minimum: float | None = None, strict: bool = False) -> float:
    """Return ``value`` as a finite float, optionally bounded below."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a real number, got {value!r}") from exc
    if not np.isfinite(x):
        raise InvalidParameterError(f"{name} must be finite, got {x!r}")
    if minimum is not None and (x < minimum or (strict and x == minimum)):
        rel = ">" if strict else ">="
        raise InvalidParameterError(f"{name} must be {rel} {minimum}, got {x!r}")
    return x


def as_psd_matrix(name: str, value, size: int) -> np.ndarray:
    """Return a symmetric positive semi-definite ``size x size`` matrix.

    Accepts a scalar ``s`` (meaning ``s I``), a vector of ``size`` diagonal
    entries, or a full symmetric matrix.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a scalar, a {size}-vector or a {size}x{size} matrix, got {value!r}") from exc
    if arr.ndim == 0:
        mat = float(arr) * np.eye(size)
    elif arr.shape == (size,):
        mat = np.diag(arr)
    elif arr.shape == (size, size):
        mat = arr.copy()
    else:
        raise InvalidParameterError(
            f"{name} must be a scalar, a {size}-vector or a {size}x{size} matrix, got shape {arr.shape}: {_short(arr)}"
        )
    if not np.all(np.isfinite(mat)):
        raise InvalidParameterError(f"{name} must be finite, got {_short(value)}")
    if not np.allclose(mat, mat.T, atol=1e-12 * max(1.0, np.abs(mat).max())):
        raise InvalidParameterError(f"{name} must be symmetric, got {_short(mat)}")
    mat = 0.5 * (mat + mat.T)
    eig_min = np.linalg.eigvalsh(mat).min() if size else 0.0
    if eig_min < -1e-12 * max(1.0, np.abs(mat).max()):
        raise InvalidParameterError(
            f"{name} must be positive semi-definite, got smallest eigenvalue {eig_min:.3g} in {_short(mat)}"
        )
    return mat


def psd_sqrt(mat: np.ndarray) -> np.ndarray:
    """Return ``L`` with ``Lᵀ L = mat`` for a symmetric PSD matrix (eigen-decomposition)."""
    w, u = np.linalg.eigh(mat)
    # Round-off leaves ~1e-16 where a mask zeroed a direction; its square root (1e-8) would
    # leak weight into the free direction, so eigenvalues that small are exact zeros.
    w[w < 1e-12 * max(1.0, float(np.abs(w).max()))] = 0.0
    return (u * np.sqrt(w)).T


_EYE3 = np.eye(3)


def is_rotation(rot: np.ndarray, atol: float = 1e-6) -> bool:
    """True for a finite 3×3 orthonormal matrix with det +1 (to ``atol``); cheap enough for every step."""
    if np.abs(rot.T.dot(rot) - _EYE3).max() > atol:
        return False
    c0, c1, c2 = rot[:, 0], rot[:, 1], rot[:, 2]
    return (c0[0] * (c1[1] * c2[2] - c1[2] * c2[1]) - c0[1] * (c1[0] * c2[2] - c1[2] * c2[0])
            + c0[2] * (c1[0] * c2[1] - c1[1] * c2[0])) > 0.0


def as_rotation(name: str, value) -> np.ndarray:
    """Return a proper rotation matrix (orthonormal, det +1) given as 3x3 array."""
    rot = as_array(name, value, (3, 3))
    if not is_rotation(rot):
        raise InvalidParameterError(f"{name} must be a rotation matrix (orthonormal, det +1), got {_short(rot)}")
    return rot
