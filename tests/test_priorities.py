"""Priority semantics of the task stack: the strict hierarchy (1.9) and the soft-weighted mode (1.10).

This file is the executable specification of docs/design.md#design-stack ("Modes").
The strict hierarchy solves, for k = 1..K,

    x_k* = argmin ½‖A_k x − b_k‖²_{W_k} + ½‖s_k‖² + ½ε‖x‖²
           s.t. hard constraints, C_k x ≤ c_k + s_k,
                A_j x = A_j x_j*,  C_j x ≤ c_j + s_j*   (j < k)

so that (a) nothing a lower level asks for can change what a higher level
achieved, and (b) each level gets the least-squares optimum of its own rows
restricted to the solution set of the levels above. The soft mode folds the
levels into one QP with weights ``w_k`` and approaches the strict solution as
the weight ratios go to zero.

Reference values are never copied from a run: every expected q̈ or residual is
computed here, independently of taskstack, with the classical nullspace
projections of the thesis' Fig. 1.4 construction::

    x_1 = A_1⁺ b_1,   N_1 = I − A_1⁺ A_1,   x_2 = x_1 + (A_2 N_1)⁺ (b_2 − A_2 x_1),   ...

Synthetic stacks use tasks that return a fixed ``LeastSquaresTerm`` on a fake
robot (``nv`` and ``name`` are all a stack needs); robot stacks use the UR5 and
the 7-DoF Panda.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taskstack as ts
from _support import FixedRows, FixedTask

SETTINGS = settings(deadline=None, max_examples=30)

#: Non-singular start configurations (rad) and a generic joint velocity (rad/s), so drifts are non-zero.
START = {
    "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
    "panda": np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
}
#: A link near the middle of the chain: the "elbow" of each arm.
ELBOW = {"ur5": "forearm_link", "panda": "panda_link4"}

#: The native QP back-ends; priority semantics must not depend on the choice.
NATIVE_SOLVERS = ["dual_active_set", "proxqp", "quadprog", "daqp"]


# --------------------------------------------------------------------------- synthetic stacks
class FakeRobot:
    """What a TaskStack needs from a robot when every term ignores the kinematics."""

    def __init__(self, nv: int):
        self.nv = nv
        self.name = f"fake{nv}"
        self.kinematics = None


NO_KINEMATICS = object()  # handed to stack.solve: synthetic terms never read it


def pinv(M: np.ndarray) -> np.ndarray:
    """Moore–Penrose pseudo-inverse (``np.linalg.pinv``) that does not invert rounding noise.

    ``A_k N_{k−1}`` has exact zero singular values (the directions level k
    shares with the levels above), which floating point turns into ~1e-16:
    they are cut at 1e-10 relative, and a numerically zero matrix (level k
    sees only locked directions) maps to zero.
    """
    if np.linalg.norm(M) < 1e-9:
        return np.zeros(M.T.shape)
    return np.linalg.pinv(M, rcond=1e-10)


def hierarchical_least_squares(levels: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Independent strict-hierarchy solution by nullspace projections (thesis Fig. 1.4 / eq. 1.9 with ε → 0).

    ``levels`` holds the weighted rows ``(L_k A_k, L_k b_k)`` of each level.
    Returns the final x and the projector ``N_k`` after each level.
    """
    nv = levels[0][0].shape[1]
    x = np.zeros(nv)
    N = np.eye(nv)
    projectors = []
    for A, b in levels:
        AN_pinv = pinv(A @ N)
        x = x + AN_pinv @ (b - A @ x)
        N = N - AN_pinv @ (A @ N)
        projectors.append(N.copy())
    return x, projectors


def well_conditioned_rows(rng: np.random.Generator, row_counts: list[int], nv: int) -> list[np.ndarray]:
    """Random A_k (full row rank) such that every restricted A_k N_{k−1} has no singular value near zero.

    The rank of each lock is then unambiguous (σ ≥ 0.05 or none at all) for
    any sensible rank tolerance; draws are repeated until that holds.
    """
    for _ in range(1000):
        As = [rng.standard_normal((m, nv)) for m in row_counts]
        N = np.eye(nv)
        ok = True
        for A in As:
            AN = A @ N
            basis = np.linalg.svd(N)[0][:, : int(round(np.trace(N)))]  # orthonormal basis of range(N)
            if basis.shape[1]:
                sv = np.linalg.svd(A @ basis, compute_uv=False)
                if sv.min() < 0.05:
                    ok = False
                    break
            N = N - pinv(AN) @ AN
        if ok:
            return As
    raise AssertionError("could not draw a well-conditioned stack")  # pragma: no cover


@st.composite
def synthetic_stacks(draw, regime: str):
    """(nv, [(A_k, b_k), ...]) with 2–4 levels; ``regime`` "under": Σ rows < nv, "over": Σ rows ≥ nv."""
    seed = draw(st.integers(0, 2**32 - 1))
    K = draw(st.integers(2, 4))
    rng = np.random.default_rng(seed)
    if regime == "under":
        nv = draw(st.integers(K + 1, 9))
        while True:
            counts = list(rng.integers(1, nv, size=K))
            if sum(counts) < nv:
                break
    else:
        nv = draw(st.integers(2, 8))
        while True:
            counts = list(rng.integers(1, nv + 1, size=K))
            if sum(counts) >= nv:
                break
    As = well_conditioned_rows(rng, counts, nv)
    return nv, [(A, rng.standard_normal(A.shape[0])) for A in As], seed


def synthetic_stack(nv, levels, **kwargs) -> ts.TaskStack:
    return ts.TaskStack(FakeRobot(nv), [FixedTask(A, b, name=f"task{k}") for k, (A, b) in enumerate(levels)], **kwargs)


# --------------------------------------------------------------------------- robot stacks
def start_state(robot):
    q = START[robot.name].copy()
    v = np.linspace(-0.3, 0.3, robot.nv)
    return q, v


def frame_position(robot, q, frame) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.frame_id(frame)].translation.copy()


def frame_placement(robot, q, frame) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.frame_id(frame)])


def pose_elbow_posture(robot, q, elbow_offset):
    """Level 1: pose (3 task points) of the end frame; level 2: elbow position; level 3: posture."""
    end = robot.end_frame
    H = frame_placement(robot, q, end)
    target = pin.SE3(H.rotation @ pin.exp3(np.array([0.2, -0.1, 0.1])), H.translation + np.array([0.05, -0.08, 0.1]))
    pose = ts.PoseTask(robot, end, target, kp=10.0, name="pose")
    elbow = ts.PositionTask(robot, ELBOW[robot.name], frame_position(robot, q, ELBOW[robot.name]) + elbow_offset,
                            kp=10.0, name="elbow")
    posture = ts.PostureTask(robot, q + 0.3, kp=4.0, name="posture")
    return pose, elbow, posture


def level_rows(out: ts.StackOutput, tasks) -> tuple[np.ndarray, np.ndarray]:
    """Stacked (A, b) of ``tasks`` at this step (unit weights), from the stack's own terms."""
    terms = [out.terms[t.name] for t in tasks]
    return np.vstack([t.A for t in terms]), np.concatenate([t.b for t in terms])


# =========================================================================== strictness
@pytest.mark.parametrize("regime", ["under", "over"])
@pytest.mark.parametrize("variant", ["retarget", "new_rows", "add_task", "add_level"])
@SETTINGS
@given(data=st.data())
def test_lower_level_task_never_changes_higher_level_residual(regime, variant, data):
    """docs/design.md#design-stack, eq. (1.9): the locks ``A_j x = A_j x_j*`` make every level blind to the levels below it.

    Changing a lower level's target or rows, adding a task to it, or adding a
    new lowest level leaves every higher level's residual ``A_j q̈ − b_j``
    unchanged (≤ 1e-8), with fewer total rows than DoF ("under") and with
    more ("over").
    """
    nv, levels, seed = data.draw(synthetic_stacks(regime))
    rng = np.random.default_rng(seed + 1)
    K = len(levels)
    k = K if variant == "add_level" else data.draw(st.integers(1, K - 1))  # 0-based index of the changed level
    base_tasks = [[FixedTask(A, b, name=f"t{j}")] for j, (A, b) in enumerate(levels)]
    changed = [list(lvl) for lvl in base_tasks]
    A_k, b_k = levels[k] if k < K else (None, None)
    if variant == "retarget":
        changed[k] = [FixedTask(A_k, b_k + rng.standard_normal(b_k.shape) * 3.0, name=f"t{k}")]
    elif variant == "new_rows":
        changed[k] = [FixedTask(rng.standard_normal(A_k.shape), rng.standard_normal(b_k.shape), name=f"t{k}")]
    elif variant == "add_task":
        m = int(rng.integers(1, nv + 1))
        changed[k] = changed[k] + [FixedTask(rng.standard_normal((m, nv)), rng.standard_normal(m), name="extra")]
    else:
        m = int(rng.integers(1, nv + 1))
        changed.append([FixedTask(rng.standard_normal((m, nv)), rng.standard_normal(m), name="extra")])

    out_base = ts.TaskStack(FakeRobot(nv), base_tasks).solve(NO_KINEMATICS)
    out_changed = ts.TaskStack(FakeRobot(nv), changed).solve(NO_KINEMATICS)
    assert out_base.ok and out_changed.ok
    for j in range(k):
        term = out_base.terms[f"t{j}"]
        before = term.residual(out_base.qdd)
        after = term.residual(out_changed.qdd)
        assert np.linalg.norm(after - before) <= 1e-8, f"level {j + 1} residual moved when level {k + 1} changed"
    if out_changed.levels[k].free_dof > 0:
        # The lower level did move q̈: the unchanged residuals above are the locks' work, not a no-op.
        assert not np.allclose(out_changed.qdd, out_base.qdd, atol=1e-6)


@pytest.mark.parametrize("regime", ["under", "over"])
@SETTINGS
@given(data=st.data())
def test_each_level_reaches_the_least_squares_optimum_restricted_to_the_levels_above(regime, data):
    """docs/design.md#design-stack, eq. (1.9): level k's residual is the optimum of ``‖A_k x − b_k‖`` over the solution set above.

    The expected residuals come from the independent nullspace-projection
    solution (thesis Fig. 1.4 construction) with ε → 0; the stack uses a
    small ε = 1e-10 (relative to each level's scale: ε μ_k² with μ_k its largest
    row norm), so they agree to ~1e-6 relative to the level's target ‖b_k‖.
    """
    nv, levels, _ = data.draw(synthetic_stacks(regime))
    out = synthetic_stack(nv, levels, epsilon=1e-10).solve(NO_KINEMATICS)
    assert out.ok
    x_ref, _ = hierarchical_least_squares(levels)
    for k, (A, b) in enumerate(levels):
        expected = np.linalg.norm(A @ x_ref - b)
        assert out.levels[k].residual == pytest.approx(expected, rel=1e-6, abs=1e-6 * max(1.0, np.linalg.norm(b)))


def test_free_dof_report_counts_what_the_levels_above_left(rng):
    """docs/design.md#design-stack (nullspace parametrization): ``free_dof`` of level k is nv minus the rank locked above it."""
    nv = 7
    levels = [(A, rng.standard_normal(A.shape[0])) for A in well_conditioned_rows(rng, [2, 3, 4, 1], nv)]
    out = synthetic_stack(nv, levels).solve(NO_KINEMATICS)
    assert [lvl.free_dof for lvl in out.levels] == [7, 5, 2, 0]
    assert out.ok


def test_changing_the_elbow_target_never_changes_the_pose_residual(robot):
    """docs/design.md#design-stack on a robot: pose (3 task points, level 1) > elbow position (level 2) > posture (level 3).

    Moving the elbow target (level 2) leaves the pose task's residual
    ``A_1 q̈ − b_1`` unchanged. On the 7-DoF Panda the elbow still has one DoF
    and q̈ does change; on the 6-DoF UR5 the pose takes every DoF.
    """
    q, v = start_state(robot)
    outputs = []
    for offset in ([0.0, 0.0, 0.0], [0.15, -0.1, 0.2], [-0.3, 0.2, -0.1]):
        pose, elbow, posture = pose_elbow_posture(robot, q, np.array(offset))
        stack = ts.TaskStack(robot, [pose, elbow, posture])
        outputs.append(stack.step(q, v))
    assert all(out.ok for out in outputs)
    reference = outputs[0].terms["pose"].residual(outputs[0].qdd)
    for out in outputs[1:]:
        assert np.linalg.norm(out.terms["pose"].residual(out.qdd) - reference) <= 1e-8
    if outputs[0].levels[1].free_dof > 0:
        assert not np.allclose(outputs[1].qdd, outputs[0].qdd, atol=1e-6)


# =========================================================================== Fig. 1.4
def conflicting_point_tasks(panda, q, case):
    """Two point tasks on the Panda (thesis Fig. 1.4); the lower one cannot be fully achieved.

    * ``same_point``: the TCP, with two different targets (fully conflicting);
    * ``second_point``: the TCP and a point 0.2 m along the hand's z axis whose target pulls the two apart;
    * ``elbow``: the TCP and panda_link4.
    """
    tcp = frame_position(panda, q, "panda_hand_tcp")
    high = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.1, 0.0, -0.05]), kp=10.0, name="high")
    if case == "same_point":
        low = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([-0.1, 0.1, 0.0]), kp=10.0, name="low")
    elif case == "second_point":
        R = frame_placement(panda, q, "panda_hand_tcp").rotation
        far = tcp + R @ np.array([0.0, 0.0, 0.2])
        low = ts.PositionTask(panda, "panda_hand_tcp", far + np.array([0.0, 0.1, 0.3]), point=[0.0, 0.0, 0.2],
                              kp=10.0, name="low")
    else:
        low = ts.PositionTask(panda, "panda_link4", frame_position(panda, q, "panda_link4") + np.array([0.0, 0.2, 0.2]),
                              kp=10.0, name="low")
    return high, low


@pytest.mark.parametrize("solver", NATIVE_SOLVERS)
@pytest.mark.parametrize("case", ["same_point", "second_point", "elbow"])
def test_higher_point_task_is_exact_and_lower_is_its_restricted_optimum(panda, case, solver):
    """Thesis Fig. 1.4 / eq. (1.9): two conflicting point tasks on a 7-DoF arm.

    The higher task is achieved exactly (residual at the level of ε = 1e-9);
    q̈ equals the independent nullspace-projection solution
    ``x_2 = x_1 + (A_2 N_1)⁺ (b_2 − A_2 x_1)`` to ~1e-6 relative (the ε
    effect), and the lower task's residual is that of ``x_2`` — strictly
    positive, so the conflict is real.
    """
    q, v = start_state(panda)
    high, low = conflicting_point_tasks(panda, q, case)
    out = ts.TaskStack(panda, [high, low], epsilon=1e-9, solver=solver).step(q, v)
    assert out.ok
    A1, b1 = level_rows(out, [high])
    A2, b2 = level_rows(out, [low])
    x_ref, _ = hierarchical_least_squares([(A1, b1), (A2, b2)])
    assert np.linalg.norm(A1 @ x_ref - b1) < 1e-10  # the higher task is reachable: the reference itself is exact
    assert np.linalg.norm(A2 @ x_ref - b2) > 0.1  # the tasks conflict
    assert out.levels[0].residual < 1e-6 * np.linalg.norm(b1)
    assert np.linalg.norm(out.qdd - x_ref) <= 1e-6 * np.linalg.norm(x_ref)
    assert out.levels[1].residual == pytest.approx(np.linalg.norm(A2 @ x_ref - b2), rel=1e-6)


@pytest.mark.parametrize("case", ["second_point", "elbow"])
def test_feasible_stack_without_constraints_is_optimal_with_default_settings(panda, case):
    """docs/design.md#design-stack: strict stack of two point tasks, no inequality anywhere, default back-end and ε = 1e-6.

    Every level's QP is strictly convex (H ⪰ εI) and unconstrained, so every
    level is OPTIMAL — even though H's curvature in the directions no task
    sees is only ε (a solver's unboundedness test must not misread them) —
    and the residuals are the hierarchical ones up to the ε effect.
    """
    q, v = START["panda"], np.zeros(panda.nv)
    high, low = conflicting_point_tasks(panda, q, case)
    out = ts.TaskStack(panda, [high, low]).step(q, v)
    assert [lvl.status for lvl in out.levels] == [ts.SolveStatus.OPTIMAL] * 2
    A1, b1 = level_rows(out, [high])
    A2, b2 = level_rows(out, [low])
    x_ref, _ = hierarchical_least_squares([(A1, b1), (A2, b2)])
    assert out.levels[0].residual < 1e-3 * np.linalg.norm(b1)
    assert out.levels[1].residual == pytest.approx(np.linalg.norm(A2 @ x_ref - b2), rel=1e-3)


# =========================================================================== rank-deficient locks
def test_rank_deficient_full_rank_lock_does_not_make_later_levels_fail(ur5):
    """docs/design.md#design-stack: 9 rows of 3 task points on UR5's 6 joints lock every DoF; the levels after it still solve.

    The pose level is rank-deficient (rank 6 < 9 rows) and uses all DoF: the
    solve stays OPTIMAL, later levels report ``free_dof = 0`` and cannot move
    q̈ (it equals the pose-only solution), and the pose residual is the
    least-squares optimum ``‖(I − A A⁺) b‖``.
    """
    q, v = start_state(ur5)
    pose, elbow, posture = pose_elbow_posture(ur5, q, np.array([0.2, 0.1, -0.1]))
    out = ts.TaskStack(ur5, [pose, elbow, posture]).step(q, v)
    alone = ts.TaskStack(ur5, [pose]).step(q, v)
    assert out.ok
    assert np.all(np.isfinite(out.qdd))
    A, b = level_rows(out, [pose])
    assert A.shape[0] == 9 and np.linalg.matrix_rank(A) == 6
    assert [lvl.free_dof for lvl in out.levels] == [6, 0, 0]
    assert [lvl.status for lvl in out.levels] == [ts.SolveStatus.OPTIMAL] * 3
    np.testing.assert_allclose(out.qdd, alone.qdd, rtol=0, atol=1e-9)
    assert out.levels[0].residual == pytest.approx(np.linalg.norm(A @ pinv(A) @ b - b), rel=1e-4, abs=1e-8)


def test_levels_after_a_full_rank_level_have_no_free_dof(rng):
    """docs/design.md#design-stack: once a level's rows span every DoF, ``dim z = 0`` and every later level reports free_dof = 0."""
    nv = 5
    full = rng.standard_normal((nv + 2, nv))  # more rows than DoF, rank nv
    levels = [(rng.standard_normal((2, nv)), rng.standard_normal(2)), (full, rng.standard_normal(nv + 2)),
              (rng.standard_normal((3, nv)), rng.standard_normal(3)), (np.eye(nv), np.zeros(nv))]
    out = synthetic_stack(nv, levels).solve(NO_KINEMATICS)
    assert out.ok
    assert [lvl.free_dof for lvl in out.levels] == [5, 3, 0, 0]


# =========================================================================== unreachable higher tasks
def test_unreachable_higher_task_keeps_its_best_residual_and_lower_levels_use_what_is_left():
    """docs/design.md#design-stack: the lock keeps what level 1 *achieved*, not its target.

    Level 1 has rank 1 (rows a and 2a) and a target outside its range: its
    residual is the independent least-squares residual ``‖(I − A A⁺) b‖ > 0``;
    level 2 still gets the optimum restricted to level 1's solution set.
    """
    a = np.array([1.0, -2.0, 0.5, 1.0])
    A1 = np.vstack([a, 2.0 * a])
    b1 = np.array([1.0, 0.0])  # not a multiple of (1, 2): unreachable
    A2 = np.array([[0.3, 1.0, 0.0, -1.0], [1.0, 0.0, 1.0, 0.5], [0.0, 1.0, -1.0, 2.0]])
    b2 = np.array([2.0, -1.0, 0.5])
    out = synthetic_stack(4, [(A1, b1), (A2, b2)], epsilon=1e-10).solve(NO_KINEMATICS)
    assert out.ok
    best_1 = np.linalg.norm(A1 @ pinv(A1) @ b1 - b1)
    assert best_1 > 0.5
    x_ref, _ = hierarchical_least_squares([(A1, b1), (A2, b2)])
    assert out.levels[0].residual == pytest.approx(best_1, rel=1e-6)
    assert out.levels[1].residual == pytest.approx(np.linalg.norm(A2 @ x_ref - b2), rel=1e-6, abs=1e-8)
    # Level 2 did use the three DoF level 1 left: it is far better than at level 1's own optimum.
    x_1 = pinv(A1) @ b1
    assert out.levels[1].residual < 0.5 * np.linalg.norm(A2 @ x_1 - b2)


def test_contradictory_weighted_tasks_on_one_level_settle_at_their_weighted_optimum(panda):
    """docs/design.md#design-stack ("each level holds one or more tasks, weighted within the level") with an unreachable level.

    Two position tasks on the same TCP with different targets on level 1,
    weights 1 and 4: the level keeps the weighted least-squares optimum
    (residual ``‖(I − M M⁺) r‖`` of the weighted rows, > 0), and the posture
    on level 2 optimizes in the four DoF the level leaves free.
    """
    q, v = start_state(panda)
    tcp = frame_position(panda, q, "panda_hand_tcp")
    t_a = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.2, 0.0, 0.0]), kp=10.0, name="a")
    t_b = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.0, 0.2, 0.0]), kp=10.0, name="b")
    posture = ts.PostureTask(panda, q + 0.4, kp=5.0, name="posture")
    level1 = ts.Level([t_a, t_b], weights=[1.0, 4.0])
    out = ts.TaskStack(panda, [level1, posture], epsilon=1e-10).step(q, v)
    assert out.ok
    Aa, ba = level_rows(out, [t_a])
    Ab, bb = level_rows(out, [t_b])
    M1 = np.vstack([Aa, 2.0 * Ab])  # √4 = 2
    r1 = np.concatenate([ba, 2.0 * bb])
    A2, b2 = level_rows(out, [posture])
    x_ref, _ = hierarchical_least_squares([(M1, r1), (A2, b2)])
    best_1 = np.linalg.norm(M1 @ x_ref - r1)
    assert best_1 > 1.0
    assert out.levels[0].residual == pytest.approx(best_1, rel=1e-6)
    assert out.levels[1].residual == pytest.approx(np.linalg.norm(A2 @ x_ref - b2), rel=1e-6)
    # The heavier task is the closer one.
    assert np.linalg.norm(Ab @ out.qdd - bb) < np.linalg.norm(Aa @ out.qdd - ba)


# =========================================================================== soft mode
def test_soft_solution_approaches_the_strict_one_as_the_weight_ratio_vanishes(panda):
    """docs/design.md#design-stack: eq. (1.10) with ``level_weights = [1, w]`` tends to eq. (1.9) as w → 0.

    Level 1: the TCP position; level 2: the conflicting second hand point of
    Fig. 1.4 plus a light posture (so no direction is left to ε alone).
    ‖q̈_soft − q̈_strict‖ decreases over w = 1e-1, 1e-3, 1e-5, and so does the
    soft solution's excess residual on level 1. The soft QP's ε weighs the
    whole problem at weight 1, i.e. level 2 sees ε/w: it is kept ≪ w here.
    """
    q, v = start_state(panda)
    high, low = conflicting_point_tasks(panda, q, "second_point")
    posture = ts.PostureTask(panda, q + 0.2, kp=2.0, name="posture")
    level2 = ts.Level([low, posture], weights=[1.0, 0.1])
    strict = ts.TaskStack(panda, [high, level2], epsilon=1e-10).step(q, v)
    assert strict.ok
    gaps, excess = [], []
    for w in (1e-1, 1e-3, 1e-5):
        soft = ts.TaskStack(panda, [high, level2], mode="soft", level_weights=[1.0, w], epsilon=1e-10).step(q, v)
        assert soft.ok
        gaps.append(np.linalg.norm(soft.qdd - strict.qdd) / np.linalg.norm(strict.qdd))
        excess.append(soft.levels[0].residual - strict.levels[0].residual)
    assert gaps[0] > gaps[1] > gaps[2], gaps
    assert gaps[0] > 1e-2  # a big ratio really is a compromise, not the hierarchy
    assert gaps[2] < 1e-3
    assert excess[0] > excess[1] > excess[2] >= -1e-8, excess


def test_soft_trade_off_moves_monotonically_with_the_weights(panda):
    """docs/design.md#design-stack, eq. (1.10): more weight on task 1 gives a smaller task-1 and a larger task-2 residual.

    Two conflicting TCP targets on two soft levels with level weights
    ``[w, 1]``, w increasing.
    """
    q, v = start_state(panda)
    tcp = frame_position(panda, q, "panda_hand_tcp")
    t1 = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.2, 0.0, 0.0]), kp=10.0, name="t1")
    t2 = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.0, 0.0, 0.2]), kp=10.0, name="t2")
    r1, r2 = [], []
    for w in (0.1, 0.3, 1.0, 3.0, 10.0):
        out = ts.TaskStack(panda, [t1, t2], mode="soft", level_weights=[w, 1.0]).step(q, v)
        assert out.ok
        r1.append(np.linalg.norm(out.terms["t1"].residual(out.qdd)))
        r2.append(np.linalg.norm(out.terms["t2"].residual(out.qdd)))
    assert all(np.diff(r1) < 0), r1
    assert all(np.diff(r2) > 0), r2


def test_one_level_soft_and_strict_are_the_same_problem(panda):
    """docs/design.md#design-stack: with a single level, (1.9) and (1.10) are the same QP — including the level's inequalities and hard bounds."""
    q, v = start_state(panda)
    tcp = frame_position(panda, q, "panda_hand_tcp")
    reach = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.1, 0.1, -0.3]), kp=30.0, name="reach")
    posture = ts.PostureTask(panda, q + 0.2, kp=2.0, name="posture")
    plane = ts.PointHalfSpace(panda, "panda_hand_tcp", origin=tcp - np.array([0, 0, 0.02]), normal=[0, 0, 1],
                              kp=100.0, name="plane")
    bounds = ts.JointBounds(panda, dt=0.01, acceleration_limit=5.0)
    level = ts.Level([reach, posture], weights=[1.0, 0.1], inequalities=[plane])
    strict = ts.TaskStack(panda, [level], hard=[bounds], mode="strict").step(q, v)
    soft = ts.TaskStack(panda, [level], hard=[bounds], mode="soft").step(q, v)
    assert strict.ok and soft.ok
    np.testing.assert_allclose(soft.qdd, strict.qdd, rtol=0, atol=1e-6 * max(1.0, np.linalg.norm(strict.qdd)))
    lower, upper = bounds.bounds(q, v)
    assert np.any(np.isclose(strict.qdd, lower) | np.isclose(strict.qdd, upper))  # a bound is active: not trivial


# =========================================================================== inequalities in the hierarchy
def test_top_level_half_space_holds_while_a_lower_target_lies_beyond_it(panda):
    """docs/design.md#design-collision/3: a PointHalfSpace on level 1 keeps the TCP above ``z = z0 + d_s``; level 2 reaches below.

    In a 3 s kinematic simulation the distance never drops below the safety
    distance (−1 mm), every step is OPTIMAL, and the TCP ends at the target's
    projection onto the safety plane: x, y at the target's, z at z0 + d_s.
    """
    q0 = START["panda"]
    tcp = frame_position(panda, q0, "panda_hand_tcp")
    z0, d_s = tcp[2] - 0.15, 0.05
    target = np.array([tcp[0] + 0.1, tcp[1] - 0.15, z0 - 0.2])  # 20 cm below the plane
    plane = ts.PointHalfSpace(panda, "panda_hand_tcp", origin=[0.0, 0.0, z0], normal=[0, 0, 1], safety_distance=d_s,
                              kp=100.0, name="table")
    reach = ts.PositionTask(panda, "panda_hand_tcp", target, kp=10.0, name="reach")
    posture = ts.PostureTask(panda, q0, kp=1.0, name="posture")
    stack = ts.TaskStack(panda, [[plane], reach, posture], hard=[ts.JointBounds(panda, dt=0.01)])
    traj = ts.simulate(stack, q0, duration=3.0)
    assert traj.solver_failures == 0
    z = np.array([frame_position(panda, q, "panda_hand_tcp")[2] for q in traj.q])
    assert (z - z0).min() >= d_s - 1e-3
    final = frame_position(panda, traj.q_final, "panda_hand_tcp")
    np.testing.assert_allclose(final[:2], target[:2], atol=5e-3)
    assert final[2] == pytest.approx(z0 + d_s, abs=5e-3)


@pytest.mark.parametrize("other", ["daqp", "starved"])
def test_compiled_level_path_and_an_external_solver_give_the_same_hierarchy(panda, other):
    """The default back-end solves the whole hierarchy in one compiled call; daqp gets the same QPs through
    ``backend.solve``; a compiled solver starved of iterations (``max_iter=0``) fails on every QP with
    active rows, so those levels go through its daqp fallback and the compiled call resumes below them.
    Along a closed-loop run with an active half-space on level 1 and joint bounds hard (every level's QP
    has active rows), all give the same q̈ and level reports."""
    q0 = START["panda"]
    tcp = frame_position(panda, q0, "panda_hand_tcp")
    z0 = tcp[2] - 0.1

    def build(solver):
        plane = ts.PointHalfSpace(panda, "panda_hand_tcp", origin=[0.0, 0.0, z0], normal=[0, 0, 1],
                                  safety_distance=0.05, kp=100.0, name="table")
        reach = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.2, -0.1, -0.3]), kp=20.0, name="reach")
        posture = ts.PostureTask(panda, q0, kp=1.0, name="posture")
        return ts.TaskStack(panda, [[plane], reach, posture], hard=[ts.JointBounds(panda, dt=0.01)], solver=solver)

    compiled = build(ts.DEFAULT_SOLVER)
    external = build("daqp" if other == "daqp" else ts.make_backend("dual_active_set", max_iter=0))
    q, v = q0.copy(), np.zeros(panda.nv)
    active_steps = 0
    for _ in range(150):
        a = compiled.step(q, v)
        b = external.step(q, v)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.qdd, b.qdd, rtol=1e-6, atol=1e-6)
        for la, lb in zip(a.levels, b.levels):
            assert la.residual == pytest.approx(lb.residual, rel=1e-6, abs=1e-6)
            assert la.slack == pytest.approx(lb.slack, rel=1e-6, abs=1e-6)
            assert la.free_dof == lb.free_dof
        rows = a.inequalities["table"]
        active_steps += bool(abs(rows.C[0] @ a.qdd - rows.lower[0]) < 1e-6)
        q, v = ts.integrate(panda.model, q, v, a.qdd, 0.01)
    assert active_steps >= 20  # the half-space row was binding on a good part of the run


def test_level_report_residual_and_cost_are_those_of_the_levels_weighted_tasks(panda):
    """StackOutput.levels (docs/design.md#design-stack, "every solve reports a status"): per level, status, ``‖M_k q̈ − r_k‖`` and ``½‖·‖²``.

    Recomputed from the step's terms: level 1 holds two tasks with weights
    2 and 0.5, level 2 one task; the residual is over the weighted rows.
    """
    q, v = start_state(panda)
    tcp = frame_position(panda, q, "panda_hand_tcp")
    t_a = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.2, 0.0, 0.0]), kp=10.0, name="a")
    t_b = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.0, 0.2, 0.0]), kp=10.0, name="b",
                          weight=np.diag([1.0, 2.0, 0.5]))
    posture = ts.PostureTask(panda, q + 0.3, kp=3.0, name="posture")
    out = ts.TaskStack(panda, [ts.Level([t_a, t_b], weights=[2.0, 0.5]), posture]).step(q, v)
    assert out.ok
    assert [lvl.status for lvl in out.levels] == [ts.SolveStatus.OPTIMAL] * 2
    cost_1 = 2.0 * out.terms["a"].cost(out.qdd) + 0.5 * out.terms["b"].cost(out.qdd)
    cost_2 = out.terms["posture"].cost(out.qdd)
    assert out.levels[0].cost == pytest.approx(cost_1, rel=1e-9)
    assert out.levels[1].cost == pytest.approx(cost_2, rel=1e-9)
    assert out.levels[0].residual == pytest.approx(np.sqrt(2.0 * cost_1), rel=1e-9)
    assert out.levels[0].slack == 0.0 and out.levels[1].slack == 0.0  # no inequality terms


def half_space_below_reach(panda, target_dz):
    """Level 1: TCP position target ``target_dz`` m from the plane's safety height; level 2: the half-space."""
    q, v = START["panda"], np.zeros(panda.nv)
    tcp = frame_position(panda, q, "panda_hand_tcp")
    plane = ts.PointHalfSpace(panda, "panda_hand_tcp", origin=tcp, normal=[0, 0, 1], safety_distance=0.0,
                              kp=100.0, name="plane")
    reach = ts.PositionTask(panda, "panda_hand_tcp", tcp + np.array([0.0, 0.0, target_dz]), kp=10.0, name="reach")
    out = ts.TaskStack(panda, [reach, [plane]]).step(q, v)
    return out


def test_slack_measures_the_violation_a_higher_level_forces_on_a_lower_inequality(panda):
    """docs/design.md#design-stack: ``C_k x ≤ c_k + s_k`` — the reported slack is the violation of level k's rows.

    Level 1 drives the TCP down through a plane that level 2's half-space
    guards (same point: level 2 has no say). The half-space row is violated
    by exactly the reported slack, which is positive.
    """
    out = half_space_below_reach(panda, target_dz=-0.2)
    assert out.ok
    rows = out.inequalities["plane"]
    violation = float(rows.lower[0] - rows.C[0] @ out.qdd)
    assert violation > 0.1
    assert out.levels[1].slack == pytest.approx(violation, rel=1e-6)
    assert out.levels[0].residual < 1e-5  # level 1 got its way


def test_slack_is_zero_when_the_higher_level_respects_the_lower_inequality(panda):
    """docs/design.md#design-stack: with the higher target above the plane, the half-space holds and the slack is 0."""
    out = half_space_below_reach(panda, target_dz=+0.2)
    assert out.ok
    rows = out.inequalities["plane"]
    assert rows.C[0] @ out.qdd >= rows.lower[0] - 1e-9
    assert out.levels[1].slack == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("solver", NATIVE_SOLVERS)
def test_inequality_level_that_can_hold_has_zero_slack_and_the_least_norm_solution(solver):
    """docs/design.md#design-stack, lexicographically: a level of inequality rows alone first asks whether they can hold.

    Level 1: q̈_0 + q̈_1 ≥ 2 and q̈_1 ≤ 0.5 (no task). They can hold, so the slack is exactly 0 and
    the locks are the rows themselves, not rows loosened by an ε-sized slack (a slack QP settles at
    s = λ ≈ ε, and level 2 could then cross the rows by that much). Level 2 wants x = (0, 0, 4): it gets
    q̈_2 = 4 and, for q̈_0, q̈_1, the point of the locked set nearest to (0, 0), where both rows bind.
    """
    nv = 3
    ge = FixedRows([[1.0, 1.0, 0.0]], [2.0], [np.inf], name="ge")
    le = FixedRows([[0.0, 1.0, 0.0]], [-np.inf], [0.5], name="le")
    want = FixedTask(np.eye(nv), np.array([0.0, 0.0, 4.0]), name="want")
    out = ts.TaskStack(FakeRobot(nv), [[ge, le], want], solver=solver).solve(NO_KINEMATICS)
    assert out.ok
    assert out.levels[0].slack == 0.0
    tol = 1e-12 if solver in ("dual_active_set", "quadprog", "daqp") else 1e-8  # proxqp stops at eps_abs
    np.testing.assert_allclose(out.qdd[:2], [1.5, 0.5], atol=tol)
    assert out.qdd[2] == pytest.approx(4.0, rel=1e-5)


def test_contradictory_rows_of_one_level_share_the_least_squares_slack_and_are_locked():
    """docs/design.md#design-stack: a level's inequalities carry the slack ½‖s_k‖², and the lock ``C_j x ≤ c_j + s_j*`` keeps it.

    Level 1: q̈_0 ≥ 1 and q̈_0 ≤ −1 (two terms): solvable with slacks, the
    optimum splits the violation (q̈_0 = 0, slack 1 each). Level 2 asks for
    q̈_0 = 5 and cannot have it; q̈_1, which level 1 leaves free, follows level 2.
    """
    nv = 3
    ge = FixedRows([[1.0, 0.0, 0.0]], [1.0], [np.inf], name="ge")
    le = FixedRows([[1.0, 0.0, 0.0]], [-np.inf], [-1.0], name="le")
    want = FixedTask(np.eye(nv)[:2], np.array([5.0, 3.0]), name="want")
    out = ts.TaskStack(FakeRobot(nv), [[ge, le], want]).solve(NO_KINEMATICS)
    assert out.ok
    assert out.levels[0].slack == pytest.approx(1.0, abs=1e-6)
    assert out.qdd[0] == pytest.approx(0.0, abs=1e-6)
    assert out.qdd[1] == pytest.approx(3.0, rel=1e-5)


class _Settable(FixedTask):
    """A fixed task whose rows the test replaces between steps (same shape)."""

    def set(self, A, b):
        self.A[:] = A
        self.b[:] = b


@pytest.mark.parametrize("mode", ["strict", "soft"])
@pytest.mark.parametrize("seed", range(12))
def test_a_reused_stack_reports_each_step_as_a_new_stack_would(mode, seed):
    """A stack keeps one record per problem shape and reuses it from step to step; nothing of one step may
    reach the next: after steps with skipped (non-finite), infeasible and slack-taking levels, every step's
    q̈ and level reports equal those of a stack built for that step alone."""
    rng = np.random.default_rng(seed)
    nv = 5
    task1 = _Settable(rng.normal(size=(3, nv)), rng.normal(size=3), name="t1")
    rows1 = FixedRows(rng.normal(size=(2, nv)), np.full(2, -np.inf), rng.normal(size=2), name="rows1")
    task2 = _Settable(rng.normal(size=(4, nv)), rng.normal(size=4), name="t2")
    hard = FixedRows(np.eye(nv), np.full(nv, -3.0), np.full(nv, 3.0), name="box")

    def build():
        return ts.TaskStack(FakeRobot(nv), [ts.Level([task1], inequalities=[rows1]), [task2]], hard=[hard],
                            mode=mode)

    reused = build()
    for _step in range(8):
        A1, b1 = rng.normal(size=(3, nv)), rng.normal(size=3) * 10.0 ** rng.integers(-1, 3)
        A2, b2 = rng.normal(size=(4, nv)), rng.normal(size=4)
        kind = rng.integers(4)
        if kind == 0:
            b2[1] = np.nan  # level 2 skipped
        elif kind == 3:
            b1[0] = np.nan  # level 1 skipped: its rows' slack must not be the last step's
        elif kind == 1:  # level 1's rows cannot hold with the box: it takes slack
            rows1.rows = ts.LinearInequality(np.vstack([np.eye(nv)[0], -np.eye(nv)[0]]), np.full(2, -np.inf),
                                             np.array([-4.0, -4.0]))
        else:
            rows1.rows = ts.LinearInequality(rng.normal(size=(2, nv)), np.full(2, -np.inf), rng.normal(size=2))
        task1.set(A1, b1)
        task2.set(A2, b2)
        got = reused.solve(NO_KINEMATICS)
        want = build().solve(NO_KINEMATICS)
        np.testing.assert_array_equal(got.qdd, want.qdd)
        assert got.status == want.status
        for g, w in zip(got.levels, want.levels):
            assert (g.name, g.status, g.method, g.free_dof, g.fallbacks) == (w.name, w.status, w.method, w.free_dof,
                                                                             w.fallbacks)
            np.testing.assert_array_equal([g.residual, g.slack, g.cost], [w.residual, w.slack, w.cost])
