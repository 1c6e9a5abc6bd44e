"""The kinematic simulation: semi-implicit Euler on the joints, and frame poses along a logged trajectory."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import taskstack as ts


def test_integrate_is_semi_implicit_euler(robot, rng):
    """v⁺ = v + δt q̈ and q⁺ = q ⊕ δt v⁺ (the new velocity moves the position), docs/design.md#design-conventions."""
    q = robot.random_configuration(rng, margin=0.1)
    v = rng.uniform(-1.0, 1.0, robot.nv)
    qdd = rng.uniform(-5.0, 5.0, robot.nv)
    dt = 0.01
    q_next, v_next = ts.integrate(robot.model, q, v, qdd, dt)
    np.testing.assert_allclose(v_next, v + dt * qdd, atol=1e-15)
    np.testing.assert_allclose(pin.difference(robot.model, q, q_next), dt * v_next, atol=1e-12)
    explicit = pin.integrate(robot.model, q, dt * v)
    assert np.abs(pin.difference(robot.model, explicit, q_next)).max() > 1e-6, "must differ from explicit Euler"


def test_frame_poses_along_a_trajectory_match_the_step_kinematics(robot, rng):
    """ts.frame_poses gives, for every logged q, the frame placement the per-step kinematics computes."""
    Q = np.array([robot.random_configuration(rng, margin=0.1) for _ in range(5)])
    origins, rotations = ts.frame_poses(robot, robot.end_frame, Q)
    assert origins.shape == (5, 3) and rotations.shape == (5, 3, 3)
    for q, o, R in zip(Q, origins, rotations):
        fs = robot.update(q).frame(robot.frame_id(robot.end_frame))
        np.testing.assert_allclose(o, fs.position, atol=1e-12)
        np.testing.assert_allclose(R, fs.rotation, atol=1e-12)


def test_simulate_logs_one_row_per_step_and_the_final_state(ur5):
    """T = duration/dt rows, the state before each step, and q_final/v_final after the last one."""
    q0 = np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])
    task = ts.PostureTask(ur5, q0 + 0.2, kp=4.0, name="posture")
    traj = ts.simulate(ts.SoftController(ur5, [task]), q0, dt=0.01, duration=0.5)
    assert traj.q.shape == (50, 6) and traj.t[-1] == 0.49
    np.testing.assert_allclose(traj.q[0], q0)
    q_last, v_last = ts.integrate(ur5.model, traj.q[-1], traj.v[-1], traj.qdd[-1], 0.01)
    np.testing.assert_allclose(traj.q_final, q_last, atol=1e-14)
    np.testing.assert_allclose(traj.v_final, v_last, atol=1e-14)
    # The logged error is the task's q ⊖ q_ref at each row's state.
    np.testing.assert_allclose(traj.tasks["posture"].error[10], pin.difference(ur5.model, q0 + 0.2, traj.q[10]), atol=1e-12)
