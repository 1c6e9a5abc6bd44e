#!/usr/bin/env python
"""Benchmark one full control step (kinematics + task terms + QP solve) per case, optionally against pink.

Each case runs its controller in closed loop on the kinematic double
integrator (δt = 0.01 s), timing every ``controller.step(q, v)`` call (the
integration is not timed) after a warm-up, and reports the median in
microseconds.

Cases:
    ur5_task_points           the reference case of the design document (section 5): UR5, pose of tool0 as
                              3 task points, soft.
    panda_pose_posture        Panda, pose of panda_hand as 3 task points + posture, soft.
    panda_pose_posture_bounds the same, with joint position/velocity/acceleration bounds hard (one QP).
    panda_strict3             Panda, strict hierarchy: pose (3 task points) > elbow position > posture,
                              joint bounds hard.
    panda_soft3               the same terms in soft mode (level weights 1, 1e-3, 1e-6).
    panda_collision           Panda, strict: collision avoidance (5 obstacles near the arm, all
                              self-collision pairs) > pose (3 task points) > posture, joint bounds hard.
    panda_collision_one_row   the same with ``witness_gap=0``: one row per pair in range (the default
                              also gives a pair's other local witnesses within 3 cm rows of their own,
                              about twice the rows here); the problem size of engines without them.

``--compare`` also times pink (velocity-level differential IK on Pinocchio, its
QP solved by daqp through qpsolvers), in the same process, interleaved with
each case in blocks of ``--block`` steps so that the host's speed, which varies
from run to run, affects both alike. Pink runs in closed loop as its users run
it: per step ``configuration.update(q)`` (Jacobians and frame placements) and
``pink.solve_ik`` are timed, ``q ← q ⊕ v δt`` is not. Its problems, with the
same robot model, start configuration and targets as the cases:

    pink_ur5_frame                  UR5, FrameTask on tool0 (no limits, as ur5_task_points).
    pink_panda_pose_posture         Panda, FrameTask on panda_hand + PostureTask (no limits).
    pink_panda_pose_posture_limits  the same + ConfigurationLimit + VelocityLimit (pink's default limits).

Pink's costs (``PINK_*_COST``) make its problems rest about where the cases
do; its task gains are 1 (pink's dead-beat default). ``ratio`` = taskstack
median / pink median per step ("× pink"): below 1, taskstack's step is faster. The 3-level
and collision cases have no pink counterpart (pink has no strict hierarchy);
their ratio is to the nearest pink problem, pose + posture + limits, and is
marked ``same_problem: false``: a scale for the host, not a like-for-like.

Usage::

    python scripts/bench.py                          # table with median, p10, p90
    python scripts/bench.py --compare                # ... and pink's median and the ratio per case
    python scripts/bench.py --compare --json         # the JSON document only (setup, params, cases)
    python scripts/bench.py --case ur5_task_points --steps 5000 --solver quadprog

The peer installs with the project's ``[bench]`` extra (``pip install -e ".[bench]"``).
Timings are wall-clock on a shared machine: compare ratios and medians of
repeated runs, never single numbers.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

import taskstack as ts
from _common import add_document_arguments, emit_document, json_safe, machine_setup, setup_line

#: Control period of the closed loops (s).
DT = 0.01
#: QP solver pink is given (through qpsolvers).
PEER_SOLVER = "daqp"
#: Distributions whose versions the output records.
VERSIONS = ("taskstack", "numpy", "numba", "pin", "daqp", "qpsolvers", "pin-pink")

_clock = time.perf_counter

PANDA_Q0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
#: Offset of the Panda hand target from its start position (m, world frame); orientation kept.
PANDA_HAND_OFFSET = np.array([0.15, 0.2, -0.1])
#: Offset of the UR5 tool0 target from its start position (m, world frame); orientation: identity.
UR5_TOOL_OFFSET = np.array([0.5, 0.0, 0.5])
#: Task-point length of the pose tasks (m); pink's orientation cost uses the same scale (cost/rad).
POSE_LENGTH = 0.1
#: Posture weight in the soft pose + posture cases (squared-norm weight of the posture term).
POSTURE_WEIGHT = 1e-2
#: Gains of the cases' pose and posture tasks (1/s²).
POSE_KP, POSTURE_KP = 10.0, 1.0
# pink's costs, chosen so that pink's problem rests about where the case does. At rest (v = 0) a case's QP
# trades ``‖J q̈ − kp e‖²`` of its three task points (each sees the frame's translation t; together they see
# a rotation θ as about ``2 l² ‖θ‖²``) against ``POSTURE_WEIGHT ‖q̈ − kp_p (q₀ − q)‖²``: it rests where
# ``kp (3 J_tᵀ t + 2 l² J_ωᵀ θ) ≈ POSTURE_WEIGHT kp_p (q₀ − q)``. Pink (gain 1) rests where
# ``c_t² J_tᵀ t + c_ω² J_ωᵀ θ = c_p² (q₀ − q)``: the same equation with the costs below. (The points also
# couple t and θ, their centroid being off the frame origin; pink's diagonal cost has no such term, so the
# Panda's rest poses differ by a few mm and hundredths of a rad.)
PINK_POSITION_COST = float(np.sqrt(3.0))  # /m
PINK_ORIENTATION_COST = float(np.sqrt(2.0)) * POSE_LENGTH  # /rad
PINK_POSTURE_COST = float(np.sqrt(POSTURE_WEIGHT * POSTURE_KP / POSE_KP))  # /rad


# ----------------------------------------------------------------------------------------------
# Closed loops: one step() = one timed control step + the untimed integration
# ----------------------------------------------------------------------------------------------


class TaskStackLoop:
    """A taskstack controller on the kinematic double integrator (semi-implicit Euler, δt = ``dt`` s).

    Attributes:
        q, v: Current configuration (rad) and velocity (rad/s).
        frame, target: The frame whose pose the case regulates and its target (world frame).
    """

    def __init__(self, controller, q0: np.ndarray, frame: str, target: pin.SE3, dt: float = DT):
        self.controller = controller
        self.model = controller.robot.model
        self.q = np.array(q0, dtype=float)
        self.v = np.zeros(self.model.nv)
        self.frame, self.target, self.dt = frame, target, dt

    def step(self) -> float:
        """One control step: returns the time of ``controller.step(q, v)`` in µs, then integrates."""
        t0 = _clock()
        out = self.controller.step(self.q, self.v)
        t1 = _clock()
        self.q, self.v = ts.integrate(self.model, self.q, self.v, out.qdd, self.dt)
        return (t1 - t0) * 1e6


class PinkLoop:
    """Pink's differential IK in closed loop: ``v = solve_ik(...)``, ``q ← q ⊕ v δt``.

    Timed per step: ``configuration.update(q)`` (forward kinematics, Jacobians,
    frame placements) and ``pink.solve_ik`` (task terms, limits, QP) — what a
    taskstack step does on its side.

    Attributes:
        q: Current configuration (rad).
        frame, target: The regulated frame and its target (world frame).
    """

    def __init__(self, model: pin.Model, q0: np.ndarray, tasks: list, limits: list, frame: str,
                 target: pin.SE3, dt: float = DT, solver: str = PEER_SOLVER):
        import pink

        self._solve_ik = pink.solve_ik
        self.model = model
        self.configuration = pink.Configuration(model, model.createData(), np.array(q0, dtype=float))
        self.tasks, self.limits = tasks, limits
        self.q = np.array(q0, dtype=float)
        self.frame, self.target, self.dt, self.solver = frame, target, dt, solver

    def step(self) -> float:
        """One control step: returns the time of the kinematics update + ``solve_ik`` in µs, then integrates."""
        conf = self.configuration
        t0 = _clock()
        conf.update(self.q)
        v = self._solve_ik(conf, self.tasks, self.dt, solver=self.solver, limits=self.limits)
        t1 = _clock()
        self.q = conf.integrate(v, self.dt)
        return (t1 - t0) * 1e6


# ----------------------------------------------------------------------------------------------
# The problems: start configuration and targets shared by a case and its pink counterpart
# ----------------------------------------------------------------------------------------------


def _ur5_start():
    robot = ts.load_robot("ur5")
    q0 = np.full(robot.nq, np.pi / 2)
    origin = robot.update(q0).frame(robot.frame_id("tool0")).position
    return robot, q0, "tool0", pin.SE3(np.eye(3), origin + UR5_TOOL_OFFSET)


def _panda_start():
    robot = ts.load_robot("panda")
    q0 = PANDA_Q0.copy()
    hand = robot.update(q0).frame(robot.frame_id("panda_hand"))
    return robot, q0, "panda_hand", pin.SE3(hand.rotation, hand.position + PANDA_HAND_OFFSET)


def _ur5_task_points(solver: str) -> TaskStackLoop:
    robot, q0, frame, target = _ur5_start()
    task = ts.PoseTask(robot, frame, target, length=POSE_LENGTH, kp=3.0)
    return TaskStackLoop(ts.SoftController(robot, [task], solver=solver), q0, frame, target)


def _panda_pose_posture(solver: str) -> TaskStackLoop:
    robot, q0, frame, target = _panda_start()
    pose = ts.PoseTask(robot, frame, target, length=POSE_LENGTH, kp=POSE_KP)
    posture = ts.PostureTask(robot, q0, kp=POSTURE_KP)
    controller = ts.SoftController(robot, [pose, posture], weights=[1.0, POSTURE_WEIGHT], solver=solver)
    return TaskStackLoop(controller, q0, frame, target)


def _panda_pose_posture_bounds(solver: str) -> TaskStackLoop:
    robot, q0, frame, target = _panda_start()
    pose = ts.PoseTask(robot, frame, target, length=POSE_LENGTH, kp=POSE_KP)
    posture = ts.PostureTask(robot, q0, kp=POSTURE_KP)
    level = ts.Level([pose, posture], weights=[1.0, POSTURE_WEIGHT])
    stack = ts.TaskStack(robot, [level], hard=[ts.JointBounds(robot, dt=DT)], solver=solver)
    return TaskStackLoop(stack, q0, frame, target)


def _panda_three_levels(mode: str) -> Callable[[str], TaskStackLoop]:
    def build(solver: str) -> TaskStackLoop:
        robot, q0, frame, target = _panda_start()
        elbow = robot.update(q0).frame(robot.frame_id("panda_link4")).position
        pose = ts.PoseTask(robot, frame, target, length=POSE_LENGTH, kp=POSE_KP)
        elbow_task = ts.PositionTask(robot, "panda_link4", elbow + np.array([0.0, 0.1, 0.05]), kp=5.0)
        posture = ts.PostureTask(robot, q0, kp=POSTURE_KP)
        bounds = ts.JointBounds(robot, dt=DT)
        stack = ts.TaskStack(robot, [pose, elbow_task, posture], hard=[bounds], mode=mode, solver=solver)
        return TaskStackLoop(stack, q0, frame, target)

    return build


def _panda_collision(solver: str, witness_gap: float | None = None) -> TaskStackLoop:
    from taskstack.collision import CollisionDistance, Obstacle

    robot, q0, frame, _ = _panda_start()
    kin = robot.update(q0)
    hand = kin.frame(robot.frame_id(frame))
    elbow = kin.frame(robot.frame_id("panda_link4")).position
    obstacles = [
        Obstacle.sphere(0.05, hand.position + np.array([0.0, 0.15, 0.05])),
        Obstacle.sphere(0.08, hand.position + np.array([0.12, -0.12, 0.0])),
        Obstacle.box([0.1, 0.1, 0.1], pin.SE3(np.eye(3), elbow + np.array([0.0, 0.18, 0.0]))),
        Obstacle.capsule(0.04, 0.3, pin.SE3(np.eye(3), elbow + np.array([0.15, -0.1, 0.1]))),
        Obstacle.sphere(0.1, np.array([0.0, 0.0, 1.3])),
    ]
    gap = {} if witness_gap is None else {"witness_gap": witness_gap}
    avoid = CollisionDistance(robot, obstacles, self_collision=True, **gap)
    target = pin.SE3(hand.rotation, hand.position + np.array([0.1, 0.25, -0.05]))
    pose = ts.PoseTask(robot, frame, target, length=POSE_LENGTH, kp=POSE_KP)
    posture = ts.PostureTask(robot, q0, kp=POSTURE_KP)
    stack = ts.TaskStack(robot, [[avoid], [pose], [posture]], hard=[ts.JointBounds(robot, dt=DT)], solver=solver)
    return TaskStackLoop(stack, q0, frame, target)


def _pink_ur5_frame(solver: str = PEER_SOLVER) -> PinkLoop:
    from pink.tasks import FrameTask

    robot, q0, frame, target = _ur5_start()
    task = FrameTask(frame, position_cost=PINK_POSITION_COST, orientation_cost=PINK_ORIENTATION_COST)
    task.set_target(target)
    return PinkLoop(robot.model, q0, [task], [], frame, target, solver=solver)


def _pink_panda(with_limits: bool) -> Callable[..., PinkLoop]:
    def build(solver: str = PEER_SOLVER) -> PinkLoop:
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        robot, q0, frame, target = _panda_start()
        pose = FrameTask(frame, position_cost=PINK_POSITION_COST, orientation_cost=PINK_ORIENTATION_COST)
        pose.set_target(target)
        posture = PostureTask(cost=PINK_POSTURE_COST)
        posture.set_target(q0)
        limits = [ConfigurationLimit(robot.model), VelocityLimit(robot.model)] if with_limits else []
        return PinkLoop(robot.model, q0, [pose, posture], limits, frame, target, solver=solver)

    return build


@dataclass(frozen=True)
class Case:
    """A benchmark case: its taskstack loop, the pink problem it is compared with, and whether that is
    the same problem (``same_problem``) or only the nearest one (a scale for the host)."""

    description: str
    build: Callable[[str], TaskStackLoop]
    peer: str
    same_problem: bool


#: pink problems: name → (description, builder).
PEERS: dict[str, tuple[str, Callable[..., PinkLoop]]] = {
    "pink_ur5_frame": ("UR5, FrameTask on tool0", _pink_ur5_frame),
    "pink_panda_pose_posture": ("Panda, FrameTask on panda_hand + PostureTask", _pink_panda(False)),
    "pink_panda_pose_posture_limits": ("Panda, FrameTask + PostureTask, configuration + velocity limits",
                                       _pink_panda(True)),
}

CASES: dict[str, Case] = {
    "ur5_task_points": Case("UR5, pose as 3 task points, soft", _ur5_task_points, "pink_ur5_frame", True),
    "panda_pose_posture": Case("Panda, pose as 3 task points + posture, soft", _panda_pose_posture,
                               "pink_panda_pose_posture", True),
    "panda_pose_posture_bounds": Case("Panda, pose + posture, soft, joint bounds hard", _panda_pose_posture_bounds,
                                      "pink_panda_pose_posture_limits", True),
    "panda_strict3": Case("Panda, strict: pose > elbow position > posture, joint bounds hard",
                          _panda_three_levels("strict"), "pink_panda_pose_posture_limits", False),
    "panda_soft3": Case("Panda, the same terms, soft", _panda_three_levels("soft"),
                        "pink_panda_pose_posture_limits", False),
    "panda_collision": Case("Panda, strict: avoidance (5 obstacles, all self pairs) > pose > posture",
                            _panda_collision, "pink_panda_pose_posture_limits", False),
    "panda_collision_one_row": Case("the same, one row per pair (witness_gap=0)",
                                    lambda solver: _panda_collision(solver, witness_gap=0.0),
                                    "pink_panda_pose_posture_limits", False),
}


# ----------------------------------------------------------------------------------------------
# Timing
# ----------------------------------------------------------------------------------------------


def time_interleaved(loops: Sequence, steps: int, warmup: int, block: int) -> list[np.ndarray]:
    """Run the closed loops side by side and return each one's per-step times (µs).

    Every loop first runs ``warmup`` untimed steps, then the loops take turns
    in blocks of ``block`` steps until each has ``steps`` timed ones, so that
    a change of the host's speed during the run affects them alike.
    """
    for loop in loops:
        for _ in range(warmup):
            loop.step()
    times = [np.empty(steps) for _ in loops]
    for start in range(0, steps, block):
        stop = min(start + block, steps)
        for loop, t in zip(loops, times):
            for k in range(start, stop):
                t[k] = loop.step()
    return times


def run_case(build: Callable[[str], TaskStackLoop], solver: str, steps: int, warmup: int) -> np.ndarray:
    """Time ``steps`` closed-loop control steps of one case alone; returns per-step times in µs."""
    return time_interleaved([build(solver)], steps, warmup, block=steps)[0]


def _stats(times: np.ndarray) -> dict:
    return {"median_us": float(np.median(times)), "p10_us": float(np.percentile(times, 10)),
            "p90_us": float(np.percentile(times, 90))}


def bench_case(name: str, solver: str, steps: int, warmup: int, compare: bool, block: int) -> dict:
    """Benchmark one case (with its pink problem, interleaved, if ``compare``).

    Returns:
        ``median_us``, ``p10_us``, ``p90_us`` of the taskstack step; with ``compare`` also ``peer``
        (pink problem name), ``same_problem``, ``peer_median_us``, ``peer_p10_us``, ``peer_p90_us``
        and ``ratio`` = ``median_us / peer_median_us`` (below 1: faster than pink); else those are None.
    """
    case = CASES[name]
    out = {"description": case.description, "peer": None, "same_problem": None, "peer_median_us": None,
           "peer_p10_us": None, "peer_p90_us": None, "ratio": None}
    if not compare:
        out.update(_stats(run_case(case.build, solver, steps, warmup)))
        return out
    ours, theirs = time_interleaved([case.build(solver), PEERS[case.peer][1]()], steps, warmup, block)
    mine, peer = _stats(ours), _stats(theirs)
    out.update(mine)
    out.update(peer=case.peer, same_problem=case.same_problem, peer_median_us=peer["median_us"],
               peer_p10_us=peer["p10_us"], peer_p90_us=peer["p90_us"],
               ratio=mine["median_us"] / peer["median_us"])
    return out


def _require_pink() -> None:
    try:
        import pink  # noqa: F401
    except ImportError as exc:
        raise SystemExit("--compare needs pink: pip install pin-pink "
                         '(or the project\'s extra: pip install -e ".[bench]")') from exc


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_document_arguments(parser, progress=False)
    parser.add_argument("--case", action="append", choices=list(CASES), help="run only this case (repeatable)")
    parser.add_argument("--compare", action="store_true",
                        help="also time pink on each case's problem, interleaved, and report the ratio")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per case (default 3000)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps first (default 200)")
    parser.add_argument("--block", type=int, default=50,
                        help="with --compare: steps per turn of taskstack and pink (default 50)")
    parser.add_argument("--solver", default=ts.DEFAULT_SOLVER,
                        help=f"QP back-end (default {ts.DEFAULT_SOLVER}; e.g. proxqp, daqp, quadprog)")
    args = parser.parse_args(argv)
    for name in ("steps", "block"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.warmup < 0:
        parser.error(f"--warmup must be >= 0, got {args.warmup}")
    if args.solver not in ts.available_solvers():
        parser.error(f"unknown --solver {args.solver!r}; available: {', '.join(ts.available_solvers())}")
    return args


def print_table(doc: dict) -> None:
    """Readable table of the document: setup line, parameters, one row per case."""
    p = doc["params"]
    print(setup_line(doc["setup"]))
    line = (f"{p['steps']} timed steps after {p['warmup']} warm-up per case, δt {p['dt_s']} s closed loop, "
            f"median per step; taskstack solver {p['solver']}")
    if p["compare"]:
        line += (f"; pink (solver {p['peer_solver']}) interleaved in blocks of {p['block']} steps; "
                 "× pink = taskstack / pink time per step (< 1: faster)")
    print(line)
    head = f"{'case':<27}{'median µs':>10}{'p10':>8}{'p90':>8}"
    if p["compare"]:
        head += f"{'pink µs':>9}{'× pink':>8}  pink problem"
    print(head)
    for name, r in doc["cases"].items():
        row = f"{name:<27}{r['median_us']:>10.1f}{r['p10_us']:>8.1f}{r['p90_us']:>8.1f}"
        if r["ratio"] is not None:
            note = "" if r["same_problem"] else " (nearest; not the same problem)"
            row += f"{r['peer_median_us']:>9.1f}{r['ratio']:>8.2f}  {r['peer']}{note}"
        print(row)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the benchmark; returns the JSON document (``setup``, ``params``, ``peers``, ``cases[name]``)."""
    args = parse_args(argv)
    from taskstack.precompile import precompile

    precompile()  # compile before timing (stderr; a no-op once done on this machine)
    if args.compare:
        _require_pink()
    names = list(dict.fromkeys(args.case or CASES))
    setup = machine_setup(VERSIONS)
    cases = {name: bench_case(name, args.solver, args.steps, args.warmup, args.compare, args.block) for name in names}
    setup["load_average_end"] = machine_setup(())["load_average"]
    doc = json_safe({
        "setup": setup,
        "params": {"steps": args.steps, "warmup": args.warmup, "dt_s": DT, "solver": args.solver,
                   "compare": args.compare, "block": args.block if args.compare else None,
                   "peer_solver": PEER_SOLVER if args.compare else None,
                   "ratio": "median_us / peer_median_us (below 1: taskstack's step is faster than pink's)"},
        "peers": {name: PEERS[name][0] for name in dict.fromkeys(CASES[n].peer for n in names)} if args.compare else {},
        "cases": cases,
    })
    emit_document(doc, args.out, args.json, print_table)
    return doc


if __name__ == "__main__":
    main()
    sys.exit(0)
