"""QP back-ends (every answer certified), the compiled dual active set, and the KKT certificate."""

from .backends import (CLOSED_FORM, DEFAULT_SOLVER, QPBackend, QPResult, SolveStatus, available_solvers,
                       check_solver, make_backend)
from .certificate import TOLERANCE, Certificate, certify

__all__ = ["CLOSED_FORM", "Certificate", "DEFAULT_SOLVER", "QPBackend", "QPResult", "SolveStatus", "TOLERANCE",
           "available_solvers", "certify", "check_solver", "make_backend"]
