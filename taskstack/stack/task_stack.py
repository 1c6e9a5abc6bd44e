"""A task stack with priority levels, solved as a strict hierarchy (eq. 1.9) or soft-weighted (eq. 1.10).

Levels ``1..K`` each hold equality tasks (weighted within the level) and
optionally inequality terms; hard constraints (level 0) hold in every QP
(design document, section 3).

**Strict mode (1.9)** — for k = 1..K::

    x_k* = argmin ½‖A_k x − b_k‖²_{W_k} + ½‖s_k‖² + ½ε μ_k²‖x‖²
           s.t. hard constraints, C_k x ≤ c_k + s_k,
                A_j x = A_j x_j*,  C_j x ≤ c_j + s_j*   (j < k)

The lock keeps what level j *achieved*, not its target: an unreachable
higher task keeps its best residual and lower levels use what is left. ε is
relative to the level's scale μ_k (the largest norm of its weighted task
rows), so a level's solution depends only on the ratios of its weights and
scaling them never changes it, nor any level above. A level with inequality
rows and no tasks first holds them as hard rows (slack exactly 0 if they
can hold: the lexicographic optimum); only if they cannot does its slack
decide. The locks are kept by the nullspace parametrization ``x = x̂ + Z z``
(Z orthonormal, updated by a column-pivoted QR of each level's rows), so
rank-deficient locks never reach a solver.

**Soft mode (1.10)** — one QP::

    min Σ_k w_k (½‖A_k x − b_k‖²_{W_k} + ½‖s_k‖²) + ½ε μ²‖x‖²
    s.t. hard constraints,  C_k x ≤ c_k + s_k

(μ the largest norm of the rows ``√w_k A_k``): the slack of level k's rows
is weighted ``w_k``, exactly; a level with ``w_k = 0`` is left out.

Both modes run through the same compiled level step
(:mod:`taskstack.stack._kernels`): the soft mode is one level. Every QP
answer is certified (KKT residuals ≤ 1e-9, :mod:`taskstack.solvers.certificate`)
before it is applied; the default compiled dual active set hands what it
cannot certify to its fallbacks (``daqp``, then ``proxqp``), and a level that
no method settles keeps the levels above it and reports why. Each
:class:`LevelReport` names the method that settled the level and how many
fallbacks ran; :attr:`TaskStack.statistics` counts them over the stack's life.

Robustness: a level whose rows are not finite is skipped and reported
``non_finite_input`` (the levels above keep their solution); non-finite hard
rows fail the whole step. q̈ is projected onto the hard box rows (joint
bounds) at the end; the output reports the violation the projection removed,
and a violation beyond rounding makes the step ``uncertified``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from .._validation import as_scalar
from ..constraints import LinearInequality
from ..exceptions import InvalidParameterError
from ..inequalities import InequalityTerm
from ..kinematics import Kinematics
from ..solvers.backends import (DEFAULT_SOLVER, INF, DualActiveSetBackend, QPBackend, QPResult, SolveStatus,
                                check_solver, make_backend)
from ..tasks.base import LeastSquaresTerm, Task, is_identity_weight
from . import _kernels as K
from .levels import Level, LevelReport, StackOutput, as_level, level_name, level_weights

MODES = ("strict", "soft")
_EMPTY = np.zeros(0)
_METHODS = ("none", "closed_form", DualActiveSetBackend.name)  # by the kernel's method code
_NO_LEVELS = np.zeros(0, dtype=np.int64)


def _contiguous(state: K.State) -> K.State:
    """``state`` with C-contiguous arrays: the compiled step is typed (and compiled, once) for those; a state
    that an external level's :func:`~taskstack.stack._kernels.finish_level` left may hold views."""
    x_hat, Z, LG, Lh, widen = state
    return K.State(np.ascontiguousarray(x_hat), np.ascontiguousarray(Z), np.ascontiguousarray(LG),
                   np.ascontiguousarray(Lh), bool(widen))


@dataclass
class StackStatistics:
    """What a stack's solves needed, counted since it was built (or since :meth:`TaskStack.reset_statistics`).

    Attributes:
        steps: Calls of :meth:`TaskStack.solve` (or ``step``).
        external_solves: Level QPs that went to a back-end call from Python (a fallback, or a
            non-compiled back-end).
        fallbacks: Methods that failed before another one settled a level (or none did).
        failures: Levels that no method settled (status neither optimal nor non-finite input).
    """

    steps: int = 0
    external_solves: int = 0
    fallbacks: int = 0
    failures: int = 0


class _Problem(NamedTuple):
    """One step's rows as the compiled level step takes them (flat), plus what the reports need."""

    B: np.ndarray
    r: np.ndarray
    G: np.ndarray
    h: np.ndarray
    w: np.ndarray
    hard: K.HardRows
    layout: np.ndarray
    own_level: np.ndarray


class _Layout(NamedTuple):
    """The per-level layout of a strict stack for one set of own-row counts (cached): the ``layout``
    matrix (columns ``K.L_*``), the rows' slack weights (all 1) and each own row's level."""

    matrix: np.ndarray
    weights: np.ndarray
    own_level: np.ndarray


class _Step(NamedTuple):
    """One step's inputs to the level loop and the reports: the rows, the box of the hard bounds
    ``(lower, upper, n_terms)`` or None, the levels' finiteness, the terms by name, the mode."""

    problem: _Problem
    box: tuple | None
    finite: list
    terms: dict
    ineqs: dict
    mode: str


class _Outcome:
    """What the level loop produced: the projected q̈, the violation the projection removed and whether it was
    rounding, the compiled report (3, K) and per-own-row slack, the levels' squared residuals, and per level
    the external back-end's result (None where the compiled step settled it; ``external`` is None when the
    compiled step settled every level).

    A stack keeps one record per shape and reuses it (a step is not re-entrant): :meth:`reset` clears it
    at the start of every step to what a new record holds, so no step sees another's values, and its
    arrays leave the step only as copies (``tolist``, the per-level slack). Three allocations and the
    record's construction cost a few µs a step."""

    __slots__ = ("x", "violation", "rounding", "report", "slack", "squared", "level_slack", "external")
    x: np.ndarray | None
    violation: float
    rounding: bool
    external: list | None

    def __init__(self, n_levels: int, n_own: int, n_reported: int):
        self.report = np.zeros((3, n_levels), dtype=np.int64)
        self.slack = np.zeros(n_own)
        self.squared = np.empty(n_reported)  # written for every reported level before it is read
        self.level_slack = np.empty(n_reported)  # the same
        self.reset()

    def reset(self) -> "_Outcome":
        """Clear the record for a new step: no solution, no external result (the step's first compiled call
        zeroes ``report`` and ``slack``, :func:`~taskstack.stack._kernels.run`)."""
        self.x = None
        self.violation, self.rounding = 0.0, True
        self.external = None
        return self


class TaskStack:
    """Prioritized task stack on one robot; ``step`` solves it in strict or soft mode.

    Args:
        robot: The :class:`~taskstack.robots.RobotModel` (its kinematics is updated once per :meth:`step`).
        levels: Highest priority first. Each item is a :class:`Level`, a task, an inequality term, or a
            sequence of tasks/terms.
        hard: Inequality terms that hold in every QP (joint bounds, hard collision rows).
        mode: ``"strict"`` (default) or ``"soft"``.
        level_weights: Soft mode's weight per level; default ``1e-3^(k−1)``: each level 1000× below the
            one above. Levels with weight 0 are left out of the soft QP.
        solver: Back-end name (default ``DEFAULT_SOLVER``, the compiled dual active set) or a back-end.
        epsilon: Regularization ε on ‖q̈‖², relative to each level's scale (module docstring); > 0.
        rank_tol: Relative threshold of a level's rank: QR pivots above ``rank_tol · μ_k`` count.
        **settings: Back-end settings (e.g. ``fallback``, ``eps_abs``).

    Raises:
        InvalidParameterError: an empty stack, a level without tasks or inequality terms, the same task
            (or name) twice, a task for a different robot size, an unknown mode, bad weights or tolerances.
        UnknownSolverError: a back-end name that is not available (raised here, not at the first step).
    """

    def __init__(self, robot, levels: Sequence, *, hard: Iterable[InequalityTerm] = (), mode: str = "strict",
                 level_weights: Sequence[float] | None = None, solver: str | QPBackend = DEFAULT_SOLVER,
                 epsilon: float = 1e-6, rank_tol: float = 1e-6, **settings):
        levels = list(levels) if not isinstance(levels, (Task, InequalityTerm, Level)) else [levels]
        if not levels:
            raise InvalidParameterError("a task stack needs at least one level, got none")
        self.robot = robot
        self.nv = robot.nv
        self.levels = [as_level(item, k + 1) for k, item in enumerate(levels)]
        for lvl in self.levels:
            if not lvl.tasks and not lvl.inequalities:
                raise InvalidParameterError(f"{lvl.name} has no tasks and no inequality terms")
        self.hard = list(hard)
        for h in self.hard:
            if not isinstance(h, InequalityTerm):
                raise InvalidParameterError(f"hard constraints must be inequality terms, got {h!r}")
        self._check_terms(robot)
        self.mode = self._check_mode(mode)
        n_levels = len(self.levels)
        if level_weights is None:
            level_weights = [1e-3 ** k for k in range(n_levels)]
        level_weights = list(level_weights)
        if len(level_weights) != n_levels:
            raise InvalidParameterError(f"got {len(level_weights)} level weights for {n_levels} levels")
        self.level_weights = [as_scalar(f"level_weights[{k}]", w, minimum=0.0) for k, w in enumerate(level_weights)]
        self.epsilon = as_scalar("epsilon", epsilon, minimum=0.0, strict=True)
        self.rank_tol = as_scalar("rank_tol", rank_tol, minimum=0.0, strict=True)
        check_solver(solver)
        make_backend(solver, **settings)  # bad settings fail here, not at the first step
        self._solver_spec = solver
        self._settings = settings
        self._backends: dict[object, QPBackend] = {}
        self._backend_key: tuple[str, int] | None = None  # (mode, number of levels) of _level_backend_list
        self.statistics = StackStatistics()
        self._B: np.ndarray | None = None  # weighted task rows of every level, laid out by _plan
        self._layouts: dict[tuple, _Layout] = {}
        self._soft_layouts: dict[int, np.ndarray] = {}
        self._soft_problem_cache: _Problem | None = None  # a soft stack without inequality or hard terms
        self._unit_level_weights = all(w == 1.0 for w in self.level_weights)
        self._ineq_levels = [k for k, lvl in enumerate(self.levels) if lvl.inequalities]  # levels with own rows
        self._no_inequalities = not self._ineq_levels
        self._no_rows = np.zeros((0, self.nv))
        self._no_own = (self._no_rows, _EMPTY, True)  # a level without inequality terms (never written)
        self._no_hard = K.HardRows(self._no_rows, _EMPTY, _EMPTY)
        self._outcomes: dict[tuple[int, int, int], _Outcome] = {}  # reused per shape (_Outcome.reset)
        self._x0 = np.zeros(self.nv)  # the compiled step never writes into its inputs
        self._eye = np.eye(self.nv)

    def _check_terms(self, robot) -> None:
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

    @staticmethod
    def _check_mode(mode: str) -> str:
        if mode not in MODES:
            raise InvalidParameterError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
        return mode

    def _backend(self, key) -> QPBackend:
        b = self._backends.get(key)
        if b is None:
            b = self._backends[key] = make_backend(self._solver_spec, **self._settings)
        return b

    def reset_solvers(self) -> None:
        """Forget the back-ends' warm starts, so that the next solves do not depend on earlier ones."""
        self._backends.clear()
        self._backend_key = None

    def reset_statistics(self) -> None:
        """Zero :attr:`statistics`."""
        self.statistics = StackStatistics()

    @property
    def tasks(self) -> list[Task]:
        """Every equality task, level by level."""
        return [t for lvl in self.levels for t in lvl.tasks]

    # ------------------------------------------------------------------ step
    def step(self, q, v, mode: str | None = None) -> StackOutput:
        """Update kinematics at the measured (q (rad), v (rad/s)) once and solve the stack."""
        kin = self.robot.kinematics
        kin.update(q, v)
        return self.solve(kin, mode)

    def solve(self, kin: Kinematics, mode: str | None = None, *, term_cache: dict | None = None) -> StackOutput:
        """Solve at already-updated kinematics (lets a caller share one update between stacks).

        Args:
            kin: Kinematics updated at the current state.
            mode: ``"strict"`` or ``"soft"``; default the stack's mode.
            term_cache: Optional dict shared by several stacks solved at the *same* state with the
                *same* references (a blend between phases): each term's output is computed once and
                reused (keyed by the term object's id).
        """
        mode = self.mode if mode is None else self._check_mode(mode)
        self.statistics.steps += 1
        if term_cache is None:
            def computed(term_object):
                return term_object.compute(kin)
        else:
            def computed(term_object):
                out = term_cache.get(id(term_object))
                if out is None:
                    out = term_cache[id(term_object)] = term_object.compute(kin)
                return out

        terms: dict[str, LeastSquaresTerm] = {}
        ineqs: dict[str, LinearInequality] = {}
        terms_by_level = []
        for lvl in self.levels:
            lvl_terms = []
            for task in lvl.tasks:
                term = terms[task.name] = computed(task)
                lvl_terms.append(term)
            terms_by_level.append(lvl_terms)
        if not self._fill_rows(terms_by_level):  # a task changed its row count: lay the buffer out again
            self._plan(terms_by_level)
            self._fill_rows(terms_by_level)
        own = [self._no_own] * len(self.levels)
        for k in self._ineq_levels:
            own[k] = self._own_rows(self.levels[k], computed, ineqs)
        hard, box = self._hard_rows(computed, ineqs)
        if hard.C.shape[0] and not K.inequality_rows_finite(hard.C, hard.lower, hard.upper):
            # Safety rows are unknown: nothing can be trusted, every level reports it.
            nan = SolveStatus.NON_FINITE_INPUT
            reports = [LevelReport(level_name(lvl), nan, math.nan, 0.0, math.nan, 0) for lvl in self.levels]
            return StackOutput(np.zeros(self.nv), nan, reports, terms, ineqs, mode)
        if K.rows_finite(self._B, self._r):
            finite = [True] * len(own)
        else:
            finite = K.level_rows_finite(self._B, self._r, self._level_starts, self._level_stops).tolist()
        for k in self._ineq_levels:
            if not own[k][2]:
                finite[k] = False
        problem = self._strict_problem(own, hard, finite) if mode == "strict" else \
            self._soft_problem(own, hard, finite)
        step = _Step(problem, box, finite, terms, ineqs, mode)
        return self._output(step, self._run(step))

    # ----------------------------------------------------------- the rows of a step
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
            task_slices = []
            for m in lvl_sizes:
                task_slices.append(slice(start, start + m))
                start += m
            self._slices.append(slice(lvl_start, start))
            self._task_slices.append(task_slices)
        self._level_starts = np.array([sl.start for sl in self._slices], dtype=np.int64)
        self._level_stops = np.array([sl.stop for sl in self._slices], dtype=np.int64)
        self._level_rows = np.ascontiguousarray(np.stack([self._level_starts, self._level_stops], axis=1))
        self._layouts = {}
        # Soft mode's row weights: √w_k on every row of level k.
        self._sqrt_level_weight = np.concatenate(
            [np.full(sl.stop - sl.start, math.sqrt(w)) for sl, w in zip(self._slices, self.level_weights)]) \
            if m_total else np.zeros(0)

    def _task_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The buffer of weighted task rows (B, r) that :meth:`_plan` laid out and :meth:`_fill_rows` filled."""
        if self._B is None:
            raise RuntimeError("the task rows are read before _plan laid them out (a bug of TaskStack.solve)")
        return self._B, self._r

    def _fill_rows(self, terms_by_level) -> bool:
        """Write the weighted rows √w_i L_i A_i, √w_i L_i b_i in place; False if the layout does not fit."""
        if self._B is None:
            return False
        B, r_all = self._B, self._r
        for lvl, lvl_terms, slices in zip(self.levels, terms_by_level, self._task_slices):
            for w, term, sl in zip(level_weights(lvl), lvl_terms, slices):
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

    def _own_rows(self, lvl: Level, computed, ineqs) -> tuple[np.ndarray, np.ndarray, bool]:
        """A level's inequality rows as one-sided rows ``G x ≤ h`` and whether they are finite."""
        if not lvl.inequalities:
            return self._no_own
        Gs, hs, finite = [], [], True
        for term in lvl.inequalities:
            rowset = ineqs[term.name] = computed(term)
            G, h, ok = K.one_sided_rows(rowset.C, rowset.lower, rowset.upper, INF)
            finite &= ok  # checked before the split: a NaN bound would drop its row silently
            Gs.append(G)
            hs.append(h)
        if len(Gs) == 1:
            return Gs[0], hs[0], finite
        return np.vstack(Gs), np.concatenate(hs), finite

    def _hard_rows(self, computed, ineqs) -> tuple[K.HardRows, tuple[np.ndarray, np.ndarray, int] | None]:
        """The hard rows stacked, and the intersection of the box terms (for the final projection)."""
        if not self.hard:
            return self._no_hard, None
        rowsets = []
        box = None
        for term in self.hard:
            rowset = ineqs[term.name] = computed(term)
            rowsets.append(rowset)
            if term.is_box:
                box = (rowset.lower, rowset.upper, 1) if box is None else \
                    (np.maximum(box[0], rowset.lower), np.minimum(box[1], rowset.upper), box[2] + 1)
        if not rowsets:
            return self._no_hard, None
        if len(rowsets) == 1:
            rs = rowsets[0]
            return K.HardRows(np.ascontiguousarray(rs.C, dtype=float), rs.lower, rs.upper), box
        return K.HardRows(np.vstack([h.C for h in rowsets]), np.concatenate([h.lower for h in rowsets]),
                          np.concatenate([h.upper for h in rowsets])), box

    def _strict_problem(self, own, hard, finite) -> _Problem:
        sizes = tuple(o[0].shape[0] for o in own)
        layout = self._layouts.get(sizes)
        if layout is None:  # the levels' row counts changed (an inequality term's active rows): lay out again
            layout = self._layouts[sizes] = self._strict_layout(sizes)
        layout.matrix[:, K.L_FINITE] = finite
        present = [o for o in own if o[0].shape[0]]
        if not present:
            G, h = self._no_rows, _EMPTY
        elif len(present) == 1:
            G, h = present[0][0], present[0][1]
        else:
            G, h = np.vstack([o[0] for o in present]), np.concatenate([o[1] for o in present])
        B, r = self._task_rows()
        return _Problem(B, r, G, h, layout.weights, hard, layout.matrix, layout.own_level)

    def _strict_layout(self, sizes) -> "_Layout":
        n_levels = len(sizes)
        stops = np.cumsum(np.array(sizes, dtype=np.int64))
        matrix = np.zeros((n_levels, 7), dtype=np.int64)
        matrix[:, K.L_TASK_START] = self._level_starts
        matrix[:, K.L_TASK_STOP] = self._level_stops
        matrix[:, K.L_OWN_START] = stops - np.array(sizes, dtype=np.int64)
        matrix[:, K.L_OWN_STOP] = stops
        has_tasks = self._level_stops > self._level_starts
        matrix[:, K.L_ENTRY] = np.where(has_tasks & (np.array(sizes) > 0), K.SLACK, K.HARD)
        matrix[:, K.L_LOCK] = 1
        matrix[-1, K.L_LOCK] = 0
        return _Layout(matrix, np.ones(int(stops[-1])), np.repeat(np.arange(n_levels), sizes))

    def _soft_problem(self, own, hard, finite) -> _Problem:
        """The soft QP as one level: rows √w_k (task rows of level k); own rows with slack weight w_k."""
        B, r = self._task_rows()  # if every √w_k = 1: the rows as they are (the kernel does not write into them)
        if self._no_inequalities and not self.hard and self._unit_level_weights and all(finite):
            cached = self._soft_problem_cache  # the same rows every step: built once per layout of B
            if cached is None or cached.B is not B:
                cached = self._soft_problem_cache = _Problem(B, r, self._no_rows, _EMPTY, _EMPTY, self._no_hard,
                                                             self._soft_layout(B.shape[0]), _NO_LEVELS)
            return cached
        if not (self._unit_level_weights and all(finite)):
            B = B * self._sqrt_level_weight[:, None]
            r = r * self._sqrt_level_weight
            for sl, ok in zip(self._slices, finite):
                if not ok:  # a non-finite level is left out; the others are solved
                    B[sl] = 0.0
                    r[sl] = 0.0
        parts = [] if self._no_inequalities else \
            [(o[0], o[1], w, k) for k, (o, w, ok) in enumerate(zip(own, self.level_weights, finite))
             if ok and w > 0.0 and o[0].shape[0]]
        if not parts:
            return _Problem(B, r, self._no_rows, _EMPTY, _EMPTY, hard, self._soft_layout(B.shape[0]), _NO_LEVELS)
        G = np.vstack([p[0] for p in parts])
        h = np.concatenate([p[1] for p in parts])
        w = np.concatenate([np.full(p[0].shape[0], p[2]) for p in parts])
        own_level = np.concatenate([np.full(p[0].shape[0], p[3]) for p in parts])
        layout = np.array([[0, B.shape[0], 0, G.shape[0], 1, K.SLACK, 0]], dtype=np.int64)
        return _Problem(B, r, G, h, w, hard, layout, own_level)

    def _soft_layout(self, m: int) -> np.ndarray:
        """The layout of the soft QP's one level without own rows, for m task rows (cached)."""
        layout = self._soft_layouts.get(m)
        if layout is None:
            layout = self._soft_layouts[m] = np.array([[0, m, 0, 0, 1, K.HARD, 0]], dtype=np.int64)
        return layout

    # ----------------------------------------------------------- the level loop
    def _run(self, step: "_Step") -> "_Outcome":
        """Levels through the compiled step; a level it cannot settle goes to its back-end's methods."""
        problem = step.problem
        layout = problem.layout
        n_levels = layout.shape[0]
        backends = self._level_backend_list if self._backend_key == (step.mode, n_levels) else \
            self._level_backends(step.mode, n_levels)
        compiled = self._compiled
        shape = (n_levels, problem.G.shape[0], len(self.levels))
        out = self._outcomes.get(shape)
        out = self._outcomes[shape] = _Outcome(*shape) if out is None else out.reset()
        hard = problem.hard
        box_lo, box_hi, n_box = step.box if step.box is not None else (_EMPTY, _EMPTY, 0)
        x_hat, Z, LG, Lh, widen = self._x0, self._eye, self._no_rows, _EMPTY, False
        k, stage = 0, int(layout[0, K.L_ENTRY])
        while True:
            k, stage, x, violation, rounding, packed = K.run(
                problem.B, problem.r, problem.G, problem.h, problem.w, hard.C, hard.lower, hard.upper, layout,
                self.epsilon, self.rank_tol, INF, self._max_iter, compiled, x_hat, Z, LG, Lh, widen, k, stage,
                out.report, out.slack, box_lo, box_hi, n_box, self._B, self._r, self._level_rows, out.squared,
                problem.own_level, out.level_slack)
            if k == n_levels:
                out.x, out.violation, out.rounding = x, violation, rounding
                return out
            state = K.unpack_state(packed)
            res, state = self._external(problem, state, k, stage, backends[k], compiled, out)
            x_hat, Z, LG, Lh, widen = _contiguous(state)
            if res is None:  # the stage's rows cannot hold as hard rows: its slack decides
                stage = K.SLACK
                continue
            if out.external is None:
                out.external = [None] * n_levels
            out.external[k] = res
            k += 1
            stage = int(layout[k, K.L_ENTRY]) if k < n_levels else K.HARD

    def _level_backends(self, mode: str, n_levels: int) -> list[QPBackend]:
        """One persistent back-end per strict level (warm starts stay meaningful), one for the soft QP; sets
        ``_compiled`` (all of them the compiled dual active set) and ``_max_iter``."""
        key = (mode, n_levels)
        if self._backend_key != key:
            backends = [self._backend(k if mode == "strict" else "soft") for k in range(n_levels)]
            self._compiled = all(isinstance(b, DualActiveSetBackend) for b in backends)
            first = backends[0]
            self._max_iter = first.max_iter if self._compiled and isinstance(first, DualActiveSetBackend) else 0
            self._level_backend_list, self._backend_key = backends, key
        return self._level_backend_list

    def _external(self, problem: _Problem, state, k: int, stage: int, backend: QPBackend, compiled: bool,
                  out: "_Outcome") -> tuple[QPResult | None, K.State]:
        """Level k's stage through ``backend.solve`` (after the compiled method, if that one failed).

        Returns ``(result, state)``: the result that settled (or failed to settle) the level, and the state
        after it; ``(None, state)`` when a hard-first stage of a level with own rows is infeasible.
        """
        self.statistics.external_solves += 1
        layout = problem.layout
        tasks = K.TaskRows(problem.B, problem.r, layout[:, K.L_TASK_START].copy(), layout[:, K.L_TASK_STOP].copy())
        own = K.OwnRows(problem.G, problem.h, problem.w, layout[:, K.L_OWN_START].copy(),
                        layout[:, K.L_OWN_STOP].copy())
        settings = K.Settings(self.epsilon, self.rank_tol, INF, self._max_iter, compiled)
        has_own = own.stops[k] > own.starts[k]
        H, g, rows, lo, hi, feasible = K.level_qp(tasks, own, problem.hard, state, k, stage, settings)
        if not feasible:
            if stage == K.HARD and has_own:
                return None, state
            return QPResult(np.zeros(g.shape[0]), SolveStatus.INFEASIBLE, 0,
                            "a row the levels above made constant cannot hold", method="none"), state
        res = backend.solve(H, g, None, None, rows, lo, hi, validate=False, start=1 if compiled else 0)
        if res.ok:  # certified by the back-end on exactly this QP
            method = K.M_CLOSED if res.method == "closed_form" else K.M_EXTERNAL
            rep = K.Report(out.report[0], out.report[1], out.report[2], out.slack)
            return res, K.finish_level(tasks, own, state, k, stage, res.x, bool(layout[k, K.L_LOCK]), method,
                                       settings, rep)
        if stage == K.HARD and has_own:
            return None, state  # no method settled the hard-first QP: the slack QP decides
        return res, state

    def _output(self, step: "_Step", out: "_Outcome") -> StackOutput:
        """The step's :class:`StackOutput`: a :class:`LevelReport` per level from the compiled report and the
        external results, the statistics counted."""
        level_slack = out.level_slack.tolist()
        sq = out.squared.tolist()
        codes, method_codes, free = out.report.tolist()
        strict = step.mode == "strict"
        optimal = SolveStatus.OPTIMAL
        reports = []
        status = optimal
        external = out.external
        for k, lvl in enumerate(self.levels):
            j = k if strict else 0
            res = None if external is None else external[j]
            lvl_status = optimal if res is None else res.status
            method = _METHODS[method_codes[j]] if res is None or not res.method else res.method
            sq_k = sq[k]
            if codes[j] == K.SKIPPED or not step.finite[k]:
                lvl_status, method, sq_k = SolveStatus.NON_FINITE_INPUT, "none", math.nan
            reports.append(LevelReport(level_name(lvl), lvl_status, math.sqrt(sq_k), level_slack[k], 0.5 * sq_k,
                                       free[j] if strict else self.nv, method, 0 if res is None else res.fallbacks))
            if lvl_status is not optimal:
                if status is optimal:
                    status = lvl_status
                if lvl_status is not SolveStatus.NON_FINITE_INPUT and (strict or k == 0):
                    self.statistics.failures += 1
        if external is not None:
            self.statistics.fallbacks += sum(res.fallbacks for res in external if res is not None)
        if status is optimal and not out.rounding:
            status = SolveStatus.UNCERTIFIED  # the projection removed more than rounding
        if out.x is None:
            raise RuntimeError("the level loop returned without a solution (a bug of TaskStack._run)")
        return StackOutput(out.x, status, reports, step.terms, step.ineqs, step.mode, out.violation)
