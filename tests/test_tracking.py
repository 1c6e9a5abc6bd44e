"""Computed-torque execution of the QP's q̈ in PyBullet (envs/tracking.py)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

pytest.importorskip("pybullet")
from taskstack.envs.tracking import ComputedTorque, run_in_pybullet  # noqa: E402
from taskstack.envs.world import PyBulletWorld  # noqa: E402

Q0 = {"panda": np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8]), "ur5": np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])}


def test_joint_tracking_error_stays_below_5_mrad_on_a_fast_posture_move(robot):
    """A posture step of 0.4 rad on every joint (k_p = 25, joint bounds hard): the measured joints stay within
    5 mrad of the integrated references, and the arm ends at the target (< 1 mrad).

    No floor: the UR5 would otherwise hit the ground on this move, which is contact, not tracking.
    """
    q0 = Q0[robot.name]
    target = q0 + 0.4
    stack = ts.TaskStack(robot, [ts.PostureTask(robot, target, kp=25.0)], hard=[ts.JointBounds(robot, 0.01)])
    world = PyBulletWorld(robot, floor=False)
    try:
        run = run_in_pybullet(stack, world, q0, duration=2.0, control_dt=0.01)
        q_final, _ = world.measured_state()
    finally:
        world.close()
    assert run.solver_failures == 0
    assert np.abs(run.qdd).max() > 1.0, "the move must be fast enough to test tracking"
    assert run.tracking_error.max() < 5e-3
    assert np.abs(q_final - target).max() < 1e-3


def test_without_the_inverse_dynamics_the_same_pd_tracks_worse(panda):
    """The RNEA feed-forward matters: PD alone (zero commanded q̈ in the torque law) lags by far more."""
    q0 = Q0["panda"]

    class PDOnly(ComputedTorque):
        def torque(self, q, v, q_ref, v_ref, qdd):
            return self.kp * (q_ref - q) + self.kd * (v_ref - v)

    errors = []
    for tracker in (ComputedTorque(panda), PDOnly(panda)):
        stack = ts.TaskStack(panda, [ts.PostureTask(panda, q0 + 0.4, kp=25.0)], hard=[ts.JointBounds(panda, 0.01)])
        world = PyBulletWorld(panda, floor=False)
        try:
            errors.append(run_in_pybullet(stack, world, q0, duration=1.0, tracker=tracker).tracking_error.max())
        finally:
            world.close()
    assert errors[1] > 5 * errors[0]


def test_control_period_must_be_a_multiple_of_the_physics_step(panda):
    world = PyBulletWorld(panda, time_step=1e-3)
    try:
        stack = ts.TaskStack(panda, [ts.PostureTask(panda, Q0["panda"])])
        with pytest.raises(ValueError, match="multiple"):
            run_in_pybullet(stack, world, Q0["panda"], duration=0.1, control_dt=0.0105)
    finally:
        world.close()


class _PushPast:
    """A controller that keeps accelerating joint 2 towards (and past) its upper limit, as a QP at a stop would,
    and holds the other joints where they started with a joint PD (k_p = 25 1/s², critically damped): the loop
    is closed by the controller, from the measured state."""

    def __init__(self, q_hold):
        self.q_hold = np.asarray(q_hold, dtype=float)

    def step(self, q, v):
        from taskstack.envs.tracking import JointTargetOutput

        qdd = 25.0 * (self.q_hold - q) - 10.0 * np.asarray(v)
        qdd[1] = 4.0
        return JointTargetOutput(qdd, ts.SolveStatus.OPTIMAL)


def test_references_do_not_wind_up_past_a_joint_stop(panda):
    """PyBullet stops the joint at its URDF limit: the references restart at the measured state every control
    step, so the tracking error stays at one period's travel (½ q̈ δt²) instead of growing step after step
    (and the PD does not push ever harder into the stop)."""
    from taskstack.envs.tracking import TrackedExecution

    world = PyBulletWorld(panda, floor=False)
    try:
        q0 = Q0["panda"].copy()
        q0[1] = panda.upper_position_limit[1] - 0.2
        execution = TrackedExecution(_PushPast(q0), world, control_dt=0.05)
        execution.reset(q0)
        errors = []
        for _ in range(40):  # 2 s: the push reaches the stop after about 0.3 s
            q, v = world.measured_state()
            errors.append(execution.tracking_error(q))
            execution.control_step(q, v)
        q, _ = world.measured_state()
    finally:
        world.close()
    assert q[1] == pytest.approx(panda.upper_position_limit[1], abs=0.02)
    one_period = 0.5 * 4.0 * 0.05 ** 2  # rad: how far the pushed reference runs past the stop in one period
    assert max(errors[-20:]) < one_period + 2e-3
    assert errors[-1] <= max(errors[-20:-10]) + 1e-4  # not growing


@pytest.mark.parametrize("name", ["panda", "kinova"])
def test_references_are_the_constant_acceleration_motion_of_the_physics_substeps(name, rng):
    """The references after k substeps equal k steps of PyBullet's semi-implicit Euler with constant q̈
    (``v += h q̈; θ += h v``) on the joint angles θ from the given state, iterated independently here; a continuous
    joint's reference is the (cos θ, sin θ) of that angle (the Kinova's joints 1, 4 and 6, angles beyond ±π)."""
    from taskstack.envs.tracking import TrackedExecution

    robot = ts.load_robot(name)
    world = PyBulletWorld(robot, floor=False, time_step=0.005)
    try:
        execution = TrackedExecution(_Constant(np.zeros(robot.nv)), world, control_dt=0.05)
        for _ in range(5):
            angles = rng.uniform(-3.0 * np.pi, 3.0 * np.pi, robot.nv)
            q, v, qdd = robot.configuration(angles), rng.uniform(-1, 1, robot.nv), rng.uniform(-10, 10, robot.nv)
            theta, vk = angles.copy(), v.copy()
            for k in range(execution.substeps + 1):
                q_ref, v_ref = execution.references(q, v, qdd, k)
                np.testing.assert_allclose(q_ref, robot.configuration(theta), atol=1e-12)
                np.testing.assert_allclose(v_ref, vk, atol=1e-12)
                vk = vk + world.time_step * qdd
                theta = theta + world.time_step * vk
            rows = execution.references(q, v, qdd, np.arange(execution.substeps + 1))  # the vectorized form
            for k in range(execution.substeps + 1):
                np.testing.assert_array_equal(rows[0][k], execution.references(q, v, qdd, k)[0])
                np.testing.assert_array_equal(rows[1][k], execution.references(q, v, qdd, k)[1])
    finally:
        world.close()


class _Constant:
    """A controller that asks for the same q̈ (rad/s²) at every state."""

    def __init__(self, qdd):
        self.qdd = np.asarray(qdd, dtype=float)

    def step(self, q, v):
        from taskstack.envs.tracking import JointTargetOutput

        return JointTargetOutput(self.qdd.copy(), ts.SolveStatus.OPTIMAL)


def test_a_control_period_of_constant_acceleration_ends_where_pin_integrate_says_on_the_kinova(rng):
    """From random moving states of the Kinova (continuous joints anywhere on their circle), one tracked control
    period of a constant q̈ (10 substeps of 5 ms) ends at ``pin.integrate(q, δt v + (n+1)/(2n) δt² q̈)`` and ``v + δt q̈``: the
    computed torque tracks the motion on the joints' circles. Measured: ≤ 1.6e-5 rad and 4.6e-4 rad/s for motions
    of 1–2e-2 rad (the bounds leave 4–6× margin); adding the displacement to the (cos, sin) coordinates
    instead would be off by the motion itself."""
    from taskstack.envs.tracking import TrackedExecution

    robot = ts.load_robot("kinova")
    model, dt = robot.model, 0.05
    world = PyBulletWorld(robot, floor=False, time_step=0.005)
    try:
        for _ in range(6):
            q = robot.random_configuration(rng, margin=0.2)  # 1-DoF joints in the middle 60 % of their range
            v = rng.uniform(-0.5, 0.5, robot.nv) * robot.velocity_limit
            qdd = rng.uniform(-5.0, 5.0, robot.nv)
            execution = TrackedExecution(_Constant(qdd), world, control_dt=dt)
            world.reset(q, v)
            execution.control_step(*world.measured_state())
            q_end, v_end = world.measured_state()
            n = execution.substeps
            expected = pin.integrate(model, q, dt * v + (n + 1) / (2 * n) * dt * dt * qdd)
            assert np.abs(pin.difference(model, expected, q_end)).max() < 1e-4
            assert np.abs(v_end - (v + dt * qdd)).max() < 2e-3
            assert execution.tracking_error(q_end) < 1e-4
    finally:
        world.close()


def test_references_restart_at_the_measured_state_after_a_disturbance(panda):
    """A disturbance (the state is moved by 0.1 rad and given 1 rad/s) does not leave the references behind: the
    next control period starts from the measured state, and the period ends where its q̈ should have taken the
    arm (tracking error well below the disturbance) — an exact model leaves almost nothing to correct."""
    from taskstack.envs.tracking import TrackedExecution

    stack = ts.TaskStack(panda, [ts.PostureTask(panda, Q0["panda"], kp=25.0)], hard=[ts.JointBounds(panda, 0.05)])
    world = PyBulletWorld(panda, floor=False, time_step=0.005)
    try:
        execution = TrackedExecution(stack, world, control_dt=0.05)
        execution.reset(Q0["panda"])
        for _ in range(3):
            execution.control_step(*world.measured_state())
        world.reset(Q0["panda"] + 0.1, np.ones(panda.nv))  # the push
        q, v = world.measured_state()
        out = execution.control_step(q, v)
        qm, vm = world.measured_state()
    finally:
        world.close()
    assert execution.tracking_error(qm) < 2e-3
    np.testing.assert_allclose(execution.v_ref, v + 0.05 * out.qdd, atol=1e-12)
    assert np.abs(vm - execution.v_ref).max() < 0.05


def test_joint_limits_bound_the_1dof_joints_and_leave_continuous_ones_free():
    """The Kinova's continuous joints have no position limits: their (cos, sin) coordinates get (−∞, ∞); its
    other joints keep the URDF's, and a state past one of them shows the excess (rad), whatever the continuous
    joints' angles."""
    from taskstack.envs.tracking import JointLimits

    robot = ts.load_robot("kinova")
    limits = JointLimits(robot)
    bounded = robot.bounded_coordinates()
    assert bounded.tolist() == [False, False, True, True, False, False, True, False, False]
    assert np.all(np.isneginf(limits.lower[~bounded])) and np.all(np.isposinf(limits.upper[~bounded]))
    np.testing.assert_array_equal(limits.lower[bounded], robot.lower_position_limit[bounded])
    np.testing.assert_array_equal(limits.upper[bounded], robot.upper_position_limit[bounded])
    angles = np.array([7.0, 3.0, 2.0, -9.0, 3.0, 4.0])
    assert limits.excess(robot.configuration(angles), np.zeros(6)) == (0.0, 0.0)
    angles[4] = robot.upper_position_limit[6] + 0.03  # joint 5 (q index 6) 30 mrad past its upper limit
    v = 0.5 * robot.velocity_limit
    excess = limits.excess(robot.configuration(angles), v)
    assert excess.position_excess_rad == pytest.approx(0.03, abs=1e-12) and excess.speed_ratio == pytest.approx(0.5)
