#!/usr/bin/env python
"""Task priorities and phase switching on the 7-DoF Panda (DESIGN.md section 3).

Two demonstrations from R.J.M. van der Struijk, *Reach Tasks in QP Robot
Control* (TU/e, 2019):

1. **Conflicting point tasks (thesis Fig. 1.4).** Task A: a PositionTask on
   ``panda_hand_tcp``; task B: a PositionTask on ``panda_link5``, the wrist
   centre; both ``k_p = 10`` (1/s²), critically damped, plus a posture task
   (``k_p = 1``) at the lowest level and the joint bounds as hard constraints.
   The TCP is always :data:`RIGID_DISTANCE` ≈ 0.228 m from the wrist centre
   (joints 6 and 7 only rotate the hand about it), so targets taken from the
   forward kinematics of two different configurations are each reachable
   alone but not together: by the triangle inequality
   ``‖e_A‖ + ‖e_B‖ ≥ | ‖d_A − d_B‖ − 0.228 m |`` (the *conflict gap*). Runs:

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
   :class:`~taskstack.SwitchingController` with phases ``"position"`` (strict
   stack [PositionTask], [posture]) and ``"pose"`` ([PoseTask with 3 points
   0.1 m along the TCP axes], [posture]) on ``panda_hand_tcp``, and the
   transition position → pose on ``ErrorBelow(position_task, 0.01 m)``,
   blended over 0.2 s. For comparison the same switch is also run without a
   blend, to show the jump in q̈ that blending removes.

Outputs, in ``--out DIR``:

- ``fig_1_4_errors.png``: ‖e_A‖ and ‖e_B‖ vs time, a line per mode, with the
  conflict gap marked (linear scale on top, log scale below);
- ``position_then_pose.png``: position and pose error norms and the
  orientation error vs time, with the phases shaded, the switch marked, and
  ‖q̈‖ with and without the blend;
- ``summary.json``: final residuals per mode, the switch events and the final
  errors (see :func:`summarize`).

"Final" values are those of the last logged control step (``t = duration − dt``).

Usage::

    python scripts/demo_priorities.py --out /tmp/prio [--duration 6.0] [--dt 0.01] [--no-plots]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

import taskstack as ts
from _common import json_safe

ROBOT = "panda"
#: Start configuration (rad): the Panda's usual "ready" pose, well inside the joint limits.
Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

# --- part 1: conflicting point tasks
FRAME_A = "panda_hand_tcp"
FRAME_B = "panda_link5"  # wrist centre: origin of joints 5 and 6
#: Configurations (rad) whose forward kinematics give the targets of A and B.
Q_TARGET_A = Q0 + np.array([0.3, 0.4, 0.0, 0.4, 0.0, 0.0, 0.0])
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
MODE_LABELS = {
    "strict_A_over_B": "strict, A > B > posture",
    "strict_B_over_A": "strict, B > A > posture",
    "soft": "soft, w = (1, 0.1, 1e-4)",
    "soft_equal": "soft, w = (1, 1, 1e-4)",
}

# --- part 2: position first, then pose
FRAME_POSE = "panda_hand_tcp"
POSE_OFFSET = np.array([0.1, 0.25, -0.1])  # target origin = initial TCP origin + offset (m)
POSE_RPY = np.array([0.5, -0.4, 0.7])  # target rotation = rpy (rad, world axes) · initial rotation
POSE_KP = 10.0  # 1/s², position and pose tasks
POINT_LENGTH = 0.1  # m, pose task points along the TCP axes
SWITCH_EPSILON = 0.01  # m, position error that triggers position -> pose
BLEND = 0.2  # s


# --------------------------------------------------------------------------- metrics
def error_norms(traj: ts.Trajectory, task: str) -> np.ndarray:
    """2-norm of a task's logged error per step (task units, m for point tasks); NaN where inactive."""
    return np.linalg.norm(traj.tasks[task].error, axis=1)


def final_value(signal) -> float:
    """Last sample of a signal (NaN if it is NaN there, i.e. the task was inactive at the end)."""
    return float(np.asarray(signal, dtype=float)[-1])


def first_below(t, signal, threshold: float) -> float:
    """First sample time at which ``signal < threshold`` (NaN samples never count); NaN if never."""
    idx = np.flatnonzero(np.asarray(signal, dtype=float) < threshold)
    return float(np.asarray(t)[idx[0]]) if idx.size else math.nan


def max_step_change(qdd) -> float:
    """Largest ‖q̈_{k+1} − q̈_k‖ between consecutive steps (rad/s²)."""
    qdd = np.asarray(qdd, dtype=float)
    return float(np.max(np.linalg.norm(np.diff(qdd, axis=0), axis=1))) if len(qdd) > 1 else 0.0


def rotation_angle(R) -> np.ndarray:
    """Angle (rad) of rotation matrices, shape (..., 3, 3) → (...); ``‖log3(R)‖`` in [0, π]."""
    c = (np.trace(np.asarray(R, dtype=float), axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


# --------------------------------------------------------------------------- part 1
@dataclass
class ConflictSetup:
    """Targets of the two conflicting point tasks (m) and the distances that make them conflict."""

    target_a: np.ndarray
    target_b: np.ndarray
    target_distance: float  # ‖d_A − d_B‖ (m)
    rigid_distance: float  # ‖p_A − p_B‖, the same in every configuration (m)

    @property
    def gap(self) -> float:
        """Lower bound of ‖e_A‖ + ‖e_B‖ in every configuration (m)."""
        return abs(self.target_distance - self.rigid_distance)


@dataclass
class ConflictRun:
    """One simulated run of part 1: its trajectory and the error norms (m) of A and B per step."""

    name: str
    mode: str
    levels: list[str]
    level_weights: list[float] | None
    traj: ts.Trajectory
    error_a: np.ndarray
    error_b: np.ndarray


def conflict_setup(robot: ts.RobotModel) -> ConflictSetup:
    """Targets from the forward kinematics of :data:`Q_TARGET_A` (for A) and :data:`Q_TARGET_B` (for B)."""
    fa, fb = robot.frame_id(FRAME_A), robot.frame_id(FRAME_B)
    target_a = robot.update(Q_TARGET_A).frame(fa).position.copy()
    target_b = robot.update(Q_TARGET_B).frame(fb).position.copy()
    kin = robot.update(Q0)
    rigid = float(np.linalg.norm(kin.frame(fa).position - kin.frame(fb).position))
    return ConflictSetup(target_a, target_b, float(np.linalg.norm(target_a - target_b)), rigid)


def run_conflict(robot: ts.RobotModel, setup: ConflictSetup, name: str, duration: float, dt: float) -> ConflictRun:
    """Simulate one entry of :data:`MODES` from ``Q0`` at rest (fresh tasks, so runs do not share state)."""
    mode, order, weights = MODES[name]
    tasks = {
        "A": ts.PositionTask(robot, FRAME_A, setup.target_a, kp=KP, name="A"),
        "B": ts.PositionTask(robot, FRAME_B, setup.target_b, kp=KP, name="B"),
    }
    posture = ts.PostureTask(robot, Q0, kp=POSTURE_KP, name="posture")
    stack = ts.TaskStack(robot, [[tasks[k]] for k in order] + [[posture]], hard=[ts.JointBounds(robot, dt)],
                         mode=mode, level_weights=weights)
    traj = ts.simulate(stack, Q0, dt=dt, duration=duration)
    return ConflictRun(name, mode, list(order) + ["posture"], None if weights is None else list(weights), traj,
                       error_norms(traj, "A"), error_norms(traj, "B"))


# --------------------------------------------------------------------------- part 2
@dataclass
class SwitchRun:
    """The position-then-pose run (and its unblended twin) with errors from forward kinematics.

    Attributes:
        traj: Trajectory of the blended switch; ``traj.extra["phase"]`` is the phase per step.
        controller: Its :class:`~taskstack.SwitchingController` (``events`` is the event log).
        position_task, pose_task: The tasks of the two phases.
        position_error: ‖o_TCP − o_D‖ at every step (m), from forward kinematics (also where inactive).
        pose_error: Norm of the pose task's 3-point error at every step (m), from forward kinematics.
        orientation_error: Angle of ``R_Dᵀ R_TCP`` at every step (rad).
        traj_no_blend, events_no_blend: The same switch with ``blend = 0``.
    """

    traj: ts.Trajectory
    controller: ts.SwitchingController
    position_task: ts.PositionTask
    pose_task: ts.PoseTask
    target: pin.SE3
    position_error: np.ndarray
    pose_error: np.ndarray
    orientation_error: np.ndarray
    traj_no_blend: ts.Trajectory
    events_no_blend: list


def _switching_controller(robot: ts.RobotModel, target: pin.SE3, dt: float, blend: float):
    position = ts.PositionTask(robot, FRAME_POSE, target.translation, kp=POSE_KP, name="position")
    pose = ts.PoseTask(robot, FRAME_POSE, target, length=POINT_LENGTH, kp=POSE_KP, name="pose")
    posture = ts.PostureTask(robot, Q0, kp=POSTURE_KP, name="posture")
    bounds = ts.JointBounds(robot, dt)  # the same hard term in both phases: blends respect it too
    phases = {
        "position": ts.TaskStack(robot, [[position], [posture]], hard=[bounds]),
        "pose": ts.TaskStack(robot, [[pose], [posture]], hard=[bounds]),
    }
    transitions = [ts.Transition("position", "pose", ts.ErrorBelow(position, SWITCH_EPSILON), blend=blend)]
    return ts.SwitchingController(robot, phases, transitions, initial="position", dt=dt), position, pose


def pose_target(robot: ts.RobotModel) -> pin.SE3:
    """Target frame D: initial TCP origin + :data:`POSE_OFFSET`, rotated by :data:`POSE_RPY` (world axes)."""
    start = robot.update(Q0).frame(robot.frame_id(FRAME_POSE))
    return pin.SE3(pin.utils.rpyToMatrix(*POSE_RPY) @ start.rotation, start.position + POSE_OFFSET)


def run_position_then_pose(robot: ts.RobotModel, duration: float, dt: float) -> SwitchRun:
    """Simulate the switch with the blend and without it."""
    target = pose_target(robot)
    ctrl, position, pose = _switching_controller(robot, target, dt, BLEND)
    traj = ts.simulate(ctrl, Q0, dt=dt, duration=duration)
    ctrl0, _, _ = _switching_controller(robot, target, dt, 0.0)
    traj0 = ts.simulate(ctrl0, Q0, dt=dt, duration=duration)

    origins, rotations = ts.frame_poses(robot, robot.frame_id(FRAME_POSE), traj.q)
    points = np.einsum("tij,nj->tni", rotations, pose.points) + origins[:, None, :]  # (T, 3, 3) world points
    pose_err = np.linalg.norm((points - pose.reference[0][None]).reshape(len(traj.t), -1), axis=1)
    return SwitchRun(traj, ctrl, position, pose, target, np.linalg.norm(origins - target.translation, axis=1),
                     pose_err, rotation_angle(np.einsum("ji,tjk->tik", target.rotation, rotations)), traj0,
                     list(ctrl0.events))


# --------------------------------------------------------------------------- summary
@dataclass
class DemoResult:
    """What :func:`main` returns: the summary dict and the runs behind it."""

    summary: dict
    setup: ConflictSetup
    conflict: dict[str, ConflictRun]
    switching: SwitchRun


def _events(events) -> list[dict]:
    return [{"time_s": float(e.time), "from": e.source, "to": e.target, "cause": e.cause} for e in events]


def summarize(setup: ConflictSetup, conflict: dict[str, ConflictRun], sw: SwitchRun, duration: float, dt: float) -> dict:
    """The content of ``summary.json``.

    ``conflicting_points[mode].final_residual_m`` holds the final error norms
    of A and B (m). ``position_then_pose.final_error`` holds the final TCP
    position error and pose-task error norm (m, from forward kinematics: the
    position task is inactive at the end) and the orientation error (rad).
    """
    modes = {}
    for name, run in conflict.items():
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
            "dt_s": dt,
            "duration_s": duration,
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


def format_summary(summary: dict) -> str:
    """Short human-readable tables of the summary."""
    f = lambda x, spec: "n/a" if x is None else format(x, spec)  # noqa: E731
    cp = summary["setup"]["conflicting_points"]
    lines = [
        f"Conflicting point tasks: A = {FRAME_A}, B = {FRAME_B} (kp = {KP:g}); targets {cp['target_distance_m']:.4f} m "
        f"apart, points always {cp['rigid_distance_m']:.4f} m apart -> gap {cp['conflict_gap_m']:.4f} m",
        f"  {'run':<17}{'levels':<20}{'final |e_A| (m)':>16}{'final |e_B| (m)':>16}{'failures':>10}{'max|qdd|':>10}",
    ]
    for name, m in summary["conflicting_points"].items():
        levels = " > ".join(m["levels"]) if m["mode"] == "strict" else \
            "w " + "/".join(f"{w:g}" for w in m["level_weights"])
        r = m["final_residual_m"]
        lines.append(f"  {name:<17}{levels:<20}{f(r['A'], '.2e'):>16}{f(r['B'], '.2e'):>16}"
                     f"{m['solver_failures']:>10}{m['max_abs_qdd_rad_s2']:>10.2f}")
    pp = summary["position_then_pose"]
    lines.append(f"Position first, then pose ({FRAME_POSE}, switch when |e_position| < {SWITCH_EPSILON:g} m, "
                 f"blend {BLEND:g} s)")
    for e in pp["events"]:
        lines.append(f"  t = {e['time_s']:.2f} s: {e['from']} -> {e['to']} ({e['cause']})")
    if not pp["events"]:
        lines.append("  no switch")
    fe = pp["final_error"]
    step = pp["max_qdd_step_change_rad_s2"]
    lines += [
        f"  final: position {f(fe['position_m'], '.2e')} m, pose (3 points) {f(fe['pose_m'], '.2e')} m, "
        f"orientation {f(fe['orientation_rad'], '.2e')} rad; solver failures {pp['solver_failures']}",
        f"  max step change of q̈: {step['blend']:.3f} rad/s² with the blend, {step['no_blend']:.3f} rad/s² without",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures
MODE_STYLES = {
    "strict_A_over_B": dict(color="C0", ls="-"),
    "strict_B_over_A": dict(color="C3", ls="-"),
    "soft": dict(color="C2", ls="--"),
    "soft_equal": dict(color="C4", ls="-."),
}


def plot_conflict(setup: ConflictSetup, conflict: dict[str, ConflictRun], path: Path) -> None:
    """‖e_A‖ and ‖e_B‖ vs time, a line per run: linear scale (top), log scale (bottom)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), sharex=True)
    tasks = (("A", f"task A: {FRAME_A} position", "error_a"), ("B", f"task B: {FRAME_B} (wrist centre) position", "error_b"))
    gap_mm = 1e3 * setup.gap
    for col, (key, title, attr) in enumerate(tasks):
        for row in range(2):
            ax = axes[row, col]
            for name, run in conflict.items():
                e = 1e3 * getattr(run, attr)
                label = f"{MODE_LABELS[name]}: final {e[-1]:.3g} mm"
                ax.plot(run.traj.t, e, label=label, lw=1.8, **MODE_STYLES[name])
            ax.axhline(gap_mm, color="k", ls=":", lw=1, label=f"conflict gap {gap_mm:.1f} mm")
            ax.grid(True, which="both", alpha=0.3)
            ax.set_ylabel(f"‖e_{key}‖ (mm)" + (", log scale" if row else ""))
        axes[0, col].set_title(title)
        axes[0, col].set_ylim(bottom=0.0)
        axes[1, col].set_yscale("log")
        axes[1, col].set_ylim(1e-5, 1e3)
        axes[1, col].set_xlabel("time (s)")
        axes[1, col].legend(fontsize="small", loc="lower left", framealpha=0.9)
    fig.suptitle(f"Two conflicting point tasks on the Panda (k_p = {KP:g} 1/s², joint bounds hard): targets "
                 f"{1e3 * setup.target_distance:.0f} mm apart, points always {1e3 * setup.rigid_distance:.0f} mm apart")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _phase_spans(t: np.ndarray, phases: list[str]) -> list[tuple[str, float, float]]:
    """Consecutive runs of the same phase as (phase, t_start, t_end), t_end the next run's start (s)."""
    spans = []
    start = 0
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    for k in range(1, len(phases) + 1):
        if k == len(phases) or phases[k] != phases[start]:
            end = t[k] if k < len(phases) else t[-1] + dt
            spans.append((phases[start], float(t[start]), float(end)))
            start = k
    return spans


def plot_position_then_pose(sw: SwitchRun, path: Path) -> None:
    """Errors of both tasks (solid where the task is active), orientation angle, and ‖q̈‖ with/without blend."""
    import matplotlib.pyplot as plt

    traj, t = sw.traj, sw.traj.t
    fig, axes = plt.subplots(3, 1, figsize=(11, 10), sharex=True)
    colours = {"position": "C0", "pose": "C1"}
    for ax in axes:
        for phase, a, b in _phase_spans(t, traj.extra["phase"]):
            ax.axvspan(a, b, color=colours[phase], alpha=0.08, lw=0)
        for e in sw.controller.events:
            ax.axvline(e.time, color="k", ls="--", lw=1)
            ax.axvspan(e.time, e.time + BLEND, color="gray", alpha=0.2, lw=0)
        ax.grid(True, alpha=0.3)

    ax = axes[0]
    active_pos = ~np.isnan(error_norms(traj, sw.position_task.name))
    active_pose = ~np.isnan(error_norms(traj, sw.pose_task.name))
    for err, active, label, c in ((sw.position_error, active_pos, "position task: ‖o_TCP − o_D‖", "C0"),
                                  (sw.pose_error, active_pose, "pose task: 3-point error norm", "C1")):
        mm = 1e3 * err
        ax.plot(t, np.where(active, mm, np.nan), color=c, lw=2, label=f"{label} (active)")
        ax.plot(t, np.where(active, np.nan, mm), color=c, lw=1, ls=":", label=f"{label} (inactive)")
    ax.axhline(1e3 * SWITCH_EPSILON, color="C0", lw=0.8, ls="-.", label=f"switch threshold ε = {1e3 * SWITCH_EPSILON:g} mm")
    ax.set_yscale("log")
    ax.set_ylim(1e-3, 2e3)
    ax.set_ylabel("error norm (mm), log scale")
    ax.set_title("Task errors (from forward kinematics at every step)")
    ax.legend(fontsize="small", loc="lower left", framealpha=0.9)

    ax = axes[1]
    ax.plot(t, np.degrees(sw.orientation_error), color="C2", lw=2)
    ax.set_ylabel("orientation error (deg)")
    ax.set_ylim(bottom=0.0)
    ax.set_title("TCP orientation error ∠(R_Dᵀ R_TCP): uncontrolled in the position phase")

    ax = axes[2]
    ax.plot(sw.traj_no_blend.t, np.linalg.norm(sw.traj_no_blend.qdd, axis=1), color="C3", lw=1.2,
            label="switch without blend")
    ax.plot(t, np.linalg.norm(traj.qdd, axis=1), color="k", lw=1.8, label=f"switch blended over {BLEND:g} s")
    ax.set_ylabel("‖q̈‖ (rad/s²)")
    ax.set_xlabel("time (s)")
    ax.set_title("Joint acceleration norm")
    ax.legend(fontsize="small", loc="upper right")

    # Legend proxies for the shading and the switch line (top axis).
    from matplotlib.patches import Patch
    from matplotlib.lines import Line2D

    handles = [Patch(color="C0", alpha=0.2, label="phase: position"), Patch(color="C1", alpha=0.2, label="phase: pose"),
               Patch(color="gray", alpha=0.4, label=f"blend ({BLEND:g} s)")]
    handles += [Line2D([], [], color="k", ls="--", lw=1, label=f"switch at t = {e.time:.2f} s") for e in sw.controller.events]
    axes[1].legend(handles=handles, fontsize="small", loc="upper right")
    fig.suptitle(f"Position first (1 point), then pose (3 points at {POINT_LENGTH:g} m) on the Panda {FRAME_POSE}, "
                 f"k_p = {POSE_KP:g} 1/s²")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def make_figures(result: DemoResult, out: Path) -> list[Path]:
    """Write both PNG figures into ``out`` (Agg backend); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    paths = [out / "fig_1_4_errors.png", out / "position_then_pose.png"]
    plot_conflict(result.setup, result.conflict, paths[0])
    plot_position_then_pose(result.switching, paths[1])
    return paths


# --------------------------------------------------------------------------- CLI
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Task priorities on the Panda: two conflicting point tasks in strict (A > B, B > A) and soft "
        "mode (thesis Fig. 1.4), and a position-then-pose phase switch (thesis 3.4.1); writes PNG figures and "
        "summary.json.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated time of each run in s (default: 6.0)")
    parser.add_argument("--dt", type=float, default=0.01, help="control period in s (default: 0.01, i.e. 100 Hz)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures (summary.json only)")
    return parser.parse_args(argv)


def run_all(duration: float, dt: float) -> DemoResult:
    """Every simulation of both parts and their summary."""
    robot = ts.load_robot(ROBOT)
    setup = conflict_setup(robot)
    conflict = {name: run_conflict(robot, setup, name, duration, dt) for name in MODES}
    sw = run_position_then_pose(robot, duration, dt)
    return DemoResult(json_safe(summarize(setup, conflict, sw, duration, dt)), setup, conflict, sw)


def main(argv: Sequence[str] | None = None) -> DemoResult:
    """Run both demonstrations, write summary.json (and figures) into ``--out``; returns the summary and runs."""
    args = parse_args(argv)
    start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    result = run_all(args.duration, args.dt)
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    if not args.no_plots:
        make_figures(result, out)
    print(format_summary(result.summary))
    print(f"wrote {out.resolve()} in {time.perf_counter() - start:.2f} s")
    return result


if __name__ == "__main__":
    main()
    sys.exit(0)
