#!/usr/bin/env python
"""Reproduce the seed's reference reach of thesis section 4.2.2 (DESIGN.md section 5).

The reference case of R.J.M. van der Struijk, *Reach Tasks in QP Robot
Control* (TU/e, 2019), section 4.2.2:

- UR5 (example-robot-data ``ur5_robot.urdf``), frame ``tool0``,
  ``q₀ = π/2·1`` (rad), ``v₀ = 0``;
- a pose task of three task points 0.1 m along tool0's x, y and z axes
  (thesis eq. 3.2, DESIGN.md 2.1), ``k_p = 3`` (1/s²), ``k_d = 2√3`` (1/s),
  ``W = I``;
- reference: the same three points on a world-aligned frame D whose origin is
  tool0's initial origin plus (0.5, 0, 0.5) m, so ``d_1 = (0.49085, −0.2976,
  0.246459)`` m;
- one soft-weighted QP per step on ``q̈`` at 100 Hz, the joints integrated as
  double integrators (semi-implicit Euler, DESIGN.md section 1).

The thesis reports a critically damped approach of every point, completed
around 4 s. For a scalar critically damped error ``e(t) = e₀ (1 + ωt) e^{−ωt}``
with ``ω = √k_p = √3`` the 2 % settling time is ≈ 3.37 s.

For comparison the same reach is run with the SE(3) task of thesis eq. (3.1)
(DESIGN.md 2.2) at the same gains; its error is ``[o_B − o_D; log3(R_Dᵀ R_B)]``
(m, rad). The SE(3) law drives the pose along the geodesic of SE(3) in B's
body frame (a screw motion), so its end-effector origin need not follow a
straight line, whereas each task point is driven toward its target by a
per-point linear law.

Outputs, in ``--out DIR``:

- ``joints.png``: q̈, q̇ and q per joint vs time (cf. the thesis figures of 4.2.2);
- ``point_errors.png``: per-point position error (top) and velocity error
  (bottom) components vs time, with the 2 % settling time marked;
- ``point_paths_3d.png``: the three points' paths in 3-D with start and target;
- ``se3_vs_task_points.png``: task points vs SE(3): tool0 position error norm,
  orientation error angle, the tool0 origin's distance from the straight
  start–end line, and the tool0 origin path in 3-D with the straight line;
- ``summary.json``: the metrics below.

Metrics (pure functions at module level, unit-tested in
``tests/test_reproduce_thesis.py``):

- :func:`settle_time`: first time after which a signal stays below 2 % of its
  initial value (linearly interpolated between samples);
- :func:`overshoot`: for a component that starts non-zero, the largest
  excursion past zero on the other side (0 if none); for one that starts at
  zero, the largest absolute excursion;
- :func:`path_length_ratio`: path length over the straight-line distance
  between its start and end (≥ 1, = 1 for a straight path).

"Final" errors are those of the last logged control step (``t = duration − dt``).

Usage::

    python scripts/reproduce_thesis.py --out /tmp/repro [--duration 6.0] [--dt 0.01] [--no-plots]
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

#: Reference case of DESIGN.md section 5.
ROBOT = "ur5"
FRAME = "tool0"
OFFSET = np.array([0.5, 0.0, 0.5])  # target origin = tool0's initial origin + OFFSET (m)
KP = 3.0  # 1/s²
KD = 2.0 * math.sqrt(KP)  # 1/s, critical damping
POINT_LENGTH = 0.1  # m, distance of the task points from tool0's origin
SETTLE_FRACTION = 0.02  # 2 % settling criterion
ZERO_START = 1e-9  # |e₀| below this: the component "starts at zero" (overshoot definition)


# --------------------------------------------------------------------------- metrics
def settle_time(t, signals, fraction: float = SETTLE_FRACTION) -> float:
    """First time after which every signal stays below ``fraction`` of its own initial value.

    Args:
        t: Sample times (s), shape (T,), increasing.
        signals: Non-negative signals (e.g. error norms), shape (T,) or (T, k);
            with several columns the criterion is combined: all must have
            settled, so the result is the latest of the per-column times.
        fraction: Threshold as a fraction of each signal's initial value.

    Returns:
        The settling time (s). Between the last sample at or above the
        threshold and the next one the crossing is interpolated linearly;
        ``t[0]`` if a signal never reaches its threshold after the start; NaN
        if a signal is still at or above its threshold at the last sample.
        Columns that start at exactly zero have no relative threshold and are
        ignored.

    Raises:
        ValueError: shapes disagree, ``fraction`` is not in (0, 1], or every
            signal starts at zero.
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signals, dtype=float)
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or s.shape[0] != t.shape[0] or t.ndim != 1 or t.size == 0:
        raise ValueError(f"t must have shape (T,) and signals (T,) or (T, k); got {t.shape} and {np.shape(signals)}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    times = []
    for col in s.T:
        if col[0] == 0.0:
            continue
        thr = fraction * abs(col[0])
        above = np.flatnonzero(np.abs(col) >= thr)
        last = above[-1]  # index 0 is always "above" (|e₀| ≥ fraction·|e₀| for fraction ≤ 1)
        if last == t.size - 1:
            times.append(math.nan)
            continue
        a, b = abs(col[last]), abs(col[last + 1])
        w = (a - thr) / (a - b) if a > b else 0.0
        times.append(float(t[last] + w * (t[last + 1] - t[last])))
    if not times:
        raise ValueError("every signal starts at zero: the relative settling criterion is undefined")
    return math.nan if any(math.isnan(x) for x in times) else max(times)


def overshoot(signal, zero_tol: float = ZERO_START) -> float:
    """Overshoot of one error component (same units as the signal), ≥ 0.

    For a component that starts non-zero (``|e₀| ≥ zero_tol``): the largest
    excursion past zero on the side opposite to ``e₀`` (0 if it never
    crosses). For a component that starts at zero: its largest absolute
    excursion.
    """
    e = np.asarray(signal, dtype=float).ravel()
    if e.size == 0:
        raise ValueError("overshoot of an empty signal")
    e0 = e[0]
    if abs(e0) < zero_tol:
        return float(np.max(np.abs(e)))
    return float(max(0.0, np.max(-np.sign(e0) * e)))


def path_length_ratio(path) -> float:
    """Length of a polyline over the straight-line distance between its first and last point.

    Args:
        path: Points, shape (T, d) (e.g. (T, 3) in m).

    Raises:
        ValueError: fewer than two points, or start and end coincide.
    """
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[0] < 2:
        raise ValueError(f"path must have shape (T >= 2, d), got {p.shape}")
    chord = float(np.linalg.norm(p[-1] - p[0]))
    if chord == 0.0:
        raise ValueError("path starts and ends at the same point: the ratio is undefined")
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) / chord)


def rotation_angle(R) -> np.ndarray:
    """Angle (rad) of rotation matrices, shape (..., 3, 3) → (...); ``‖log3(R)‖`` in [0, π]."""
    R = np.asarray(R, dtype=float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


# --------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One simulated reach and what the figures and summary need of it.

    Attributes:
        traj: The logged :class:`~taskstack.Trajectory`.
        origin: tool0 origin in A at each step (m), shape (T, 3).
        position_error: ``o_B − o_D`` (m), shape (T, 3).
        rotation_error: rotation angle of ``R_Dᵀ R_B`` (rad), shape (T,).
    """

    traj: ts.Trajectory
    origin: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


@dataclass
class Reference:
    """Both runs of the reference case plus the setup they share."""

    robot: ts.RobotModel
    q0: np.ndarray
    target: pin.SE3
    pose_task: ts.PoseTask
    se3_task: ts.SE3Task
    task_points: Run
    se3: Run


def run_reference(duration: float = 6.0, dt: float = 0.01, progress: bool = False) -> Reference:
    """Simulate the reference reach with task points (PoseTask) and with the SE(3) task."""
    robot = ts.load_robot(ROBOT)
    fid = robot.frame_id(FRAME)
    q0 = np.full(robot.nq, np.pi / 2)
    start = robot.update(q0).frame(fid)
    target = pin.SE3(np.eye(3), start.position + OFFSET)

    pose_task = ts.PoseTask(robot, FRAME, target, length=POINT_LENGTH, kp=KP, name="task_points")
    traj_tp = ts.simulate(ts.SoftController(robot, [pose_task]), q0, dt=dt, duration=duration, progress=progress)
    origin, rot = ts.frame_poses(robot, fid, traj_tp.q)
    tp = Run(traj_tp, origin, origin - target.translation, rotation_angle(target.rotation.T @ rot))

    se3_task = ts.SE3Task(robot, FRAME, target, kp=KP, name="se3")
    traj_se3 = ts.simulate(ts.SoftController(robot, [se3_task]), q0, dt=dt, duration=duration, progress=progress)
    err = traj_se3.tasks[se3_task.name].error
    se3 = Run(traj_se3, err[:, :3] + target.translation, err[:, :3], np.linalg.norm(err[:, 3:], axis=1))
    return Reference(robot, q0, target, pose_task, se3_task, tp, se3)


def point_positions(ref: Reference) -> np.ndarray:
    """World positions of the task points (m), shape (T, 3, 3): reference + error."""
    return ref.pose_task.reference[0][None] + ref.task_points.traj.point_errors(ref.pose_task.name)


# --------------------------------------------------------------------------- summary
def summarize(ref: Reference) -> dict:
    """The metrics of ``summary.json`` (see the module docstring)."""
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


def format_summary(summary: dict) -> str:
    """Short human-readable table of the summary."""
    tp, se3 = summary["task_points"], summary["se3"]
    f = lambda x, spec: "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)  # noqa: E731
    lines = [
        "Task points (PoseTask, 3 points at 0.1 m on tool0's axes)",
        f"  {'point':<6}{'e0 (m)':>10}{'settle 2% (s)':>15}{'final (m)':>12}{'overshoot x/y/z (m)':>32}",
    ]
    for i, p in enumerate(tp["points"], 1):
        o = p["max_overshoot_m"]
        lines.append(
            f"  p{i:<5}{f(p['initial_error_m'], '.4f'):>10}{f(p['settle_time_2pct_s'], '.3f'):>15}"
            f"{f(p['final_error_m'], '.2e'):>12}   {o['x']:9.2e} {o['y']:9.2e} {o['z']:9.2e}"
        )
    lines += [
        f"  max |q̈| = {tp['max_abs_qdd']:.3f} rad/s², solver failures = {tp['solver_failures']}, "
        f"tool0 path length ratio = {tp['path_length_ratio']:.4f}",
        "SE(3) task (eq. 3.1)",
        f"  initial error: {se3['initial_position_error_m']:.4f} m, {se3['initial_rotation_error_rad']:.4f} rad",
        f"  settle 2% (position and angle): {f(se3['settle_time_2pct_s'], '.3f')} s",
        f"  final error: {se3['final_position_error_m']:.2e} m, {se3['final_rotation_error_rad']:.2e} rad",
        f"  max |q̈| = {se3['max_abs_qdd']:.3f} rad/s², solver failures = {se3['solver_failures']}, "
        f"tool0 path length ratio = {se3['path_length_ratio']:.4f}",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures
def _set_axes_equal(ax, pts: np.ndarray) -> None:
    """Equal scaling of a 3-D axis: a cube around the bounding box of ``pts`` (N, 3)."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 1e-3) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def plot_joints(ref: Reference, path: Path) -> None:
    """q̈, q̇ and q per joint vs time (three stacked subplots)."""
    import matplotlib.pyplot as plt

    traj, names = ref.task_points.traj, ref.robot.joint_names
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for data, ax, label in (
        (traj.qdd, axes[0], "q̈ (rad/s²)"),
        (traj.v, axes[1], "q̇ (rad/s)"),
        (traj.q, axes[2], "q (rad)"),
    ):
        for j, name in enumerate(names):
            ax.plot(traj.t, data[:, j], label=name)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Joint accelerations")
    axes[1].set_title("Joint velocities")
    axes[2].set_title("Joint positions")
    axes[2].set_xlabel("time (s)")
    axes[0].legend(loc="upper right", fontsize="small", ncol=2)
    fig.suptitle(f"UR5 pose reach with 3 task points (k_p = {KP:g}, k_d = 2√{KP:g}, 100 Hz)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_point_errors(ref: Reference, summary: dict, path: Path) -> None:
    """Per-point position (top row) and velocity (bottom row) error components vs time."""
    import matplotlib.pyplot as plt

    traj, name = ref.task_points.traj, ref.pose_task.name
    err = traj.point_errors(name)
    rate = traj.tasks[name].error_rate.reshape(err.shape)
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    for i in range(3):
        ts_i = summary["task_points"]["points"][i]["settle_time_2pct_s"]
        for row, data, unit in ((0, err, "m"), (1, rate, "m/s")):
            ax = axes[row, i]
            for j, ax_name in enumerate("xyz"):
                ax.plot(traj.t, data[:, i, j], label=ax_name)
            ax.axhline(0.0, color="k", lw=0.5)
            if ts_i is not None and math.isfinite(ts_i):
                ax.axvline(ts_i, color="gray", ls="--", lw=1, label=f"2% settle {ts_i:.2f} s")
            ax.set_ylabel(f"{'position' if row == 0 else 'velocity'} error ({unit})")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
        axis = "xyz"[i]
        axes[0, i].set_title(f"point {i + 1} ({POINT_LENGTH:g} m on tool0 {axis}): p − d")
        axes[1, i].set_title(f"point {i + 1}: ṗ − ḋ")
        axes[1, i].set_xlabel("time (s)")
    fig.suptitle("Task-point errors, world components (critically damped, k_p = 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_point_paths(ref: Reference, path: Path) -> None:
    """3-D paths of the three task points with start and target markers."""
    import matplotlib.pyplot as plt

    P = point_positions(ref)
    d = ref.pose_task.reference[0]
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    for i in range(3):
        (line,) = ax.plot(*P[:, i].T, label=f"point {i + 1} (tool0 {'xyz'[i]})")
        c = line.get_color()
        ax.plot(*np.stack([P[0, i], d[i]]).T, color=c, ls=":", lw=1)
        ax.scatter(*P[0, i], color=c, marker="o", s=30)
        ax.scatter(*d[i], color=c, marker="*", s=120)
    # Legend proxies for the markers and the straight lines.
    ax.scatter([], [], color="gray", marker="o", label="start")
    ax.scatter([], [], color="gray", marker="*", s=120, label="target")
    ax.plot([], [], color="gray", ls=":", label="straight line")
    _set_axes_equal(ax, np.vstack([P.reshape(-1, 3), d]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Task-point paths in the world frame")
    ax.legend(loc="upper left", fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def distance_from_chord(path) -> np.ndarray:
    """Distance (m) of each point of a path (T, 3) from the straight line through its first and last point."""
    p = np.asarray(path, dtype=float)
    u = p[-1] - p[0]
    u = u / np.linalg.norm(u)
    d = p - p[0]
    return np.linalg.norm(d - np.outer(d @ u, u), axis=1)


def plot_se3_vs_task_points(ref: Reference, summary: dict, path: Path) -> None:
    """Task points vs SE(3): tool0 position error norm, orientation angle, distance from the straight line, origin paths."""
    import matplotlib.pyplot as plt

    runs = (("task points", ref.task_points, summary["task_points"]["path_length_ratio"], "C0"),
            ("SE(3)", ref.se3, summary["se3"]["path_length_ratio"], "C3"))
    fig = plt.figure(figsize=(15, 9.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.25))
    ax_p = fig.add_subplot(grid[0, 0])
    ax_r = fig.add_subplot(grid[1, 0], sharex=ax_p)
    ax_c = fig.add_subplot(grid[2, 0], sharex=ax_p)
    ax_3 = fig.add_subplot(grid[:, 1], projection="3d")
    for label, run, ratio, c in runs:
        t = run.traj.t
        ax_p.plot(t, np.linalg.norm(run.position_error, axis=1), color=c, label=label)
        ax_r.plot(t, run.rotation_error, color=c, label=label)
        ax_c.plot(t, 1e3 * distance_from_chord(run.origin), color=c, label=label)
        ax_3.plot(*run.origin.T, color=c, lw=2, label=f"{label}: path length / distance = {ratio:.4f}")
    o0, oD = ref.se3.origin[0], ref.target.translation
    ax_3.plot(*np.stack([o0, oD]).T, color="k", ls="--", lw=1, label="straight line")
    ax_3.scatter(*o0, color="k", marker="o", s=30, label="start")
    ax_3.scatter(*oD, color="k", marker="*", s=150, label="target")
    ax_p.set(title="tool0 position error ‖o_B − o_D‖", ylabel="position error (m)")
    ax_r.set(title="tool0 orientation error ‖log3(R_Dᵀ R_B)‖", ylabel="angle (rad)")
    ax_c.set(title="tool0 origin: distance from the straight start–end line", xlabel="time (s)", ylabel="distance (mm)")
    for ax in (ax_p, ax_r, ax_c):
        ax.grid(True, alpha=0.3)
        ax.legend()
    _set_axes_equal(ax_3, np.vstack([ref.task_points.origin, ref.se3.origin, oD]))
    ax_3.set_xlabel("x (m)")
    ax_3.set_ylabel("y (m)")
    ax_3.set_zlabel("z (m)")
    ax_3.set_title("tool0 origin path")
    ax_3.legend(loc="upper left")
    fig.suptitle("Pose reach: task points (eq. 3.2) vs SE(3) task (eq. 3.1), k_p = 3, k_d = 2√3")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def make_figures(ref: Reference, summary: dict, out: Path) -> list[Path]:
    """Write the four PNG figures into ``out`` (Agg backend); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    paths = [out / n for n in ("joints.png", "point_errors.png", "point_paths_3d.png", "se3_vs_task_points.png")]
    plot_joints(ref, paths[0])
    plot_point_errors(ref, summary, paths[1])
    plot_point_paths(ref, paths[2])
    plot_se3_vs_task_points(ref, summary, paths[3])
    return paths


# --------------------------------------------------------------------------- CLI
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Reproduce the UR5 task-point pose reach of thesis section 4.2.2 (DESIGN.md section 5) "
        "and compare it with the SE(3) task; writes PNG figures and summary.json.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated time in s (default: 6.0)")
    parser.add_argument("--dt", type=float, default=0.01, help="control period in s (default: 0.01, i.e. 100 Hz)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures (summary.json only)")
    parser.add_argument("--progress", action="store_true", help="show a tqdm progress bar per simulation")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run both reaches, write the summary (and figures) into ``--out``; returns the summary dict."""
    args = parse_args(argv)
    start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ref = run_reference(duration=args.duration, dt=args.dt, progress=args.progress)
    summary = json_safe(summarize(ref))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not args.no_plots:
        make_figures(ref, summary, out)
    print(format_summary(summary))
    print(f"wrote {out.resolve()} in {time.perf_counter() - start:.2f} s")
    return summary


if __name__ == "__main__":
    main()
    sys.exit(0)
