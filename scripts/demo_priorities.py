#!/usr/bin/env python
"""Task priorities and phase switching on the 7-DoF Panda (thesis Fig. 1.4 and section 3.4.1).

Runs :func:`taskstack.reproductions.priorities.run_all` — two conflicting point
tasks (TCP and wrist centre) in strict (A > B, B > A) and soft mode, and a
position-then-pose phase switch with and without a blend; the setup and the
expected results are described in :mod:`taskstack.reproductions.priorities` —
and writes, in ``--out DIR``:

- ``fig_1_4_errors.png``: ‖e_A‖ and ‖e_B‖ vs time, a line per mode, with the
  conflict gap marked (linear scale on top, log scale below);
- ``position_then_pose.png``: position and pose error norms and the
  orientation error vs time, with the phases shaded, the switch marked, and
  ‖q̈‖ with and without the blend;
- ``summary.json``: final residuals per mode, the switch events and the final
  errors (:func:`taskstack.reproductions.priorities.summarize`).

Usage::

    python scripts/demo_priorities.py --out /tmp/prio [--duration 6.0] [--dt 0.01] [--no-plots]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from taskstack.analysis import error_norms
from taskstack.reproductions import priorities as prio
from taskstack.reproductions.priorities import (BLEND, FRAME_A, FRAME_B, FRAME_POSE, KP, POINT_LENGTH, POSE_KP,
                                                SWITCH_EPSILON, ConflictRun, ConflictSetup, PrioritiesResult, SwitchRun)
from _common import add_simulation_arguments, json_safe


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
MODE_LABELS = {
    "strict_A_over_B": "strict, A > B > posture",
    "strict_B_over_A": "strict, B > A > posture",
    "soft": "soft, w = (1, 0.1, 1e-4)",
    "soft_equal": "soft, w = (1, 1, 1e-4)",
}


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


def make_figures(result: PrioritiesResult, out: Path) -> list[Path]:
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
    add_simulation_arguments(parser, "each run")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run both demonstrations, write summary.json (and figures) into ``--out``; returns the summary."""
    args = parse_args(argv)
    start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    result = prio.run_all(args.duration, args.dt)
    summary = json_safe(prio.summarize(result))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    if not args.no_plots:
        make_figures(result, out)
    print(format_summary(summary))
    print(f"wrote {out.resolve()} in {time.perf_counter() - start:.2f} s")
    return summary


if __name__ == "__main__":
    main()
    sys.exit(0)
