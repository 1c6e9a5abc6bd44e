#!/usr/bin/env python
"""Scripted reach + gaze + collision avoidance on the Panda (the card's multi-task demo).

The Panda's hand reaches a goal position while its wrist camera looks at a
separate inspection point, with an obstacle on the straight path from the
hand to the goal. Four variants:

* ``static_strict`` / ``moving_strict`` — strict hierarchy (eq. 1.9):
  avoidance > reach > gaze (> posture);
* ``static_soft`` / ``moving_soft`` — the same levels soft-weighted (eq. 1.10),
  avoidance's slack weighted far above the tasks;

with the obstacle static or moving across the path. Two simulations:

``--sim kinematic`` (default): the controller on the kinematic double
integrator (``taskstack.simulate``, control period ``--dt``, default 10 ms).
The obstacle is a sphere. The stack is the environments' own for this phase
(``taskstack.envs.stacks.build_stacks``, phase ``avoid>reach>gaze``): the avoidance level holds the
sphere, the self-collision pairs (docs/design.md#design-collision) and the floor; the posture is a
regularization inside the last level; the joint bounds are hard (docs/design.md#design-joint-bounds).
The avoidance term is given the control period (its one-step bound). A scripted router
(``taskstack.policies.scripted.ViaPointRouter``) sends the reach task a via point beside the sphere
while the straight way is blocked. Measured without it (static variants): the avoidance rows alone
also slide the hand around this sphere, but graze d_s (5.00 and 4.96 cm at closest, against
6.8 cm with the router) — obstacles placed to trap reactive avoidance are the
panel scenes of the environments, which the PyBullet path runs.

``--sim pybullet``: the Gymnasium environments, stepped in PyBullet —
``TaskStack/ReachGazeAvoid-v0`` (static panel) for the ``static_*`` variants,
``TaskStack/ReachGazeAvoidMoving-v0`` (the panel sliding along its width) for
the ``moving_*`` ones, made with ``mode="strict"``/``"soft"``. The high-level
decisions come from the scripted policy
(``taskstack.policies.scripted.ScriptedPolicy``): the reach reference climbs over the
panel's top edge, goes across above the goal, then the goal itself; the phase
is avoidance > reach > gaze, switched to avoidance > gaze > reach within 3 cm
of the goal. Environment defaults: physics with joint PD and inverse dynamics
(computed torque from the measured state) at 200 Hz, the QP at 20 Hz, one env
step = 0.1 s. The scene is drawn by ``reset(seed=--seed)`` (default 0). The
env is made with ``distance_threshold`` = 1 cm and ``gaze_threshold_deg`` =
1° (the success criteria below) and ``max_episode_steps`` = ``--duration`` /
0.1 s; the episode ends on success, on a collision, or at that limit. Solver
failures are env steps in which some level's worst QP status is not optimal
(the env reports per-step statuses, not per-solve ones).

Usage::

    python scripts/demo_reach_gaze_avoid.py --sim kinematic --out results/demo
    python scripts/demo_reach_gaze_avoid.py --sim pybullet --out results/demo_pb --gif
    python scripts/demo_reach_gaze_avoid.py --sim pybullet --robot ur5 --out results/demo_ur5

writes ``DIR/<variant>.png`` (minimum robot–obstacle distance with d_s, reach
error, gaze angle error vs time; shaded while the router/policy detours) and
``DIR/summary.json``: per variant ``min_distance_m``, ``safety_distance_m``,
``final_reach_error_m``, ``final_gaze_error_deg``, ``time_to_reach_s`` (first
time within 1 cm, else null), ``solver_failures``, ``success`` (never closer
than d_s − 5 mm, finally within 1 cm and 1°, no failed solve; with PyBullet
also the env's ``is_success`` and no collision) and ``detours``. The PyBullet
path adds ``joint_tracking_error_rad`` (largest ‖q_ref − q‖∞ of the run),
``collisions``, ``seed``, ``env_id``, ``robot`` and ``steps``, and with ``--gif`` writes
``DIR/<variant>.gif`` (the env's 320×240 ``rgb_array`` frames, the reset
frame and one per env step, 10 fps). The exit code is 0 only if every variant
succeeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import taskstack as ts
from taskstack.policies.scripted import SphereRegion, ViaPointRouter
from taskstack.precompile import precompile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_gif  # noqa: E402
from taskstack.collision import CollisionDistance, Obstacle
from taskstack.envs.stacks import build_stacks, floor_guard

VARIANTS = ("static_strict", "static_soft", "moving_strict", "moving_soft")
SAFETY_DISTANCE = 0.05  # m, d_s
INFLUENCE_DISTANCE = 0.15  # m
#: The one phase of the kinematic scenes (the environments' ``ReachGazeAvoid`` approach phase).
PHASE = "avoid>reach>gaze"
REACH_TOLERANCE = 0.01  # m: reached when the hand is within this of the goal
GAZE_TOLERANCE_DEG = 1.0
Q_START = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
HAND = "panda_hand_tcp"
#: --sim pybullet: the environments of the static and the moving variants, and their step (s).
ENV_STATIC = "TaskStack/ReachGazeAvoid-v0"
ENV_MOVING = "TaskStack/ReachGazeAvoidMoving-v0"
ENV_DT = 0.1


@dataclass
class Scene:
    """Geometry of the demo (m, world frame)."""

    start: np.ndarray
    goal: np.ndarray
    inspect: np.ndarray
    obstacle_radius: float
    obstacle_centre: np.ndarray
    obstacle_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def obstacle_at(self, t: float) -> np.ndarray:
        return self.obstacle_centre + t * self.obstacle_velocity


def make_scene(robot, moving: bool) -> Scene:
    """Goal 0.5 m to the side of the start, the sphere on the straight path; the moving one crosses it."""
    start = robot.update(Q_START).frame(robot.frame_id(HAND)).position.copy()
    goal = start + np.array([0.0, 0.5, 0.0])
    centre = 0.5 * (start + goal)
    radius = 0.06
    if moving:
        # Starts 0.25 m before the path (along x) and crosses it at 0.1 m/s, on the path at t = 2.5 s.
        velocity = np.array([0.1, 0.0, 0.0])
        return Scene(start, goal, np.array([0.6, 0.25, 0.0]), radius, centre - 2.5 * velocity, velocity)
    return Scene(start, goal, np.array([0.6, 0.25, 0.0]), radius, centre)


@dataclass
class VariantResult:
    """Time series and summary of one variant."""

    t: np.ndarray
    min_distance: np.ndarray
    reach_error: np.ndarray
    gaze_error_deg: np.ndarray
    router_mode: list[str]
    summary: dict
    detour_label: str = "router: detour via point"


def run_variant(name: str, duration: float, dt: float, progress: bool = False) -> VariantResult:
    """Simulate one variant on the kinematic double integrator (``--sim kinematic``)."""
    moving = name.startswith("moving")
    mode = name.split("_")[1]
    robot = ts.load_robot("panda")
    scene = make_scene(robot, moving)
    ball = Obstacle.sphere(scene.obstacle_radius, scene.obstacle_at(0.0), linear_velocity=scene.obstacle_velocity,
                           name="ball")
    avoid = CollisionDistance(robot, [ball], self_collision=True, safety_distance=SAFETY_DISTANCE,
                              influence_distance=INFLUENCE_DISTANCE, dt=dt, name="avoid")
    # Measures robot–obstacle distances only (self pairs are in `avoid`, not in the metric).
    meter = CollisionDistance(robot, [ball], self_collision=False, safety_distance=SAFETY_DISTANCE,
                              influence_distance=INFLUENCE_DISTANCE, name="meter")
    reach = ts.PositionTask(robot, HAND, scene.goal, kp=10.0, name="reach")
    gaze = ts.GazeTask(robot, scene.inspect, kp=10.0, name="gaze")
    posture = ts.PostureTask(robot, Q_START, kp=1.0, name="posture")
    # The environments' stack for this phase (taskstack.envs.stacks): avoidance (with the floor) > reach >
    # gaze, the posture a regularization in the last level; soft mode weights the levels 10⁻ᵏ.
    stack = build_stacks(robot, [PHASE], {"avoid": avoid, "reach": reach, "gaze": gaze}, posture, floor_guard(robot),
                         [ts.JointBounds(robot, dt)], mode=mode)[PHASE]
    # The hand's collision capsule is ~5 cm thick: route the hand point that much farther out.
    router = ViaPointRouter(clearance=SAFETY_DISTANCE + 0.08, margin=0.03)
    log_t, log_d, log_e, log_g, log_mode = [], [], [], [], []

    def before_step(t, q, v):
        centre = scene.obstacle_at(t)
        ball.set_pose(position=centre)
        kin = robot.update(q, v)
        hand = kin.frame(robot.frame_id(HAND)).position
        reach.set_target(router.reference(t, hand, scene.goal, [SphereRegion(centre, scene.obstacle_radius)]))
        log_t.append(t)
        log_d.append(float(np.min(meter.distances(kin))))
        log_e.append(float(np.linalg.norm(hand - scene.goal)))
        log_g.append(float(np.degrees(gaze.gaze_angle(kin))))
        log_mode.append(router.mode)

    traj = ts.simulate(stack, Q_START, dt=dt, duration=duration, before_step=before_step, progress=progress)
    failures = traj.solver_failures
    t = np.asarray(log_t)
    d = np.asarray(log_d)
    e = np.asarray(log_e)
    g = np.asarray(log_g)
    reached = np.flatnonzero(e < REACH_TOLERANCE)
    time_to_reach = float(t[reached[0]]) if reached.size else None
    summary = {
        "min_distance_m": float(d.min()),
        "safety_distance_m": SAFETY_DISTANCE,
        "final_reach_error_m": float(e[-1]),
        "final_gaze_error_deg": float(g[-1]),
        "time_to_reach_s": time_to_reach,
        "solver_failures": int(failures),
        "success": bool(d.min() >= SAFETY_DISTANCE - 0.005 and e[-1] < REACH_TOLERANCE
                        and g[-1] < GAZE_TOLERANCE_DEG and failures == 0),
        "detours": sum(m == "detour" for _, m in router.events),
    }
    return VariantResult(t, d, e, g, log_mode, summary)


def run_env_variant(name: str, duration: float, seed: int = 0, gif: Path | None = None,
                    robot: str = "panda", progress: bool = False) -> VariantResult:
    """Run one variant as an episode of the Gymnasium env in PyBullet (``robot``: ``"panda"`` or
    ``"ur5"``), driven by the scripted policy; ``progress``: a tqdm bar over the env steps (stderr).

    Logged per env step (t = step index × ``env.unwrapped.dt``, from the reset observation at t = 0):
    the env's ``min_distance_m``, ``reach_error_m``, ``gaze_error_deg``, ``tracking_error_rad`` and the
    policy's mode in effect from that observation on (``"detour"`` in ``router_mode`` while it is not
    ``"direct"``, so that the figures shade it as for the kinematic router).
    """
    import gymnasium as gym

    from taskstack import envs
    from taskstack.envs.core import SAFETY_DISTANCE as ENV_SAFETY_DISTANCE
    from taskstack.policies.scripted import ScriptedPolicy

    moving = name.startswith("moving")
    mode = name.split("_")[1]
    env_id = ENV_MOVING if moving else ENV_STATIC
    steps = max(1, int(round(duration / ENV_DT)))
    gym.register_envs(envs)
    env = gym.make(env_id, robot=robot, mode=mode, render_mode="rgb_array" if gif is not None else None,
                   distance_threshold=REACH_TOLERANCE, gaze_threshold_deg=GAZE_TOLERANCE_DEG, max_episode_steps=steps)
    try:
        dt = env.unwrapped.dt
        if abs(dt - ENV_DT) > 1e-9:
            raise RuntimeError(f"{env_id} steps {dt} s, the demo expects {ENV_DT} s (its episode length)")
        policy = ScriptedPolicy(env)
        obs, info = env.reset(seed=seed)
        policy.reset()
        infos, modes, frames = [info], [], []
        if gif is not None:
            frames.append(env.render())
        bar = tqdm(total=steps, desc=f"{name} (env steps)", unit="step", disable=not progress, leave=False)
        while True:
            action = policy(obs)
            modes.append(policy.mode)
            obs, _, terminated, truncated, info = env.step(action)
            bar.update()
            infos.append(info)
            if gif is not None:
                frames.append(env.render())
            if terminated or truncated:
                break
        bar.close()
    finally:
        env.close()
    modes.append(modes[-1])  # the final observation takes no decision
    t = dt * np.arange(len(infos))
    d = np.array([i["min_distance_m"] for i in infos])
    e = np.array([i["reach_error_m"] for i in infos])
    g = np.array([i["gaze_error_deg"] for i in infos])
    tracking = np.array([i["tracking_error_rad"] for i in infos])
    failures = sum(any(s != "optimal" for s in i["qp_status"].values()) for i in infos[1:])
    collisions = sum(bool(i["collision"]) for i in infos)
    reached = np.flatnonzero(e < REACH_TOLERANCE)
    time_to_reach = float(t[reached[0]]) if reached.size else None
    detours = sum(m == "climb" and prev != "climb" for prev, m in zip(["direct", *modes[:-1]], modes))
    summary = {
        "min_distance_m": float(d.min()),
        "safety_distance_m": ENV_SAFETY_DISTANCE,
        "final_reach_error_m": float(e[-1]),
        "final_gaze_error_deg": float(g[-1]),
        "time_to_reach_s": time_to_reach,
        "solver_failures": int(failures),
        "success": bool(infos[-1]["is_success"] and d.min() >= ENV_SAFETY_DISTANCE - 0.005
                        and collisions == 0 and failures == 0),
        "detours": int(detours),
        "joint_tracking_error_rad": float(tracking.max()),
        "collisions": int(collisions),
        "seed": int(seed),
        "env_id": env_id,
        "robot": robot,
        "steps": len(infos) - 1,
    }
    if gif is not None:
        write_gif(frames, gif, fps=1.0 / dt)
    router_mode = ["direct" if m == "direct" else "detour" for m in modes]
    return VariantResult(t, d, e, g, router_mode, summary, detour_label="policy: reference over the panel")


def plot_variant(name: str, res: VariantResult, path: Path) -> None:
    """Three stacked panels: distance with d_s, reach error, gaze angle error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    detour = np.array([m == "detour" for m in res.router_mode])
    for ax in axes:
        if detour.any():
            ax.fill_between(res.t, 0, 1, where=detour, transform=ax.get_xaxis_transform(), color="tab:orange",
                            alpha=0.12, label=res.detour_label)
    axes[0].plot(res.t, 100 * res.min_distance, color="tab:blue", label="min robot–obstacle distance")
    axes[0].axhline(100 * SAFETY_DISTANCE, color="tab:red", ls="--", label=f"d_s = {100 * SAFETY_DISTANCE:.0f} cm")
    axes[0].set_ylabel("distance (cm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].semilogy(res.t, 100 * np.maximum(res.reach_error, 1e-6), color="tab:green", label="‖p_hand − goal‖")
    axes[1].axhline(100 * REACH_TOLERANCE, color="gray", ls=":", label=f"reached: {100 * REACH_TOLERANCE:.0f} cm")
    axes[1].set_ylabel("reach error (cm)")
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].semilogy(res.t, np.maximum(res.gaze_error_deg, 1e-4), color="tab:purple", label="gaze angle error")
    axes[2].axhline(GAZE_TOLERANCE_DEG, color="gray", ls=":", label=f"{GAZE_TOLERANCE_DEG:g}°")
    axes[2].set_ylabel("gaze error (deg)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=8)
    s = res.summary
    fig.suptitle(f"{name}: min distance {100 * s['min_distance_m']:.1f} cm, final reach {1000 * s['final_reach_error_m']:.1f} mm, "
                 f"gaze {s['final_gaze_error_deg']:.2f}°, {'success' if s['success'] else 'FAILED'}", fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.1, right=0.97, top=0.94, bottom=0.07, hspace=0.12)  # tight_layout: 0.6 s a figure
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sim", choices=["kinematic", "pybullet"], default="kinematic",
                        help="kinematic double integrator (default) or the Gymnasium envs in PyBullet")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated time per variant (s)")
    parser.add_argument("--dt", type=float, default=0.01,
                        help="kinematic control period (s); the PyBullet envs keep their own rates")
    parser.add_argument("--seed", type=int, default=0, help="with --sim pybullet: the scene seed passed to reset")
    parser.add_argument("--variant", action="append", choices=VARIANTS, help="run only this variant (repeatable)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="progress lines and bars on stderr: the kernel compilation, the variants, each episode")
    parser.add_argument("--gif", action="store_true", help="with --sim pybullet: also write DIR/<variant>.gif")
    parser.add_argument("--robot", choices=["panda", "ur5"], default="panda",
                        help="with --sim pybullet: the env's robot (the kinematic demo is the Panda's)")
    args = parser.parse_args(argv)
    if args.robot != "panda" and args.sim != "pybullet":
        parser.error("--robot ur5 needs --sim pybullet (the kinematic demo's scene is built for the Panda)")
    args.out.mkdir(parents=True, exist_ok=True)
    tic = time.perf_counter()
    variants = args.variant or VARIANTS
    if args.progress:
        print(f"demo: {len(variants)} variant(s), --sim {args.sim}, writing {args.out}", file=sys.stderr, flush=True)
    precompile(progress=args.progress)  # once per machine and version; a no-op afterwards
    summary, results = {}, {}
    for name in tqdm(variants, desc="variants", unit="variant", disable=not args.progress):
        gif = args.out / f"{name}.gif" if (args.gif and args.sim == "pybullet") else None
        if args.sim == "pybullet":
            res = run_env_variant(name, args.duration, seed=args.seed, gif=gif, robot=args.robot,
                                  progress=args.progress)
        else:
            res = run_variant(name, args.duration, args.dt, args.progress)
        results[name] = res
        summary[name] = res.summary
        if not args.no_plots:
            plot_variant(name, res, args.out / f"{name}.png")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{'variant':<15}{'min d (cm)':>11}{'reach (mm)':>11}{'gaze (°)':>10}{'t_reach (s)':>12}{'fails':>7}  success")
    for name, s in summary.items():
        t_reach = "-" if s["time_to_reach_s"] is None else f"{s['time_to_reach_s']:.2f}"
        print(f"{name:<15}{100 * s['min_distance_m']:>11.2f}{1000 * s['final_reach_error_m']:>11.2f}"
              f"{s['final_gaze_error_deg']:>10.3f}{t_reach:>12}{s['solver_failures']:>7}  {s['success']}")
    if args.sim == "pybullet":
        print("joint tracking error (rad): " + ", ".join(f"{n} {s['joint_tracking_error_rad']:.2e}" for n, s in summary.items()))
    print(f"d_s = {100 * SAFETY_DISTANCE:.0f} cm; wrote {args.out} in {time.perf_counter() - tic:.1f} s")
    return {"summary": summary, "results": results}


if __name__ == "__main__":
    out = main()
    sys.exit(0 if all(s["success"] for s in out["summary"].values()) else 1)
