"""Task priorities and phase switching on the 7-DoF Panda (thesis Fig. 1.4 and section 3.4.1).

Two demonstrations from R.J.M. van der Struijk, *Reach Tasks in QP Robot
Control* (TU/e, 2019), modes of the design document's section 3:

1. **Conflicting point tasks (thesis Fig. 1.4).** Task A: a PositionTask on
   ``panda_hand_tcp``; task B: a PositionTask on ``panda_link5``, the wrist
   centre; both ``k_p = 10`` (1/s²), critically damped, plus a posture task
   (``k_p = 1``) at the lowest level and the joint bounds as hard constraints.
   The TCP is always ``rigid_distance`` ≈ 0.228 m from the wrist centre
   (joints 6 and 7 only rotate the hand about it), so targets taken from the
   forward kinematics of two different configurations are each reachable
   alone but not together: by the triangle inequality
   ``‖e_A‖ + ‖e_B‖ ≥ | ‖d_A − d_B‖ − 0.228 m |`` (the *conflict gap*,
   :attr:`ConflictSetup.gap`). Runs (:data:`MODES`):

   * ``strict_A_over_B``: strict hierarchy (1.9), levels [A], [B], [posture];
   * ``strict_B_over_A``: the priority swapped, [B], [A], [posture];
   * ``soft``: soft weighting (1.10) with level weights (1, 0.1, 1e-4);
   * ``soft_equal``: soft weighting with equal weights (1, 1, 1e-4).

   Expected: strict A over B achieves A (‖e_A‖ → 0) and leaves B the whole
   gap; swapping swaps them; soft weighting sits in between — at steady state
   the weighted accelerations balance, ``w_A ‖e_A‖ ≈ w_B ‖e_B‖``, so the weights
   (1, 0.1) leave A about 1/11 of the gap and equal weights split it in half.

   (Why not the elbow, ``panda_link4``: the elbow–TCP distance ranges over
   [0.17, 0.62] m, so an elbow/TCP conflict is resolved at an end of that
   range — a stretched or folded wrist, a kinematic singularity of the
   lower-priority task. There its acceleration-level solution grows like
   1/σ and chatters at the joint acceleration limits (thesis section 4.2.1),
   which hides the priority semantics this figure is meant to show. The wrist
   centre conflicts through a constant distance instead, with no singularity.)

2. **Position first, then pose (thesis section 3.4.1).** A
   :class:`~taskstack.switching.SwitchingController` with phases ``"position"``
   (strict stack [PositionTask], [posture]) and ``"pose"`` ([PoseTask with 3
   points 0.1 m along the TCP axes], [posture]) on ``panda_hand_tcp``, and the
   transition position → pose on ``ErrorBelow(position_task, 0.01 m)``,
   blended over 0.2 s. For comparison the same switch is also run without a
   blend, to show the jump in q̈ that blending removes.

"Final" values are those of the last logged control step (``t = duration − dt``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..analysis import error_norms, final_value, first_below, max_step_change, rotation_angle
from ..exceptions import InvalidParameterError
from ..inequalities import JointBounds
from ..robots import RobotModel, load_robot
from ..simulation import Trajectory, frame_poses, simulate
from ..stack import TaskStack
from ..switching import ErrorBelow, SwitchEvent, SwitchingController, Transition
from ..tasks import PoseTask, PositionTask, PostureTask

__all__ = [
    "BLEND", "FRAME_A", "FRAME_B", "FRAME_POSE", "KP", "MODES", "POINT_LENGTH", "POSE_KP", "POSE_OFFSET", "POSE_RPY",
    "POSTURE_KP", "Q0", "Q_TARGET_A", "Q_TARGET_B", "ROBOT", "SWITCH_EPSILON",
    "ConflictRun", "ConflictSetup", "PrioritiesResult", "SwitchRun",
    "conflict_setup", "pose_target", "run_all", "run_conflict", "run_position_then_pose", "summarize",
]

ROBOT = "panda"
#: Start configuration (rad): the Panda's usual "ready" pose, well inside the joint limits.
Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

# --- part 1: conflicting point tasks
FRAME_A = "panda_hand_tcp"
FRAME_B = "panda_link5"  # wrist centre: origin of joints 5 and 6
#: Configuration (rad) whose forward kinematics gives the target of A.
Q_TARGET_A = Q0 + np.array([0.3, 0.4, 0.0, 0.4, 0.0, 0.0, 0.0])
#: Configuration (rad) whose forward kinematics gives the target of B.
Q_TARGET_B = Q0 + np.array([-0.3, -0.2, 0.0, -0.3, 0.0, 0.0, 0.0])
KP = 10.0  # 1/s², both point tasks (k_d = 2√k_p)
POSTURE_KP = 1.0  # 1/s², lowest level (k_d = 2)
#: Runs of part 1: name -> (mode, level order, soft level weights).
MODES: dict[str, tuple[str, str, tuple[float, ...] | None]] = {
    "strict_A_over_B": ("strict", "AB", None),
    "strict_B_over_A": ("strict", "BA", None),
    "soft": ("soft", "AB", (1.0, 1e-1, 1e-4)),
    "soft_equal": ("soft", "AB", (1.0, 1.0, 1e-4)),
}

# --- part 2: position first, then pose
FRAME_POSE = "panda_hand_tcp"
#: Target origin = initial TCP origin + POSE_OFFSET (m, world frame).
POSE_OFFSET = np.array([0.1, 0.25, -0.1])
#: Target rotation = rpy(POSE_RPY) (rad, world axes) · initial TCP rotation.
POSE_RPY = np.array([0.5, -0.4, 0.7])
POSE_KP = 10.0  # 1/s², position and pose tasks
POINT_LENGTH = 0.1  # m, pose task points along the TCP axes
SWITCH_EPSILON = 0.01  # m, position error that triggers position -> pose
BLEND = 0.2  # s


# --------------------------------------------------------------------------- part 1
class ConflictSetup(NamedTuple):
    """Targets of the two conflicting point tasks and the distances that make them conflict.

    Attributes:
        target_a, target_b: Targets ``d_A``, ``d_B`` of A and B (m, world frame).
        target_distance: ``‖d_A − d_B‖`` (m).
        rigid_distance: ``‖p_A − p_B‖``, the same in every configuration (m).
    """

    target_a: np.ndarray
    target_b: np.ndarray
    target_distance: float
    rigid_distance: float

    @property
    def gap(self) -> float:
        """Lower bound of ``‖e_A‖ + ‖e_B‖`` in every configuration (m): ``|target_distance − rigid_distance|``."""
        return abs(self.target_distance - self.rigid_distance)


class ConflictRun(NamedTuple):
    """One simulated run of part 1.

    Attributes:
        name: Its key in :data:`MODES`.
        mode: ``"strict"`` or ``"soft"``.
        levels: Task names per level, highest first.
        level_weights: The soft level weights, None for strict.
        traj: The logged trajectory.
        error_a, error_b: ``‖e_A‖``, ``‖e_B‖`` per step (m).
    """

    name: str
    mode: str
    levels: list[str]
    level_weights: list[float] | None
    traj: Trajectory
    error_a: np.ndarray
    error_b: np.ndarray


def conflict_setup(robot: RobotModel) -> ConflictSetup:
    """Targets from the forward kinematics of :data:`Q_TARGET_A` (for A) and :data:`Q_TARGET_B` (for B).

    Args:
        robot: The Panda (:data:`ROBOT`).
    """
    fa, fb = robot.frame_id(FRAME_A), robot.frame_id(FRAME_B)
    target_a = robot.update(Q_TARGET_A).frame(fa).position.copy()
    target_b = robot.update(Q_TARGET_B).frame(fb).position.copy()
    kin = robot.update(Q0)
    rigid = float(np.linalg.norm(kin.frame(fa).position - kin.frame(fb).position))
    return ConflictSetup(target_a, target_b, float(np.linalg.norm(target_a - target_b)), rigid)


def run_conflict(robot: RobotModel, setup: ConflictSetup, name: str, duration: float, dt: float) -> ConflictRun:
    """Simulate one entry of :data:`MODES` from :data:`Q0` at rest (fresh tasks: runs share no state).

    Args:
        robot: The Panda.
        setup: From :func:`conflict_setup`.
        name: A key of :data:`MODES`.
        duration: Simulated time (s).
        dt: Control period (s).

    Raises:
        InvalidParameterError: an unknown ``name``, a bad ``duration`` or ``dt``.
    """
    if name not in MODES:
        raise InvalidParameterError(f"unknown run {name!r}; valid runs: {', '.join(MODES)}")
    mode, order, weights = MODES[name]
    tasks = {
        "A": PositionTask(robot, FRAME_A, setup.target_a, kp=KP, name="A"),
        "B": PositionTask(robot, FRAME_B, setup.target_b, kp=KP, name="B"),
    }
    posture = PostureTask(robot, Q0, kp=POSTURE_KP, name="posture")
    stack = TaskStack(robot, [[tasks[k]] for k in order] + [[posture]], hard=[JointBounds(robot, dt)],
                      mode=mode, level_weights=weights)
    traj = simulate(stack, Q0, dt=dt, duration=duration)
    return ConflictRun(name, mode, list(order) + ["posture"], None if weights is None else list(weights), traj,
                       error_norms(traj, "A"), error_norms(traj, "B"))


# --------------------------------------------------------------------------- part 2
class SwitchRun(NamedTuple):
    """The position-then-pose run (and its unblended twin) with errors from forward kinematics.

    Attributes:
        traj: Trajectory of the blended switch; ``traj.extra["phase"]`` is the phase per step.
        controller: Its :class:`~taskstack.switching.SwitchingController` (``events`` is the event log).
        position_task, pose_task: The tasks of the two phases.
        target: The target frame D (world frame), :func:`pose_target`.
        position_error: ``‖o_TCP − o_D‖`` at every step (m), from forward kinematics (also where inactive).
        pose_error: Norm of the pose task's 3-point error at every step (m), from forward kinematics.
        orientation_error: Angle of ``R_Dᵀ R_TCP`` at every step (rad).
        traj_no_blend, events_no_blend: The same switch with ``blend = 0``.
    """

    traj: Trajectory
    controller: SwitchingController
    position_task: PositionTask
    pose_task: PoseTask
    target: pin.SE3
    position_error: np.ndarray
    pose_error: np.ndarray
    orientation_error: np.ndarray
    traj_no_blend: Trajectory
    events_no_blend: list[SwitchEvent]


def _switching_controller(robot: RobotModel, target: pin.SE3, dt: float, blend: float):
    position = PositionTask(robot, FRAME_POSE, target.translation, kp=POSE_KP, name="position")
    pose = PoseTask(robot, FRAME_POSE, target, length=POINT_LENGTH, kp=POSE_KP, name="pose")
    posture = PostureTask(robot, Q0, kp=POSTURE_KP, name="posture")
    bounds = JointBounds(robot, dt)  # the same hard term in both phases: blends respect it too
    phases = {
        "position": TaskStack(robot, [[position], [posture]], hard=[bounds]),
        "pose": TaskStack(robot, [[pose], [posture]], hard=[bounds]),
    }
    transitions = [Transition("position", "pose", ErrorBelow(position, SWITCH_EPSILON), blend=blend)]
    return SwitchingController(robot, phases, transitions, initial="position", dt=dt), position, pose


def pose_target(robot: RobotModel) -> pin.SE3:
    """Target frame D (world frame): initial TCP origin + :data:`POSE_OFFSET`, rotated by :data:`POSE_RPY` (world axes)."""
    start = robot.update(Q0).frame(robot.frame_id(FRAME_POSE))
    return pin.SE3(pin.utils.rpyToMatrix(*POSE_RPY) @ start.rotation, start.position + POSE_OFFSET)


def run_position_then_pose(robot: RobotModel, duration: float, dt: float) -> SwitchRun:
    """Simulate the switch with the blend (:data:`BLEND`) and without it, from :data:`Q0` at rest.

    Args:
        robot: The Panda.
        duration: Simulated time of each run (s).
        dt: Control period (s).
    """
    target = pose_target(robot)
    ctrl, position, pose = _switching_controller(robot, target, dt, BLEND)
    traj = simulate(ctrl, Q0, dt=dt, duration=duration)
    ctrl0, _, _ = _switching_controller(robot, target, dt, 0.0)
    traj0 = simulate(ctrl0, Q0, dt=dt, duration=duration)

    origins, rotations = frame_poses(robot, robot.frame_id(FRAME_POSE), traj.q)
    points = np.einsum("tij,nj->tni", rotations, pose.points) + origins[:, None, :]  # (T, 3, 3) world points
    pose_err = np.linalg.norm((points - pose.reference[0][None]).reshape(len(traj.t), -1), axis=1)
    return SwitchRun(traj, ctrl, position, pose, target, np.linalg.norm(origins - target.translation, axis=1),
                     pose_err, rotation_angle(np.einsum("ji,tjk->tik", target.rotation, rotations)), traj0,
                     list(ctrl0.events))


# --------------------------------------------------------------------------- both parts
class PrioritiesResult(NamedTuple):
    """Every run of both parts (:func:`run_all`).

    Attributes:
        setup: The targets of part 1.
        conflict: The runs of part 1 by :data:`MODES` name.
        switching: The run of part 2.
        duration, dt: Simulated time of each run and control period (s).
    """

    setup: ConflictSetup
    conflict: dict[str, ConflictRun]
    switching: SwitchRun
    duration: float
    dt: float


def run_all(duration: float = 6.0, dt: float = 0.01) -> PrioritiesResult:
    """Every simulation of both parts, on a freshly loaded Panda.

    Args:
        duration: Simulated time of each run (s).
        dt: Control period (s).
    """
    robot = load_robot(ROBOT)
    setup = conflict_setup(robot)
    conflict = {name: run_conflict(robot, setup, name, duration, dt) for name in MODES}
    return PrioritiesResult(setup, conflict, run_position_then_pose(robot, duration, dt), duration, dt)


def _events(events) -> list[dict]:
    return [{"time_s": float(e.time), "from": e.source, "to": e.target, "cause": e.cause} for e in events]


def summarize(result: PrioritiesResult) -> dict:
    """The setup and metrics of both parts, as plain JSON-ready values (None where a metric is undefined).

    ``conflicting_points[mode].final_residual_m`` holds the final error norms
    of A and B (m). ``position_then_pose.final_error`` holds the final TCP
    position error and pose-task error norm (m, from forward kinematics: the
    position task is inactive at the end) and the orientation error (rad);
    ``first_time_position_error_below_epsilon_s`` the first logged step with
    ``‖e_position‖ < ε`` (:func:`~taskstack.analysis.first_below`) and
    ``max_qdd_step_change_rad_s2`` the largest per-step change of q̈ with and
    without the blend (:func:`~taskstack.analysis.max_step_change`).
    """
    setup, sw = result.setup, result.switching
    modes = {}
    for name, run in result.conflict.items():
        modes[name] = {
            "mode": run.mode,
            "levels": run.levels,
            "level_weights": run.level_weights,
            "final_residual_m": {"A": final_value(run.error_a), "B": final_value(run.error_b)},
            "solver_failures": int(run.traj.solver_failures),
            "max_abs_qdd_rad_s2": float(np.max(np.abs(run.traj.qdd))),
        }
    t = sw.traj.t
    return {
        "setup": {
            "robot": ROBOT,
            "dt_s": result.dt,
            "duration_s": result.duration,
            "q0_rad": Q0.tolist(),
            "conflicting_points": {
                "task_A": f"PositionTask on {FRAME_A}, kp = {KP:g} 1/s²",
                "task_B": f"PositionTask on {FRAME_B}, kp = {KP:g} 1/s²",
                "posture_kp": POSTURE_KP,
                "target_A_m": setup.target_a.tolist(),
                "target_B_m": setup.target_b.tolist(),
                "target_distance_m": setup.target_distance,
                "rigid_distance_m": setup.rigid_distance,
                "conflict_gap_m": setup.gap,
            },
            "position_then_pose": {
                "frame": FRAME_POSE,
                "target_position_m": sw.target.translation.tolist(),
                "kp": POSE_KP,
                "switch_epsilon_m": SWITCH_EPSILON,
                "blend_s": BLEND,
            },
        },
        "conflicting_points": modes,
        "position_then_pose": {
            "events": _events(sw.controller.events),
            "first_time_position_error_below_epsilon_s": first_below(t, error_norms(sw.traj, sw.position_task.name),
                                                                     SWITCH_EPSILON),
            "final_error": {
                "position_m": final_value(sw.position_error),
                "pose_m": final_value(sw.pose_error),
                "orientation_rad": final_value(sw.orientation_error),
            },
            "solver_failures": int(sw.traj.solver_failures),
            "max_abs_qdd_rad_s2": float(np.max(np.abs(sw.traj.qdd))),
            "max_qdd_step_change_rad_s2": {"blend": max_step_change(sw.traj.qdd),
                                           "no_blend": max_step_change(sw.traj_no_blend.qdd)},
        },
    }
