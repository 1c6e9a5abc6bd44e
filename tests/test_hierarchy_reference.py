"""The strict hierarchy against an independent reference, over hundreds of seeded random stacks.

The stack (nullspace parametrization, compiled dual active set, certificate)
is checked against :func:`taskstack.reference.reference_solve`: explicit locks
and one generic QP per level in x itself, solved by DAQP (an independent
implementation; the stack's levels are settled by its own compiled dual
active set, which the test checks) — a different method and a different
solver for the same problem as posed (eq. 1.9 with ε
relative to each level's scale). Random stacks mix task-point, pose,
orientation and posture tasks on several robots, with task weights from 1e-3
to 1e7, rank-deficient rows (more rows than DoF, duplicated levels, levels
fully determined by the levels above), hard joint bounds tight enough to
saturate many joints at once, and inequality rows inside levels.

What must hold on every case:

* every level is ``optimal`` (certified) and its residual equals the
  reference's to 1e-6 relative (to the level's target norm ‖r_k‖);
* the hard bounds hold at the returned q̈ (exactly: the box projection only
  removes rounding, and the reported pre-projection violation is within the
  certificate's tolerance);
* scaling any level's weights by 1e-3 … 1e6 changes nothing above it, and —
  for a level without inequality rows — not its own q̈ either (the level's QP
  is normalized to its own scale).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack.reference import reference_solve
from _support import FixedRows, FixedTask


ROBOTS = ["panda", "ur5", "xarm7", "kinova"]
CASES_PER_ROBOT = 60
#: Frames with links of different depth in each chain, for task points.
FRAMES = {
    "panda": ["panda_hand_tcp", "panda_link4", "panda_link6", "panda_link3"],
    "ur5": ["tool0", "forearm_link", "wrist_2_link", "upper_arm_link"],
    "xarm7": ["link_eef", "link4", "link6", "link3"],
    "kinova": ["j2s6s200_end_effector", "j2s6s200_link_4", "j2s6s200_link_5", "j2s6s200_link_3"],
}


@pytest.fixture(scope="module")
def robots():
    return {name: ts.load_robot(name) for name in ROBOTS}


def random_configuration(robot, rng):
    """A configuration drawn from ``rng`` (pinocchio's own generator is not seeded): a tangent step of up to
    ±π from the neutral one, bounded joints clipped inside their limits."""
    model = robot.model
    q = pin.integrate(model, pin.neutral(model), rng.uniform(-np.pi, np.pi, robot.nv))
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    bounded = np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 1e3)
    q[bounded] = np.clip(q[bounded], lo[bounded] + 1e-3, hi[bounded] - 1e-3)
    return pin.normalize(model, q)


def random_state(robot, rng):
    return random_configuration(robot, rng), rng.uniform(-1.0, 1.0, robot.nv)


def random_target(rng):
    return rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.2])


def random_task(robot, rng, name):
    frame = FRAMES[robot.name][rng.integers(len(FRAMES[robot.name]))]
    kind = rng.choice(["position", "pose", "orientation", "posture", "plane"])
    kp = 10.0 ** rng.uniform(0, 3)
    if kind == "position":
        return ts.PositionTask(robot, frame, random_target(rng), point=rng.uniform(-0.1, 0.1, 3), kp=kp, name=name)
    if kind == "pose":
        R = pin.exp3(rng.uniform(-np.pi, np.pi, 3))
        return ts.PoseTask(robot, frame, pin.SE3(R, random_target(rng)), length=rng.uniform(0.05, 0.3), kp=kp, name=name)
    if kind == "orientation":
        return ts.OrientationTask(robot, frame, pin.exp3(rng.uniform(-np.pi, np.pi, 3)), kp=kp, name=name)
    if kind == "plane":
        return ts.PlaneTask(robot, frame, random_target(rng), normal=rng.standard_normal(3), kp=kp, name=name)
    return ts.PostureTask(robot, random_configuration(robot, rng), kp=kp, name=name)


def random_stack(robot, rng):
    """2–4 levels of 1–2 random tasks with weights 1e-3…1e7; sometimes a duplicated level, a level the ones
    above determine, joint bounds tight enough to saturate several joints."""
    n_levels = int(rng.integers(2, 5))
    levels, count = [], 0
    for _ in range(n_levels):
        tasks = [random_task(robot, rng, f"t{count + i}") for i in range(int(rng.integers(1, 3)))]
        count += len(tasks)
        levels.append(ts.Level(tasks, weights=list(10.0 ** rng.uniform(-3, 7, len(tasks)))))
    special = rng.choice(["none", "duplicate", "determined"])
    if special != "none":
        # A lower level repeating a task of level 1 (same frame, target, gains): "duplicate" keeps nothing
        # new to do; "determined" adds it below a pose task that already used its directions.
        src = levels[0].tasks[0]
        copy = ts.PositionTask(robot, FRAMES[robot.name][0], random_target(rng), kp=5.0, name=f"t{count}")
        if special == "duplicate" and type(src) is ts.PositionTask:
            copy = ts.PositionTask(robot, src.frame, src._ref_pos[0], point=src.points[0], kp=src.kp[0, 0, 0],
                                   name=f"t{count}")
        levels.append(ts.Level([copy], weights=[10.0 ** rng.uniform(-3, 7)]))
    a_max = 10.0 ** rng.uniform(0.0, 1.5)  # 1 to 30 rad/s²: low limits saturate many joints at once
    bounds = ts.JointBounds(robot, 10.0 ** rng.uniform(-3, -1), acceleration_limit=a_max)
    return ts.TaskStack(robot, levels, hard=[bounds])


def assert_matches_reference(stack, out, kin, context):
    ref = reference_solve(stack, kin)
    assert out.ok, f"{context}: {[(lvl.status.value, lvl.method) for lvl in out.levels]}"
    assert all(lvl.method != "daqp" for lvl in out.levels), f"{context}: the reference's solver settled a level"
    for k, (lvl, res_ref) in enumerate(zip(out.levels, ref.residuals)):
        scale = max(1.0, float(np.linalg.norm(np.concatenate([t.compute(kin).b for t in stack.levels[k].tasks])))
                    * max(np.sqrt(w) for w in stack.levels[k].weights)) if stack.levels[k].tasks else 1.0
        assert abs(lvl.residual - res_ref) <= 1e-6 * scale, (
            f"{context}, level {k + 1}: residual {lvl.residual:.9g}, reference {res_ref:.9g} (scale {scale:.3g})")
    rows = stack.hard[0].compute(kin)
    assert np.all(out.qdd >= rows.lower) and np.all(out.qdd <= rows.upper), context
    return ref


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_random_stacks_equal_the_independent_reference(robots, robot_name):
    """60 random stacks per robot (240 in all): certified optimal, each level's residual equal to the
    explicit-lock reference's, the hard bounds held; the saturated and weighted cases are really there."""
    robot = robots[robot_name]
    rng = np.random.default_rng(1000 + ROBOTS.index(robot_name))
    saturated = 0
    for case in range(CASES_PER_ROBOT):
        stack = random_stack(robot, rng)
        q, v = random_state(robot, rng)
        out = stack.step(q, v)
        assert_matches_reference(stack, out, robot.kinematics, f"{robot_name} case {case}")
        rows = stack.hard[0].compute(robot.kinematics)
        saturated = max(saturated, int(np.sum(np.isclose(out.qdd, rows.lower) | np.isclose(out.qdd, rows.upper))))
    assert saturated >= 3, "no case saturated several joint bounds at once"


@pytest.mark.parametrize("robot_name", ["panda", "ur5"])
def test_scaling_a_levels_weights_changes_nothing_above_it_nor_its_own_solution(robots, robot_name):
    """Level k's weights × α (α from 1e-3 to 1e6): every level above keeps its residual (1e-9 relative); a
    level without inequality rows keeps its own q̈ too (its QP is normalized to its own scale)."""
    robot = robots[robot_name]
    rng = np.random.default_rng(77)
    for case in range(15):
        stack = random_stack(robot, rng)
        q, v = random_state(robot, rng)
        base = stack.step(q, v)
        assert base.ok
        k = int(rng.integers(len(stack.levels)))
        original = list(stack.levels[k].weights)
        for alpha in (1e-3, 1e3, 1e6):
            stack.levels[k].weights = [alpha * w for w in original]
            scaled = stack.step(q, v)
            assert scaled.ok
            for j in range(k):
                assert scaled.levels[j].residual == pytest.approx(base.levels[j].residual, rel=1e-9, abs=1e-12)
            np.testing.assert_allclose(scaled.qdd, base.qdd, rtol=1e-7, atol=1e-7 * max(1.0, np.abs(base.qdd).max()),
                                       err_msg=f"{robot_name} case {case}: level {k + 1} × {alpha}")
        stack.levels[k].weights = original


# --------------------------------------------------------------------------- synthetic stacks with inequality rows
class FakeRobot:
    def __init__(self, nv):
        self.nv, self.name, self.kinematics = nv, f"fake{nv}", None


def synthetic_stack(rng, nv):
    """Random task rows (weights 1e-3…1e7, some levels rank-deficient), inequality rows inside some levels
    (some levels without tasks), and hard two-sided rows."""
    levels, count = [], 0
    for _ in range(int(rng.integers(2, 5))):
        tasks, ineqs = [], []
        if rng.random() < 0.8:
            m = int(rng.integers(1, nv + 2))
            rank = int(rng.integers(1, min(m, nv) + 1))
            A = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, nv))
            tasks.append(FixedTask(A, rng.standard_normal(m), name=f"t{count}"))
        if rng.random() < 0.5 or not tasks:
            ms = int(rng.integers(1, 4))
            ineqs.append(FixedRows(rng.standard_normal((ms, nv)), np.full(ms, -np.inf), rng.standard_normal(ms),
                                   name=f"g{count}"))
        count += 1
        levels.append(ts.Level(tasks, weights=list(10.0 ** rng.uniform(-3, 7, len(tasks))), inequalities=ineqs))
    C = rng.standard_normal((int(rng.integers(0, nv)), nv))
    mid = rng.standard_normal(C.shape[0])
    hard = [FixedRows(C, mid - 3.0, mid + 3.0, name="hard")] if C.shape[0] else []
    box = 10.0 ** rng.uniform(-1, 1)
    hard.append(FixedRows(np.eye(nv), np.full(nv, -box), np.full(nv, box), name="box"))
    return ts.TaskStack(FakeRobot(nv), levels, hard=hard)


def test_synthetic_stacks_with_inequality_levels_equal_the_reference():
    """300 random synthetic stacks (nv 3–9) with inequality rows in levels: each level's residual and slack
    equal the reference's; a level without tasks whose rows can hold has zero slack."""
    rng = np.random.default_rng(4242)
    for case in range(300):
        nv = int(rng.integers(3, 10))
        stack = synthetic_stack(rng, nv)
        out = stack.solve(None)
        ref = reference_solve(stack, None)
        assert out.ok, f"case {case}: {[(lvl.status.value, lvl.method) for lvl in out.levels]}"
        for k, lvl in enumerate(out.levels):
            r = np.concatenate([t.b * np.sqrt(w) for t, w in zip(stack.levels[k].tasks, stack.levels[k].weights)]
                               or [np.zeros(1)])
            scale = max(1.0, float(np.linalg.norm(r)))
            assert abs(lvl.residual - ref.residuals[k]) <= 1e-6 * scale, f"case {case} level {k + 1}"
            assert abs(lvl.slack - ref.slacks[k]) <= 1e-6 * max(1.0, ref.slacks[k]), f"case {case} level {k + 1}"


# --------------------------------------------------------------------------- the cases that broke the promise
def test_recorded_ill_conditioned_level_qp_is_solved_and_certified():
    """The recorded level QP (8 variables, 15 rows, eig(H) 1e-6…8e3, x = 0 feasible): the default back-end
    used to report ``optimal`` at a point violating a row by 2.49; daqp and quadprog call it infeasible.
    Now: certified optimal, every row held, an objective no worse than the feasible x = 0, and the same
    objective as the reference interior-point solver (to 1e-6 of the objective's scale)."""
    from pathlib import Path

    import qpsolvers

    data = np.load(Path(__file__).parent / "data" / "ill_conditioned_level_qp.npz")
    H, g, C, lo, hi = (data[k] for k in ("H", "g", "C", "l", "u"))
    result = ts.make_backend().solve(H, g, None, None, C, lo, hi)
    assert result.status is ts.SolveStatus.OPTIMAL and result.certificate.ok
    x = result.x
    assert np.all(C @ x >= lo - 1e-9 * (1 + np.abs(lo))) and np.all(C @ x <= hi + 1e-9 * (1 + np.abs(hi)))
    f = lambda y: 0.5 * y @ H @ y + g @ y  # noqa: E731
    assert f(x) <= 1e-9
    up, low = np.isfinite(hi), np.isfinite(lo)
    ref = qpsolvers.solve_qp(H, g, np.vstack([C[up], -C[low]]), np.concatenate([hi[up], -lo[low]]), solver="clarabel")
    assert abs(f(x) - f(ref)) <= 1e-6 * max(1.0, np.abs(g).max() * np.abs(ref).max())
    for name in ("daqp", "quadprog"):  # every method is held to the certificate: none may claim a false answer
        other = ts.make_backend(name).solve(H, g, None, None, C, lo, hi)
        assert other.status is not ts.SolveStatus.INFEASIBLE
        assert other.status is not ts.SolveStatus.OPTIMAL or other.certificate.ok


ISSUE_Q = np.array([-1.2479521440900168, 0, 0, -0.0698, 0, 0, -1.4193574303906205])
ISSUE_V = np.array([-0.15491278463745395, -0.6259129903127217, -0.21978897796669575, 0.41009948262033996,
                    -0.5514436533403696, -1.7098118699229314, -0.13070832054594647])


@pytest.mark.parametrize("w", [1.0, 1e4, 1e5, 1e6, 1e7, 1e8])
def test_recorded_panda_case_is_optimal_and_independent_of_the_level_weight(robots, w):
    """The recorded Panda stack (two position tasks, hard joint bounds) with level-2 weight w: at w = 1e6
    level 2 used to be reported infeasible by every back-end although staying put satisfies every row.
    Now every w is optimal, equal to the reference, and q̈ does not depend on w."""
    panda = robots["panda"]

    def stack(weight):
        l1 = ts.PositionTask(panda, "panda_hand_tcp", [-0.22767184867854973, -0.05404096867684688, 0.7964032578354426],
                             point=[-0.02647703280838036, -0.13378769240194252, 0.09868687402854362],
                             kp=7.922915531524391, weight=3.0853435007857155, name="l1")
        l2 = ts.PositionTask(panda, "panda_hand_tcp", [0.033351312831424194, -0.16531017711498014, 0.8727955856960846],
                             kp=34.76214897453041, weight=1.927247356951411, name="l2")
        bounds = ts.JointBounds(panda, 0.05, acceleration_limit=18.35074821806949,
                                position_margin=0.013231754572020193)
        return ts.TaskStack(panda, [ts.Level([l1]), ts.Level([l2], weights=[weight])], hard=[bounds])

    s = stack(w)
    out = s.step(ISSUE_Q, ISSUE_V)
    assert_matches_reference(s, out, panda.kinematics, f"w={w}")
    unit = stack(1.0).step(ISSUE_Q, ISSUE_V)
    np.testing.assert_allclose(out.qdd, unit.qdd, rtol=1e-8, atol=1e-8)


def test_soft_stacks_equal_the_independent_reference(robots):
    """Soft mode (eq. 1.10) on random stacks with inequality levels: the one QP's level residuals and slacks
    equal the reference's (the same problem, level k's slack weighted w_k)."""
    rng = np.random.default_rng(99)
    for case in range(100):
        nv = int(rng.integers(3, 9))
        strict = synthetic_stack(rng, nv)
        weights = list(10.0 ** rng.uniform(-6, 0, len(strict.levels)))
        weights[int(rng.integers(len(weights)))] = 0.0 if rng.random() < 0.2 else weights[0]
        stack = ts.TaskStack(FakeRobot(nv), strict.levels, hard=strict.hard, mode="soft", level_weights=weights)
        out = stack.solve(None)
        ref = reference_solve(stack, None)
        assert out.ok, f"case {case}"
        np.testing.assert_allclose([lvl.residual for lvl in out.levels], ref.residuals, rtol=1e-6,
                                   atol=1e-6 * max(1.0, max(ref.residuals)), err_msg=f"case {case}")


def test_a_level_the_compiled_solver_cannot_settle_reports_its_fallback():
    """With the compiled method starved (max_iter = 0) every level with active rows goes to its fallback
    (daqp): the report names it and counts the fallback, and the answer still equals the reference."""
    rng = np.random.default_rng(5)
    used = 0
    for _case in range(20):
        nv = int(rng.integers(3, 8))
        base = synthetic_stack(rng, nv)
        stack = ts.TaskStack(FakeRobot(nv), base.levels, hard=base.hard, max_iter=0)
        out = stack.solve(None)
        ref = reference_solve(stack, None)
        assert out.ok
        for lvl, res in zip(out.levels, ref.residuals):
            assert lvl.fallback == (lvl.method == "daqp")
            assert lvl.method in ("closed_form", "none", "daqp")
            assert abs(lvl.residual - res) <= 1e-6 * max(1.0, res)
        assert stack.statistics.fallbacks == sum(lvl.fallbacks for lvl in out.levels)
        used += sum(lvl.method == "daqp" for lvl in out.levels)
    assert stack.statistics.steps == 1
    assert used >= 5, "the cases never needed the fallback"


class BoxRows(FixedRows):
    """Fixed bounds on each q̈_i (``C = I``): a box the stack projects onto at the end, as JointBounds."""

    is_box = True


def _lexicographic_with_locks(levels, lower, upper, rank_tol):
    """A third computation of eq. (1.9) without ε: each level one Clarabel QP in x with the box and, as explicit
    equality rows, the locks of the levels above (their significant rows on what was left free, the stack's rank
    rule) at the values they were solved to. Returns the per-level residuals."""
    import qpsolvers

    nv = lower.shape[0]
    free, lock_A, lock_b, x = np.eye(nv), np.zeros((0, nv)), np.zeros(0), np.zeros(nv)
    G, h = np.vstack([np.eye(nv), -np.eye(nv)]), np.concatenate([upper, -lower])
    for M, r in levels:
        mu = float(np.linalg.norm(M, axis=1).max())
        x = qpsolvers.solve_qp(M.T @ M / mu**2, -M.T @ r / mu**2, G, h, lock_A if lock_A.shape[0] else None,
                               lock_b if lock_b.shape[0] else None, solver="clarabel", tol_gap_abs=1e-12,
                               tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=1000)
        assert x is not None
        U, S, Vt = np.linalg.svd(M @ free)
        rank = int(np.sum(S > rank_tol * mu))
        rows = U[:, :rank].T @ M
        lock_A, lock_b = np.vstack([lock_A, rows]), np.concatenate([lock_b, rows @ x])
        free = free @ Vt[rank:].T
    return [float(np.linalg.norm(M @ x - r)) for M, r in levels]


@pytest.mark.parametrize("case", ["a", "b"])
def test_recorded_rounding_level_rows_do_not_pin_a_free_direction(case):
    """Two recorded UR5 steps of the stress run (seed 0, kinematic episodes 622 and 811: gaze, pose, position and
    posture levels, acceleration box of 13.6 / 22.7 rad/s²), where the levels above left one free direction,
    the last wrist joint, with components of ~1e-12 on joints whose box rows were exactly active (the gaze
    Jacobian's rounding entries of the wrist). Those rows used to pin z at 0: the last level reported
    ``optimal`` with a residual 2.7e-3 (case a) / 3e-5 (case b) above the optimum. Now every level is certified
    and equals the reference and a third computation (Clarabel with explicit equality locks), and q̈ is in
    the box."""
    from pathlib import Path

    data = np.load(Path(__file__).parent / "data" / "rounding_pinned_levels.npz")
    levels = [(data[f"{case}_M{k}"], data[f"{case}_r{k}"]) for k in range(int(data[f"{case}_levels"]))]
    lower, upper = data[f"{case}_lower"], data[f"{case}_upper"]
    nv = lower.shape[0]
    stack = ts.TaskStack(FakeRobot(nv), [ts.Level([FixedTask(M, r, name=f"t{k}")]) for k, (M, r) in enumerate(levels)],
                         hard=[BoxRows(np.eye(nv), lower, upper, name="box")])
    out = stack.solve(None)
    ref = reference_solve(stack, None)
    third = _lexicographic_with_locks(levels, lower, upper, stack.rank_tol)
    assert out.ok, [(lvl.status.value, lvl.method) for lvl in out.levels]
    assert np.all(out.qdd >= lower) and np.all(out.qdd <= upper)
    for k, (lvl, (_, r)) in enumerate(zip(out.levels, levels)):
        scale = max(1.0, float(np.linalg.norm(r)))
        assert abs(ref.residuals[k] - third[k]) <= 1e-6 * scale, f"level {k + 1}: the references disagree"
        assert abs(lvl.residual - ref.residuals[k]) <= 1e-6 * scale, (
            f"level {k + 1}: residual {lvl.residual:.9g}, reference {ref.residuals[k]:.9g}, third {third[k]:.9g}")


# --------------------------------------------------------------------------- a row that cannot hold, at rounding level
def _rounding_row_stack(rng, nv, with_tiny_row=True):
    """Level 1: inequality rows with no tasks, one of them ``c·q̈ ≤ −b`` with ‖c‖ ~ 1e-11 (a distance
    Jacobian that is 0 in exact kinematics, with rounding left in it) and b ≥ 1, so it cannot hold.
    Level 2: random task rows. Hard: a box."""
    G = rng.standard_normal((3, nv))
    h = np.abs(rng.standard_normal(3)) + 1.0  # these hold at q̈ = 0
    b = 10.0 ** rng.uniform(0, 1.5)
    tiny = 10.0 ** rng.uniform(-12, -10) * rng.standard_normal((1, nv))
    rows = [FixedRows(G, np.full(3, -np.inf), h, name="holdable")]
    if with_tiny_row:
        rows.append(FixedRows(tiny, [-np.inf], [-b], name="rounding"))
    m = int(rng.integers(1, nv + 1))
    task = FixedTask(rng.standard_normal((m, nv)), 10.0 * rng.standard_normal(m), name="task")
    box = 10.0 ** rng.uniform(0.5, 1.5)
    levels = [ts.Level([], inequalities=rows), ts.Level([task])]
    return ts.TaskStack(FakeRobot(nv), levels, hard=[BoxRows(np.eye(nv), np.full(nv, -box), np.full(nv, box),
                                                             name="box")]), b


def test_a_row_at_rounding_level_that_cannot_hold_does_not_pin_the_levels_below():
    """80 random stacks (nv 3–7): level 1 holds a row ``c·q̈ ≤ −b`` with ‖c‖ 1e-12…1e-10 that cannot hold, so
    its slack is b to within rounding whatever q̈ does. Its lock ``c·q̈ ≤ −b + s`` must not cut the levels
    below down to a half-space of rounding noise. That was the stress run's Z1 case (episode 2156): the level
    under it reported 27.05 where the reference found 0.30. Level 2 must equal the reference of the same
    stack without that row, and the row's slack must be b."""
    rng = np.random.default_rng(2156)
    for case in range(80):
        nv = int(rng.integers(3, 8))
        state = rng.bit_generator.state
        stack, b = _rounding_row_stack(rng, nv)
        rng.bit_generator.state = state
        without, _ = _rounding_row_stack(rng, nv, with_tiny_row=False)
        out = stack.solve(None)
        ref = reference_solve(without, None)
        assert out.ok, f"case {case}: {[(lvl.status.value, lvl.method) for lvl in out.levels]}"
        assert abs(out.levels[0].slack - b) <= 1e-8 * b, f"case {case}: slack {out.levels[0].slack} vs {b}"
        scale = max(1.0, float(np.linalg.norm(stack.levels[1].tasks[0].b)))
        assert abs(out.levels[1].residual - ref.residuals[1]) <= 1e-6 * scale, (
            f"case {case}: level 2 residual {out.levels[1].residual:.9g}, reference {ref.residuals[1]:.9g}")


def test_improves_on_detects_a_better_feasible_point_and_nothing_else():
    """``improves_on`` (the stress run's test of a stalled reference): for 60 random synthetic stacks it is False
    for the reference's own answer. It is False for the stack's answer wherever the two agree. For the stack's
    answer against a degraded reference (q̈ moved off the last level's optimum along the levels' common free
    directions, still in the box), it is True. For a point outside the box, it is False."""
    from taskstack.reference import ReferenceSolution, improves_on

    rng = np.random.default_rng(77)
    checked = 0
    for case in range(60):
        nv = int(rng.integers(3, 9))
        stack = synthetic_stack(rng, nv)
        out = stack.solve(None)
        ref = reference_solve(stack, None)
        last = len(stack.levels) - 1
        assert not improves_on(stack, None, ref, last, ref.qdd), f"case {case}"
        assert not improves_on(stack, None, ref, last, out.qdd), f"case {case}"
        outside = ref.qdd.copy()
        outside[0] = 10.0 * np.abs(ref.qdd).max() + 1e3
        assert not improves_on(stack, None, ref, last, outside), f"case {case}"
        # A degraded reference: off the last level's optimum, in a direction no level above sees.
        Ms = [np.vstack([t.compute(None).A for t in lvl.tasks] or [np.zeros((0, nv))])
              for lvl in stack.levels[:last]]
        Gs = [np.vstack([i.compute(None).C for i in lvl.inequalities] or [np.zeros((0, nv))])
              for lvl in stack.levels[:last]]
        above = np.vstack(Ms + Gs + [np.zeros((0, nv))])
        _, S, Vt = np.linalg.svd(above) if above.shape[0] else (None, np.zeros(0), np.eye(nv))
        free = Vt[int(np.sum(S > 1e-9 * max(S.max(initial=0.0), 1.0))):].T
        if not free.shape[1] or not stack.levels[last].tasks:
            continue
        M_last = np.vstack([t.compute(None).A for t in stack.levels[last].tasks])
        if np.linalg.norm(M_last @ free) < 1e-3:
            continue
        step = free @ np.linalg.svd(M_last @ free)[2][0]  # the free direction the last level sees most
        degraded = ref.qdd + 0.05 * stack.hard[-1].rows.upper[0] * step * rng.choice([-1.0, 1.0])
        if not out.ok or not _holds_hard(stack, degraded):
            continue
        worse = ReferenceSolution(degraded, ref.residuals, ref.slacks, ref.feasible)
        assert improves_on(stack, None, worse, last, out.qdd), f"case {case}"
        checked += 1
    assert checked >= 10, checked


def test_improves_on_in_soft_mode_compares_the_whole_weighted_objective():
    """Soft mode is one QP (eq. 1.10): over 80 random soft stacks ``improves_on`` is False for the reference's own
    answer and for the stack's (they agree), and True for the stack's answer against a reference degraded in
    the box along a direction level 1's rows do not see but the lower levels' do: only the whole weighted
    objective, not level 1's alone, tells the degraded point is worse."""
    from taskstack.reference import ReferenceSolution, improves_on

    rng = np.random.default_rng(1010)
    checked = 0
    for case in range(80):
        nv = int(rng.integers(3, 9))
        strict = synthetic_stack(rng, nv)
        weights = list(10.0 ** rng.uniform(-2, 0, len(strict.levels)))  # lower levels that weigh in the total
        stack = ts.TaskStack(FakeRobot(nv), strict.levels, hard=strict.hard, mode="soft", level_weights=weights)
        out = stack.solve(None)
        ref = reference_solve(stack, None)
        assert not improves_on(stack, None, ref, 0, ref.qdd), f"case {case}"
        assert not improves_on(stack, None, ref, 0, out.qdd), f"case {case}"
        def rows_of(lvl):
            return np.vstack([t.compute(None).A for t in lvl.tasks] + [i.compute(None).C for i in lvl.inequalities]
                             + [np.zeros((0, nv))])

        first = rows_of(stack.levels[0])
        _, S, Vt = np.linalg.svd(first) if first.shape[0] else (None, np.zeros(0), np.eye(nv))
        free = Vt[int(np.sum(S > 1e-9 * max(S.max(initial=0.0), 1.0))):].T  # what level 1 does not see
        below = np.vstack([np.sqrt(w) * t.compute(None).A for w, lvl in zip(weights[1:], stack.levels[1:])
                           for t in lvl.tasks] + [np.zeros((0, nv))])
        if not free.shape[1] or not below.shape[0] or np.linalg.norm(below @ free) < 1e-3 or not out.ok:
            continue
        direction = free @ np.linalg.svd(below @ free)[2][0]
        degraded = ref.qdd + 0.05 * stack.hard[-1].rows.upper[0] * direction * rng.choice([-1.0, 1.0])
        if not _holds_hard(stack, degraded):
            continue
        def total(y):  # eq. (1.10) by hand, without its ε term
            f = 0.0
            for w, lvl in zip(weights, stack.levels):
                f += sum(0.5 * w * np.sum((t.compute(None).A @ y - t.compute(None).b) ** 2) for t in lvl.tasks)
                for i in lvl.inequalities:
                    rows = i.compute(None)
                    f += 0.5 * w * np.sum(np.maximum(rows.C @ y - rows.upper, 0.0) ** 2)
            return f

        if total(degraded) - total(ref.qdd) <= 1e-5 * (abs(total(ref.qdd)) + 1.0):
            continue  # the degradation is lost in the objective's size: nothing to detect
        worse = ReferenceSolution(degraded, ref.residuals, ref.slacks, ref.feasible)
        assert improves_on(stack, None, worse, 0, out.qdd), f"case {case}"
        checked += 1
    assert checked >= 10, checked


def _holds_hard(stack, x):
    return all(np.all(rows.C @ x >= rows.lower - 1e-12) and np.all(rows.C @ x <= rows.upper + 1e-12)
               for rows in (term.compute(None) for term in stack.hard))
