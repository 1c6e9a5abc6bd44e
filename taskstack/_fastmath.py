"""Small-array math for the hot paths (one control step calls these tens of times).

``np.cross`` costs about 15–50 µs on 3-vectors (axis normalization, moveaxis);
:func:`cross` does the same products in a few µs.
"""

from __future__ import annotations

import numpy as np


def cross(a, b) -> np.ndarray:
    """``a × b`` for 3-vectors or arrays of shape (..., 3), broadcast as :func:`numpy.cross` does."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
