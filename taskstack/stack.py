"""A task stack with priority levels, solved soft-weighted (eq. 1.10) or as a strict hierarchy (eq. 1.9).

Levels ``1..K`` each hold one or more equality tasks (weighted within the
level) and optionally inequality terms; hard constraints (level 0) hold in
every QP (DESIGN.md section 3).

**Soft mode (1.10)** — one QP over ``x = q̈`` and a slack per inequality row
of the levels::

    min Σ_k w_k (½‖A_k x − b_k‖²_{W_k} + ½‖s_k‖²) + ½ε‖x‖²
    s.t. hard constraints,  C_k x ≤ c_k + s_k

**Strict mode (1.9)** — for k = 1..K::

    x_k* = argmin ½‖A_k x − b_k‖²_{W_k} + ½‖s_k‖² + ½ε‖x‖²
           s.t. hard constraints, C_k x ≤ c_k + s_k,
                A_j x = A_j x_j*,  C_j x ≤ c_j + s_j*   (j < k)

The lock keeps what level j *achieved*, not its target: an unreachable
higher task keeps its best residual and lower levels use what is left.

How the equality locks are kept — **nullspace parametrization**. Locks are
often rank-deficient (three task points give 9 rows on 6 joints; a level can
use every DoF), which makes them degenerate equality constraints for a QP
solver. Instead the stack keeps ``x = x̂ + Z z`` with ``Z`` an orthonormal
basis of the nullspace of every locked row so far: after level k, a
column-pivoted QR of the level's weighted rows on z, ``(M_k Z)ᵀ = Q R Pᵀ``,
splits Q into the rank part and the rest, and ``Z ← Z Q_null``. Rank is
decided by ``|R_jj| > rank_tol · max(1, |R_11|)``. Then

* the locks hold by construction (no equality rows reach the solver, so
  rank deficiency cannot make a solve fail),
* each lower level solves a smaller QP in ``z`` (``dim z = nv − rank``),
* a level left with ``dim z = 0`` is reported without a solve (nothing left).

Inequality locks ``C_j x ≤ c_j + s_j*`` and hard constraints are carried into
z-space as ``C Z z ≤ c − C x̂``, widened where needed so that ``z = 0`` stays
feasible: the levels above may sit on a bound up to their solver's tolerance,
and a lower level must never fail over it. Rows the locks made constant
(``C Z ≈ 0``) are dropped.

A level with inequality rows but no equality task first solves with its
rows as hard rows: if they can hold, ``s_k* = 0`` exactly and ``x`` is the
least-norm point that satisfies them — the lexicographic optimum (least
‖s‖, then least ε‖x‖²) that the one-QP slack formulation above only
approaches to O(ε) (there ``s = λ``, the rows' multipliers, which ε makes
small but not zero). Only if the hard QP is infeasible does the slack QP
decide. A level with equality tasks trades its cost against its slack in one
QP, as written above.

With the default back-end the whole hierarchy is one compiled call
(:func:`taskstack._kernels.compiled_hierarchy`, one
:func:`~taskstack._kernels.compiled_level` per level); a level its solver
cannot settle goes through ``backend.solve`` and its fallback, and the call
resumes below it. Other back-ends get the same QPs through ``backend.solve``.

Robustness: a level whose rows are not finite is skipped and reported
``NON_FINITE_INPUT`` (the levels above keep their solution); non-finite hard
rows fail the whole step. A level that fails keeps the solution above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from ._kernels import (advance, compiled_hierarchy, equality_level, inequality_level_qp, inequality_rows_finite,
                       level_rows_finite, level_squared_residuals, one_sided_rows)
from ._validation import as_scalar
from .constraints import LinearInequality
from .exceptions import InvalidParameterError
from .inequalities import InequalityTerm
from .kinematics import Kinematics
from .solvers.backends import DEFAULT_SOLVER, INF, DualActiveSetBackend, QPBackend, QPResult, SolveStatus, make_backend
from .tasks.base import LeastSquaresTerm, Task, is_identity_weight

MODES = ("strict", "soft")
_EMPTY = np.zeros(0)
_SOLVED = QPResult(_EMPTY, SolveStatus.OPTIMAL)  # a level its unconstrained minimizer settled


@dataclass
class Level:
    """One priority level: equality tasks with weights, and inequality terms (with slack).

    Attributes:
        tasks: Equality tasks of the level.
        weights: Scalar weight per task within the level (default 1).
        inequalities: Inequality terms of the level; their violation is a
            slack penalized at this level.
        name: Label for reports (default ``"level k"``).
    """

    tasks: list[Task] = field(default_factory=list)
    weights: list[float] | None = None
    inequalities: list[InequalityTerm] = field(default_factory=list)
    name: str | None = None

    def __post_init__(self):
        self.tasks = list(self.tasks)
        self.inequalities = list(self.inequalities)
        if self.weights is None:
            self.weights = [1.0] * len(self.tasks)
        self.weights = [float(w) for w in self.weights]
        if len(self.weights) != len(self.tasks):
            raise InvalidParameterError(f"level {self.name!r}: {len(self.weights)} weights for {len(self.tasks)} tasks")
        bad = [w for w in self.weights if not np.isfinite(w) or w < 0]
        if bad:
            raise InvalidParameterError(f"level {self.name!r}: task weights must be finite and >= 0, got {bad}")


class LevelReport(NamedTuple):
    """What one level achieved.

    Attributes:
        name: Level label.
        status: Status of the level's QP (strict) or of the single QP (soft).
        residual: ‖M_k q̈ − r_k‖ of the level's weighted task rows at the final q̈
            (task acceleration units; 0 for a level without equality tasks).
        slack: Largest slack of the level's inequality rows (0 if none or all satisfied).
        cost: ``Σ w_i ½‖A_i q̈ − b_i‖²_{W_i}`` of the level's tasks at the final q̈.
        free_dof: Dimension of the space the level could still move in (strict mode).
    """

    name: str
    status: SolveStatus
    residual: float
    slack: float
    cost: float
    free_dof: int


class StackOutput(NamedTuple):
    """Result of one stack step.

    Attributes:
        qdd: Joint accelerations (rad/s²), never NaN; if level k fails, the
            solution of the levels above it is kept (zeros if level 1 fails).
        status: OPTIMAL if every QP was, else the first non-optimal status.
        levels: One :class:`LevelReport` per level.
        terms: Every equality task's term at this step, by name.
        inequalities: Every inequality term's rows at this step, by name (hard ones included).
        mode: ``"strict"`` or ``"soft"``.
    """

    qdd: np.ndarray
    status: SolveStatus
    levels: list[LevelReport]
    terms: dict[str, LeastSquaresTerm]
    inequalities: dict[str, LinearInequality]
    mode: str

    @property
    def ok(self) -> bool:
        """True if every QP was solved to optimality."""
        return self.status is SolveStatus.OPTIMAL


def _as_level(item, index: int) -> Level:
    if isinstance(item, Level):
        if item.name is None:
            item.name = f"level {index}"
        return item
    if isinstance(item, (Task, InequalityTerm)):
        item = [item]
    items = list(item)
    tasks = [t for t in items if isinstance(t, Task)]
    ineqs = [t for t in items if isinstance(t, InequalityTerm)]
    other = [t for t in items if not isinstance(t, (Task, InequalityTerm))]
    if other:
        raise InvalidParameterError(f"level {index} holds objects that are neither tasks nor inequality terms: {other}")
    return Level(tasks, None, ineqs, f"level {index}")


class TaskStack:
    """Prioritized task stack on one robot; ``step`` solves it in soft or strict mode.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel` (its kinematics is
            updated once per :meth:`step`).
        levels: Highest priority first. Each item is a :class:`Level`, a
            task, an inequality term, or a sequence of tasks/terms.
        hard: Inequality terms that hold in every QP (joint bounds, hard
            collision rows).
        mode: ``"strict"`` (default) or ``"soft"``.
        level_weights: Soft mode's scalar weight per level; default
            ``1e-3^(k−1)``: each level 1000× below the one above.
        solver: back-end name (default ``DEFAULT_SOLVER``, the compiled dual active set) or a back-end.
        epsilon: Regularization ε on ‖q̈‖² in every QP.
        rank_tol: Relative threshold of the lock rank, on the pivots of its QR (≈ singular values).
        **settings: Back-end settings (e.g. ``eps_abs``).

    Raises:
        InvalidParameterError: an empty stack, a level without tasks or
            inequality terms, the same task (or name) twice, a task for a
            different robot size, an unknown mode.
    """

    def __init__(self, robot, levels: Sequence, *, hard: Iterable[InequalityTerm] = (), mode: str = "strict",
                 level_weights: Sequence[float] | None = None, solver: str | QPBackend = DEFAULT_SOLVER,
                 epsilon: float = 1e-6, rank_tol: float = 1e-6, **settings):
        levels = list(levels) if not isinstance(levels, (Task, InequalityTerm, Level)) else [levels]
        if not levels:
            raise InvalidParameterError("a task stack needs at least one level, got none")
        self.robot = robot
        self.nv = robot.nv
        self.levels = [_as_level(item, k + 1) for k, item in enumerate(levels)]
        for lvl in self.levels:
            if not lvl.tasks and not lvl.inequalities:
                raise InvalidParameterError(f"{lvl.name} has no tasks and no inequality terms")
        self.hard = list(hard)
        for h in self.hard:
            if not isinstance(h, InequalityTerm):
                raise InvalidParameterError(f"hard constraints must be inequality terms, got {h!r}")
        everything = [t for lvl in self.levels for t in lvl.tasks + lvl.inequalities] + self.hard
        seen_ids: set[int] = set()
        seen_names: set[str] = set()
        for t in everything:
            if id(t) in seen_ids or t.name in seen_names:
                raise InvalidParameterError(f"task {t.name!r} appears twice in the stack; each task may appear once")
            seen_ids.add(id(t))
            seen_names.add(t.name)
            if t.nv != robot.nv:
                raise InvalidParameterError(f"{t.name!r} has nv={t.nv}, robot {robot.name!r} has nv={robot.nv}")
        self.mode = self._check_mode(mode)
        K = len(self.levels)
        if level_weights is None:
            level_weights = [1e-3 ** k for k in range(K)]
        if len(level_weights) != K:
            raise InvalidParameterError(f"got {len(level_weights)} level weights for {K} levels")
        self.level_weights = [as_scalar(f"level_weights[{k}]", w, minimum=0.0) for k, w in enumerate(level_weights)]
        self.epsilon = as_scalar("epsilon", epsilon, minimum=0.0, strict=True)
        self.rank_tol = as_scalar("rank_tol", rank_tol, minimum=0.0, strict=True)
        self._solver_spec = solver
        self._settings = settings
        # One persistent back-end per strict level (warm starts stay meaningful), one for soft.
        self._backends: dict[object, QPBackend] = {}
        self._strict_backends: tuple[list[QPBackend], bool] | None = None
        self._eyes: dict[int, np.ndarray] = {}
        self._no_rows = np.zeros((0, self.nv))  # an empty row block, for the compiled kernels
        self._B: np.ndarray | None = None  # weighted task rows of every level, laid out by _plan

    @staticmethod
    def _check_mode(mode: str) -> str:
        if mode not in MODES:
            raise InvalidParameterError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
        return mode

    def _backend(self, key) -> QPBackend:
        b = self._backends.get(key)
        if b is None:
            b = self._backends[key] = make_backend(self._solver_spec, **self._settings) \
                if not isinstance(self._solver_spec, QPBackend) else self._solver_spec
        return b

    def reset_solvers(self) -> None:
        """Forget the back-ends' warm starts, so that the next solves do not depend on earlier ones
        (reproducible episodes)."""
        self._backends.clear()
        self._strict_backends = None

    @property
    def tasks(self) -> list[Task]:
        """Every equality task, level by level."""
        return [t for lvl in self.levels for t in lvl.tasks]

    # ------------------------------------------------------------------ step
    def step(self, q, v, mode: str | None = None) -> StackOutput:
        """Update kinematics at the measured (q, v) once and solve the stack."""
        kin = self.robot.kinematics
        kin.update(q, v)
        return self.solve(kin, mode)

    def _plan(self, terms_by_level) -> None:
        """Lay out every level's weighted task rows in one buffer (level k: rows ``_slices[k]``)."""
        sizes = [[t.A.shape[0] for t in lvl_terms] for lvl_terms in terms_by_level]
        m_total = sum(map(sum, sizes))
        self._B = np.zeros((m_total, self.nv))
        self._r = np.zeros(m_total)
        self._slices, self._task_slices = [], []
        start = 0
        for lvl_sizes in sizes:
            lvl_start = start
            ts_ = []
            for m in lvl_sizes:
                ts_.append(slice(start, start + m))
                start += m
            self._slices.append(slice(lvl_start, start))
            self._task_slices.append(ts_)
        # Soft mode's row weights: level weight w_k on every row of level k.
        self._row_level_weight = np.concatenate(
            [np.full(sl.stop - sl.start, w) for sl, w in zip(self._slices, self.level_weights)]) if m_total else np.zeros(0)
        self._level_starts = np.array([sl.start for sl in self._slices])
        self._level_stops = np.array([sl.stop for sl in self._slices])

    def _fill_rows(self, terms_by_level) -> bool:
        """Write the weighted rows √w_i L_i A_i, √w_i L_i b_i in place; False if the layout does not fit."""
        if self._B is None:
            return False
        B, r_all = self._B, self._r
        for lvl, lvl_terms, slices in zip(self.levels, terms_by_level, self._task_slices):
            for w, term, sl in zip(lvl.weights, lvl_terms, slices):
                if term.A.shape[0] != sl.stop - sl.start:
                    return False
                if is_identity_weight(term.sqrt_W):
                    B[sl] = term.A
                    r_all[sl] = term.b
                else:
                    np.matmul(term.sqrt_W, term.A, out=B[sl])
                    np.matmul(term.sqrt_W, term.b, out=r_all[sl])
                if w != 1.0:
                    sw = math.sqrt(w)
                    B[sl] *= sw
                    r_all[sl] *= sw
        return True

    def solve(self, kin: Kinematics, mode: str | None = None, *, term_cache: dict | None = None) -> StackOutput:
        """Solve at already-updated kinematics (lets a caller share one update between stacks).

        Args:
            kin: Kinematics updated at the current state.
            mode: ``"strict"`` or ``"soft"``; default the stack's mode.
            term_cache: Optional dict shared by several stacks solved at the *same* state with the
                *same* references (a blend between phases): each task's and inequality term's
                output is computed once and reused (keyed by the term object's id).
        """
        mode = self.mode if mode is None else self._check_mode(mode)
        cache = {} if term_cache is None else term_cache

        def computed(term_object):
            out = cache.get(id(term_object))
            if out is None:
                out = cache[id(term_object)] = term_object.compute(kin)
            return out

        terms: dict[str, LeastSquaresTerm] = {}
        ineqs: dict[str, LinearInequality] = {}
        terms_by_level = []
        for lvl in self.levels:
            lvl_terms = []
            for task in lvl.tasks:
                term = computed(task)
                terms[task.name] = term
                lvl_terms.append(term)
            terms_by_level.append(lvl_terms)
        if not self._fill_rows(terms_by_level):  # a task changed its row count: lay the buffer out again
            self._plan(terms_by_level)
            self._fill_rows(terms_by_level)
        B, r_all = self._B, self._r
        level_ineqs = []
        ineqs_finite = [True] * len(self.levels)
        for k, lvl in enumerate(self.levels):
            Gs, hs = [], []
            for term in lvl.inequalities:
                rowset = computed(term)
                ineqs[term.name] = rowset
                G, h, ok = one_sided_rows(rowset.C, rowset.lower, rowset.upper, INF)
                ineqs_finite[k] &= ok  # checked before the split: a NaN bound would drop its row silently
                Gs.append(G)
                hs.append(h)
            if len(Gs) == 1:
                level_ineqs.append((Gs[0], hs[0]))
            elif Gs:
                level_ineqs.append((np.vstack(Gs), np.concatenate(hs)))
            else:
                level_ineqs.append(None)
        hard_rows = []
        box = None
        n_box = 0
        for term in self.hard:
            rowset = computed(term)
            ineqs[term.name] = rowset
            hard_rows.append(rowset)
            if term.is_box:
                n_box += 1
                box = (rowset.lower, rowset.upper) if box is None else \
                    (np.maximum(box[0], rowset.lower), np.minimum(box[1], rowset.upper))
        if len(hard_rows) == 1:
            Ch, lh, uh = hard_rows[0]
        elif hard_rows:
            Ch = np.vstack([h.C for h in hard_rows])
            lh = np.concatenate([h.lower for h in hard_rows])
            uh = np.concatenate([h.upper for h in hard_rows])
        else:
            Ch, lh, uh = None, None, None
        if not self._hard_rows_finite(Ch, lh, uh):
            # Safety rows are unknown: nothing can be trusted, every level reports it.
            nan_status = SolveStatus.NON_FINITE_INPUT
            reports = [LevelReport(lvl.name, nan_status, math.nan, 0.0, math.nan, 0) for lvl in self.levels]
            return StackOutput(np.zeros(self.nv), nan_status, reports, terms, ineqs, mode)
        # A level with a non-finite row is left out (reported NON_FINITE_INPUT); the others are solved.
        finite = [rows_ok and ineq_ok for rows_ok, ineq_ok in
                  zip(level_rows_finite(B, r_all, self._level_starts, self._level_stops).tolist(), ineqs_finite)]
        if mode == "soft":
            x, statuses, slacks = self._solve_soft(level_ineqs, Ch, lh, uh, finite)
            free = [self.nv] * len(self.levels)
        else:
            x, statuses, slacks, free = self._solve_strict(level_ineqs, Ch, lh, uh, finite)
        if box is not None:
            # Hard box rows (joint bounds) are projected exactly: removes solver-tolerance violations.
            # One box term never has lower > upper (JointBounds collapses a non-viable joint); two may.
            lo, hi = box
            clipped = np.minimum(np.maximum(x, lo), hi)
            x = clipped if n_box == 1 else np.where(lo <= hi, clipped, x)
        # Per-level residual ‖M_k x − r_k‖ of the weighted rows: ½‖·‖² is the level's cost.
        if not all(finite):
            for sl, ok in zip(self._slices, finite):
                if not ok:
                    B[sl] = 0.0
                    r_all[sl] = 0.0
        sq = level_squared_residuals(B, r_all, x, self._level_starts, self._level_stops).tolist()
        reports = []
        for k, lvl in enumerate(self.levels):
            sq_k = sq[k] if finite[k] else math.nan
            reports.append(LevelReport(lvl.name, statuses[k], math.sqrt(sq_k), slacks[k], 0.5 * sq_k, free[k]))
        status = next((s for s in statuses if s is not SolveStatus.OPTIMAL), SolveStatus.OPTIMAL)
        return StackOutput(x, status, reports, terms, ineqs, mode)

    @staticmethod
    def _hard_rows_finite(Ch, lh, uh) -> bool:
        """Finite hard rows (bounds may be ±inf, never NaN)."""
        return Ch is None or inequality_rows_finite(Ch, lh, uh)

    # ------------------------------------------------------------------ soft
    def _solve_soft(self, level_ineqs, Ch, lh, uh, finite):
        nv = self.nv
        B, r_all, d = self._B, self._r, self._row_level_weight
        if not all(finite):
            for sl, ok in zip(self._slices, finite):
                if not ok:
                    B[sl] = 0.0
                    r_all[sl] = 0.0
            level_ineqs = [li if ok else None for li, ok in zip(level_ineqs, finite)]
        m_s = [0 if li is None else li[0].shape[0] for li in level_ineqs]
        ns = sum(m_s)
        Bw = B * d[:, None]
        if ns == 0:
            H = Bw.T.dot(B)
            H.flat[:: nv + 1] += self.epsilon
            g = -Bw.T.dot(r_all)
            res = self._backend("soft").solve(H, g, None, None, Ch, lh, uh, validate=False)
            return res.x, self._soft_statuses(res.status, finite), [0.0] * len(level_ineqs)
        n = nv + ns
        H = np.zeros((n, n))
        g = np.zeros(n)
        H[:nv, :nv] = Bw.T.dot(B)
        H[np.arange(nv), np.arange(nv)] += self.epsilon
        g[:nv] = -Bw.T.dot(r_all)
        G_all, h_all = [], []
        offset = nv
        for w, li, ms in zip(self.level_weights, level_ineqs, m_s):
            if ms:
                G, h = li
                idx = np.arange(offset, offset + ms)
                H[idx, idx] = max(w, self.epsilon)
                block = np.zeros((ms, n))
                block[:, :nv] = G
                block[np.arange(ms), idx] = -1.0
                G_all.append(block)
                h_all.append(h)
            offset += ms
        C, lo, hi = self._stack_rows(Ch, lh, uh, G_all, h_all, n, nv)
        res = self._backend("soft").solve(H, g, None, None, C, lo, hi, validate=False)
        x = res.x[:nv]
        slacks, offset = [], nv
        for ms in m_s:
            slacks.append(float(max(0.0, res.x[offset:offset + ms].max())) if ms else 0.0)
            offset += ms
        return x, self._soft_statuses(res.status, finite), slacks

    @staticmethod
    def _soft_statuses(status: SolveStatus, finite: list[bool]) -> list[SolveStatus]:
        return [status if ok else SolveStatus.NON_FINITE_INPUT for ok in finite]

    @staticmethod
    def _stack_rows(Ch, lh, uh, G_blocks, h_blocks, n, nv):
        """Soft mode's rows on ``y = (q̈, s)``: hard rows (padded with zero slack columns) and the
        one-sided blocks ``G y ≤ h``, as ``lo ≤ C y ≤ hi``."""
        Cs, los, his = [], [], []
        if Ch is not None:
            if n == nv:
                Cs.append(Ch)
            else:
                Cz = np.zeros((Ch.shape[0], n))
                Cz[:, :nv] = Ch
                Cs.append(Cz)
            los.append(lh)
            his.append(uh)
        for G, h in zip(G_blocks, h_blocks):
            Cs.append(G)
            los.append(np.full(G.shape[0], -np.inf))
            his.append(h)
        if not Cs:
            return None, None, None
        if len(Cs) == 1:
            return Cs[0], los[0], his[0]
        return np.vstack(Cs), np.concatenate(los), np.concatenate(his)

    # ---------------------------------------------------------------- strict
    def _solve_strict(self, level_ineqs, Ch, lh, uh, finite):
        nv = self.nv
        K = len(self.levels)
        x_hat = np.zeros(nv)
        Z = self._eye(nv)  # orthonormal basis of the still-free directions
        if Ch is None:  # the kernels take arrays: no hard rows is zero rows
            Ch, lh, uh = self._no_rows, _EMPTY, _EMPTY
        # Inequality locks of the levels above, in x space: locks_G x ≤ locks_h.
        locks_G, locks_h = self._no_rows, _EMPTY
        statuses: list = [None] * K
        slacks = [0.0] * K
        free = [0] * K
        backends, compiled = self._level_backends()
        if compiled:
            # Every level's one-sided rows in one block, level after level.
            sizes = [0 if li is None else li[0].shape[0] for li in level_ineqs]
            blocks = [li for li in level_ineqs if li is not None and li[0].shape[0]]
            if not blocks:
                G_all, h_all = self._no_rows, _EMPTY
            elif len(blocks) == 1:
                G_all, h_all = blocks[0]
            else:
                G_all, h_all = np.vstack([b[0] for b in blocks]), np.concatenate([b[1] for b in blocks])
            g_sizes, finite_arr = np.array(sizes), np.array(finite)
            max_iter = backends[0].max_iter
        k = 0
        while k < K:
            if compiled:
                # Levels k, k+1, … in one compiled call, until one its solver cannot settle.
                k_stop, x_hat, Z, locks_G, locks_h, code, slack_max, free_arr = compiled_hierarchy(
                    self._B, self._r, self._level_starts, self._level_stops, G_all, h_all, g_sizes, finite_arr, k,
                    x_hat, Z, locks_G, locks_h, Ch, lh, uh, self.epsilon, self.rank_tol, INF, max_iter)
                for j in range(k, k_stop):
                    statuses[j] = SolveStatus.NON_FINITE_INPUT if code[j] else SolveStatus.OPTIMAL
                    slacks[j] = float(slack_max[j])
                    free[j] = int(free_arr[j])
                k = k_stop
                if k == K:
                    break
            # Level k through its back-end (and, for the compiled one, its fallback).
            x_hat, Z, locks_G, locks_h = self._strict_level(k, level_ineqs[k], finite[k], backends[k], x_hat, Z,
                                                            locks_G, locks_h, Ch, lh, uh, statuses, slacks, free)
            k += 1
        return x_hat, statuses, slacks, free

    def _level_backends(self) -> tuple[list[QPBackend], bool]:
        """The strict levels' back-ends, and whether all are the compiled dual active set (cached until
        :meth:`reset_solvers`)."""
        cached = self._strict_backends
        if cached is None:
            backends = [self._backend(k) for k in range(len(self.levels))]
            cached = self._strict_backends = (backends, all(isinstance(b, DualActiveSetBackend) for b in backends))
        return cached

    def _strict_level(self, k, li, finite, backend, x_hat, Z, locks_G, locks_h, Ch, lh, uh, statuses, slacks, free):
        """Level k of the strict hierarchy in Python (any back-end); fills ``statuses``, ``slacks``, ``free``
        at k and returns the new ``(x_hat, Z, locks_G, locks_h)``."""
        sl = self._slices[k]
        M, r = self._B[sl], self._r[sl]
        G, h = li if li is not None else (self._no_rows, _EMPTY)
        nz, ms = Z.shape[1], G.shape[0]
        free[k] = nz
        statuses[k], slacks[k] = SolveStatus.OPTIMAL, 0.0
        if not finite:
            # Non-finite rows: this level is skipped, the levels above keep what they achieved.
            statuses[k] = SolveStatus.NON_FINITE_INPUT
            return x_hat, Z, locks_G, locks_h
        if nz == 0:
            # Nothing left to move: the level gets what the levels above left it.
            if ms:
                viol = np.maximum(G.dot(x_hat) - h, 0.0)
                slacks[k] = float(viol.max())
                locks_G, locks_h = np.vstack((locks_G, G)), np.concatenate((locks_h, h + viol))
            return x_hat, Z, locks_G, locks_h
        lock = k < len(self.levels) - 1
        res, x_new, Z_new, slack = self._level_through_backend(backend, M, r, x_hat, Z, k == 0, Ch, lh, uh, G, h,
                                                               locks_G, locks_h, lock)
        if not res.ok:
            # Keep what the levels above achieved; this level adds no locks.
            statuses[k] = res.status
            return x_hat, Z, locks_G, locks_h
        if ms:
            slacks[k] = float(slack.max())
            locks_G, locks_h = np.vstack((locks_G, G)), np.concatenate((locks_h, h + slack))
        return x_new, Z_new, locks_G, locks_h

    def _level_through_backend(self, backend, M, r, x_hat, Z, first, Ch, lh, uh, G, h, locks_G, locks_h, lock):
        """One strict level through ``backend.solve``: the same QPs, in the same order, as
        :func:`~taskstack._kernels.compiled_level` (see there), for any back-end.

        Returns:
            ``(result, x_hat, Z, slack)``: the back-end's last result and, if it is optimal, the
            updated x̂, Z and the level's slacks.
        """
        eps, nz, ms = self.epsilon, Z.shape[1], G.shape[0]
        if not ms and not locks_h.size:
            solved, x_new, Z_new, H, g, C, lo, hi, MZ = equality_level(M, r, x_hat, Z, eps, first, Ch, lh, uh,
                                                                       self.rank_tol, lock)
            if solved:
                return _SOLVED, x_new, Z_new, _EMPTY
            res = backend.solve(H, g, None, None, C, lo, hi, validate=False)
        else:
            res = None
            if ms and not M.shape[0]:
                # No task rows: the level's rows as hard rows first (slack exactly 0 if they can hold).
                MZ, H, g, C, lo, hi, feasible = inequality_level_qp(M, r, x_hat, Z, eps, first, Ch, lh, uh, G, h,
                                                                    locks_G, locks_h, False)
                if feasible:
                    res = backend.solve(H, g, None, None, C, lo, hi, validate=False)
                    if res.ok:
                        x_new, Z_new = advance(x_hat, Z, res.x, MZ, self.rank_tol, lock)
                        return res, x_new, Z_new, np.zeros(ms)
            MZ, H, g, C, lo, hi, _ = inequality_level_qp(M, r, x_hat, Z, eps, first, Ch, lh, uh, G, h, locks_G,
                                                         locks_h, True)
            res = backend.solve(H, g, None, None, C, lo, hi, validate=False)
        if not res.ok:
            return res, x_hat, Z, _EMPTY
        # x̂ ← x̂ + Z z; the rank part of MZ is locked, Z keeps the directions it leaves free.
        x_new, Z_new = advance(x_hat, Z, res.x, MZ, self.rank_tol, lock)
        return res, x_new, Z_new, np.maximum(res.x[nz:], 0.0)

    def _eye(self, n: int) -> np.ndarray:
        eye = self._eyes.get(n)
        if eye is None:
            eye = self._eyes[n] = np.eye(n)
        return eye
