"""Joint bounds as hard rows on q̈ (docs/design.md#design-joint-bounds): position with braking (viability), velocity, acceleration.

For the semi-implicit Euler integrator ``v⁺ = v + δt q̈``, ``q⁺ = q + δt v⁺``
that ``ts.integrate`` implements, the rows are

    a_min ≤ q̈ ≤ a_max,    v_min ≤ v⁺ ≤ v_max,    (v⁺)² ≤ 2 a_max (q_max − q⁺)  (and symmetric below)

The last one (A. Del Prete, RA-L 3(1), 2018) keeps the next state able to stop
before the limit with the available deceleration, so from a viable state the
QP stays feasible and the limits are never crossed. The tests check that
behaviour — never crossing, always feasible, stopping — not the formula.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taskstack as ts

DT = 0.01
A_MAX = 10.0
TOL = 1e-9

START = {
    "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
    "panda": np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
}
ELBOW = {"ur5": "forearm_link", "panda": "panda_link4"}
#: The UR5's URDF allows ±2π on most joints, which random reaching rarely touches: the stress test
#: narrows them so that position bounds are actually hit (Panda: its own URDF limits).
UR5_STRESS_LIMITS = (np.array([-2.5, -3.0, -2.5, -3.0, -2.5, -3.0]), np.array([2.5, 0.0, 2.5, 0.5, 2.5, 3.0]))

STRESS_STEPS = 4_000  # per case: 40 s of aggressive references, 80 retargets
#: proxqp (an iterative method, ~10× the default's time per step here) runs a quarter of it.
STRESS_STEPS_PER_SOLVER = {"proxqp": 1_000}
RETARGET_STEPS = int(round(0.5 / DT))


def random_pose(rng: np.random.Generator) -> pin.SE3:
    """A pose anywhere in a 3 m × 3 m × 2.3 m box around the base (far outside reach included), random orientation."""
    position = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 1.8])
    quat = rng.standard_normal(4)
    quat /= np.linalg.norm(quat)
    return pin.SE3(pin.Quaternion(*quat).toRotationMatrix(), position)


def stress_bounds(robot) -> ts.JointBounds:
    if robot.name == "ur5":
        lower, upper = UR5_STRESS_LIMITS
        return ts.JointBounds(robot, DT, position_lower=lower, position_upper=upper, acceleration_limit=A_MAX)
    return ts.JointBounds(robot, DT, acceleration_limit=A_MAX)


# =========================================================================== stress
@pytest.mark.parametrize("robot_name, solver", [
    ("ur5", "dual_active_set"),  # the default back-end
    ("panda", "dual_active_set"),
    ("panda", "proxqp"),  # an iterative back-end: its answers must pass the same certificate
    ("ur5", "daqp"),
])
def test_aggressive_random_references_never_violate_bounds_nor_fail_a_solve(request, robot_name, solver):
    """docs/design.md#design-joint-bounds + 3: 4 000 steps per case of pose and elbow targets jumping every 0.5 s, k_p = 100.

    Strict stack [pose (3 task points), elbow position, posture] with hard
    JointBounds (δt = 0.01 s, a_max = 10 rad/s²). Targets land anywhere in a
    box around the base, outside the workspace too. Every step is OPTIMAL and
    no position, velocity or acceleration bound is exceeded by more than 1e-9.
    The run must actually press on every kind of bound (checked at the end).
    A failed solve stops the run at once (it is the first assertion).
    """
    robot = request.getfixturevalue(robot_name)
    rng = np.random.default_rng(7)
    n_steps = STRESS_STEPS_PER_SOLVER.get(solver, STRESS_STEPS)
    bounds = stress_bounds(robot)
    pose = ts.PoseTask(robot, robot.end_frame, random_pose(rng), kp=100.0, name="pose")
    elbow = ts.PositionTask(robot, ELBOW[robot.name], rng.uniform(-1.0, 1.0, 3), kp=100.0, name="elbow")
    posture = ts.PostureTask(robot, START[robot.name], kp=1.0, name="posture")
    stack = ts.TaskStack(robot, [pose, elbow, posture], hard=[bounds], solver=solver)
    model, nv = robot.model, robot.nv
    Q = np.empty((n_steps, robot.nq))
    V = np.empty((n_steps, nv))
    QDD = np.empty((n_steps, nv))
    q, v = START[robot.name].copy(), np.zeros(nv)
    optimal = ts.SolveStatus.OPTIMAL
    integrate, step = ts.integrate, stack.step
    tic = time.perf_counter()
    for k in range(n_steps):
        if k % RETARGET_STEPS == 0:
            pose.set_target(random_pose(rng))
            elbow.set_target(rng.uniform([-1.0, -1.0, -0.3], [1.0, 1.0, 1.3]))
        out = step(q, v)
        if out.status is not optimal:
            pytest.fail(f"step {k}: status {out.status}, levels {[str(lvl.status) for lvl in out.levels]}")
        q, v = integrate(model, q, v, out.qdd, DT)
        Q[k], V[k], QDD[k] = q, v, out.qdd
    elapsed = time.perf_counter() - tic
    print(f"{robot.name}/{solver}: {n_steps} steps in {elapsed:.1f} s ({1e6 * elapsed / n_steps:.0f} µs/step)")
    assert (Q - bounds.q_max).max() <= TOL
    assert (bounds.q_min - Q).max() <= TOL
    assert (np.abs(V) - bounds.v_max).max() <= TOL
    assert (np.abs(QDD) - bounds.a_max).max() <= TOL
    # The references were aggressive enough to reach every kind of bound on some step.
    room = np.minimum(bounds.q_max - Q, Q - bounds.q_min).min(axis=1)
    assert (room < 1e-3).any(), "no position bound was approached"
    assert (np.abs(V) >= bounds.v_max - 1e-9).any(), "no velocity bound was reached"
    assert (np.abs(QDD) >= bounds.a_max - 1e-9).any(), "no acceleration bound was reached"


# =========================================================================== viability
@st.composite
def viable_approach(draw):
    """One joint of the UR5 or Panda moving toward one of its limits from a viable state.

    Viable in the continuous sense: ``v² ≤ 2 a (room)``, |v| within the velocity limit.
    """
    robot_name = draw(st.sampled_from(["ur5", "panda"]))
    side = draw(st.sampled_from([+1, -1]))
    a = draw(st.floats(1.0, 30.0))
    room = draw(st.floats(0.0, 0.5))
    fraction = draw(st.floats(0.0, 1.0))
    return robot_name, side, a, room, fraction


def one_joint_state(robot, bounds, joint, side, room, fraction):
    """(q, v): every joint mid-range at rest except ``joint``, ``room`` rad from its limit on ``side``, moving toward it."""
    mid = 0.5 * (bounds.q_min + bounds.q_max)
    q = mid.copy()
    v = np.zeros(robot.nv)
    limit = bounds.q_max[joint] if side > 0 else bounds.q_min[joint]
    q[joint] = limit - side * room
    speed = fraction * min(bounds.v_max[joint], np.sqrt(2.0 * bounds.a_max[joint] * room))
    v[joint] = side * speed
    return q, v, limit


@settings(deadline=None, max_examples=30)
@given(case=viable_approach(), joint_choice=st.integers(0, 6))
def test_worst_case_push_toward_a_limit_stops_the_joint_before_it(ur5, panda, case, joint_choice):
    """docs/design.md#design-joint-bounds (viability): always taking the most outward q̈ the rows allow, the joint never crosses its limit.

    From a viable state near a limit, moving toward it, with the adversarial
    choice ``q̈ = upper`` (``lower`` for the lower limit) at every step of
    the integrator the bounds are derived for: the bounds stay consistent
    (lower ≤ upper), q never passes the limit, and the joint comes to rest.
    """
    robot_name, side, a, room, fraction = case
    robot = ur5 if robot_name == "ur5" else panda
    joint = joint_choice % robot.nv
    bounds = ts.JointBounds(robot, DT, acceleration_limit=a)
    q, v, limit = one_joint_state(robot, bounds, joint, side, room, fraction)
    for _ in range(400):
        lower, upper = bounds.bounds(q, v)
        assert lower[joint] <= upper[joint]
        qdd = np.zeros(robot.nv)
        qdd[joint] = upper[joint] if side > 0 else lower[joint]
        q, v = ts.integrate(robot.model, q, v, qdd, DT)
        assert side * (q[joint] - limit) <= 1e-12, "crossed the limit"
    assert abs(v[joint]) < 1e-6, "did not stop"


@settings(deadline=None, max_examples=30)
@given(case=viable_approach(), joint_choice=st.integers(0, 6))
def test_stack_pulling_a_joint_past_its_limit_stops_it_at_the_limit(ur5, panda, case, joint_choice):
    """docs/design.md#design-joint-bounds in a stack: a stiff posture target 1 rad beyond a limit, approached at speed.

    Every solve is OPTIMAL (the bounds never make the QP infeasible from a
    viable state) and the joint never crosses the limit.
    """
    robot_name, side, a, room, fraction = case
    robot = ur5 if robot_name == "ur5" else panda
    joint = joint_choice % robot.nv
    bounds = ts.JointBounds(robot, DT, acceleration_limit=a)
    q, v, limit = one_joint_state(robot, bounds, joint, side, room, fraction)
    q_ref = q.copy()
    q_ref[joint] = limit + side * 1.0
    stack = ts.TaskStack(robot, [ts.PostureTask(robot, q_ref, kp=100.0)], hard=[bounds])
    for _ in range(150):
        out = stack.step(q, v)
        assert out.ok
        q, v = ts.integrate(robot.model, q, v, out.qdd, DT)
        assert side * (q[joint] - limit) <= TOL


@settings(deadline=None, max_examples=30)
@given(robot_name=st.sampled_from(["ur5", "panda"]), joint_choice=st.integers(0, 6), side=st.sampled_from([+1, -1]),
       beyond=st.floats(0.01, 0.3), fraction=st.floats(0.0, 1.0))
def test_start_beyond_a_limit_returns_inside_without_a_failed_solve(ur5, panda, robot_name, joint_choice, side, beyond,
                                                                    fraction):
    """docs/design.md#design-joint-bounds: a non-viable start (past a limit, moving further out) is braked and brought back inside.

    The rows collapse to the most braking admissible acceleration, so every
    solve stays OPTIMAL; the joint is back inside within 2 s and never leaves
    again, even with a posture target outside the limit.
    """
    robot = ur5 if robot_name == "ur5" else panda
    joint = joint_choice % robot.nv
    bounds = ts.JointBounds(robot, DT, acceleration_limit=A_MAX)
    q = 0.5 * (bounds.q_min + bounds.q_max)
    v = np.zeros(robot.nv)
    limit = bounds.q_max[joint] if side > 0 else bounds.q_min[joint]
    q[joint] = limit + side * beyond
    v[joint] = side * fraction * bounds.v_max[joint]
    q_ref = q.copy()
    q_ref[joint] = limit + side * 0.5
    stack = ts.TaskStack(robot, [ts.PostureTask(robot, q_ref, kp=10.0)], hard=[bounds])
    outside = []
    for _ in range(200):
        out = stack.step(q, v)
        assert out.ok
        assert np.all(np.isfinite(out.qdd))
        q, v = ts.integrate(robot.model, q, v, out.qdd, DT)
        outside.append(side * (q[joint] - limit) > TOL)
    outside = np.array(outside)
    assert not outside[-1]
    first_inside = int(np.argmin(outside))
    assert not outside[first_inside:].any(), "left the bounds again after returning"


# =========================================================================== where the numbers come from
def test_default_bounds_are_the_urdf_limits(robot):
    """docs/design.md#design-joint-bounds: position and velocity bounds default to the URDF's; URDFs carry no acceleration limit (10 rad/s²)."""
    bounds = ts.JointBounds(robot, DT)
    model = robot.model
    assert model.nq == robot.nv  # both arms: one coordinate per revolute joint
    np.testing.assert_array_equal(bounds.q_min, model.lowerPositionLimit)
    np.testing.assert_array_equal(bounds.q_max, model.upperPositionLimit)
    np.testing.assert_array_equal(bounds.v_max, model.velocityLimit)
    np.testing.assert_array_equal(bounds.a_max, np.full(robot.nv, 10.0))


def test_overridden_limits_replace_the_urdf_ones_in_the_rows(robot):
    """docs/design.md#design-joint-bounds: ``position_lower/upper``, ``velocity_limit``, ``acceleration_limit`` override the URDF.

    The rows obey the overrides: at rest mid-range q̈ is bounded by the given
    acceleration limit; at the given upper position at rest no joint may
    accelerate outward; at the given velocity limit it may not speed up.
    """
    nv = robot.nv
    lower = robot.model.lowerPositionLimit + 0.3
    upper = robot.model.upperPositionLimit - 0.4
    v_lim = np.linspace(0.5, 1.0, nv)
    a_lim = np.linspace(2.0, 4.0, nv)
    bounds = ts.JointBounds(robot, DT, position_lower=lower, position_upper=upper, velocity_limit=v_lim,
                            acceleration_limit=a_lim)
    np.testing.assert_array_equal(bounds.q_min, lower)
    np.testing.assert_array_equal(bounds.q_max, upper)
    np.testing.assert_array_equal(bounds.v_max, v_lim)
    np.testing.assert_array_equal(bounds.a_max, a_lim)
    mid = 0.5 * (lower + upper)
    lo, hi = bounds.bounds(mid, np.zeros(nv))
    np.testing.assert_allclose(hi, a_lim)
    np.testing.assert_allclose(lo, -a_lim)
    lo, hi = bounds.bounds(upper, np.zeros(nv))
    assert np.all(hi <= 1e-12)
    _, hi = bounds.bounds(mid, v_lim)
    assert np.all(hi <= 1e-12)


def test_position_margin_keeps_the_bounds_inside_the_urdf_limits(robot):
    """docs/design.md#design-joint-bounds: ``position_margin`` shrinks the URDF position range on both sides."""
    bounds = ts.JointBounds(robot, DT, position_margin=0.05)
    np.testing.assert_allclose(bounds.q_min, robot.model.lowerPositionLimit + 0.05)
    np.testing.assert_allclose(bounds.q_max, robot.model.upperPositionLimit - 0.05)
