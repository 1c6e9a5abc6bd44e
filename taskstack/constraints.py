"""Linear constraints on the joint accelerations ``x = q̈`` (rad/s²).

Hard constraints hold in every QP (design document section 3, level 0). The
inequality terms (joint bounds, collision distance, half-spaces) produce these
rows; an equality is a row with ``lower = upper``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._validation import as_array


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
