#!/usr/bin/env python
"""Benchmark one full control step (kinematics + task terms + QP solve) per case.

Each case runs its controller in closed loop on the kinematic double
integrator, timing every ``controller.step(q, v)`` call (the integration is
not timed) after a warm-up, and reports the median in microseconds.

Cases:
    ur5_task_points     the reference case of DESIGN.md section 5: UR5, 3 task points on tool0, soft.
    panda_pose_posture  Panda, pose as 3 task points on panda_hand + posture, soft.
    panda_strict3       Panda, strict hierarchy: pose (3 task points) > elbow position > posture,
                        joint bounds hard.
    panda_soft3         the same terms in soft mode (level weights 1, 1e-3, 1e-6).
    panda_collision     Panda, strict: collision avoidance (5 obstacles near the arm, all
                        self-collision pairs) > pose (3 task points) > posture, joint bounds hard.

Usage::

    python scripts/bench.py              # table with median, p10, p90
    python scripts/bench.py --json       # {"case": median_us, ...}
    python scripts/bench.py --case ur5_task_points --steps 5000 --solver quadprog

Timings are wall-clock on a shared machine: compare medians of repeated runs,
never single numbers.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Callable

import numpy as np
import pinocchio as pin

import taskstack as ts


def _ur5_task_points(solver: str):
    robot = ts.load_robot("ur5")
    q0 = np.full(robot.nq, np.pi / 2)
    kin = robot.update(q0)
    origin = kin.frame(robot.frame_id("tool0")).position
    target = pin.SE3(np.eye(3), origin + np.array([0.5, 0.0, 0.5]))
    task = ts.PoseTask(robot, "tool0", target, length=0.1, kp=3.0)
    return ts.SoftController(robot, [task], solver=solver), q0


def _panda_pose_posture(solver: str):
    robot = ts.load_robot("panda")
    q0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
    kin = robot.update(q0)
    fs = kin.frame(robot.frame_id("panda_hand"))
    target = pin.SE3(fs.rotation, fs.position + np.array([0.15, 0.2, -0.1]))
    pose = ts.PoseTask(robot, "panda_hand", target, length=0.1, kp=10.0)
    posture = ts.PostureTask(robot, q0, kp=1.0)
    return ts.SoftController(robot, [pose, posture], weights=[1.0, 1e-2], solver=solver), q0


def _panda_three_levels(mode: str):
    def build(solver: str):
        robot = ts.load_robot("panda")
        q0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
        kin = robot.update(q0)
        hand = kin.frame(robot.frame_id("panda_hand"))
        elbow = kin.frame(robot.frame_id("panda_link4"))
        pose = ts.PoseTask(robot, "panda_hand", pin.SE3(hand.rotation, hand.position + np.array([0.15, 0.2, -0.1])),
                           length=0.1, kp=10.0)
        elbow_task = ts.PositionTask(robot, "panda_link4", elbow.position + np.array([0.0, 0.1, 0.05]), kp=5.0)
        posture = ts.PostureTask(robot, q0, kp=1.0)
        bounds = ts.JointBounds(robot, dt=0.01)
        stack = ts.TaskStack(robot, [pose, elbow_task, posture], hard=[bounds], mode=mode, solver=solver)
        return stack, q0

    return build


def _panda_collision(solver: str):
    from taskstack.collision import CollisionDistance, Obstacle

    robot = ts.load_robot("panda")
    q0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
    kin = robot.update(q0)
    hand = kin.frame(robot.frame_id("panda_hand"))
    elbow = kin.frame(robot.frame_id("panda_link4")).position
    obstacles = [
        Obstacle.sphere(0.05, hand.position + np.array([0.0, 0.15, 0.05])),
        Obstacle.sphere(0.08, hand.position + np.array([0.12, -0.12, 0.0])),
        Obstacle.box([0.1, 0.1, 0.1], pin.SE3(np.eye(3), elbow + np.array([0.0, 0.18, 0.0]))),
        Obstacle.capsule(0.04, 0.3, pin.SE3(np.eye(3), elbow + np.array([0.15, -0.1, 0.1]))),
        Obstacle.sphere(0.1, np.array([0.0, 0.0, 1.3])),
    ]
    avoid = CollisionDistance(robot, obstacles, self_collision=True)
    pose = ts.PoseTask(robot, "panda_hand", pin.SE3(hand.rotation, hand.position + np.array([0.1, 0.25, -0.05])),
                       length=0.1, kp=10.0)
    posture = ts.PostureTask(robot, q0, kp=1.0)
    stack = ts.TaskStack(robot, [[avoid], [pose], [posture]], hard=[ts.JointBounds(robot, dt=0.01)], solver=solver)
    return stack, q0


CASES: dict[str, Callable] = {
    "ur5_task_points": _ur5_task_points,
    "panda_pose_posture": _panda_pose_posture,
    "panda_strict3": _panda_three_levels("strict"),
    "panda_soft3": _panda_three_levels("soft"),
    "panda_collision": _panda_collision,
}


def run_case(build: Callable, solver: str, steps: int, warmup: int, dt: float = 0.01) -> np.ndarray:
    """Time ``steps`` closed-loop control steps; returns per-step times in µs."""
    controller, q = build(solver)
    robot = controller.robot
    v = np.zeros(robot.nv)
    times = np.empty(steps)
    clock = time.perf_counter
    for k in range(warmup + steps):
        t0 = clock()
        out = controller.step(q, v)
        t1 = clock()
        if k >= warmup:
            times[k - warmup] = (t1 - t0) * 1e6
        q, v = ts.integrate(robot.model, q, v, out.qdd, dt)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print only {case: median_us} as JSON")
    parser.add_argument("--case", action="append", choices=sorted(CASES), help="run only this case (repeatable)")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per case (default 3000)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps first (default 200)")
    parser.add_argument("--solver", default=ts.DEFAULT_SOLVER,
                        help=f"QP back-end (default {ts.DEFAULT_SOLVER}; e.g. proxqp, daqp, quadprog)")
    args = parser.parse_args(argv)

    results = {}
    for name in args.case or list(CASES):
        times = run_case(CASES[name], args.solver, args.steps, args.warmup)
        results[name] = times
    if args.json:
        print(json.dumps({name: round(float(np.median(t)), 2) for name, t in results.items()}))
        return 0
    print(f"python {platform.python_version()}, numpy {np.__version__}, pinocchio {pin.__version__}, "
          f"solver {args.solver}, {args.steps} steps after {args.warmup} warm-up, machine {platform.machine()}")
    print(f"{'case':<22}{'median µs':>10}{'p10':>8}{'p90':>8}")
    for name, t in results.items():
        print(f"{name:<22}{np.median(t):>10.1f}{np.percentile(t, 10):>8.1f}{np.percentile(t, 90):>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
