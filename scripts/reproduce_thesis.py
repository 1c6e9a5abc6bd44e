#!/usr/bin/env python
"""Reproduce the reference reach of thesis section 4.2.2 and compare it with the SE(3) task.

Runs :func:`taskstack.reproductions.reference_reach.run_reference` — the UR5
tool0 pose reach with three task points (eq. 3.2), ``k_p = 3``, ``k_d = 2√3``,
100 Hz, and the same reach with the SE(3) task (eq. 3.1); the setup is
described in :mod:`taskstack.reproductions.reference_reach` — and writes, in
``--out DIR``:

- ``joints.png``: q̈, q̇ and q per joint vs time (cf. the thesis figures of 4.2.2);
- ``point_errors.png``: per-point position error (top) and velocity error
  (bottom) components vs time, with the 2 % settling time marked;
- ``point_paths_3d.png``: the three points' paths in 3-D with start and target;
- ``se3_vs_task_points.png``: task points vs SE(3): tool0 position error norm,
  orientation error angle, the tool0 origin's distance from the straight
  start–end line, and the tool0 origin path in 3-D with the straight line;
- ``summary.json``: settling times, overshoots, final errors and path length
  ratios (:func:`taskstack.reproductions.reference_reach.summarize`; the
  metrics are those of :mod:`taskstack.analysis`).

Usage::

    python scripts/reproduce_thesis.py --out /tmp/repro [--duration 6.0] [--dt 0.01] [--no-plots] [--progress]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from taskstack.analysis import distance_from_chord
from taskstack.reproductions import reference_reach as reach
from taskstack.reproductions.reference_reach import KP, POINT_LENGTH, ReferenceReach
from _common import add_simulation_arguments, json_safe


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


def plot_joints(ref: ReferenceReach, path: Path) -> None:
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


def plot_point_errors(ref: ReferenceReach, summary: dict, path: Path) -> None:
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


def plot_point_paths(ref: ReferenceReach, path: Path) -> None:
    """3-D paths of the three task points with start and target markers."""
    import matplotlib.pyplot as plt

    P = reach.point_positions(ref)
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


def plot_se3_vs_task_points(ref: ReferenceReach, summary: dict, path: Path) -> None:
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


def make_figures(ref: ReferenceReach, summary: dict, out: Path) -> list[Path]:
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
        description="Reproduce the UR5 task-point pose reach of thesis section 4.2.2 "
        "and compare it with the SE(3) task; writes PNG figures and summary.json.",
    )
    add_simulation_arguments(parser, "each reach")
    parser.add_argument("--progress", action="store_true", help="show a tqdm progress bar per simulation")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run both reaches, write the summary (and figures) into ``--out``; returns the summary dict."""
    args = parse_args(argv)
    start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ref = reach.run_reference(duration=args.duration, dt=args.dt, progress=args.progress)
    summary = json_safe(reach.summarize(ref))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not args.no_plots:
        make_figures(ref, summary, out)
    print(format_summary(summary))
    print(f"wrote {out.resolve()} in {time.perf_counter() - start:.2f} s")
    return summary


if __name__ == "__main__":
    main()
    sys.exit(0)
