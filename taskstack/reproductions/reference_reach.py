"""The reference pose reach of thesis section 4.2.2 (the design document, section 5), and its SE(3) twin.

The reference case of R.J.M. van der Struijk, *Reach Tasks in QP Robot
Control* (TU/e, 2019), section 4.2.2:

- UR5 (example-robot-data ``ur5_robot.urdf``), frame ``tool0`` (B),
  ``q₀ = π/2·1`` (rad), ``v₀ = 0``;
- a pose task of three task points 0.1 m along tool0's x, y and z axes
  (thesis eq. 3.2), ``k_p = 3`` (1/s²), ``k_d = 2√3`` (1/s), ``W = I``;
- reference: the same three points on a world-aligned frame D whose origin is
  tool0's initial origin plus (0.5, 0, 0.5) m (world frame A), so
  ``d_1 = (0.49085, −0.2976, 0.246459)`` m;
- one soft-weighted QP (1.10) per step on ``q̈`` at 100 Hz, the joints
  integrated as double integrators (semi-implicit Euler).

The thesis reports a critically damped approach of every point, completed
around 4 s. For a scalar critically damped error ``e(t) = e₀ (1 + ωt) e^{−ωt}``
with ``ω = √k_p = √3`` the 2 % settling time is ≈ 3.37 s
(:func:`~taskstack.analysis.settle_time`).

For comparison the same reach is run with the SE(3) task of thesis eq. (3.1)
at the same gains; its error is ``[o_B − o_D; log3(R_Dᵀ R_B)]`` (m, rad). The
SE(3) law drives the pose along the geodesic of SE(3) in B's body frame (a
screw motion), so its end-effector origin need not follow a straight line,
whereas each task point is driven toward its target by a per-point linear law.

"Final" errors are those of the last logged control step (``t = duration − dt``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..analysis import overshoot, path_length_ratio, rotation_angle, settle_time
from ..controller import SoftController
from ..exceptions import InvalidParameterError
from ..robots import RobotModel, load_robot
from ..simulation import Trajectory, frame_poses, simulate
from ..tasks import PoseTask, SE3Task

__all__ = ["FRAME", "KD", "KP", "OFFSET", "POINT_LENGTH", "ROBOT", "ReachRun", "ReferenceReach", "point_positions",
           "run_reference", "summarize"]

ROBOT = "ur5"
FRAME = "tool0"
#: Target origin = tool0's initial origin + OFFSET (m, world frame).
OFFSET = np.array([0.5, 0.0, 0.5])
KP = 3.0  # 1/s²
KD = 2.0 * math.sqrt(KP)  # 1/s, critical damping
POINT_LENGTH = 0.1  # m, distance of the task points from tool0's origin


class ReachRun(NamedTuple):
    """One simulated reach.

    Attributes:
        traj: The logged :class:`~taskstack.simulation.Trajectory`.
        origin: tool0 origin ``o_B`` in the world frame at each step (m), shape (T, 3).
        position_error: ``o_B − o_D`` (m, world frame), shape (T, 3).
        rotation_error: Angle of ``R_Dᵀ R_B`` (rad), shape (T,).
    """

    traj: Trajectory
    origin: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


class ReferenceReach(NamedTuple):
    """Both runs of the reference case and the setup they share.

    Attributes:
        robot: The UR5 model.
        q0: Start configuration (rad).
        target: Target frame D in the world frame (world-aligned).
        pose_task: The task-points task (3.2) of the first run.
        se3_task: The SE(3) task (3.1) of the second run.
        task_points: The run with ``pose_task``.
        se3: The run with ``se3_task``.
    """

    robot: RobotModel
    q0: np.ndarray
    target: pin.SE3
    pose_task: PoseTask
    se3_task: SE3Task
    task_points: ReachRun
    se3: ReachRun


def run_reference(duration: float = 6.0, dt: float = 0.01, progress: bool = False) -> ReferenceReach:
    """Simulate the reference reach with task points (PoseTask) and with the SE(3) task.

    Args:
        duration: Simulated time of each run (s).
        dt: Control period (s); 0.01 is the reference's 100 Hz.
        progress: Show a tqdm progress bar per run.

    Raises:
        InvalidParameterError: a non-positive or non-finite ``duration`` or ``dt``.
    """
    robot = load_robot(ROBOT)
    fid = robot.frame_id(FRAME)
    q0 = np.full(robot.nq, np.pi / 2)
    start = robot.update(q0).frame(fid)
    target = pin.SE3(np.eye(3), start.position + OFFSET)

    pose_task = PoseTask(robot, FRAME, target, length=POINT_LENGTH, kp=KP, kd=KD, name="task_points")
    traj_tp = simulate(SoftController(robot, [pose_task]), q0, dt=dt, duration=duration, progress=progress)
    origin, rot = frame_poses(robot, fid, traj_tp.q)
    tp = ReachRun(traj_tp, origin, origin - target.translation, rotation_angle(target.rotation.T @ rot))

    se3_task = SE3Task(robot, FRAME, target, kp=KP, kd=KD, name="se3")
    traj_se3 = simulate(SoftController(robot, [se3_task]), q0, dt=dt, duration=duration, progress=progress)
    err = traj_se3.tasks[se3_task.name].error
    se3 = ReachRun(traj_se3, err[:, :3] + target.translation, err[:, :3], np.linalg.norm(err[:, 3:], axis=1))
    return ReferenceReach(robot, q0, target, pose_task, se3_task, tp, se3)


def point_positions(ref: ReferenceReach) -> np.ndarray:
    """World positions of the task points (m) at each step, shape (T, 3, 3): reference + logged error."""
    positions = ref.pose_task.reference[0]
    if positions is None:
        raise InvalidParameterError(f"task {ref.pose_task.name!r} has no reference positions: its target was never set")
    return positions[None] + ref.task_points.traj.point_errors(ref.pose_task.name)


def summarize(ref: ReferenceReach) -> dict:
    """The metrics of both runs, as plain JSON-ready values (None where a metric is undefined).

    ``task_points.points[i]``: initial and final error norm of point i (m), its
    2 % settling time (s, :func:`~taskstack.analysis.settle_time`) and the
    overshoot of each world component of its error (m,
    :func:`~taskstack.analysis.overshoot`); ``max_abs_qdd`` (rad/s²), the
    number of failed solves and the tool0 path length ratio
    (:func:`~taskstack.analysis.path_length_ratio`). ``se3``: initial and final
    position error norm (m) and rotation angle (rad), the combined 2 % settling
    time of both, the path length ratio, ``max_abs_qdd`` and failures.
    """
    tp, se3 = ref.task_points, ref.se3
    t = tp.traj.t
    errors = tp.traj.point_errors(ref.pose_task.name)  # (T, 3, 3)
    points = []
    for i in range(errors.shape[1]):
        e = errors[:, i, :]
        norm = np.linalg.norm(e, axis=1)
        points.append({
            "initial_error_m": float(norm[0]),
            "settle_time_2pct_s": settle_time(t, norm),
            "final_error_m": float(norm[-1]),
            "max_overshoot_m": {ax: overshoot(e[:, j]) for j, ax in enumerate("xyz")},
        })
    pos_norm = np.linalg.norm(se3.position_error, axis=1)
    return {
        "task_points": {
            "points": points,
            "max_abs_qdd": float(np.max(np.abs(tp.traj.qdd))),
            "solver_failures": int(tp.traj.solver_failures),
            "path_length_ratio": path_length_ratio(tp.origin),
        },
        "se3": {
            "initial_position_error_m": float(pos_norm[0]),
            "initial_rotation_error_rad": float(se3.rotation_error[0]),
            "settle_time_2pct_s": settle_time(se3.traj.t, np.column_stack([pos_norm, se3.rotation_error])),
            "final_position_error_m": float(pos_norm[-1]),
            "final_rotation_error_rad": float(se3.rotation_error[-1]),
            "path_length_ratio": path_length_ratio(se3.origin),
            "max_abs_qdd": float(np.max(np.abs(se3.traj.qdd))),
            "solver_failures": int(se3.traj.solver_failures),
        },
    }
