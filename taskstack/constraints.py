"""Linear constraints on the joint accelerations ``x = q̈`` (rad/s²).

Hard constraints hold in every QP (DESIGN.md section 3, level 0). Issue-level
terms (joint bounds, collision distance) produce these rows; users may pass
their own.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._validation import as_array


class LinearEquality(NamedTuple):
    """Rows ``A q̈ = b``; A has shape (m, nv), b shape (m,)."""

    A: np.ndarray
    b: np.ndarray

    @classmethod
    def checked(cls, A, b, nv: int) -> "LinearEquality":
        """Validate shapes and finiteness."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        A = as_array("equality A", A, (A.shape[0], nv))
        return cls(A, as_array("equality b", b, (A.shape[0],)))


class LinearInequality(NamedTuple):
    """Rows ``lower ≤ C q̈ ≤ upper``; ±inf marks a one-sided row."""

    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def checked(cls, C, lower, upper, nv: int) -> "LinearInequality":
        """Validate shapes; bounds may be ±inf but not NaN, C must be finite."""
        C = np.atleast_2d(np.asarray(C, dtype=float))
        C = as_array("inequality C", C, (C.shape[0], nv))
        m = C.shape[0]
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (m,)).copy()
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (m,)).copy()
        from .exceptions import InvalidParameterError

        if np.isnan(lo).any() or np.isnan(hi).any():
            raise InvalidParameterError(f"inequality bounds must not be NaN, got lower={lo}, upper={hi}")
        return cls(C, lo, hi)

    @classmethod
    def upper_only(cls, C, c) -> "LinearInequality":
        """Rows ``C q̈ ≤ c``."""
        C = np.atleast_2d(np.asarray(C, dtype=float))
        return cls(C, np.full(C.shape[0], -np.inf), np.asarray(c, dtype=float))


def stack_equalities(items, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack equality constraints into one (A, b)."""
    items = list(items)
    if not items:
        return np.zeros((0, nv)), np.zeros(0)
    return np.vstack([e.A for e in items]), np.concatenate([e.b for e in items])


def stack_inequalities(items, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack inequality constraints into one (C, lower, upper)."""
    items = list(items)
    if not items:
        return np.zeros((0, nv)), np.zeros(0), np.zeros(0)
    return (np.vstack([c.C for c in items]), np.concatenate([c.lower for c in items]),
            np.concatenate([c.upper for c in items]))
