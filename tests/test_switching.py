"""Switching between phases of a task stack (docs/design.md#design-stack, "Switching"; thesis 1.2.3, 3.4.1).

A phase is a TaskStack; transitions fire on a task error below ε, a distance
crossing a threshold, elapsed time or an external command. Conditions are
evaluated on the measured state at the start of a step, so a transition acts
at the step its condition first holds. A transition may blend q̈ over τ.

Every expected switching step is computed here, offline, from the logged
trajectory (independent Pinocchio forward kinematics on the logged q), never
copied from a run.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

DT = 0.01
Q0 = np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])  # UR5, non-singular


def tool_position(robot, q) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.frame_id("tool0")].translation.copy()


def tool_placement(robot, q) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.frame_id("tool0")])


def posture(robot, name="posture"):
    return ts.PostureTask(robot, Q0, kp=1.0, name=name)


def first_step(mask: np.ndarray) -> int:
    """Index of the first True entry (asserting there is one)."""
    assert mask.any(), "the condition never holds in the run"
    return int(np.argmax(mask))


def assert_phase_log(traj, switch_step: int, before: str, after: str):
    phases = np.array(traj.extra["phase"])
    assert (phases[:switch_step] == before).all()
    assert (phases[switch_step:] == after).all()


# =========================================================================== error below ε
def test_reach_task_2_starts_at_the_first_step_task_1_error_is_below_epsilon(ur5):
    """Thesis 1.2.3 / docs/design.md#design-stack: "reach task 1 then task 2 once ‖e_1‖ < ε" — ErrorBelow fires on that very step.

    The expected step is the first logged state whose tool position is within
    ε of target 1 (independent forward kinematics); the event is logged with
    that step's time, the two phase names and a cause naming the task.
    """
    p0 = tool_position(ur5, Q0)
    task1 = ts.PositionTask(ur5, "tool0", p0 + np.array([0.1, 0.1, -0.1]), kp=10.0, name="reach1")
    task2 = ts.PositionTask(ur5, "tool0", p0 + np.array([-0.1, 0.15, 0.05]), kp=10.0, name="reach2")
    eps = 0.01
    ctrl = ts.SwitchingController(
        ur5,
        {"first": ts.TaskStack(ur5, [task1, posture(ur5)]), "second": ts.TaskStack(ur5, [task2, posture(ur5)])},
        [ts.Transition("first", "second", ts.ErrorBelow(task1, eps))],
        initial="first", dt=DT,
    )
    traj = ts.simulate(ctrl, Q0, dt=DT, duration=3.0)
    assert traj.solver_failures == 0
    error_1 = np.array([np.linalg.norm(tool_position(ur5, q) - task1.reference[0][0]) for q in traj.q])
    k = first_step(error_1 < eps)
    assert k > 0
    assert len(ctrl.events) == 1
    event = ctrl.events[0]
    assert event.time == pytest.approx(traj.t[k], abs=1e-12)
    assert (event.source, event.target) == ("first", "second")
    assert "reach1" in event.cause
    assert_phase_log(traj, k, "first", "second")
    # Task 2 is what the robot does afterwards: it ends at target 2.
    assert np.linalg.norm(tool_position(ur5, traj.q_final) - task2.reference[0][0]) < 0.02


def test_position_first_then_pose_switches_when_the_position_error_is_below_epsilon(ur5):
    """Thesis section 3.4.1: first the position (1 task point), then the pose (3 task points) once ‖e_pos‖ < ε.

    The switch happens at the first step the tool origin is within ε of the
    target position; the pose phase then also turns the tool to the target
    orientation, which the position phase left alone.
    """
    H0 = tool_placement(ur5, Q0)
    target = pin.SE3(H0.rotation @ pin.exp3(np.array([0.0, 0.4, 0.3])), H0.translation + np.array([0.05, 0.1, -0.1]))
    position = ts.PositionTask(ur5, "tool0", target.translation, kp=10.0, name="position")
    pose = ts.PoseTask(ur5, "tool0", target, kp=10.0, name="pose")
    eps = 0.005
    ctrl = ts.SwitchingController(
        ur5,
        {"position": ts.TaskStack(ur5, [position, posture(ur5)]), "pose": ts.TaskStack(ur5, [pose])},
        [ts.Transition("position", "pose", ts.ErrorBelow(position, eps))],
        initial="position", dt=DT,
    )
    traj = ts.simulate(ctrl, Q0, dt=DT, duration=4.0)
    assert traj.solver_failures == 0
    error = np.array([np.linalg.norm(tool_position(ur5, q) - target.translation) for q in traj.q])
    k = first_step(error < eps)
    assert [(e.source, e.target) for e in ctrl.events] == [("position", "pose")]
    assert ctrl.events[0].time == pytest.approx(traj.t[k], abs=1e-12)
    assert "position" in ctrl.events[0].cause
    assert_phase_log(traj, k, "position", "pose")
    rotation_error = lambda q: np.linalg.norm(pin.log3(tool_placement(ur5, q).rotation.T @ target.rotation))  # noqa: E731
    assert rotation_error(traj.q[k]) > 0.2  # the position phase had not turned the tool
    assert rotation_error(traj.q_final) < 0.01


# =========================================================================== distance with hysteresis
def test_avoidance_takes_full_priority_while_the_distance_is_below_the_threshold(ur5):
    """docs/design.md#design-stack: "collision avoidance takes full priority while a distance is below a threshold".

    Phase "reach" = [reach, posture]; phase "avoid" = [[half-space], reach,
    posture]. DistanceBelow(0.15 m) enters "avoid", DistanceAbove(0.25 m)
    leaves it (hysteresis). The reach target first lies under the plane, then
    (t = 3 s) moves above it. The expected switching steps follow from the
    logged distances with the same two thresholds; there are exactly two
    switches (no chattering), and while avoiding the distance stays above the
    half-space's safety distance.
    """
    p0 = tool_position(ur5, Q0)
    z0, d_s = p0[2] - 0.3, 0.05
    plane = ts.PointHalfSpace(ur5, "tool0", origin=[0.0, 0.0, z0], normal=[0.0, 0.0, 1.0], safety_distance=d_s,
                              kp=100.0, name="table")
    low = p0 + np.array([0.05, 0.05, -0.5])  # 20 cm under the plane
    high = p0 + np.array([0.0, -0.05, 0.05])
    reach = ts.PositionTask(ur5, "tool0", low, kp=4.0, name="reach")
    on, off = 0.15, 0.25
    ctrl = ts.SwitchingController(
        ur5,
        {"reach": ts.TaskStack(ur5, [reach, posture(ur5)]),
         "avoid": ts.TaskStack(ur5, [[plane], reach, posture(ur5)])},
        [ts.Transition("reach", "avoid", ts.DistanceBelow(plane, on)),
         ts.Transition("avoid", "reach", ts.DistanceAbove(plane, off))],
        initial="reach", dt=DT,
    )

    def move_target(t, q, v):
        if t >= 3.0 - 1e-9:
            reach.set_target(high)

    traj = ts.simulate(ctrl, Q0, dt=DT, duration=6.0, before_step=move_target)
    assert traj.solver_failures == 0
    distance = np.array([tool_position(ur5, q)[2] - z0 for q in traj.q])
    expected, phase = [], "reach"
    for k, d in enumerate(distance):
        if phase == "reach" and d < on:
            expected.append((traj.t[k], "reach", "avoid"))
            phase = "avoid"
        elif phase == "avoid" and d > off:
            expected.append((traj.t[k], "avoid", "reach"))
            phase = "reach"
    assert [(s, t) for _, s, t in expected] == [("reach", "avoid"), ("avoid", "reach")]
    assert [(e.source, e.target) for e in ctrl.events] == [(s, t) for _, s, t in expected]
    np.testing.assert_allclose([e.time for e in ctrl.events], [t for t, _, _ in expected], atol=1e-12)
    assert "table" in ctrl.events[0].cause and "table" in ctrl.events[1].cause
    phases = np.array(traj.extra["phase"])
    assert distance[phases == "avoid"].min() >= d_s - 2e-3
    assert distance.min() >= d_s - 2e-3  # the target under the plane was never reached


# =========================================================================== time and commands
def test_time_elapsed_fires_at_the_first_step_the_phase_has_lasted_long_enough(ur5):
    """docs/design.md#design-stack ("elapsed time"): TimeElapsed(s) fires at the first step with ≥ s in the current phase.

    Phases "a" (0.5 s) and "b" (0.3 s) alternate; the expected steps are
    computed with integer step counts from the phase start.
    """
    ctrl = ts.SwitchingController(
        ur5,
        {"a": ts.TaskStack(ur5, [posture(ur5)]), "b": ts.TaskStack(ur5, [posture(ur5)])},
        [ts.Transition("a", "b", ts.TimeElapsed(0.5)), ts.Transition("b", "a", ts.TimeElapsed(0.3))],
        initial="a", dt=DT,
    )
    traj = ts.simulate(ctrl, Q0, dt=DT, duration=2.0)
    duration_steps = {"a": 50, "b": 30}
    expected, phase, start = [], "a", 0
    for k in range(len(traj.t)):
        if k - start >= duration_steps[phase]:
            new = "b" if phase == "a" else "a"
            expected.append((k, phase, new))
            phase, start = new, k
    assert [(e.source, e.target) for e in ctrl.events] == [(s, t) for _, s, t in expected]
    np.testing.assert_allclose([e.time for e in ctrl.events], [traj.t[k] for k, _, _ in expected], atol=1e-12)
    assert [k for k, _, _ in expected][:3] == [50, 80, 130]
    assert "0.5" in ctrl.events[0].cause


def command_controller(ur5):
    return ts.SwitchingController(
        ur5,
        {"a": ts.TaskStack(ur5, [posture(ur5)]), "b": ts.TaskStack(ur5, [posture(ur5)]),
         "c": ts.TaskStack(ur5, [posture(ur5)])},
        [ts.Transition("a", "b", ts.Command("go")), ts.Transition("b", "c", ts.Command("next"))],
        initial="a", dt=DT,
    )


def test_command_fires_at_the_next_step_after_it_is_posted(ur5):
    """docs/design.md#design-stack ("an external command (the high-level policy)"): ``command(name)`` acts at the next step.

    Ten steps in phase "a", then ``command("go")``: the eleventh step is the
    first in "b", with the event at its time and the command as cause.
    """
    ctrl = command_controller(ur5)
    q, v = Q0.copy(), np.zeros(ur5.nv)
    for _ in range(10):
        out = ctrl.step(q, v)
        assert out.phase == "a" and not out.events
    ctrl.command("go")
    out = ctrl.step(q, v)
    assert out.phase == "b"
    assert len(out.events) == 1
    event = out.events[0]
    assert (event.source, event.target) == ("a", "b")
    assert event.time == pytest.approx(10 * DT, abs=1e-12)
    assert "go" in event.cause
    assert ctrl.events == [event]


def test_a_command_is_consumed_by_the_next_step_even_if_nothing_fires(ur5):
    """docs/design.md#design-stack: commands are events of one step; a command no transition of the current phase uses is dropped.

    "next" posted in phase "a" (which only reacts to "go") does not make the
    later phase "b" jump on to "c".
    """
    ctrl = command_controller(ur5)
    q, v = Q0.copy(), np.zeros(ur5.nv)
    ctrl.command("next")
    assert ctrl.step(q, v).phase == "a"
    ctrl.command("go")
    assert ctrl.step(q, v).phase == "b"
    for _ in range(3):
        assert ctrl.step(q, v).phase == "b"
    assert [(e.source, e.target) for e in ctrl.events] == [("a", "b")]


# =========================================================================== blending
SWITCH_TIME = 0.5
TAU = 0.2


def two_targets(ur5):
    p0 = tool_position(ur5, Q0)
    reach_a = ts.PositionTask(ur5, "tool0", p0 + np.array([0.15, 0.1, -0.1]), kp=10.0, name="reach_a")
    reach_b = ts.PositionTask(ur5, "tool0", p0 + np.array([-0.15, 0.1, 0.1]), kp=10.0, name="reach_b")
    return reach_a, reach_b


def run_switch(ur5, blend: float):
    """Phase "a" → "b" at t = 0.5 s (TimeElapsed), blended over ``blend`` s; also q̈ of each phase alone on the logged states."""
    reach_a, reach_b = two_targets(ur5)
    post = posture(ur5)
    ctrl = ts.SwitchingController(
        ur5,
        {"a": ts.TaskStack(ur5, [reach_a, post]), "b": ts.TaskStack(ur5, [reach_b, post])},
        [ts.Transition("a", "b", ts.TimeElapsed(SWITCH_TIME), blend=blend)],
        initial="a", dt=DT,
    )
    traj = ts.simulate(ctrl, Q0, dt=DT, duration=1.2)
    assert traj.solver_failures == 0
    # The phases' q̈ on the very same states, from separate stacks over the same tasks.
    alone_a = ts.TaskStack(ur5, [reach_a, post])
    alone_b = ts.TaskStack(ur5, [reach_b, post])
    f = np.array([alone_a.step(q, v).qdd for q, v in zip(traj.q, traj.v)])
    g = np.array([alone_b.step(q, v).qdd for q, v in zip(traj.q, traj.v)])
    k_switch = int(round(SWITCH_TIME / DT))
    assert ctrl.events[0].time == pytest.approx(traj.t[k_switch], abs=1e-12)
    return traj, f, g, k_switch


def test_blending_bounds_the_per_step_change_of_qdd_across_a_switch(ur5):
    """docs/design.md#design-stack ("a transition may blend over τ seconds so that q̈ does not jump").

    With q̈ = (1 − α) q̈_from + α q̈_to, α growing by δt/τ per step, the change
    of q̈ from one step to the next, from just before the switch to just after
    the blend, is at most ``(δt/τ)·max‖q̈_to − q̈_from‖`` plus the larger
    per-step variation of the two phases alone (both measured here on the
    logged states).
    """
    traj, f, g, k = run_switch(ur5, blend=TAU)
    window = range(k - 1, k + int(round(TAU / DT)) + 2)
    gap = max(np.linalg.norm(g[j] - f[j]) for j in window)
    assert gap > 1.0  # the phases really want different q̈
    for j in window:
        step_change = np.linalg.norm(traj.qdd[j + 1] - traj.qdd[j])
        own = max(np.linalg.norm(f[j + 1] - f[j]), np.linalg.norm(g[j + 1] - g[j]))
        assert step_change <= (DT / TAU) * gap + own + 1e-9, f"step {j}"


def test_blended_qdd_is_the_convex_combination_of_the_two_phases(ur5):
    """switching.py docstring / docs/design.md#design-stack: during the blend q̈ = (1 − α) q̈_from + α q̈_to with α = (t − t_s)/τ, then q̈_to."""
    traj, f, g, k = run_switch(ur5, blend=TAU)
    n_blend = int(round(TAU / DT))
    for j in range(k, k + n_blend):
        alpha = (traj.t[j] - traj.t[k]) / TAU
        np.testing.assert_allclose(traj.qdd[j], (1 - alpha) * f[j] + alpha * g[j], atol=1e-7)
    for j in range(k + n_blend, len(traj.t)):
        np.testing.assert_allclose(traj.qdd[j], g[j], atol=1e-7)
    np.testing.assert_allclose(traj.qdd[:k], f[:k], atol=1e-7)


def test_without_blending_qdd_jumps_by_the_full_difference_of_the_phases(ur5):
    """docs/design.md#design-stack: blending is what keeps q̈ continuous — switching at once jumps by ‖q̈_to − q̈_from‖.

    The jump at the switch without blending is several times the largest
    per-step change with blending over τ = 0.2 s.
    """
    traj_hard, f, g, k = run_switch(ur5, blend=0.0)
    jump = np.linalg.norm(traj_hard.qdd[k] - traj_hard.qdd[k - 1])
    own = max(np.linalg.norm(f[k] - f[k - 1]), np.linalg.norm(g[k] - g[k - 1]))
    assert jump >= np.linalg.norm(g[k] - f[k]) - own - 1e-9
    traj_blend, *_ = run_switch(ur5, blend=TAU)
    window = traj_blend.qdd[k - 1:k + int(round(TAU / DT)) + 2]
    blended_max = np.linalg.norm(np.diff(window, axis=0), axis=1).max()
    assert jump > 4.0 * blended_max


# =========================================================================== bad input
@pytest.mark.parametrize("where", ["target", "source"])
def test_unknown_phase_in_a_transition_is_rejected_listing_the_phases(ur5, where):
    """SwitchingController: a transition naming an unknown phase raises UnknownPhaseError listing the valid phases."""
    phases = {"reach": ts.TaskStack(ur5, [posture(ur5)]), "avoid": ts.TaskStack(ur5, [posture(ur5)])}
    tr = ts.Transition("reach", "hover", ts.TimeElapsed(1.0)) if where == "target" else \
        ts.Transition("hover", "reach", ts.TimeElapsed(1.0))
    with pytest.raises(ts.UnknownPhaseError) as info:
        ts.SwitchingController(ur5, phases, [tr], initial="reach", dt=DT)
    message = str(info.value)
    assert "hover" in message and "reach" in message and "avoid" in message


def test_unknown_initial_phase_is_rejected_listing_the_phases(ur5):
    """SwitchingController: an unknown ``initial`` raises UnknownPhaseError listing the valid phases."""
    phases = {"reach": ts.TaskStack(ur5, [posture(ur5)]), "avoid": ts.TaskStack(ur5, [posture(ur5)])}
    with pytest.raises(ts.UnknownPhaseError) as info:
        ts.SwitchingController(ur5, phases, [], initial="reachh", dt=DT)
    message = str(info.value)
    assert "reachh" in message and "reach" in message and "avoid" in message
