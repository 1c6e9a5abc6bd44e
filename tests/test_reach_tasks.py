"""Reach tasks (docs/design.md#design-reach-tasks, #design-se3, #design-posture) as behaviour: what each task controls, what it leaves free.

Conventions of this file:

* Every simulation is the kinematic double integrator of ``ts.simulate`` at
  100 Hz with ``ts.SoftController`` (soft mode, eq. 1.10).
* Targets are the forward kinematics of a configuration near the start, so
  they are reachable; errors are measured with an independent Pinocchio
  forward-kinematics call, not with the task's own ``error`` output.
* Where a task leaves DoF free, a joint-*damping* regularizer is added
  (``PostureTask`` with ``kp=0``, weight 1e-3): it removes the free drift
  of the null space without moving the soft optimum at rest (a stiff posture
  term would pull the equilibrium off the target).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

DT = 0.01
KP = 10.0

#: Non-singular start configurations (rad).
START = {
    "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
    "panda": np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
}
#: Offsets to a nearby configuration whose forward kinematics is the target (rad).
TARGET_OFFSET = {
    "ur5": np.array([0.25, -0.2, 0.2, 0.3, -0.25, 0.3]),
    "panda": np.array([0.25, 0.2, -0.2, 0.3, 0.25, -0.2, 0.3]),
}


# --------------------------------------------------------------------------- helpers
def placement(robot, q, frame) -> pin.SE3:
    """ᴬH_F at q from a fresh Pinocchio data (independent of the robot's kinematics buffer)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.frame_id(frame)])


def world_aligned_jacobian(robot, q, frame) -> np.ndarray:
    """Frame Jacobian mapping v to ``[ȯ_F; ω]`` (``pin.LOCAL_WORLD_ALIGNED``), shape (6, nv)."""
    data = robot.model.createData()
    return pin.computeFrameJacobian(robot.model, data, q, robot.frame_id(frame), pin.LOCAL_WORLD_ALIGNED)


def qdd_for_frame_motion(robot, q, frame, linear, angular) -> np.ndarray:
    """A q̈ that (at v = 0) gives the frame exactly the acceleration ``[ö_F; ω̇] = [linear; angular]``."""
    J = world_aligned_jacobian(robot, q, frame)
    target = np.concatenate([linear, angular])
    qdd = np.linalg.pinv(J) @ target
    assert np.allclose(J @ qdd, target, atol=1e-10), "start configuration must be non-singular"
    return qdd


def joint_damping(robot) -> ts.PostureTask:
    """Low-weight regularizer that damps joint velocity without a position bias."""
    return ts.PostureTask(robot, kp=0.0, kd=2.0, weight=1e-3, name="regularizer")


def rotation_angle(R_a, R_b) -> float:
    """Angle (rad) of the rotation between two orientations."""
    return float(np.linalg.norm(pin.log3(R_a.T @ R_b)))


def axis_angle(u, w) -> float:
    """Angle (rad) between two unit vectors."""
    return float(np.arccos(np.clip(np.dot(u, w), -1.0, 1.0)))


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def run(robot, tasks, duration, **kwargs) -> ts.Trajectory:
    controller = ts.SoftController(robot, tasks)
    return ts.simulate(controller, START[robot.name], dt=DT, duration=duration, **kwargs)


# --------------------------------------------------------------------------- convergence of every named task
def _case_position(robot, frame, goal, q_goal):
    task = ts.PositionTask(robot, frame, goal.translation, kp=KP)
    return task, lambda H, q: np.linalg.norm(H.translation - goal.translation)


def _case_line(robot, frame, goal, q_goal):
    axis = unit([1.0, 1.0, 0.0])
    task = ts.LineTask(robot, frame, goal.translation, axis, kp=KP)
    perp = np.eye(3) - np.outer(axis, axis)
    return task, lambda H, q: np.linalg.norm(perp @ (H.translation - goal.translation))


def _case_plane(robot, frame, goal, q_goal):
    normal = unit([0.0, 1.0, 1.0])
    task = ts.PlaneTask(robot, frame, goal.translation, normal, kp=KP)
    return task, lambda H, q: abs(normal @ (H.translation - goal.translation))


def _case_position_direction(robot, frame, goal, q_goal):
    u = goal.rotation[:, 2]
    task = ts.PositionDirectionTask(robot, frame, goal.translation, u, axis=(0, 0, 1), kp=KP)
    return task, lambda H, q: max(np.linalg.norm(H.translation - goal.translation), axis_angle(H.rotation[:, 2], u))


def _case_pose(robot, frame, goal, q_goal):
    task = ts.PoseTask(robot, frame, goal, kp=KP)
    return task, lambda H, q: max(np.linalg.norm(H.translation - goal.translation), rotation_angle(H.rotation, goal.rotation))


def _case_pose_split(robot, frame, goal, q_goal):
    task = ts.PoseSplitTask(robot, frame, goal, kp=KP)
    return task, lambda H, q: max(np.linalg.norm(H.translation - goal.translation), rotation_angle(H.rotation, goal.rotation))


def _case_orientation(robot, frame, goal, q_goal):
    task = ts.OrientationTask(robot, frame, goal.rotation, kp=KP)
    return task, lambda H, q: rotation_angle(H.rotation, goal.rotation)


def _case_direction(robot, frame, goal, q_goal):
    u = goal.rotation[:, 2]
    task = ts.DirectionTask(robot, frame, u, axis=(0, 0, 1), kp=KP)
    return task, lambda H, q: axis_angle(H.rotation[:, 2], u)


def _case_se3(robot, frame, goal, q_goal):
    task = ts.SE3Task(robot, frame, goal, kp=KP)
    return task, lambda H, q: max(np.linalg.norm(H.translation - goal.translation), rotation_angle(H.rotation, goal.rotation))


def _case_posture(robot, frame, goal, q_goal):
    task = ts.PostureTask(robot, q_goal, kp=KP)
    return task, lambda H, q: np.linalg.norm(pin.difference(robot.model, q_goal, q))


REACH_CASES = {
    "PositionTask": _case_position,
    "LineTask": _case_line,
    "PlaneTask": _case_plane,
    "PositionDirectionTask": _case_position_direction,
    "PoseTask": _case_pose,
    "PoseSplitTask": _case_pose_split,
    "OrientationTask": _case_orientation,
    "DirectionTask": _case_direction,
    "SE3Task": _case_se3,
    "PostureTask": _case_posture,
}


@pytest.mark.parametrize("kind", list(REACH_CASES))
def test_named_reach_task_converges_to_reachable_target(robot, kind):
    """From a non-singular start, each named task drives its error (m or rad) below 1e-3 and 1% of the start error within 4 s, with no solver failure."""
    frame = robot.end_frame
    q0 = START[robot.name]
    q_goal = q0 + TARGET_OFFSET[robot.name]
    goal = placement(robot, q_goal, frame)
    task, task_error = REACH_CASES[kind](robot, frame, goal, q_goal)
    tasks = [task] if kind == "PostureTask" else [task, joint_damping(robot)]

    traj = run(robot, tasks, duration=4.0)

    initial = task_error(placement(robot, q0, frame), q0)
    final = task_error(placement(robot, traj.q_final, frame), traj.q_final)
    assert traj.solver_failures == 0
    assert initial > 0.02, "the start must be a real offset from the target"
    assert final < 1e-3
    assert final < 1e-2 * initial


# --------------------------------------------------------------------------- orientation: translation free
def test_orientation_rows_are_blind_to_pure_translation(robot):
    """A q̈ that only translates the frame (ω̇ = 0) leaves the orientation residual unchanged: A q̈ = 0."""
    frame, q = robot.end_frame, START[robot.name]
    task = ts.OrientationTask(robot, frame, np.eye(3), kp=KP)
    robot.update(q)
    term = task.compute(robot.kinematics)
    for direction in np.eye(3):
        qdd = qdd_for_frame_motion(robot, q, frame, direction, np.zeros(3))
        assert np.linalg.norm(term.A @ qdd) < 1e-9


def test_orientation_rows_respond_to_rotation_as_rigid_points(robot):
    """A q̈ with angular acceleration ω̇ changes each relative point's acceleration by ω̇ × R r_i (so the rows are not trivially zero)."""
    frame, q = robot.end_frame, START[robot.name]
    task = ts.OrientationTask(robot, frame, np.eye(3), length=0.1, kp=KP)
    robot.update(q)
    term = task.compute(robot.kinematics)
    R = placement(robot, q, frame).rotation
    alpha = np.array([0.3, -0.5, 0.8])
    qdd = qdd_for_frame_motion(robot, q, frame, np.zeros(3), alpha)
    expected = np.concatenate([np.cross(alpha, R @ r) for r in 0.1 * np.eye(3)])
    np.testing.assert_allclose(term.A @ qdd, expected, atol=1e-9)


def test_orientation_error_depends_only_on_rotations(robot):
    """The orientation error is (R_F − R_D) r_i per point: no frame position, and the target's translation is ignored."""
    frame, q = robot.end_frame, START[robot.name]
    R_D = pin.exp3(np.array([0.2, -0.4, 0.1]))
    robot.update(q)
    R_F = placement(robot, q, frame).rotation
    points = 0.1 * np.eye(3)
    expected = np.concatenate([(R_F - R_D) @ r for r in points])
    errors = []
    for origin in ([0.0, 0.0, 0.0], [1.0, -2.0, 3.0]):
        task = ts.OrientationTask(robot, frame, pin.SE3(R_D, np.array(origin)), points=points, kp=KP)
        errors.append(task.compute(robot.kinematics).error)
    np.testing.assert_allclose(errors[0], expected, atol=1e-12)
    np.testing.assert_allclose(errors[1], expected, atol=1e-12)


def test_orientation_trajectory_is_independent_of_a_concurrent_position_target(ur5):
    """UR5 (6 DoF): orientation + position task; moving the position target changes where the origin goes but not the orientation error history.

    Both tasks are achievable together, so the QP realises each one's task
    acceleration; the only coupling left is the O(δt) joint-space integrator
    (the difference halves with δt), hence the tolerance of 2e-3 of the error scale.
    """
    frame, q0 = ur5.end_frame, START["ur5"]
    start = placement(ur5, q0, frame)
    goal_rotation = placement(ur5, q0 + TARGET_OFFSET["ur5"], frame).rotation
    histories, finals, goals = [], [], []
    for shift in ([0.05, 0.05, -0.05], [0.10, 0.0, 0.0]):
        goal = start.translation + np.array(shift)
        orientation = ts.OrientationTask(ur5, frame, goal_rotation, kp=KP, name="orientation")
        position = ts.PositionTask(ur5, frame, goal, kp=KP, name="position")
        traj = run(ur5, [orientation, position], duration=3.0)
        assert traj.solver_failures == 0
        histories.append(traj.tasks["orientation"].error)
        finals.append(placement(ur5, traj.q_final, frame).translation)
        goals.append(goal)
    for final, goal in zip(finals, goals):
        assert np.linalg.norm(final - goal) < 1e-3
    scale = np.abs(histories[0]).max()
    assert scale > 1e-2
    assert np.abs(histories[0] - histories[1]).max() < 2e-3 * scale


# --------------------------------------------------------------------------- direction: rotation about the axis free
def test_direction_rows_are_blind_to_rotation_about_the_axis(robot):
    """A q̈ that only spins the frame about its controlled axis (twist [0; R a]) leaves the direction residual unchanged."""
    frame, q = robot.end_frame, START[robot.name]
    axis = unit([0.0, 0.0, 1.0])
    task = ts.DirectionTask(robot, frame, [1.0, 0.0, 0.0], axis=axis, kp=KP)
    robot.update(q)
    term = task.compute(robot.kinematics)
    axis_world = placement(robot, q, frame).rotation @ axis
    spin = qdd_for_frame_motion(robot, q, frame, np.zeros(3), axis_world)
    tilt = qdd_for_frame_motion(robot, q, frame, np.zeros(3), unit(np.cross(axis_world, [1.0, 0.0, 0.0])))
    assert np.linalg.norm(term.A @ spin) < 1e-9
    assert np.linalg.norm(term.A @ tilt) > 0.05  # a tilt of the axis is seen (lever 0.1 m)


def test_direction_rows_are_blind_to_translation(robot):
    """A q̈ that only translates the frame leaves the direction residual unchanged (the position is free too)."""
    frame, q = robot.end_frame, START[robot.name]
    task = ts.DirectionTask(robot, frame, [1.0, 0.0, 0.0], kp=KP)
    robot.update(q)
    term = task.compute(robot.kinematics)
    qdd = qdd_for_frame_motion(robot, q, frame, np.array([0.3, -0.2, 0.5]), np.zeros(3))
    assert np.linalg.norm(term.A @ qdd) < 1e-9


def test_direction_task_aligns_axis_with_direction(robot):
    """The controlled body axis converges to the target direction, starting 0.5 rad away."""
    frame, q0 = robot.end_frame, START[robot.name]
    R0 = placement(robot, q0, frame).rotation
    u = pin.exp3(0.5 * unit(np.cross(R0[:, 0], [0.0, 0.0, 1.0]))) @ R0[:, 0]
    task = ts.DirectionTask(robot, frame, u, axis=(1.0, 0.0, 0.0), kp=KP)
    traj = run(robot, [task, joint_damping(robot)], duration=4.0)
    assert traj.solver_failures == 0
    assert axis_angle(R0[:, 0], u) > 0.4
    assert axis_angle(placement(robot, traj.q_final, frame).rotation[:, 0], u) < 1e-3


# --------------------------------------------------------------------------- line / plane: unspecified directions free
FIXED_MASK = pin.exp3(np.array([0.4, -0.7, 0.9]))


def weighted_norm(term, qdd) -> float:
    """‖sqrt_W A q̈‖: the size of a task-acceleration change as the QP sees it.

    ``sqrt_W`` comes from an eigen-decomposition, so a zeroed direction keeps
    the square root of a rounding-level eigenvalue (~1e-8): "zero" is 1e-7 here,
    i.e. a squared weight below 1e-14.
    """
    return float(np.linalg.norm(term.sqrt_W @ (term.A @ qdd)))


def _mask(kind, robot, frame, q):
    """(mask_frame argument, ᴬR_M at q) for the world, a fixed rotation, or a robot frame."""
    if kind == "world":
        return None, np.eye(3)
    if kind == "rotation":
        return FIXED_MASK, FIXED_MASK
    return frame, placement(robot, q, frame).rotation


@pytest.mark.parametrize("mask_kind", ["world", "rotation", "robot_frame"])
def test_line_task_weight_frees_motion_along_the_line(robot, mask_kind):
    """Motion of the point along the line (axis given in the mask frame) is weighted to zero; motion across it keeps its full size."""
    frame, q = robot.end_frame, START[robot.name]
    mask_frame, R_M = _mask(mask_kind, robot, frame, q)
    axis_in_mask = unit([1.0, 2.0, -0.5])
    task = ts.LineTask(robot, frame, [0.3, 0.1, 0.4], axis_in_mask, kp=KP, mask_frame=mask_frame)
    robot.update(q)
    term = task.compute(robot.kinematics)
    axis = R_M @ axis_in_mask
    across = unit(np.cross(axis, [0.0, 0.0, 1.0]))
    along = qdd_for_frame_motion(robot, q, frame, axis, np.zeros(3))
    perpendicular = qdd_for_frame_motion(robot, q, frame, across, np.zeros(3))
    assert weighted_norm(term, along) < 1e-7
    assert weighted_norm(term, perpendicular) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("mask_kind", ["world", "rotation", "robot_frame"])
def test_plane_task_weight_frees_motion_in_the_plane(robot, mask_kind):
    """Motion of the point within the plane (normal given in the mask frame) is weighted to zero; motion along the normal is not."""
    frame, q = robot.end_frame, START[robot.name]
    mask_frame, R_M = _mask(mask_kind, robot, frame, q)
    normal_in_mask = unit([0.5, -1.0, 2.0])
    task = ts.PlaneTask(robot, frame, [0.3, 0.1, 0.4], normal_in_mask, kp=KP, mask_frame=mask_frame)
    robot.update(q)
    term = task.compute(robot.kinematics)
    normal = R_M @ normal_in_mask
    in_plane_1 = unit(np.cross(normal, [1.0, 0.0, 0.0]))
    in_plane_2 = np.cross(normal, in_plane_1)
    for direction in (in_plane_1, in_plane_2):
        qdd = qdd_for_frame_motion(robot, q, frame, direction, np.zeros(3))
        assert weighted_norm(term, qdd) < 1e-7
    qdd = qdd_for_frame_motion(robot, q, frame, normal, np.zeros(3))
    assert weighted_norm(term, qdd) == pytest.approx(1.0, abs=1e-9)


def _oblique(offset):
    """A unit vector at 45° to ``offset``."""
    d = unit(offset)
    return unit(d + unit(np.cross(d, [0.0, 0.0, 1.0])))


@pytest.mark.parametrize("mask_kind", ["world", "rotation"])
def test_line_task_reaches_the_line_but_not_the_target_point(robot, mask_kind):
    """The point converges onto the line through the target, while its coordinate along the line stays away from the target's."""
    frame, q0 = robot.end_frame, START[robot.name]
    target = placement(robot, q0 + TARGET_OFFSET[robot.name], frame).translation
    p0 = placement(robot, q0, frame).translation
    axis = _oblique(p0 - target)
    mask_frame, R_M = _mask(mask_kind, robot, frame, q0)
    task = ts.LineTask(robot, frame, target, R_M.T @ axis, kp=KP, mask_frame=mask_frame)
    traj = run(robot, [task, joint_damping(robot)], duration=4.0)
    offset = placement(robot, traj.q_final, frame).translation - target
    assert traj.solver_failures == 0
    assert np.linalg.norm(offset - (offset @ axis) * axis) < 1e-3  # on the line
    assert abs(offset @ axis) > 0.02  # but not at the target point


@pytest.mark.parametrize("mask_kind", ["world", "rotation"])
def test_plane_task_reaches_the_plane_but_not_the_target_point(robot, mask_kind):
    """The point converges onto the plane through the target, while its in-plane position stays away from the target's."""
    frame, q0 = robot.end_frame, START[robot.name]
    target = placement(robot, q0 + TARGET_OFFSET[robot.name], frame).translation
    p0 = placement(robot, q0, frame).translation
    normal = _oblique(p0 - target)
    mask_frame, R_M = _mask(mask_kind, robot, frame, q0)
    task = ts.PlaneTask(robot, frame, target, R_M.T @ normal, kp=KP, mask_frame=mask_frame)
    traj = run(robot, [task, joint_damping(robot)], duration=4.0)
    offset = placement(robot, traj.q_final, frame).translation - target
    assert traj.solver_failures == 0
    assert abs(offset @ normal) < 1e-3  # on the plane
    assert np.linalg.norm(offset - (offset @ normal) * normal) > 0.02  # but not at the target point


# --------------------------------------------------------------------------- task-point singularity
COLLINEAR = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
NON_COLLINEAR = 0.1 * np.eye(3)


def test_pose_task_rejects_collinear_points(ur5):
    """Three collinear points cannot fix a pose: TaskPointSingularityError (thesis 3.5)."""
    with pytest.raises(ts.TaskPointSingularityError, match="collinear"):
        ts.PoseTask(ur5, "tool0", pin.SE3.Identity(), points=COLLINEAR)


def test_pose_task_rejects_two_points(ur5):
    """Two points leave the rotation about their line free: TaskPointSingularityError."""
    with pytest.raises(ts.TaskPointSingularityError):
        ts.PoseTask(ur5, "tool0", pin.SE3.Identity(), points=COLLINEAR[:2])


def test_orientation_task_rejects_points_collinear_with_the_origin(ur5):
    """Relative points on one line through the frame origin cannot fix an orientation."""
    with pytest.raises(ts.TaskPointSingularityError):
        ts.OrientationTask(ur5, "tool0", np.eye(3), points=COLLINEAR)


def test_pose_split_task_rejects_collinear_orientation_points(ur5):
    """The orientation part of a split pose task has the same singularity."""
    with pytest.raises(ts.TaskPointSingularityError):
        ts.PoseSplitTask(ur5, "tool0", pin.SE3.Identity(), points=COLLINEAR)


def test_task_points_report_collinearity(ur5):
    """TaskPoints.is_collinear is True for collinear points and a single point, False for three axis points."""
    assert ts.TaskPoints(ur5, "tool0", COLLINEAR).is_collinear
    assert ts.TaskPoints(ur5, "tool0", [[0.0, 0.0, 0.0]]).is_collinear
    assert not ts.TaskPoints(ur5, "tool0", NON_COLLINEAR).is_collinear


# --------------------------------------------------------------------------- thesis reference case (docs/design.md#design-thesis-case)
OMEGA = np.sqrt(3.0)


@pytest.fixture(scope="module")
def reference_case(ur5):
    """UR5, q0 = π/2·1, PoseTask with points 0.1 m along tool0's axes, world-aligned target +(0.5, 0, 0.5) m, kp = 3."""
    q0 = np.full(6, np.pi / 2)
    origin = placement(ur5, q0, "tool0").translation
    target = pin.SE3(np.eye(3), origin + np.array([0.5, 0.0, 0.5]))
    task = ts.PoseTask(ur5, "tool0", target, length=0.1, kp=3.0, kd=2.0 * np.sqrt(3.0), weight=1.0, name="pose")
    reference = task.reference[0].copy()
    traj = ts.simulate(ts.SoftController(ur5, [task]), q0, dt=DT, duration=6.0)
    return reference, traj


def test_reference_case_first_point_reference_matches_design(reference_case):
    """The first point's reference is d_1 = (0.49085, −0.2976, 0.246459) m (docs/design.md#design-thesis-case)."""
    reference, _ = reference_case
    np.testing.assert_allclose(reference[0], [0.49085, -0.2976, 0.246459], atol=1e-5)


def test_reference_case_has_no_solver_failures(reference_case):
    """Every one of the 600 QPs of the reference case is solved to optimality."""
    _, traj = reference_case
    assert traj.solver_failures == 0


def test_reference_case_points_follow_critically_damped_law(reference_case):
    """Each point's error norm follows e0 (1 + ωt) exp(−ωt), ω = √3, within 3% of e0."""
    _, traj = reference_case
    norms = np.linalg.norm(traj.point_errors("pose"), axis=2)  # (T, 3)
    e0 = norms[0]
    law = e0[None, :] * ((1.0 + OMEGA * traj.t) * np.exp(-OMEGA * traj.t))[:, None]
    assert np.all(e0 > 0.5)
    assert np.all(np.abs(norms - law).max(axis=0) < 0.03 * e0)


def test_reference_case_settles_between_3_and_4_seconds(reference_case):
    """The 2% settling time of every point lies in [3, 4] s (thesis: completed around 4 s)."""
    _, traj = reference_case
    norms = np.linalg.norm(traj.point_errors("pose"), axis=2)
    for i in range(3):
        outside = np.nonzero(norms[:, i] > 0.02 * norms[0, i])[0]
        settle = traj.t[outside[-1]] + traj.dt
        assert 3.0 <= settle <= 4.0


def test_reference_case_does_not_overshoot(reference_case):
    """No error component that starts away from zero crosses zero by more than 1 mm.

    (Components that start at zero have no direction to overshoot in; they are
    bounded by the law test above.)
    """
    _, traj = reference_case
    err = traj.point_errors("pose")  # (T, 3, 3)
    sign = np.sign(err[0])
    moving = np.abs(err[0]) > 1e-3
    assert moving.sum() >= 6
    beyond = -(err * sign[None])  # > 0 once a component is past zero
    assert beyond[:, moving].max() < 1e-3


# --------------------------------------------------------------------------- SE(3)
def test_se3_error_and_rhs_vanish_at_reference(robot):
    """At rest on the reference pose, the SE(3) term has zero error and asks for zero acceleration (b = 0)."""
    frame, q = robot.end_frame, START[robot.name]
    task = ts.SE3Task(robot, frame, placement(robot, q, frame), kp=KP)
    robot.update(q, np.zeros(robot.nv))
    term = task.compute(robot.kinematics)
    np.testing.assert_allclose(term.error, 0.0, atol=1e-10)
    np.testing.assert_allclose(term.b, 0.0, atol=1e-10)


def test_se3_rhs_is_nonzero_off_reference(robot):
    """Off the reference the SE(3) term does ask for an acceleration (the zero above is not trivial)."""
    frame, q = robot.end_frame, START[robot.name]
    target = placement(robot, q, frame) * pin.SE3(pin.exp3(np.array([0.0, 0.1, 0.0])), np.array([0.05, 0.0, 0.0]))
    task = ts.SE3Task(robot, frame, target, kp=KP)
    robot.update(q, np.zeros(robot.nv))
    term = task.compute(robot.kinematics)
    assert np.linalg.norm(term.error) > 0.05
    assert np.linalg.norm(term.b) > 0.5


def test_se3_error_decays_monotonically_from_offset_start(robot):
    """From an offset start with a static reference, the SE(3) error norm never increases and ends below 1% of its start."""
    frame, q0 = robot.end_frame, START[robot.name]
    goal = placement(robot, q0 + TARGET_OFFSET[robot.name], frame)
    task = ts.SE3Task(robot, frame, goal, kp=KP, name="se3")
    traj = run(robot, [task, joint_damping(robot)], duration=3.0)
    norms = np.linalg.norm(traj.tasks["se3"].error, axis=1)
    assert traj.solver_failures == 0
    assert np.all(np.diff(norms) <= 1e-12)
    assert norms[-1] < 1e-2 * norms[0]


def _constant_twist_run(robot, with_feedforward: bool):
    """SE(3) task tracking D(t) = exp(t ξ) D0, ξ a constant spatial twist; returns the trajectory."""
    frame, q0 = robot.end_frame, START[robot.name]
    start = placement(robot, q0, frame)
    xi = ts.spatial_twist(start.translation, [0.05, -0.03, 0.04], [0.1, -0.15, 0.08])
    D0 = start * pin.SE3(pin.exp3(np.array([0.05, 0.02, -0.03])), np.array([0.02, -0.02, 0.03]))
    task = ts.SE3Task(robot, frame, D0, kp=KP, name="se3")

    def before_step(t, q, v):
        reference = pin.exp6(pin.Motion(t * xi)) * D0
        task.set_target(reference, twist=xi if with_feedforward else None)

    return run(robot, [task, joint_damping(robot)], duration=3.0, before_step=before_step)


def test_se3_tracks_reference_moving_with_constant_twist(robot):
    """With the reference twist fed forward, a pose moving at a constant spatial twist is tracked to < 1e-3 (m, rad) after 3 s."""
    traj = _constant_twist_run(robot, with_feedforward=True)
    err = traj.tasks["se3"].error
    assert traj.solver_failures == 0
    assert np.linalg.norm(err[0]) > 0.05
    assert np.linalg.norm(err[-1]) < 1e-3


def test_se3_without_twist_feedforward_lags_moving_reference(robot):
    """Given only the moving pose (no twist), the same task lags by more than 1 cm: the tracking above relies on v_D."""
    traj = _constant_twist_run(robot, with_feedforward=False)
    assert traj.solver_failures == 0
    assert np.linalg.norm(traj.tasks["se3"].error[-1]) > 1e-2


def world_twist(robot, q, v, frame) -> tuple[pin.SE3, np.ndarray]:
    """(ᴬH_F, spatial twist of F) at (q, v) from a fresh Pinocchio data."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q, v)
    fid = robot.frame_id(frame)
    return pin.updateFramePlacement(robot.model, data, fid), pin.getFrameVelocity(robot.model, data, fid, pin.WORLD).vector


def test_se3_body_velocity_error_decays_exponentially_under_pure_damping(robot):
    """kp = 0: the velocity error in B's frame, X_B⁻¹ (v_D − v_B), obeys ė = −k_d e exactly (the −v_B × v_D term of 3.1 cancels the frame's motion).

    Start moving (v0 ≠ 0, so v_B is not parallel to v_D) behind a reference
    with constant spatial twist; the body-frame error keeps its direction and
    shrinks as exp(−k_d t), to 2% of its size (discretization).
    """
    frame, q0 = robot.end_frame, START[robot.name]
    start = placement(robot, q0, frame)
    xi = ts.spatial_twist(start.translation, [0.05, -0.03, 0.04], [0.6, -0.5, 0.4])
    kd = 2.0
    task = ts.SE3Task(robot, frame, start, kp=0.0, kd=kd, name="se3")

    def before_step(t, q, v):
        task.set_target(pin.exp6(pin.Motion(t * xi)) * start, twist=xi)

    v0 = np.linspace(0.6, -0.6, robot.nv)
    traj = ts.simulate(ts.SoftController(robot, [task]), q0, v0, dt=DT, duration=1.5, before_step=before_step)
    errors = []
    for q, v in zip(traj.q, traj.v):
        B, v_B = world_twist(robot, q, v, frame)
        errors.append(B.toActionMatrixInverse() @ (xi - v_B))
    errors = np.array(errors)
    law = errors[0][None, :] * np.exp(-kd * traj.t)[:, None]
    assert traj.solver_failures == 0
    assert np.linalg.norm(errors[0]) > 0.5
    assert np.abs(errors - law).max() < 0.02 * np.abs(errors[0]).max()


def test_task_point_velocity_error_decays_exponentially_under_pure_damping(robot):
    """kp = 0: a point off the frame origin, starting with the arm in motion, has ṗ − ḋ = e0 exp(−k_d t) (the drift a_i, centripetal term included, is exact).

    The reference moves at constant velocity; the point's velocity is measured
    independently as ȯ_F + ω × R_F r.
    """
    frame, q0 = robot.end_frame, START[robot.name]
    r = np.array([0.1, 0.05, 0.15])
    velocity = np.array([0.05, -0.03, 0.04])
    p0 = placement(robot, q0, frame).act(r)
    kd = 2.0
    task = ts.PositionTask(robot, frame, p0, point=r, kp=0.0, kd=kd, name="point")

    def before_step(t, q, v):
        task.set_target(p0 + t * velocity, velocity)

    v0 = np.linspace(0.8, -0.8, robot.nv)
    traj = ts.simulate(ts.SoftController(robot, [task]), q0, v0, dt=DT, duration=1.5, before_step=before_step)
    errors = []
    for q, v in zip(traj.q, traj.v):
        data = robot.model.createData()
        pin.forwardKinematics(robot.model, data, q, v)
        fid = robot.frame_id(frame)
        R = pin.updateFramePlacement(robot.model, data, fid).rotation
        twist = pin.getFrameVelocity(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED).vector
        errors.append(twist[:3] + np.cross(twist[3:], R @ r) - velocity)
    errors = np.array(errors)
    law = errors[0][None, :] * np.exp(-kd * traj.t)[:, None]
    assert traj.solver_failures == 0
    assert np.linalg.norm(errors[0]) > 0.2
    assert np.abs(errors - law).max() < 0.02 * np.abs(errors[0]).max()


# --------------------------------------------------------------------------- time-varying task-point reference
def _circle_tracking_error(robot, with_feedforward: bool) -> float:
    """Max position error (m) over the last second of following a 5 cm circle at 1.5 rad/s for 4 s."""
    frame, q0 = robot.end_frame, START[robot.name]
    radius, rate = 0.05, 1.5
    centre = placement(robot, q0, frame).translation - np.array([radius, 0.0, 0.0])
    task = ts.PositionTask(robot, frame, centre, kp=KP, name="circle")

    def before_step(t, q, v):
        c, s = np.cos(rate * t), np.sin(rate * t)
        position = centre + radius * np.array([c, s, 0.0])
        if with_feedforward:
            velocity = radius * rate * np.array([-s, c, 0.0])
            acceleration = -radius * rate**2 * np.array([c, s, 0.0])
            task.set_target(position, velocity, acceleration)
        else:
            task.set_target(position)

    traj = run(robot, [task, joint_damping(robot)], duration=4.0, before_step=before_step)
    assert traj.solver_failures == 0
    steady = traj.t >= 3.0
    return float(np.linalg.norm(traj.tasks["circle"].error[steady], axis=1).max())


def test_position_feedforward_reduces_circle_tracking_error(robot):
    """Following a circle, giving the reference velocity and acceleration cuts the steady-state error by more than 10x."""
    with_ff = _circle_tracking_error(robot, with_feedforward=True)
    without_ff = _circle_tracking_error(robot, with_feedforward=False)
    assert without_ff > 1e-2  # PD alone lags a moving target
    assert with_ff < 0.1 * without_ff
