"""Helpers shared by the test modules (imported as ``_support``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

import taskstack as ts
from taskstack.tasks.base import identity_weight

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(filename: str):
    """Import ``scripts/<filename>`` as a module (scripts/ is not a package)."""
    path = SCRIPTS / filename
    if str(SCRIPTS) not in sys.path:  # the scripts import their shared helpers (_common) as siblings
        sys.path.insert(0, str(SCRIPTS))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    return module


class FixedTask(ts.Task):
    """A task whose least-squares term is the fixed ``½‖A x − b‖²_W`` (no kinematics read)."""

    def __init__(self, A, b, W=None, name=None):
        A = np.atleast_2d(np.asarray(A, dtype=float))
        super().__init__(A.shape[1], name)
        m = A.shape[0]
        self.A = A
        self.b = np.asarray(b, dtype=float)
        if W is None:
            self.W = self.sqrt_W = identity_weight(m)
        else:
            self.W = np.asarray(W, dtype=float)
            self.sqrt_W = np.linalg.cholesky(self.W).T  # Lᵀ L = W

    def compute(self, kin) -> ts.LeastSquaresTerm:
        return ts.LeastSquaresTerm(self.A, self.b, self.W, self.sqrt_W, self.b.copy(), np.zeros(self.A.shape[0]))


class FixedRows(ts.InequalityTerm):
    """Fixed rows ``lower ≤ C q̈ ≤ upper``."""

    def __init__(self, C, lower, upper, name=None):
        C = np.atleast_2d(np.asarray(C, dtype=float))
        super().__init__(C.shape[1], name)
        self.rows = ts.LinearInequality(C, np.asarray(lower, dtype=float), np.asarray(upper, dtype=float))

    def compute(self, kin) -> ts.LinearInequality:
        return self.rows


def row_bound(e, rate, kp, kd):
    """The collision row's bound on d̈ (m/s²) at ``e = d − d_s`` (m) and ``ḋ = rate`` (m/s), written out
    independently of the kernel, vectorized: the damper ``−k_d ḋ − k_p e``, or the braking deceleration
    ``ḋ²/(2e)`` when closing faster than the damper's comparison system stops (``−ḋ > s e``, s the fast
    root's magnitude; any closing speed when underdamped), whichever is larger. The rows' drift is
    ``row_bound(...) − lower``."""
    disc = kd ** 2 - 4.0 * kp
    s = np.where(disc >= 0.0, 0.5 * (kd + np.sqrt(np.maximum(disc, 0.0))), 0.0)
    fast = (rate < 0.0) & (e > 0.0) & (-rate > s * e)
    brake = np.where(fast, rate ** 2 / (2.0 * np.where(e > 0.0, e, 1.0)), -np.inf)
    return np.maximum(-kd * rate - kp * e, brake)
