"""The task stacks of a scenario: one :class:`taskstack.TaskStack` per phase, built from the task terms.

The one place that turns a :class:`taskstack.envs.scenes.Scenario`'s phases into levels, used by
:class:`taskstack.envs.core.TaskStackEnv` (and by anyone who wants the env's stacks without PyBullet). A phase
``"avoid>reach>gaze"`` lists the scenario's terms, highest priority first (strict, eq. 1.9, or
soft-weighted, eq. 1.10, with level weights ``10⁻ᵏ``); :func:`phase_levels` makes

* one level per term, the avoidance term as an inequality (the design document, section 2.6);
* the posture task a regularization inside the last level (weight :data:`POSTURE_WEIGHT`) instead of a level
  of its own: one QP fewer per control step, and it still only uses what is left;
* the floor (:func:`floor_guard`) an inequality of the avoidance level when that is the top level, else a
  level of its own above all.

The hard terms (joint bounds, torque limits: above every level) are the caller's.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import pinocchio as pin

import taskstack as ts
from taskstack.collision import CollisionDistance, Obstacle

#: Weight of the posture task inside the last level (relative to that level's task).
POSTURE_WEIGHT = 1e-6
#: Regularization ε of the env's stacks, relative to each level's scale (taskstack.TaskStack). Above the library's
#: 1e-6: the last level's gaze rows have a scale of ~0.17, and with less damping of their nearly singular
#: directions the UR5's wrist wound up chasing an unreachable gaze target (1 of 5 test scenes, seeds 0–4;
#: 4e-5 and up settle it).
STACK_EPSILON = 5e-5
#: Safety and influence distances (m) of the floor term: the links' capsules (which enclose their meshes) keep
#: off the floor plane z = 0 of the world.
FLOOR_SAFETY_DISTANCE = 0.005
FLOOR_INFLUENCE_DISTANCE = 0.10


def floor_links(robot) -> list[str]:
    """The links of ``robot`` whose capsules keep off the floor: those with a collision shape whose parent joint
    is the third or later. The base and the first link turn about the vertical at a fixed height; the second
    (the upper arm) hangs from the shoulder at the base's height, its capsule within millimetres of the floor
    when horizontal (the UR5's fitted capsule: 2 mm), and its lowest point is then its elbow end, which the
    next link's capsule covers."""
    from taskstack.collision import robot_collision_model

    model = robot.model
    return [link for link in robot_collision_model(robot).link_names  # frame_id: the body frame of a link
            if model.frames[robot.frame_id(link)].parentJoint >= 3]  # whose name a joint shares (z1)


def floor_guard(robot) -> CollisionDistance:
    """The floor as an obstacle: a 4 × 4 × 0.2 m box under z = 0 (world) that the :func:`floor_links` keep
    :data:`FLOOR_SAFETY_DISTANCE` from (influence :data:`FLOOR_INFLUENCE_DISTANCE`).

    Every witness branch of a pair gets its row (``witness_gap`` = the influence distance): a link swinging
    down about its proximal joint brings its far end in fast while the near end sets the distance."""
    floor = Obstacle.box([4.0, 4.0, 0.2], pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.1])), name="floor")
    return CollisionDistance(robot, [floor], links=floor_links(robot), self_collision=False,
                             witness_gap=FLOOR_INFLUENCE_DISTANCE, safety_distance=FLOOR_SAFETY_DISTANCE,
                             influence_distance=FLOOR_INFLUENCE_DISTANCE, name="floor")


def phase_levels(phase: str, terms: Mapping[str, Any], posture, floor) -> list[ts.Level]:
    """The levels of one phase (module docstring), highest priority first.

    Args:
        phase: ``">"``-separated term names, highest priority first (``"avoid>reach>gaze"``).
        terms: The task terms by name (``reach``, ``gaze``: least-squares terms; ``avoid``: an inequality).
        posture: The posture task (the last level's regularization).
        floor: The floor term (an inequality, :func:`floor_guard`).

    Raises:
        ValueError: a phase naming a term ``terms`` does not have (the message lists those it has).
    """
    names = phase.split(">")
    missing = [n for n in names if terms.get(n) is None]
    if missing:
        raise ValueError(f"phase {phase!r} names the terms {missing}, which this stack does not have; "
                         f"it has {sorted(n for n, t in terms.items() if t is not None)}")
    levels = [ts.Level(inequalities=[terms[n]], name=n) if n == "avoid" else ts.Level([terms[n]], name=n)
              for n in names[:-1]]
    last = names[-1]
    levels.append(ts.Level([terms[last], posture], weights=[1.0, POSTURE_WEIGHT], name=last)
                  if last != "avoid" else ts.Level([posture], inequalities=[terms[last]], name=last))
    if names[0] == "avoid":  # the floor joins the avoidance level; otherwise it gets a level above all
        levels[0] = ts.Level(inequalities=[terms["avoid"], floor], name="avoid")
    else:
        levels.insert(0, ts.Level(inequalities=[floor], name="floor"))
    return levels


def build_stacks(robot, phases: Sequence[str], terms: Mapping[str, Any], posture, floor, hard: Sequence, *,
                 mode: str = "strict", solver: str = ts.DEFAULT_SOLVER,
                 epsilon: float = STACK_EPSILON) -> dict[str, ts.TaskStack]:
    """One :class:`taskstack.TaskStack` per phase (:func:`phase_levels`), level weights ``10⁻ᵏ`` (soft mode).

    Args:
        robot: The robot model.
        phases: The phases (a scenario's ``phases``, or some of them).
        terms, posture, floor: As in :func:`phase_levels`.
        hard: The hard terms above every level (joint bounds, torque limits), shared by the stacks.
        mode: ``"strict"`` (eq. 1.9) or ``"soft"`` (eq. 1.10).
        solver: The QP back-end.
        epsilon: The stacks' relative regularization (default :data:`STACK_EPSILON`).
    """
    stacks = {}
    for phase in phases:
        levels = phase_levels(phase, terms, posture, floor)
        weights = [10.0 ** -k for k in range(len(levels))]
        stacks[phase] = ts.TaskStack(robot, levels, hard=list(hard), mode=mode, level_weights=weights,
                                     solver=solver, epsilon=epsilon)
    return stacks
