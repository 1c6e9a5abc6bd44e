"""Gaze task (docs/design.md#design-gaze): the optical axis points at the target; position and roll about the axis stay free."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

START = {
    "panda": np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8]),
    "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
}
GAZE_POINT = {"panda": np.array([0.6, -0.3, 0.0]), "ur5": np.array([0.5, 0.4, 0.0])}
REACH_FRAME = {"panda": "panda_hand_tcp", "ur5": "tool0"}


def _camera_axis_and_roll_reference(task: ts.GazeTask, kin) -> tuple[np.ndarray, np.ndarray]:
    """World optical axis and the camera's x axis (which rotation about the optical axis moves)."""
    fs = kin.frame(task.frame_id)
    R_C = fs.rotation.dot(task.camera.placement.rotation)
    return R_C[:, 2], R_C[:, 0]


def test_gaze_and_reach_converge_together(robot):
    """With a position task on level 1 and gaze on level 2, the gaze angle ends below 1° and the reach error below 1 mm."""
    q0 = START[robot.name]
    kin = robot.update(q0)
    start = kin.frame(robot.frame_id(REACH_FRAME[robot.name])).position.copy()
    reach = ts.PositionTask(robot, REACH_FRAME[robot.name], start + np.array([0.1, 0.1, -0.1]), kp=10.0, name="reach")
    gaze = ts.GazeTask(robot, GAZE_POINT[robot.name], kp=10.0, name="gaze")
    initial_angle = gaze.gaze_angle(kin)
    stack = ts.TaskStack(robot, [reach, gaze, ts.PostureTask(robot, q0, kp=1.0, name="posture")],
                         hard=[ts.JointBounds(robot, 0.01)])
    traj = ts.simulate(stack, q0, duration=4.0)
    kin = robot.update(traj.q_final)
    assert initial_angle > np.radians(5.0), "the start must not already look at the target"
    assert gaze.gaze_angle(kin) < np.radians(1.0)
    assert np.linalg.norm(traj.tasks["reach"].error[-1]) < 1e-3
    assert traj.solver_failures == 0


def test_gaze_rows_ignore_rotation_about_the_optical_axis_and_camera_translation(panda, rng):
    """A q̈ that only spins the camera about its optical axis, or only translates it, leaves the gaze residual unchanged."""
    q = START["panda"]
    kin = panda.update(q, np.zeros(panda.nv))
    gaze = ts.GazeTask(panda, GAZE_POINT["panda"], kp=10.0)
    term = gaze.compute(kin)
    fs = kin.frame(gaze.frame_id)
    J_world = pin.getFrameJacobian(panda.model, panda.kinematics.data, gaze.frame_id,
                                   pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    axis, _ = _camera_axis_and_roll_reference(gaze, kin)
    spin = np.linalg.pinv(J_world).dot(np.concatenate([np.zeros(3), axis]))      # pure rotation about the axis
    shift = np.linalg.pinv(J_world).dot(np.concatenate([rng.normal(size=3), np.zeros(3)]))  # pure translation
    for qdd in (spin, shift):
        achieved = J_world.dot(qdd)
        assert np.linalg.norm(achieved) > 1e-3, "the test motion must move the frame"
        assert np.linalg.norm(term.A.dot(qdd)) < 1e-9 * np.linalg.norm(qdd) + 1e-12
    tilt = np.linalg.pinv(J_world).dot(np.concatenate([np.zeros(3), np.cross(axis, fs.rotation[:, 0]) + 0.3]))
    assert np.linalg.norm(term.A.dot(tilt)) > 1e-3, "a tilt of the axis must be seen"


def test_gaze_leaves_the_roll_about_the_optical_axis_to_lower_levels(panda):
    """Gaze on level 1 (camera position held) and a level-2 orientation asking for a 40° roll about the
    line of sight: both end achieved, so the gaze task does not constrain the rotation about its axis."""
    q0 = START["panda"]
    kin = panda.update(q0)
    gaze = ts.GazeTask(panda, GAZE_POINT["panda"], kp=10.0, name="gaze")
    cam_origin, _, _ = gaze.camera_pose(kin)
    hold = ts.PositionTask(panda, gaze.frame, cam_origin, point=gaze.camera.placement.translation, kp=10.0, name="hold")
    u, _ = gaze.line_of_sight(kin)
    # Camera orientation whose z is the line of sight and whose x is the current x, projected, then rolled by 40°.
    _, x_now = _camera_axis_and_roll_reference(gaze, kin)
    x_axis = x_now - u * u.dot(x_now)
    x_axis /= np.linalg.norm(x_axis)
    R_cam = np.column_stack([x_axis, np.cross(u, x_axis), u]).dot(pin.rpy.rpyToMatrix(0.0, 0.0, np.radians(40.0)))
    R_frame = R_cam.dot(gaze.camera.placement.rotation.T)  # the orientation target is for the parent frame
    roll = ts.OrientationTask(panda, gaze.frame, R_frame, kp=10.0, name="roll")
    stack = ts.TaskStack(panda, [[hold, gaze], [roll], [ts.PostureTask(panda, q0, kp=1.0, name="posture")]],
                         hard=[ts.JointBounds(panda, 0.01)])
    traj = ts.simulate(stack, q0, duration=4.0)
    kin = panda.update(traj.q_final)
    assert gaze.gaze_angle(kin) < np.radians(0.5)
    assert np.linalg.norm(traj.tasks["roll"].error[0]) > 0.05, "the roll target must start away"
    assert np.linalg.norm(traj.tasks["roll"].error[-1]) < 1e-3
    assert traj.solver_failures == 0


def test_gaze_follows_a_moving_target(panda):
    """A target moving at 0.2 m/s is tracked within 1° after the transient (velocity feed-forward)."""
    q0 = START["panda"]
    gaze = ts.GazeTask(panda, GAZE_POINT["panda"], kp=25.0, name="gaze")
    stack = ts.TaskStack(panda, [gaze, ts.PostureTask(panda, q0, kp=1.0, name="posture")], hard=[ts.JointBounds(panda, 0.01)])
    angles = []

    def move(t, q, v):
        y = -0.3 + 0.2 * np.sin(t)
        gaze.set_gaze_target([0.6, y, 0.0], [0.0, 0.2 * np.cos(t), 0.0])
        angles.append(gaze.gaze_angle(panda.update(q, v)))

    ts.simulate(stack, q0, duration=4.0, before_step=move)
    assert max(angles[200:]) < np.radians(1.0)


def test_gaze_rejects_bad_input(panda, ur5):
    """Non-finite targets and robots without a default camera raise clear errors."""
    with pytest.raises(ts.InvalidParameterError, match="gaze target"):
        ts.GazeTask(panda, [np.nan, 0.0, 0.0])
    gaze = ts.GazeTask(panda, [0.5, 0.0, 0.3])
    with pytest.raises(ts.InvalidParameterError, match="gaze target"):
        gaze.set_gaze_target([0.0, np.inf, 0.0])
    bare = next(name for name in ts.KNOWN_ROBOTS if name not in ts.DEFAULT_CAMERAS)  # a robot without a setup
    other = ts.load_robot(bare)
    with pytest.raises(ts.UnknownRobotError, match="panda"):
        ts.GazeTask(other, [0.5, 0.0, 0.3])
    frame = ts.KNOWN_ROBOTS[bare].end_frame
    cam = ts.CameraMount(frame, pin.SE3.Identity())
    assert ts.GazeTask(other, [0.5, 0.0, 0.3], camera=cam).frame == frame


def test_gaze_term_equals_a_direction_task_aimed_along_the_line_of_sight(robot, rng):
    """The gaze term is the direction task (eq. 3.2 on [0, L u]) re-aimed each step at u = line of sight, with the
    direction's angular velocity ω = u × u̇ from the camera's and the target's motion (independent recomputation)."""
    q0 = START[robot.name]
    for _ in range(5):
        q = q0 + rng.uniform(-0.3, 0.3, robot.nq)
        v = rng.uniform(-1.0, 1.0, robot.nv)
        kin = robot.update(q, v)
        target_velocity = rng.uniform(-0.2, 0.2, 3)
        gaze = ts.GazeTask(robot, GAZE_POINT[robot.name], kp=7.0, kd=3.0)
        gaze.set_gaze_target(GAZE_POINT[robot.name], target_velocity)
        term = gaze.compute(kin)
        origin, _, origin_velocity = gaze.camera_pose(kin)
        delta = GAZE_POINT[robot.name] - origin
        dist = np.linalg.norm(delta)
        u = delta / dist
        rel = target_velocity - origin_velocity
        u_dot = (rel - u * u.dot(rel)) / dist
        reference = ts.DirectionTask(robot, gaze.camera.frame, u, axis=gaze.axis, length=gaze.length, kp=7.0, kd=3.0)
        reference.set_target(u, angular_velocity=np.cross(u, u_dot))
        expected = reference.compute(kin)
        np.testing.assert_allclose(term.A, expected.A, atol=1e-12)
        np.testing.assert_allclose(term.b, expected.b, atol=1e-10)
        np.testing.assert_allclose(term.error, expected.error, atol=1e-12)
        np.testing.assert_allclose(term.error_rate, expected.error_rate, atol=1e-12)


def test_gaze_angle_to_another_point_leaves_the_target_alone(panda):
    """``gaze_angle(kin, point)`` measures the axis against any point (the env's inspection point while
    the camera aims at an offset one) and equals the angle after aiming at it; the target is not touched."""
    kin = panda.update(START["panda"])
    aimed = ts.GazeTask(panda, GAZE_POINT["panda"], name="gaze")
    aimed.set_gaze_target(GAZE_POINT["panda"], velocity=[0.0, 0.1, 0.0])
    other = np.asarray(GAZE_POINT["panda"]) + [0.2, -0.1, 0.0]
    angle = aimed.gaze_angle(kin, other)
    np.testing.assert_array_equal(aimed.target, GAZE_POINT["panda"])
    np.testing.assert_array_equal(aimed.target_velocity, [0.0, 0.1, 0.0])  # and its velocity
    assert angle == pytest.approx(ts.GazeTask(panda, other, name="g2").gaze_angle(kin), abs=1e-12)
    assert abs(angle - aimed.gaze_angle(kin)) > 1e-3
    with pytest.raises(ValueError, match="gaze point"):
        aimed.gaze_angle(kin, [np.nan, 0.0, 0.0])
