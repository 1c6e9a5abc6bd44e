"""QP back-ends and the soft-weighted solve."""

from .backends import DEFAULT_SOLVER, QPBackend, QPResult, SolveStatus, available_solvers, make_backend
from .soft import SoftWeightedSolver

__all__ = ["DEFAULT_SOLVER", "QPBackend", "QPResult", "SolveStatus", "available_solvers", "make_backend", "SoftWeightedSolver"]
