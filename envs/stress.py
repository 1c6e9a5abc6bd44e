r"""The project's own stress run: seeded randomized episodes and the figures that say whether anything broke.

Three parts, each a sum over independent, seeded work units (the figures do not depend on how many
processes run them, nor in which order):

**Kinematic episodes** (taskstack only, the double integrator of :func:`taskstack.integrate`).
Episode ``i`` draws everything from ``numpy.random.default_rng([seed, 0, i])``:

* robot: every name of :data:`taskstack.KNOWN_ROBOTS`, in turn (episode ``i`` uses robot
  ``i mod R``); controller: ``strict``, ``soft`` or ``switching`` in turn (``⌊i/R⌋ mod 3``) — a
  :class:`~taskstack.TaskStack` in either mode, or a :class:`~taskstack.SwitchingController` between
  two stacks over the same terms in different orders (each strict or soft), switching on
  :class:`~taskstack.TimeElapsed` / :class:`~taskstack.ErrorBelow` with blends of 0–0.3 s;
* dt log-uniform in [1 ms, 0.1 s]; 20–200 control steps (0.2–3 s of simulated time);
* 1–4 levels of 1–2 task terms: position, pose, orientation, posture, and gaze where the robot has a
  default camera (:data:`taskstack.DEFAULT_CAMERAS`), on the end frame or a frame in mid-chain; gains
  ``k_p`` log-uniform in [1, 1e4] (``k_d = 2√k_p``), task weights log-uniform in [1e-3, 1e3];
* targets (:data:`TARGET_KINDS`): ``inside`` (the frame's pose at a random configuration), ``edge``
  (at the frame's reach radius from the shoulder, measured over random configurations), ``far``
  (2–10 reach radii away; a posture 0.5–2 rad beyond the joint limits) and ``moving`` (a circle of
  5–40 cm at 0.5–3 m/s, with the reference's velocity and acceleration);
* starts (:data:`START_KINDS`): ``random``, ``singular`` (UR3/5/10: wrist ``q₅ = 0`` and/or elbow
  ``q₃ = 0``; Panda: joint 4 at its upper limit; the others: the neutral configuration, an outstretched
  arm) and ``at_limit`` (a random subset of the joints exactly at a position limit); velocities up to
  half the velocity limits, made *viable* (a joint moving towards a limit can still stop before it at
  the bounds' deceleration: ``v² ≤ 2 a (q_max − q)``), since no controller can keep a non-viable
  start inside its limits;
* hard :class:`~taskstack.JointBounds` for the episode's dt (acceleration limit log-uniform in
  [2, 50] rad/s²) in every stack;
* in 60 % of the episodes an avoidance level (:class:`~taskstack.CollisionDistance`, ``d_s`` in
  [1, 8] cm, level 1 in 80 % of them, else lower) over 1–3 obstacles (:data:`SHAPE_KINDS`: sphere,
  capsule, box, cylinder) placed near the path from the frame to its target, static or moving at up
  to 0.5 m/s (and 0.5 rad/s), with the robot's self-collision pairs in 30 % of them; every pair starts
  at least ``d_s`` + 1 cm apart.

Per control step it records:

* ``non_finite``: a NaN or inf in q̈ (the controllers promise never to return one);
* ``exceptions``: by type (the episode stops at the first);
* ``level_statuses``, ``step_statuses``: level statuses and step statuses other than ``optimal``, by
  status (figures, not failures: a status that says why is the promise);
* ``bound_violations``: ``acceleration_rows`` — q̈ outside the rows ``bounds.compute(kin)`` of that
  step by more than :data:`BOUND_TOLERANCE` (relative to ``max(1, |bound|)``); ``position`` and
  ``velocity`` — the integrated ``q⁺``, ``v⁺`` outside ``[q_min, q_max]``, ``|v| ≤ v_max`` by as much;
* ``false_optimal_rows``: a level reported ``optimal`` whose inequality rows the stack's q̈ violates by
  more than its reported slack plus :data:`ROW_TOLERANCE` (relative to the row's size
  ``‖C_i‖₁‖q̈‖∞ + |bound| + 1``);
* collision margins: ``min over steps (d − d_s)`` per obstacle shape kind (``self`` for the robot's
  own pairs; distances of :meth:`~taskstack.CollisionDistance.distances`, a cylinder as its enclosing
  capsule), split by ``feasible`` — the avoidance level reported ``optimal`` and zero slack
  (:attr:`~taskstack.LevelReport.feasible`) at every step of the episode, and the applied q̈ held its
  rows (to :data:`ROW_TOLERANCE`; a blend of two phases applies a mix the reports do not cover) —
  or ``infeasible``. ``feasible_below_margin`` counts feasible episodes whose margin went below
  ``−MARGIN_TOLERANCE`` (5 mm).

**The reference check.** At one random step per episode, and at every step where a level reports
``infeasible``, the active stack is solved again by :func:`taskstack.reference.reference_solve` (explicit
locks, three generic QP solvers) at the same kinematics, right after the stack's own solve:

* ``false_optimal_residual``: a level reported ``optimal`` (and every level above it too) whose
  residual differs from the reference's by more than :data:`RESIDUAL_TOLERANCE` × ``max(1, ‖r_k‖ max√w)``
  (``r_k`` the level's task targets, as in the project's hierarchy tests); levels the reference could
  not solve are skipped (``reference_unsolved``), and so is a level where the stack's q̈ is a feasible
  point of the reference's own level problem with a lower objective
  (:func:`taskstack.reference.improves_on`: the reference's QP methods stalled; ``reference_suboptimal``,
  a figure, not a failure);
* ``feasible_reported_infeasible``: a level reported ``infeasible`` below the first level of a strict
  stack (the nullspace construction keeps ``z = 0`` feasible there: the levels above already hold every
  lock), or on any level the reference solved.

**Env episodes.** Every given id (default: :data:`taskstack.envs.ENV_IDS`; the script adds the residual
ids of :mod:`taskstack.policies.residual`) × robot with an env setup × action mode (``references``,
``joint`` where the id has it) × stack mode (``strict``, ``soft``) × action pattern
(:data:`PATTERNS`; with ``env_combos="pairwise"``, a short run's knob, each id takes every robot × action
mode once, its stack mode alternating, so that each id still meets every pair of robot, action mode and
stack mode where it has two action modes): ``random`` (uniform in [−1, 1]), ``plus`` (all +1), ``minus`` (all −1),
``alternating`` (all +1, then all −1, ...) and ``switch`` (the switch scores name a new phase every
step, the rest random; without switch scores — ``Reach-v0``, the joint mode — random signs every step).
Episode ``e`` of id ``j`` uses ``reset(seed)`` and actions from ``default_rng([seed, 1, j, e])``;
episodes run to termination or truncation. Per env step: ``non_finite`` (NaN/inf in the observation or
the reward), ``exceptions`` by type, non-optimal ``info["qp_status"]`` entries by status, measured limit
violations (``info["joint_speed_ratio_max"]`` > :data:`SPEED_RATIO_LIMIT` or
``info["joint_position_excess_rad"]`` > :data:`POSITION_EXCESS_LIMIT`), collisions, and, in scenes with a
panel, ``min (d − d_s)`` over the episode's control steps (the avoidance term's rows at each control
step's measured state) and env steps (``info["min_distance_m"]``). An env episode is ``feasible`` if
its ``avoid`` level was ``optimal`` with zero slack at every control step and the applied q̈ held the
avoidance rows; the joint mode has no avoidance (``no_avoidance``). The level reports are read by
wrapping the env's controller (``env.unwrapped.execution.controller``) in a recorder that passes every
call through.

**Make/close cycles.** Per id, one warm-up cycle, then ``cycles`` times ``gym.make`` (robots in turn) +
``reset`` + ``step`` + ``close``. Leaks: PyBullet connections still connected after ``close``
(``pybullet.getConnectionInfo`` of each env's client id, and all connected clients at the end), file
descriptors (``/proc/self/fd``) and resident memory (``/proc/self/statm``) after the cycles minus before
(memory is a failure only above :data:`RSS_GROWTH_LIMIT_MB`).

:func:`run` returns the summary (a JSON-ready dict); :func:`failures` lists its failure counts, all of
which must be zero. Use ``scripts/stress.py``.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable, Mapping, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

import taskstack as ts
from taskstack.reference import improves_on, reference_solve

__all__ = ["PATTERNS", "SHAPE_KINDS", "START_KINDS", "TARGET_KINDS", "StressConfig", "default_env_ids", "env_episode",
           "env_robots", "failures", "format_summary", "kinematic_episode", "run"]

#: Action patterns of the env episodes (module docstring).
PATTERNS = ("random", "plus", "minus", "alternating", "switch")
#: Obstacle shape kinds of the kinematic episodes.
SHAPE_KINDS = ("sphere", "capsule", "box", "cylinder")
#: Start kinds and target kinds of the kinematic episodes.
START_KINDS = ("random", "singular", "at_limit")
TARGET_KINDS = ("inside", "edge", "far", "moving")
CONTROLLERS = ("strict", "soft", "switching")
TASK_KINDS = ("position", "pose", "orientation", "posture", "gaze")

#: q̈ against the joint-bound rows, q⁺ and v⁺ against the limits: relative to max(1, |bound|).
BOUND_TOLERANCE = 1e-9
#: A level's inequality rows at the stack's q̈, beyond the level's slack: relative to the row's size.
ROW_TOLERANCE = 1e-7
#: A level's residual against the reference's, relative to max(1, ‖r_k‖ max√w) (the hierarchy tests' rule).
RESIDUAL_TOLERANCE = 1e-6
#: How far below d_s (m) a feasible scene may go.
MARGIN_TOLERANCE = 5e-3
#: Measured limits of the env episodes: |v|/v_max (unitless) and position excess (rad).
SPEED_RATIO_LIMIT = 1.1
POSITION_EXCESS_LIMIT = 2e-3
#: Growth of resident memory (MB) over the make/close cycles of one id above which it counts as a leak.
RSS_GROWTH_LIMIT_MB = 200.0
#: Examples kept per failure kind (with what reproduces them).
MAX_EXAMPLES = 5
#: Ways an id's env episodes cycle through (robot, action mode, stack mode) (:class:`StressConfig`).
ENV_COMBOS = ("all", "pairwise")
#: Work-unit sizes: kinematic episodes and env episodes per unit (a unit makes its env once).
KINEMATIC_UNIT = 25
ENV_UNIT = 50


@dataclass(frozen=True)
class StressConfig:
    """What to run.

    Attributes:
        seed: Root seed; every episode's generator derives from it and its index.
        episodes: Kinematic episodes.
        env_episodes: Env episodes per id.
        cycles: Make/close cycles per id.
        robots: Robots of the kinematic episodes (default every known robot).
        env_ids: Id → action modes it takes (default :func:`default_env_ids`).
        kinematic_steps: Largest number of control steps per kinematic episode (default: as drawn, 20–200; a
            short run's knob: the episodes are the same, cut short).
        env_steps: Largest number of env steps per env episode (default: until it ends; a short run's knob).
        env_combos: ``"all"`` (default): an id's episodes cycle through every robot × action mode × stack mode;
            ``"pairwise"``: through every robot × action mode, the stack mode alternating (half the envs
            to make; every pair of the three still met; a short run's knob, module docstring).
        jobs: Worker processes (1: in this process).
    """

    seed: int = 0
    episodes: int = 10_000
    env_episodes: int = 1_000
    cycles: int = 200
    robots: tuple[str, ...] = tuple(ts.KNOWN_ROBOTS)
    env_ids: Mapping[str, tuple[str, ...]] | None = None
    kinematic_steps: int | None = None
    env_steps: int | None = None
    env_combos: str = "all"
    jobs: int = 1

    def __post_init__(self):
        for name in ("episodes", "env_episodes", "cycles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        for name in ("kinematic_steps", "env_steps"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be None or an integer >= 1, got {value!r}")
        if self.env_combos not in ENV_COMBOS:
            raise ValueError(f"env_combos must be one of {ENV_COMBOS}, got {self.env_combos!r}")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"jobs must be an integer >= 1, got {self.jobs!r}")
        unknown = [r for r in self.robots if r not in ts.KNOWN_ROBOTS]
        if unknown or not self.robots:
            raise ts.UnknownRobotError(unknown[0] if unknown else None, ts.KNOWN_ROBOTS, hint="stress robots")


def default_env_ids() -> dict[str, tuple[str, ...]]:
    """Every id of :data:`taskstack.envs.ENV_IDS`, with both action modes."""
    from . import ENV_IDS

    return {env_id: ("references", "joint") for env_id in ENV_IDS}


# =========================================================================== figures
def _empty_kinematic() -> dict:
    return {"episodes": 0, "control_steps": 0, "non_finite": 0, "exceptions": {}, "level_statuses": {},
            "step_statuses": {}, "bound_violations": {"acceleration_rows": 0, "position": 0, "velocity": 0},
            "false_optimal_rows": 0, "reference_checks": 0, "reference_unsolved": 0, "reference_suboptimal": 0,
            "false_optimal_residual": 0,
            "feasible_reported_infeasible": 0, "margin_m": {}, "episodes_with_obstacles": 0,
            "feasible_episodes": 0, "feasible_below_margin": 0, "coverage": {}, "examples": {}}


def _empty_env() -> dict:
    return {"episodes": 0, "env_steps": 0, "control_steps": 0, "non_finite": 0, "exceptions": {},
            "qp_statuses": {}, "limit_violations": {"speed": 0, "position": 0}, "max_speed_ratio": 0.0,
            "max_position_excess_rad": 0.0, "collisions": {}, "margin_m": {}, "feasible_below_margin": 0,
            "coverage": {}, "examples": {}}


def _empty_cycles() -> dict:
    return {"cycles": 0, "exceptions": {}, "leaked_connections": 0, "leaked_fds": 0, "rss_growth_mb": {},
            "rss_leaks": 0, "examples": {}}


def _merge(a, b):
    """Merge two figure trees: counts add, ``margin_m`` and ``min*`` entries take the min, ``max*`` the max,
    example lists concatenate (at most MAX_EXAMPLES), other dicts merge by key."""
    if isinstance(a, dict):
        out = dict(a)
        for k, v in b.items():
            if k not in out:
                out[k] = v
            elif k in ("margin_m",):
                out[k] = _merge_min(out[k], v)
            elif k.startswith("max_"):
                out[k] = max(out[k], v)
            elif k == "rss_growth_mb":
                out[k] = {**out[k], **v}
            else:
                out[k] = _merge(out[k], v)
        return out
    if isinstance(a, list):
        return (a + b)[:MAX_EXAMPLES]
    return a + b


def _merge_min(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict):
            out[k] = _merge_min(out[k], v) if k in out else dict(v)
        else:
            out[k] = min(out.get(k, math.inf), v)
    return out


def _count(tree: dict, key: str, *labels) -> None:
    """``tree[key][labels[0]][labels[1]]... += 1``."""
    node = tree.setdefault(key, {})
    for label in labels[:-1]:
        node = node.setdefault(label, {})
    node[labels[-1]] = node.get(labels[-1], 0) + 1


def _example(figures: dict, kind: str, detail: dict) -> None:
    examples = figures["examples"].setdefault(kind, [])
    if len(examples) < MAX_EXAMPLES:
        examples.append(detail)


def _min_margin(figures: dict, kind: str, feasibility: str, value: float) -> None:
    node = figures["margin_m"].setdefault(kind, {})
    node[feasibility] = min(node.get(feasibility, math.inf), float(value))


# =========================================================================== kinematic episodes
class _RobotContext(NamedTuple):
    """What the episode generator needs of a robot, computed once per process."""

    robot: ts.RobotModel
    frames: list[str]  # end frame first, then mid-chain body frames
    reach: dict[str, float]  # frame → largest distance from the shoulder over random configurations (m)
    shoulder: np.ndarray  # origin of the second joint at the neutral configuration (m)
    q_index: np.ndarray  # q index of each velocity coordinate of a 1-DoF joint, −1 for continuous joints


_ROBOTS: dict[str, _RobotContext] = {}


def _robot_context(name: str) -> _RobotContext:
    ctx = _ROBOTS.get(name)
    if ctx is not None:
        return ctx
    robot = ts.load_robot(name)
    if robot.end_frame is None:
        raise ts.UnknownRobotError(name, ts.KNOWN_ROBOTS, hint="stress robots (arms with a default end frame)")
    model = robot.model
    frames = [robot.end_frame]
    for f in model.frames:
        if f.type == pin.FrameType.BODY and 2 <= f.parentJoint < model.njoints - 1 and f.name not in frames:
            frames.append(f.name)
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.neutral())
    shoulder = data.oMi[min(2, model.njoints - 1)].translation.copy()
    rng = np.random.default_rng(12345)
    measured = frames + ([ts.DEFAULT_CAMERAS[name].frame] if name in ts.DEFAULT_CAMERAS else [])
    ids = [robot.frame_id(f) for f in measured]
    reach = dict.fromkeys(measured, 0.0)
    for _ in range(300):
        pin.framesForwardKinematics(model, data, robot.random_configuration(rng))
        for f, fid in zip(measured, ids):
            reach[f] = max(reach[f], float(np.linalg.norm(data.oMf[fid].translation - shoulder)))
    ctx = _ROBOTS[name] = _RobotContext(robot, frames, reach, shoulder, robot.bounded_q_index())
    return ctx


def _log_uniform(rng, lo: float, hi: float) -> float:
    return float(10.0 ** rng.uniform(math.log10(lo), math.log10(hi)))


def _random_rotation(rng) -> np.ndarray:
    return pin.exp3(rng.uniform(-np.pi, np.pi, 3))


class _MovingTarget:
    """A reference point on a circle: centre c (m), radius ρ (m), angular rate ω (rad/s) in a random plane."""

    def __init__(self, rng, centre):
        self.centre = np.asarray(centre, dtype=float)
        self.radius = rng.uniform(0.05, 0.4)
        self.omega = rng.uniform(0.5, 3.0) / self.radius  # speed 0.5–3 m/s
        basis = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        self.e1, self.e2 = basis[:, 0], basis[:, 1]
        self.phase = rng.uniform(0.0, 2.0 * np.pi)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s), acceleration (m/s²) at time t (s)."""
        a = self.omega * t + self.phase
        c, s, r, w = math.cos(a), math.sin(a), self.radius, self.omega
        p = self.centre + r * (c * self.e1 + s * self.e2)
        v = r * w * (-s * self.e1 + c * self.e2)
        acc = -r * w * w * (c * self.e1 + s * self.e2)
        return p, v, acc


#: What a controller step returns: a TaskStack's output, or a SwitchingController's (its active phase's inside).
_Output = ts.StackOutput | ts.SwitchOutput
#: A test hook of :func:`kinematic_episode`: ``patch(output) -> output`` before the output is checked.
_OutputPatch = Callable[[_Output], _Output]


class _Episode(NamedTuple):
    """One kinematic episode, ready to run."""

    controller: ts.TaskStack | ts.SwitchingController
    stacks: list  # the TaskStacks (one, or the switching phases)
    q0: np.ndarray
    v0: np.ndarray
    dt: float
    steps: int
    bounds: ts.JointBounds
    avoid: ts.CollisionDistance | None
    obstacles: list
    updates: list  # callables u(t) that move references before a step
    description: dict


def _target_point(ctx: _RobotContext, frame: str, kind: str, rng) -> np.ndarray:
    robot = ctx.robot
    if kind == "inside":
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        return data.oMf[robot.frame_id(frame)].translation.copy()
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    radius = ctx.reach[frame] * (rng.uniform(0.98, 1.02) if kind == "edge" else rng.uniform(2.0, 10.0))
    return ctx.shoulder + radius * direction


def _make_task(ctx: _RobotContext, kind: str, target_kind: str, name: str, rng, updates: list) -> ts.Task:
    """A task of ``kind`` with a target of ``target_kind``; moving targets append their update to ``updates``."""
    robot = ctx.robot
    kp = _log_uniform(rng, 1.0, 1e4)
    weight = 1.0  # the level weights (drawn per task by the caller) carry the within-level weighting
    frame = ctx.frames[0] if rng.random() < 0.7 or len(ctx.frames) == 1 else ctx.frames[int(rng.integers(1, len(ctx.frames)))]
    if kind == "posture":
        q_ref = robot.random_configuration(rng)
        if target_kind in ("far", "edge"):
            bounded = ctx.q_index[ctx.q_index >= 0]
            lo, hi = robot.lower_position_limit[bounded], robot.upper_position_limit[bounded]
            beyond = rng.uniform(0.5, 2.0, bounded.size) if target_kind == "far" else np.zeros(bounded.size)
            q_ref[bounded] = np.where(rng.random(bounded.size) < 0.5, lo - beyond, hi + beyond)
        posture = ts.PostureTask(robot, q_ref, kp=kp, weight=weight, name=name)
        if target_kind == "moving":
            amplitude, omega = rng.uniform(0.2, 1.0, robot.nv), rng.uniform(1.0, 6.0)
            base = q_ref.copy()

            def move_posture(t, task=posture, base=base):
                s, c = math.sin(omega * t), math.cos(omega * t)
                q = pin.integrate(robot.model, base, amplitude * s)
                task.set_target(q, amplitude * omega * c, -amplitude * omega * omega * s)
            updates.append(move_posture)
        return posture
    if kind == "gaze":
        camera = ts.DEFAULT_CAMERAS[robot.name]
        point = _target_point(ctx, camera.frame, "inside" if target_kind == "moving" else target_kind, rng)
        gaze = ts.GazeTask(robot, point + [0.0, 0.0, 0.3 if target_kind == "inside" else 0.0], kp=kp, weight=weight,
                           name=name)
        if target_kind == "moving":
            path = _MovingTarget(rng, gaze.target)

            def move_gaze(t, task=gaze, path=path):
                p, v, _ = path.state(t)
                task.set_gaze_target(p, v)
            updates.append(move_gaze)
        return gaze
    if kind == "orientation":
        orientation = ts.OrientationTask(robot, frame, _random_rotation(rng), length=rng.uniform(0.05, 0.2), kp=kp,
                                         weight=weight, name=name)
        if target_kind == "moving":
            R0, omega = _random_rotation(rng), rng.uniform(-6.0, 6.0, 3)

            def move_orientation(t, task=orientation, R0=R0, omega=omega):
                task.set_target(pin.exp3(omega * t) @ R0, angular_velocity=omega)
            updates.append(move_orientation)
        return orientation
    point = _target_point(ctx, frame, "inside" if target_kind == "moving" else target_kind, rng)
    if kind == "position":
        position = ts.PositionTask(robot, frame, point, point=rng.uniform(-0.05, 0.05, 3), kp=kp, weight=weight,
                                   name=name)
        if target_kind == "moving":
            path = _MovingTarget(rng, point)

            def move_position(t, task=position, path=path):
                p, v, a = path.state(t)
                task.set_target(p, v, a)
            updates.append(move_position)
        return position
    pose = ts.PoseTask(robot, frame, pin.SE3(_random_rotation(rng), point), length=rng.uniform(0.05, 0.2), kp=kp,
                       weight=weight, name=name)
    if target_kind == "moving":
        path = _MovingTarget(rng, point)
        rotation = pose.target.rotation.copy()

        def move_pose(t, task=pose, path=path, rotation=rotation):
            p, v, a = path.state(t)
            task.set_target(pin.SE3(rotation, p), linear_velocity=v, linear_acceleration=a)
        updates.append(move_pose)
    return pose


def _start_state(ctx: _RobotContext, kind: str, bounds: ts.JointBounds, rng) -> tuple[np.ndarray, np.ndarray]:
    """A start of ``kind`` (module docstring) with a viable velocity."""
    robot = ctx.robot
    bounded = np.flatnonzero(ctx.q_index >= 0)
    qi = ctx.q_index
    q = robot.random_configuration(rng)
    # Bounded joints uniformly inside the joint bounds' position limits (the bounds' own q_min, q_max; the URDF's
    # limits are what random_configuration draws in).
    q[qi[bounded]] = rng.uniform(bounds.q_min[bounded], bounds.q_max[bounded])
    if kind == "singular":
        if robot.name.startswith("ur"):
            which = rng.choice(["wrist", "elbow", "both"])
            if which in ("wrist", "both"):
                q[4] = 0.0
            if which in ("elbow", "both"):
                q[2] = 0.0
        elif robot.name == "panda":
            q[3] = bounds.q_max[3]
        else:
            q = robot.neutral()
            q[qi[bounded]] = np.clip(q[qi[bounded]], bounds.q_min[bounded], bounds.q_max[bounded])
    elif kind == "at_limit":
        chosen = bounded[rng.random(bounded.size) < 0.5]
        if chosen.size == 0 and bounded.size:
            chosen = bounded[:1]
        upper = rng.random(chosen.size) < 0.5
        q[qi[chosen]] = np.where(upper, bounds.q_max[chosen], bounds.q_min[chosen])
    v = rng.uniform(-0.5, 0.5, robot.nv) * bounds.v_max * rng.uniform(0.0, 1.0)
    # Viability: a joint heading for a limit can still stop before it (v² ≤ 2 a gap); at a limit, v = 0 outwards.
    qj = bounds.joint_positions(q)
    gap_up = np.where(ctx.q_index >= 0, bounds.q_max - qj, np.inf)
    gap_lo = np.where(ctx.q_index >= 0, qj - bounds.q_min, np.inf)
    v_up = np.sqrt(2.0 * bounds.a_max * np.maximum(gap_up, 0.0)) * (1.0 - 1e-6)
    v_lo = np.sqrt(2.0 * bounds.a_max * np.maximum(gap_lo, 0.0)) * (1.0 - 1e-6)
    v = np.clip(v, -v_lo, v_up)
    return q, v


def _obstacles(ctx: _RobotContext, rng, frame_position: np.ndarray,
               target: np.ndarray | None) -> tuple[list[ts.Obstacle], list[str]]:
    """1–3 obstacles near the segment from the frame to its target (or around the frame), and their shape kinds."""
    obstacles: list[ts.Obstacle] = []
    kinds: list[str] = []
    for k in range(int(rng.integers(1, 4))):
        kind = SHAPE_KINDS[int(rng.integers(len(SHAPE_KINDS)))]
        end = frame_position if target is None else target
        along = frame_position + rng.uniform(0.2, 0.8) * (end - frame_position)
        if np.linalg.norm(along - ctx.shoulder) > 1.2 * max(ctx.reach.values()):
            along = frame_position
        centre = along + rng.normal(0.0, 0.08, 3)
        pose = pin.SE3(_random_rotation(rng), centre)
        name = f"{kind}{k}"
        if kind == "sphere":
            o = ts.Obstacle.sphere(rng.uniform(0.03, 0.12), centre, name=name)
        elif kind == "capsule":
            o = ts.Obstacle.capsule(rng.uniform(0.02, 0.08), rng.uniform(0.05, 0.35), pose, name=name)
        elif kind == "cylinder":
            o = ts.Obstacle.cylinder(rng.uniform(0.02, 0.08), rng.uniform(0.05, 0.35), pose, name=name)
        else:
            o = ts.Obstacle.box(rng.uniform(0.04, 0.3, 3), pose, name=name)
        obstacles.append(o)
        kinds.append(kind)
    return obstacles, kinds


def _draw_kinematic(seed: int, index: int, robots: Sequence[str]) -> _Episode:
    """Episode ``index`` of the run with root ``seed`` (module docstring)."""
    rng = np.random.default_rng([seed, 0, index])
    name = robots[index % len(robots)]
    controller_kind = CONTROLLERS[(index // len(robots)) % len(CONTROLLERS)]
    ctx = _robot_context(name)
    robot = ctx.robot
    dt = _log_uniform(rng, 1e-3, 0.1)
    steps = int(np.clip(round(_log_uniform(rng, 0.2, 3.0) / dt), 20, 200))
    bounds = ts.JointBounds(robot, dt, acceleration_limit=_log_uniform(rng, 2.0, 50.0), name="bounds")
    start_kind = START_KINDS[int(rng.integers(len(START_KINDS)))]
    q0, v0 = _start_state(ctx, start_kind, bounds, rng)
    kinds = [k for k in TASK_KINDS if k != "gaze" or robot.name in ts.DEFAULT_CAMERAS]
    updates: list[Callable[[float], None]] = []
    tasks: list[ts.Task] = []
    task_kinds: list[str] = []
    target_kinds: list[str] = []
    task_weights: list[float] = []
    n_levels = int(rng.integers(1, 5))
    grouping: list[list[int]] = []
    for _level in range(n_levels):
        group: list[int] = []
        for _ in range(int(rng.integers(1, 3))):
            kind = kinds[int(rng.integers(len(kinds)))]
            target_kind = TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]
            try:
                task = _make_task(ctx, kind, target_kind, f"t{len(tasks)}", rng, updates)
            except ts.TaskStackError:
                continue  # e.g. a gaze target drawn onto the camera: draw the next task instead
            tasks.append(task)
            task_kinds.append(kind)
            target_kinds.append(target_kind)
            task_weights.append(_log_uniform(rng, 1e-3, 1e3))
            group.append(len(tasks) - 1)
        if group:
            grouping.append(group)
    if not grouping:
        tasks.append(ts.PostureTask(robot, robot.random_configuration(rng), kp=10.0, name="t0"))
        task_kinds.append("posture")
        target_kinds.append("inside")
        task_weights.append(1.0)
        grouping.append([0])
    for u in updates:
        u(0.0)
    avoid: ts.CollisionDistance | None = None
    obstacles: list[ts.Obstacle] = []
    shape_kinds: list[str] = []
    self_collision = False
    kin = robot.update(q0, v0)
    if rng.random() < 0.6:
        end = kin.frame(robot.frame_id(ctx.frames[0])).position.copy()  # the end frame
        first = tasks[grouping[0][0]]
        target = getattr(first, "_ref_pos", None)
        target = None if target is None or getattr(first, "relative", np.ones(1, bool)).all() else target[0].copy()
        d_s = rng.uniform(0.01, 0.08)
        self_collision = bool(rng.random() < 0.3)
        for _ in range(20):
            obstacles, shape_kinds = _obstacles(ctx, rng, end, target)
            avoid = ts.CollisionDistance(robot, obstacles, self_collision=self_collision, safety_distance=d_s,
                                         influence_distance=d_s + rng.uniform(0.05, 0.15), dt=dt, name="avoid")
            if avoid.distance(robot.update(q0, v0)) >= d_s + 0.01:
                break
            if self_collision and rng.random() < 0.5:
                self_collision = False
        else:
            avoid, obstacles, shape_kinds = None, [], []
        if avoid is not None:
            motion = "moving" if rng.random() < 0.5 else "static"
            if motion == "moving":
                for o in obstacles:
                    direction = rng.standard_normal(3)
                    o.set_velocity(rng.uniform(0.0, 0.5) * direction / np.linalg.norm(direction),
                                   rng.uniform(-0.5, 0.5, 3) / math.sqrt(3.0))
    levels_of = [([tasks[i] for i in group], [task_weights[i] for i in group]) for group in grouping]
    avoid_level = None
    if avoid is not None:
        avoid_level = 0 if rng.random() < 0.8 else int(rng.integers(0, len(levels_of) + 1))

    def build_levels(order):
        levels = [ts.Level(list(levels_of[i][0]), weights=list(levels_of[i][1])) for i in order]
        if avoid is not None:
            levels.insert(min(avoid_level, len(levels)), ts.Level(inequalities=[avoid], name="avoid"))
        return levels

    def build_stack(order, mode):
        levels = build_levels(order)
        weights = None
        if mode == "soft" and rng.random() < 0.5:
            weights = sorted((_log_uniform(rng, 1e-6, 1.0) for _ in levels), reverse=True)
        return ts.TaskStack(robot, levels, hard=[bounds], mode=mode, level_weights=weights)

    order = list(range(len(levels_of)))
    description = {"seed": seed, "episode": index, "robot": name, "controller": controller_kind, "dt": dt,
                   "steps": steps, "start": start_kind, "acceleration_limit": float(bounds.a_max[0]),
                   "tasks": [f"{k}/{t}" for k, t in zip(task_kinds, target_kinds)], "levels": grouping,
                   "obstacles": shape_kinds, "self_collision": self_collision if avoid is not None else None,
                   "avoid_level": avoid_level}
    if controller_kind == "switching":
        other = list(rng.permutation(order))
        modes = [("strict", "soft")[int(rng.integers(2))] for _ in range(2)]
        stacks = [build_stack(order, modes[0]), build_stack(other, modes[1])]
        blend = 0.0 if rng.random() < 0.3 else rng.uniform(0.0, 0.3)
        hold = rng.uniform(0.02, 0.5)
        transitions = [ts.Transition("a", "b", ts.TimeElapsed(hold), blend=blend),
                       ts.Transition("b", "a", ts.ErrorBelow(tasks[0], rng.uniform(0.01, 0.5)), blend=blend),
                       ts.Transition("b", "a", ts.TimeElapsed(rng.uniform(0.02, 0.5)), blend=blend)]
        controller = ts.SwitchingController(robot, {"a": stacks[0], "b": stacks[1]}, transitions, "a", dt)
        description.update(phase_modes=modes, phase_b_order=[int(i) for i in other], blend=blend)
    else:
        stacks = [build_stack(order, controller_kind)]
        controller = stacks[0]
    return _Episode(controller, stacks, q0, v0, dt, steps, bounds, avoid, obstacles, updates, description)


def _row_excess(rows, qdd: np.ndarray) -> float:
    """Largest violation of ``lower ≤ C q̈ ≤ upper``, each row relative to its size (``ROW_TOLERANCE``'s rule)."""
    if rows.C.shape[0] == 0:
        return 0.0
    Cq = rows.C @ qdd
    size = np.abs(rows.C).sum(axis=1) * np.abs(qdd).max(initial=0.0) + 1.0
    lo = np.where(np.isfinite(rows.lower), rows.lower - Cq, -np.inf)
    hi = np.where(np.isfinite(rows.upper), Cq - rows.upper, -np.inf)
    finite_lower = np.where(np.isfinite(rows.lower), np.abs(rows.lower), 0.0)
    finite_upper = np.where(np.isfinite(rows.upper), np.abs(rows.upper), 0.0)
    return float(np.max(np.maximum(lo, hi) / (size + np.maximum(finite_lower, finite_upper))))


def _check_level_rows(figures, stack, out, desc, step) -> None:
    """``false_optimal_rows``: an optimal level whose rows the stack's q̈ violates beyond its slack."""
    for lvl, report in zip(stack.levels, out.levels):
        if report.status is not ts.SolveStatus.OPTIMAL or not lvl.inequalities:
            continue
        for term in lvl.inequalities:
            rows = out.inequalities.get(term.name)
            if rows is None or rows.C.shape[0] == 0:
                continue
            Cq = rows.C @ out.qdd
            size = np.abs(rows.C).sum(axis=1) * np.abs(out.qdd).max(initial=0.0) + 1.0
            lower = np.where(np.isfinite(rows.lower), rows.lower, -np.inf)
            upper = np.where(np.isfinite(rows.upper), rows.upper, np.inf)
            excess = np.maximum(lower - Cq, Cq - upper) - report.slack
            tol = ROW_TOLERANCE * (size + np.where(np.isfinite(lower), np.abs(lower), 0.0))
            if np.any(excess > tol):
                figures["false_optimal_rows"] += 1
                _example(figures, "false_optimal_rows", dict(desc, step=step, level=report.name,
                                                             excess=float(np.max(excess)), slack=report.slack))
                return


def _reference_check(figures, stack, out, kin, desc, step) -> None:
    """Solve ``stack`` again by the reference at ``kin``; count false optimal residuals and false infeasibility."""
    figures["reference_checks"] += 1
    try:
        with warnings.catch_warnings():  # qpsolvers' note that Clarabel takes sparse matrices
            warnings.simplefilter("ignore")
            ref = reference_solve(stack, kin)
    except Exception as exc:  # noqa: BLE001 — the reference failing is a figure, not the stack's failure
        figures["reference_unsolved"] += 1
        _example(figures, "reference_error", dict(desc, step=step, error=f"{type(exc).__name__}: {exc}"))
        return
    strict = stack.mode == "strict"
    # A soft stack is one QP: its levels share one status, counted once (on level 1).
    for k, report in enumerate(out.levels if strict else out.levels[:1]):
        if report.status is ts.SolveStatus.INFEASIBLE and ((strict and k > 0) or ref.feasible[k]):
            figures["feasible_reported_infeasible"] += 1
            _example(figures, "feasible_reported_infeasible",
                     dict(desc, step=step, level=report.name, reference_solved=bool(ref.feasible[k])))
    for k, (lvl, report) in enumerate(zip(stack.levels, out.levels)):
        if not ref.feasible[k]:
            figures["reference_unsolved"] += 1
            return
        if report.status is not ts.SolveStatus.OPTIMAL:
            return  # the levels below solved on top of a level that failed: nothing to compare
        if lvl.tasks:
            r = np.concatenate([t.compute(kin).b for t in lvl.tasks])
            scale = max(1.0, float(np.linalg.norm(r)) * max(math.sqrt(w) for w in lvl.weights))
        else:
            scale = 1.0
        if abs(report.residual - ref.residuals[k]) > RESIDUAL_TOLERANCE * scale:
            if report.residual < ref.residuals[k] and improves_on(stack, kin, ref, k, out.qdd):
                figures["reference_suboptimal"] += 1  # the stack's q̈ is a better feasible point: the reference stalled
                _example(figures, "reference_suboptimal", dict(desc, step=step, level=report.name,
                                                               residual=report.residual, reference=ref.residuals[k]))
                return
            figures["false_optimal_residual"] += 1
            _example(figures, "false_optimal_residual",
                     dict(desc, step=step, level=report.name, residual=report.residual,
                          reference=ref.residuals[k], scale=scale))
            return


def kinematic_episode(seed: int, index: int, robots: Sequence[str] = tuple(ts.KNOWN_ROBOTS), *,
                      max_steps: int | None = None, patch: _OutputPatch | None = None) -> dict:
    """Run kinematic episode ``index`` of root ``seed`` (module docstring) and return its figures.

    Args:
        seed, index: Which episode (reproduces it exactly).
        robots: The run's robot list (episode ``index`` uses ``robots[index % len(robots)]``).
        max_steps: Cut the episode after this many control steps (default: its drawn length).
        patch: Optional ``patch(output) -> output`` applied to each controller output before it is checked
            (fault injection for the detectors' own tests).
    """
    figures = _empty_kinematic()
    try:
        episode = _draw_kinematic(seed, index, robots)
    except Exception as exc:  # noqa: BLE001 — building an episode must not fail either: count it, keep going
        _count(figures, "exceptions", f"setup:{type(exc).__name__}")
        _example(figures, "exceptions", {"seed": seed, "episode": index, "error": f"{type(exc).__name__}: {exc}"})
        figures["episodes"] += 1
        return figures
    if max_steps is not None and episode.steps > max_steps:
        episode = episode._replace(steps=max_steps)
        episode.description["steps"] = max_steps
    desc = episode.description
    _cover(figures, desc)
    _run_kinematic(figures, episode, patch, np.random.default_rng([seed, 2, index]))
    figures["episodes"] += 1
    return figures


def _cover(figures: dict, desc: dict) -> None:
    cov = figures["coverage"]
    for key, value in (("robots", desc["robot"]), ("controllers", desc["controller"]), ("starts", desc["start"]),
                       ("dt_decades", f"1e{math.floor(math.log10(desc['dt']))}")):
        cov.setdefault(key, {})[value] = cov.get(key, {}).get(value, 0) + 1
    for task in desc["tasks"]:
        kind, target = task.split("/")
        _count(cov, "tasks", kind)
        _count(cov, "targets", target)
    for shape in desc["obstacles"]:
        _count(cov, "shapes", shape)
    if desc["self_collision"]:
        _count(cov, "shapes", "self")
    for mode in desc.get("phase_modes", ()):
        _count(cov, "phase_modes", mode)


def _solved_stack(controller: ts.TaskStack | ts.SwitchingController,
                  out: _Output) -> tuple[ts.TaskStack, ts.StackOutput]:
    """The stack that solved the step ``out`` of ``controller``, and its output (a switching output carries its
    active phase's).

    Raises:
        TypeError: an output of the other kind of controller (a bug of the episode or of a patch).
    """
    if isinstance(out, ts.SwitchOutput):
        if not isinstance(controller, ts.SwitchingController):
            raise TypeError(f"a SwitchOutput from a {type(controller).__name__}, not a SwitchingController")
        return controller.phases[out.phase], out.stack
    if not isinstance(controller, ts.TaskStack):
        raise TypeError(f"a StackOutput from a {type(controller).__name__}, not a TaskStack")
    return controller, out


def _run_kinematic(figures: dict, ep: _Episode, patch: _OutputPatch | None, rng) -> None:
    robot = ep.controller.robot
    model = robot.model
    desc = ep.description
    q, v = ep.q0.copy(), ep.v0.copy()
    reference_step = int(rng.integers(ep.steps))
    avoid = ep.avoid
    pair_kind = np.empty(0, dtype=str)  # per avoidance pair: its obstacle's shape kind, or "self"
    if avoid is not None:
        figures["episodes_with_obstacles"] += 1
        kind_of = {o.name: o.shape.kind for o in ep.obstacles}
        pair_kind = np.array([kind_of[b] if k == "obstacle" else "self"
                              for (_, b), k in zip(avoid.pair_names, avoid.pair_kinds)])
    margins: dict[str, float] = {}
    feasible = True
    bounded = ep.bounds.joint_positions  # (q → positions of the velocity coordinates)
    has_q = np.isfinite(ep.bounds.q_min) | np.isfinite(ep.bounds.q_max)
    for step in range(ep.steps):
        t = step * ep.dt
        try:
            for u in ep.updates:
                u(t)
            out = ep.controller.step(q, v)
            if patch is not None:
                out = patch(out)
        except Exception as exc:  # noqa: BLE001 — the figure is exceptions by type
            _count(figures, "exceptions", type(exc).__name__)
            _example(figures, "exceptions", dict(desc, step=step, error=f"{type(exc).__name__}: {exc}"))
            break
        figures["control_steps"] += 1
        qdd = np.asarray(out.qdd, dtype=float)
        if not np.all(np.isfinite(qdd)):
            figures["non_finite"] += 1
            _example(figures, "non_finite", dict(desc, step=step))
            break
        kin = robot.kinematics
        stack, stack_out = _solved_stack(ep.controller, out)
        if out.status is not ts.SolveStatus.OPTIMAL:
            _count(figures, "step_statuses", out.status.value)
        for report in stack_out.levels:
            if report.status is not ts.SolveStatus.OPTIMAL:
                _count(figures, "level_statuses", report.status.value)
        # Hard joint bounds: q̈ against this step's rows, then the integrated state against the limits.
        rows = ep.bounds.compute(kin)
        tol_lo = BOUND_TOLERANCE * np.maximum(1.0, np.abs(rows.lower))
        tol_hi = BOUND_TOLERANCE * np.maximum(1.0, np.abs(rows.upper))
        if np.any(qdd < rows.lower - tol_lo) or np.any(qdd > rows.upper + tol_hi):
            figures["bound_violations"]["acceleration_rows"] += 1
            _example(figures, "bound_violations", dict(desc, step=step, what="acceleration_rows",
                                                       excess=float(max(np.max(rows.lower - qdd),
                                                                        np.max(qdd - rows.upper)))))
        _check_level_rows(figures, stack, stack_out, desc, step)
        if step == reference_step or any(r.status is ts.SolveStatus.INFEASIBLE for r in stack_out.levels):
            _reference_check(figures, stack, stack_out, kin, desc, step)
        if avoid is not None:
            d = avoid.distances(kin) - avoid.safety_distance
            for kind in set(pair_kind.tolist()):
                margins[kind] = min(margins.get(kind, math.inf), float(d[pair_kind == kind].min()))
            avoid_report = next((r for r in stack_out.levels if r.name == "avoid"), None)
            if (avoid_report is None or avoid_report.status is not ts.SolveStatus.OPTIMAL
                    or not avoid_report.feasible):
                feasible = False
            elif _row_excess(stack_out.inequalities[avoid.name], qdd) > ROW_TOLERANCE:
                feasible = False
        q_next, v_next = ts.integrate(model, q, v, qdd, ep.dt)
        qj = bounded(q_next)
        tol_q = BOUND_TOLERANCE * np.maximum(1.0, np.abs(np.where(has_q, ep.bounds.q_max, 0.0)))
        if np.any(has_q & ((qj > ep.bounds.q_max + tol_q) | (qj < ep.bounds.q_min - tol_q))):
            figures["bound_violations"]["position"] += 1
            _example(figures, "bound_violations", dict(desc, step=step, what="position"))
        if np.any(np.abs(v_next) > ep.bounds.v_max * (1.0 + BOUND_TOLERANCE)):
            figures["bound_violations"]["velocity"] += 1
            _example(figures, "bound_violations", dict(desc, step=step, what="velocity"))
        q, v = q_next, v_next
        for o in ep.obstacles:
            if o.is_moving:
                o.step(ep.dt)
    else:
        if avoid is not None:  # the state after the last step
            d = avoid.distances(robot.update(q, v)) - avoid.safety_distance
            for kind in set(pair_kind.tolist()):
                margins[kind] = min(margins.get(kind, math.inf), float(d[pair_kind == kind].min()))
    if avoid is not None and margins:
        label = "feasible" if feasible else "infeasible"
        for kind, value in margins.items():
            _min_margin(figures, kind, label, value)
        if feasible:
            figures["feasible_episodes"] += 1
            worst = min(margins.values())
            if worst < -MARGIN_TOLERANCE:
                figures["feasible_below_margin"] += 1
                _example(figures, "feasible_below_margin", dict(desc, margin_m=worst, by_shape=margins))


def _kinematic_unit(seed: int, start: int, stop: int, robots: Sequence[str], max_steps: int | None) -> dict:
    figures = _empty_kinematic()
    for i in range(start, stop):
        figures = _merge(figures, kinematic_episode(seed, i, robots, max_steps=max_steps))
    return figures


# =========================================================================== env episodes
class _Recorder:
    """Passes every call to the env's controller through; keeps the avoid level's reports of each step."""

    def __init__(self, controller, avoid):
        self.controller = controller
        self._avoid = avoid
        self.feasible = True
        self.min_distance = math.inf
        self.steps = 0

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def step(self, q, v):
        out = self.controller.step(q, v)
        self.steps += 1
        stack = getattr(out, "stack", None)
        if stack is not None and self._avoid is not None:
            report = next((r for r in stack.levels if r.name == "avoid"), None)
            if report is not None:
                if report.status is not ts.SolveStatus.OPTIMAL or not report.feasible:
                    self.feasible = False
                elif self._avoid.name in stack.inequalities and \
                        _row_excess(stack.inequalities[self._avoid.name], np.asarray(out.qdd)) > ROW_TOLERANCE:
                    self.feasible = False
            _, d, _ = self._avoid.rates(self.controller.robot.kinematics)  # this step's (cached) evaluation
            if d.size:
                self.min_distance = min(self.min_distance, float(d.min()))
        return out


def _env_action(pattern: str, step: int, space, n_phases: int, rng) -> np.ndarray:
    n = space.shape[0]
    if pattern == "random":
        return rng.uniform(-1.0, 1.0, n).astype(np.float32)
    if pattern == "plus":
        return np.ones(n, np.float32)
    if pattern == "minus":
        return -np.ones(n, np.float32)
    if pattern == "alternating":
        return np.full(n, 1.0 if step % 2 == 0 else -1.0, np.float32)
    # switch: a new phase every step where there are switch scores, else random signs (bang-bang)
    if n_phases > 1:
        a = rng.uniform(-1.0, 1.0, n)
        a[n - n_phases:] = -1.0
        a[n - n_phases + (step + 1) % n_phases] = 1.0
        return a.astype(np.float32)
    return np.where(rng.random(n) < 0.5, -1.0, 1.0).astype(np.float32)


def env_robots() -> tuple[str, ...]:
    """The robots every env id takes (those with an environment setup)."""
    from .scenes import ENV_ROBOTS

    return tuple(ENV_ROBOTS)


def _env_combos(action_modes: Sequence[str], design: str = "all") -> list[tuple[str, str, str]]:
    """An id's (robot, action mode, stack mode) combinations: the full product, or (``"pairwise"``) every
    robot × action mode with the stack mode ``(robot index + action index) mod 2``. With two action modes
    the pairwise list meets every (robot, stack mode) and (action mode, stack mode) pair too."""
    modes = ("strict", "soft")
    if design == "pairwise":
        return [(robot, action, modes[(i + a) % 2]) for i, robot in enumerate(env_robots())
                for a, action in enumerate(action_modes)]
    return [(robot, action, mode) for robot in env_robots() for action in action_modes for mode in modes]


def _env_unit(seed: int, id_index: int, env_id: str, combo: tuple[str, str, str],
              episodes: Sequence[tuple[int, str]], max_steps: int | None) -> dict:
    """Run ``episodes`` ((index within the id, pattern) pairs) of one (robot, action mode, stack mode) combination
    in one env."""
    import gymnasium as gym

    from . import core  # noqa: F401  (registers the TaskStack ids)

    figures = _empty_env()
    robot_name, action_mode, mode = combo
    try:
        env = gym.make(env_id, robot=robot_name, action_mode=action_mode, mode=mode)
    except Exception as exc:  # noqa: BLE001
        _count(figures, "exceptions", f"make:{type(exc).__name__}")
        _example(figures, "exceptions", {"id": env_id, "combo": combo, "error": f"{type(exc).__name__}: {exc}"})
        return figures
    try:
        for e, pattern in episodes:
            figures = _merge(figures, env_episode(env, seed, env_id, e, pattern, id_index=id_index,
                                                  max_steps=max_steps))
    finally:
        env.close()
    return figures


def env_episode(env, seed: int, env_id: str, episode: int, pattern: str, *, id_index: int = 0,
                max_steps: int | None = None) -> dict:
    """Run one env episode (module docstring) on ``env`` (made by ``gym.make``, possibly wrapped) and return its
    figures.

    Args:
        env: The environment; ``env.unwrapped`` is a :class:`~taskstack.envs.core.TaskStackEnv`.
        seed, env_id, episode, id_index: Which episode: the reset seed and the actions come from
            ``default_rng([seed, 1, id_index, episode])``.
        pattern: One of :data:`PATTERNS`.
        max_steps: Stop after this many env steps (default: at termination or truncation).
    """
    if pattern not in PATTERNS:
        raise ValueError(f"unknown pattern {pattern!r}; valid: {', '.join(PATTERNS)}")
    figures = _empty_env()
    base = env.unwrapped
    joint = base.action_mode == "joint"
    avoid = getattr(base, "avoid", None)
    d_s = avoid.safety_distance if avoid is not None else None
    n_phases = 0 if joint else len(base.phases)
    rng = np.random.default_rng([seed, 1, id_index, episode])
    reset_seed = int(rng.integers(2**31))
    desc = {"seed": seed, "id": env_id, "episode": episode, "robot": base.robot_name,
            "action_mode": base.action_mode, "mode": base.mode, "pattern": pattern, "reset_seed": reset_seed}
    cov = figures["coverage"]
    for key, value in (("ids", env_id), ("robots", base.robot_name), ("action_modes", base.action_mode),
                       ("modes", base.mode), ("patterns", pattern)):
        _count(cov, key, value)
    figures["episodes"] += 1
    execution = base.execution
    recorder = None
    min_margin, collision = math.inf, False
    try:
        obs, info = env.reset(seed=reset_seed)
        if avoid is not None and not joint:
            recorder = execution.controller = _Recorder(execution.controller, avoid)
        step = 0
        while max_steps is None or step < max_steps:
            action = _env_action(pattern, step, env.action_space, n_phases, rng)
            obs, reward, terminated, truncated, info = env.step(action)
            figures["env_steps"] += 1
            _check_env_step(figures, obs, reward, info, dict(desc, step=step))
            if d_s is not None:
                min_margin = min(min_margin, float(info["min_distance_m"]) - d_s)
            collision = collision or bool(info["collision"])
            step += 1
            if terminated or truncated:
                break
    except Exception as exc:  # noqa: BLE001 — the figure is exceptions by type
        _count(figures, "exceptions", type(exc).__name__)
        _example(figures, "exceptions", dict(desc, error=f"{type(exc).__name__}: {exc}"))
        return figures
    finally:
        if recorder is not None:
            execution.controller = recorder.controller
            figures["control_steps"] += recorder.steps
    if d_s is None:
        return figures
    if recorder is None:
        label = "no_avoidance"
    else:
        min_margin = min(min_margin, recorder.min_distance - d_s)
        label = "feasible" if recorder.feasible else "infeasible"
    _min_margin(figures, "panel", label, min_margin)
    _count(figures, "collisions", f"{label}:{'yes' if collision else 'no'}")
    if label == "feasible" and min_margin < -MARGIN_TOLERANCE:
        figures["feasible_below_margin"] += 1
        _example(figures, "feasible_below_margin", dict(desc, margin_m=min_margin, collision=collision))
    return figures


def _check_env_step(figures: dict, obs, reward, info, desc: dict) -> None:
    """NaN/inf, non-optimal statuses and measured limit excess of one env step."""
    values = [np.asarray(obs[k], dtype=float) for k in obs] + [np.asarray([reward], dtype=float)]
    if not all(np.all(np.isfinite(x)) for x in values):
        figures["non_finite"] += 1
        _example(figures, "non_finite", desc)
    for status in info["qp_status"].values():
        if status != "optimal":
            _count(figures, "qp_statuses", status)
    ratio, excess = float(info["joint_speed_ratio_max"]), float(info["joint_position_excess_rad"])
    figures["max_speed_ratio"] = max(figures["max_speed_ratio"], ratio)
    figures["max_position_excess_rad"] = max(figures["max_position_excess_rad"], excess)
    if not ratio <= SPEED_RATIO_LIMIT:  # NaN counts
        figures["limit_violations"]["speed"] += 1
        _example(figures, "limit_violations", dict(desc, speed_ratio=ratio))
    if not excess <= POSITION_EXCESS_LIMIT:
        figures["limit_violations"]["position"] += 1
        _example(figures, "limit_violations", dict(desc, position_excess_rad=excess))


def _env_units(seed: int, env_ids: Mapping[str, Sequence[str]], n: int, max_steps: int | None,
               design: str = "all") -> list[_EnvUnit]:
    """Work units: per id, its ``n`` episodes split by combination, ``ENV_UNIT`` at a time (fixed by the config).

    Episode ``e`` of an id with C combinations runs combination ``e mod C`` with pattern
    ``(e + ⌊e / lcm(C, P)⌋) mod P`` (P patterns): the first ``max(C, P)`` episodes meet every combination and
    every pattern, the first ``lcm(C, P)·⌈P / gcd(C, P)⌉`` every pair.
    """
    units: list[_EnvUnit] = []
    P = len(PATTERNS)
    for j, (env_id, modes) in enumerate(env_ids.items()):
        combos = _env_combos(modes, design)
        C = len(combos)
        by_combo: dict[tuple[str, str, str], list[tuple[int, str]]] = {c: [] for c in combos}
        for e in range(n):
            by_combo[combos[e % C]].append((e, PATTERNS[(e + e // math.lcm(C, P)) % P]))
        for combo, episodes in by_combo.items():
            for k in range(0, len(episodes), ENV_UNIT):
                units.append(_EnvUnit(seed, j, env_id, combo, tuple(episodes[k:k + ENV_UNIT]), max_steps))
    return units


# =========================================================================== make/close cycles
def _fd_count() -> int:
    return len(os.listdir("/proc/self/fd"))


def _rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _connected(p, client: int) -> bool:
    return bool(p.getConnectionInfo(physicsClientId=client)["isConnected"])


def _cycles_unit(seed: int, id_index: int, env_id: str, cycles: int) -> dict:
    import gymnasium as gym
    import pybullet as p

    from . import core  # noqa: F401

    figures = _empty_cycles()
    robots = list(env_robots())
    clients: list[int] = []

    def cycle(k: int) -> None:
        rng = np.random.default_rng([seed, 3, id_index, k])
        env = gym.make(env_id, robot=robots[k % len(robots)])
        try:
            world = getattr(env.unwrapped, "world", None)  # a TaskStackEnv's PyBulletWorld
            if world is None:
                raise TypeError(f"{env_id} is not a TaskStack env: its unwrapped env has no PyBullet world")
            client = world.client
            clients.append(client)
            env.reset(seed=int(rng.integers(2**31)))
            env.step(rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32))
        finally:
            env.close()
        if _connected(p, client):
            figures["leaked_connections"] += 1
            _example(figures, "leaked_connections", {"id": env_id, "cycle": k, "client": client})

    def guarded(k: int) -> None:
        try:
            cycle(k)
        except Exception as exc:  # noqa: BLE001
            _count(figures, "exceptions", type(exc).__name__)
            _example(figures, "exceptions", {"id": env_id, "cycle": k, "error": f"{type(exc).__name__}: {exc}"})

    guarded(0)  # warm-up: lazy imports and caches open what they keep open
    fds, rss = _fd_count(), _rss_mb()
    for k in range(1, cycles + 1):
        guarded(k)
        figures["cycles"] += 1
    grown_fds = _fd_count() - fds
    if grown_fds > 0:
        figures["leaked_fds"] += grown_fds
        _example(figures, "leaked_fds", {"id": env_id, "fds": grown_fds, "cycles": cycles})
    growth = _rss_mb() - rss
    figures["rss_growth_mb"][env_id] = round(growth, 1)
    if growth > RSS_GROWTH_LIMIT_MB:
        figures["rss_leaks"] += 1
    still = [c for c in range(max(clients, default=-1) + 1) if _connected(p, c)]
    figures["leaked_connections"] = max(figures["leaked_connections"], len(still))
    return figures


# =========================================================================== the run
class _KinematicUnit(NamedTuple):
    """Kinematic episodes ``start … stop − 1`` of the run with root ``seed``."""

    seed: int
    start: int
    stop: int
    robots: tuple[str, ...]
    max_steps: int | None


class _EnvUnit(NamedTuple):
    """Env episodes of id number ``id_index`` in one (robot, action mode, stack mode) combination."""

    seed: int
    id_index: int
    env_id: str
    combo: tuple[str, str, str]
    episodes: tuple[tuple[int, str], ...]  # (episode index within the id, pattern)
    max_steps: int | None


class _CyclesUnit(NamedTuple):
    """The make/close cycles of id number ``id_index`` (after one warm-up cycle)."""

    seed: int
    id_index: int
    env_id: str
    cycles: int


#: One independent piece of a run (a worker process runs it, :func:`_run_unit`).
_Unit = _KinematicUnit | _EnvUnit | _CyclesUnit


def _unit_size(unit: _Unit) -> int:
    """Progress ticks of ``unit``: its episodes, or its cycles plus the warm-up one."""
    if isinstance(unit, _KinematicUnit):
        return unit.stop - unit.start
    if isinstance(unit, _EnvUnit):
        return len(unit.episodes)
    return unit.cycles + 1


def _run_unit(unit: _Unit) -> tuple[str, int, dict]:
    """``(part, episodes or cycles, figures)`` of ``unit``; ``part`` is ``"kin"``, ``"env"`` or ``"cycles"``."""
    if isinstance(unit, _KinematicUnit):
        return "kin", unit.stop - unit.start, _kinematic_unit(unit.seed, unit.start, unit.stop, unit.robots,
                                                               unit.max_steps)
    if isinstance(unit, _EnvUnit):
        return "env", len(unit.episodes), _env_unit(unit.seed, unit.id_index, unit.env_id, unit.combo, unit.episodes,
                                                    unit.max_steps)
    return "cycles", unit.cycles, _cycles_unit(unit.seed, unit.id_index, unit.env_id, unit.cycles)


def _units(config: StressConfig, env_ids: Mapping[str, Sequence[str]]) -> list[_Unit]:
    units: list[_Unit] = [_KinematicUnit(config.seed, s, min(s + KINEMATIC_UNIT, config.episodes),
                                         tuple(config.robots), config.kinematic_steps)
                          for s in range(0, config.episodes, KINEMATIC_UNIT)]
    units += _env_units(config.seed, env_ids, config.env_episodes, config.env_steps, config.env_combos)
    if config.cycles:
        units += [_CyclesUnit(config.seed, j, env_id, config.cycles) for j, env_id in enumerate(env_ids)]
    return units


def run(config: StressConfig = StressConfig(), *, progress: bool = False) -> dict:
    """Run the stress episodes of ``config`` and return the summary (module docstring; JSON-ready).

    Args:
        config: What to run.
        progress: Show a tqdm progress bar on stderr (episodes and cycles).
    """
    env_ids = dict(config.env_ids) if config.env_ids is not None else default_env_ids()
    units = _units(config, env_ids)
    total = sum(_unit_size(u) for u in units)
    parts = {"kin": _empty_kinematic(), "env": _empty_env(), "cycles": _empty_cycles()}
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="stress", unit="ep", smoothing=0.05)

    def take(result):
        kind, n, figures = result
        parts[kind] = _merge(parts[kind], figures)
        if bar is not None:
            bar.update(n + (1 if kind == "cycles" else 0))

    if config.jobs == 1:
        for unit in units:
            take(_run_unit(unit))
    else:
        import multiprocessing

        with ProcessPoolExecutor(config.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for result in pool.map(_run_unit, units):
                take(result)
    if bar is not None:
        bar.close()
    summary = {"config": {"seed": config.seed, "episodes": config.episodes, "env_episodes": config.env_episodes,
                          "cycles": config.cycles, "kinematic_steps": config.kinematic_steps,
                          "env_steps": config.env_steps, "robots": list(config.robots),
                          "env_ids": {k: list(v) for k, v in env_ids.items()}, "env_combos": config.env_combos,
                          "jobs": config.jobs},
               "kinematic": parts["kin"], "env": parts["env"], "cycles": parts["cycles"],
               "wall_time_s": round(time.perf_counter() - start, 1)}
    summary["failures"] = failures(summary)
    return summary


def failures(summary: dict) -> dict[str, int]:
    """The failure counts of a summary (all must be zero), by name."""
    k, e, c = summary["kinematic"], summary["env"], summary["cycles"]
    return {
        "kinematic.non_finite": k["non_finite"],
        "kinematic.exceptions": sum(k["exceptions"].values()),
        "kinematic.bound_violations": sum(k["bound_violations"].values()),
        "kinematic.false_optimal": k["false_optimal_rows"] + k["false_optimal_residual"],
        "kinematic.feasible_reported_infeasible": k["feasible_reported_infeasible"],
        "kinematic.feasible_below_margin": k["feasible_below_margin"],
        "env.non_finite": e["non_finite"],
        "env.exceptions": sum(e["exceptions"].values()),
        "env.limit_violations": sum(e["limit_violations"].values()),
        "env.feasible_below_margin": e["feasible_below_margin"],
        "cycles.exceptions": sum(c["exceptions"].values()),
        "cycles.leaked_connections": c["leaked_connections"],
        "cycles.leaked_fds": c["leaked_fds"],
        "cycles.rss_leaks": c["rss_leaks"],
    }


def format_summary(summary: dict) -> str:
    """The summary as a human-readable table."""
    k, e, c = summary["kinematic"], summary["env"], summary["cycles"]
    lines = [f"stress run, seed {summary['config']['seed']}, {summary['wall_time_s']} s wall", ""]

    def row(label, value):
        lines.append(f"  {label:<44} {value}")

    lines.append("kinematic episodes")
    row("episodes / control steps", f"{k['episodes']} / {k['control_steps']}")
    row("NaN/inf in q̈", k["non_finite"])
    row("exceptions", _fmt_counts(k["exceptions"]))
    row("level statuses other than optimal", _fmt_counts(k["level_statuses"]))
    row("step statuses other than optimal", _fmt_counts(k["step_statuses"]))
    row("joint-bound violations (rows, q, v)", "{acceleration_rows}, {position}, {velocity}".format(**k["bound_violations"]))
    row("reference checks (unsolved, suboptimal)",
        f"{k['reference_checks']} ({k['reference_unsolved']}, {k.get('reference_suboptimal', 0)})")
    row("false optimal (residual, rows)", f"{k['false_optimal_residual']}, {k['false_optimal_rows']}")
    row("feasible levels reported infeasible", k["feasible_reported_infeasible"])
    row("episodes with obstacles / feasible", f"{k['episodes_with_obstacles']} / {k['feasible_episodes']}")
    for shape, by in sorted(k["margin_m"].items()):
        row(f"min d - d_s, {shape} (m)", _fmt_margins(by))
    row("feasible episodes below d_s - 5 mm", k["feasible_below_margin"])
    lines += ["", "env episodes"]
    row("episodes / env steps / control steps", f"{e['episodes']} / {e['env_steps']} / {e['control_steps']}")
    row("NaN/inf in obs or reward", e["non_finite"])
    row("exceptions", _fmt_counts(e["exceptions"]))
    row("qp_status other than optimal", _fmt_counts(e["qp_statuses"]))
    row("measured limit violations (speed, position)", "{speed}, {position}".format(**e["limit_violations"]))
    row("max |v|/v_max, max position excess (rad)", f"{e['max_speed_ratio']:.3f}, {e['max_position_excess_rad']:.2e}")
    row("collisions (feasibility:yes/no)", _fmt_counts(e["collisions"]))
    for shape, by in sorted(e["margin_m"].items()):
        row(f"min d - d_s, {shape} (m)", _fmt_margins(by))
    row("feasible episodes below d_s - 5 mm", e["feasible_below_margin"])
    lines += ["", "make/close cycles"]
    row("cycles", c["cycles"])
    row("exceptions", _fmt_counts(c["exceptions"]))
    row("connections left open", c["leaked_connections"])
    row("file descriptors leaked", c["leaked_fds"])
    row("RSS growth (MB) per id", ", ".join(f"{i.split('/')[-1]} {g}" for i, g in c["rss_growth_mb"].items()) or "-")
    bad = {name: n for name, n in summary["failures"].items() if n}
    lines += ["", "failures: " + (", ".join(f"{name} {n}" for name, n in bad.items()) if bad else "none")]
    return "\n".join(lines)


def _fmt_counts(counts: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) if counts else "0"


def _fmt_margins(by: dict) -> str:
    return ", ".join(f"{label} {value:+.4f}" for label, value in sorted(by.items()))
