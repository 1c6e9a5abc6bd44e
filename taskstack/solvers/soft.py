"""Soft-weighted solve of thesis eq. (1.10) (DESIGN.md section 3)::

    min_x  Σ_k w_k ½ ‖A_k x − b_k‖²_{W_k} + ½ ε ‖x‖²   s.t. hard constraints

with ``x = q̈`` (rad/s²). The regularization ε keeps the Hessian positive
definite and ‖q̈‖ finite near singular configurations (thesis 4.2.1).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from .._validation import as_scalar
from ..constraints import LinearEquality, LinearInequality, stack_equalities, stack_inequalities
from ..exceptions import InvalidParameterError
from ..tasks.base import LeastSquaresTerm, is_identity_weight
from .backends import DEFAULT_SOLVER, QPBackend, QPResult, make_backend


class SoftWeightedSolver:
    """Builds and solves the weighted QP of eq. (1.10) with a persistent back-end.

    Args:
        nv: Number of decision variables (the robot's nv).
        solver: back-end name (default ``DEFAULT_SOLVER``, the compiled dual active set;
            ``"proxqp"``, ``"quadprog"``, ``"daqp"``, ...) or a :class:`~taskstack.solvers.backends.QPBackend`.
        epsilon: Regularization ε > 0 on ‖q̈‖² (units of the task weights).
        **settings: Passed to the back-end (e.g. ``eps_abs`` for proxqp).
    """

    def __init__(self, nv: int, solver: str | QPBackend = DEFAULT_SOLVER, epsilon: float = 1e-6, **settings):
        self.nv = int(nv)
        self.epsilon = as_scalar("epsilon", epsilon, minimum=0.0, strict=True)
        self.backend = make_backend(solver, **settings)
        self._reg = self.epsilon * np.eye(self.nv)

    def objective(self, terms: Sequence[LeastSquaresTerm], weights: Sequence[float] | None = None):
        """Hessian H (nv×nv) and gradient g (nv) of eq. (1.10) for ``terms`` with scalar ``weights``.

        ``H = Σ w_k (L_k A_k)ᵀ (L_k A_k) + ε I`` and ``g = −Σ w_k (L_k A_k)ᵀ (L_k b_k)``
        with ``L_kᵀ L_k = W_k``; identity weights skip the ``L_k`` products.
        """
        if weights is None:
            weights = [1.0] * len(terms)
        elif len(weights) != len(terms):
            raise InvalidParameterError(f"got {len(weights)} weights for {len(terms)} terms")
        rows, rhs = [], []
        for w, term in zip(weights, terms):
            if w == 0.0:
                continue
            if is_identity_weight(term.sqrt_W):
                LA, Lb = term.A, term.b
            else:
                LA, Lb = term.sqrt_W.dot(term.A), term.sqrt_W.dot(term.b)
            if w != 1.0:
                sw = np.sqrt(w)
                LA, Lb = sw * LA, sw * Lb
            rows.append(LA)
            rhs.append(Lb)
        if not rows:
            return self._reg.copy(), np.zeros(self.nv)
        M = rows[0] if len(rows) == 1 else np.vstack(rows)
        r = rhs[0] if len(rhs) == 1 else np.concatenate(rhs)
        H = M.T.dot(M)
        H += self._reg
        g = M.T.dot(r)
        np.negative(g, out=g)
        return H, g

    def solve(
        self,
        terms: Sequence[LeastSquaresTerm],
        weights: Sequence[float] | None = None,
        equalities: Iterable[LinearEquality] = (),
        inequalities: Iterable[LinearInequality] = (),
    ) -> QPResult:
        """Solve eq. (1.10); the result's ``x`` is q̈ (zeros on failure, never NaN)."""
        H, g = self.objective(terms, weights)
        A, b = stack_equalities(equalities, self.nv)
        C, lo, hi = stack_inequalities(inequalities, self.nv)
        return self.backend.solve(H, g, A, b, C, lo, hi)
