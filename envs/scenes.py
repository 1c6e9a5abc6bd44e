"""Scenarios and scene sampling of the TaskStack environments (environment issue, items 3–4).

Pure numpy: no PyBullet, no Pinocchio. A :class:`Scenario` says which task
terms an environment has (gaze? obstacles, static or moving?); a
:class:`SceneSample` is one episode's geometry, drawn by :func:`sample_scene`
from the env's seeded generator, so that ``reset(seed=s)`` fixes it.

The avoid scenes are built to trap reactive avoidance: a panel (a thin box,
:func:`panel_size`) stands across the middle of the straight segment from the
hand's start to the goal. Sent straight to the goal, the reach task presses
the hand against the panel's face, where the distance inequality
(DESIGN.md 2.6) stops it and the tangential pull is close to zero: a local
minimum. A reference routed over the panel's top edge (or around a side)
gets there. In the moving variant the panel slides back and forth along its
width, so the gap beside it opens and closes.

All positions are in the world frame (m), the robot's base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RobotSetup:
    """How an environment uses a robot.

    Attributes:
        hand: Frame reached with (its origin is the hand point).
        q0: Start configuration (rad); the hand starts above the table, pointing down.
        low, high: Workspace box (m, world) of the reach reference.
        goal_low, goal_high: Box (m, world) of the Reach and ReachGaze goals, inside the workspace
            where looking down at a point on the table is feasible from the goal.
        lateral: Unit vector (world) from the start towards the avoid scenes' goals (either sign).
        width: Unit vector (world) along the panel's width, horizontal and ⟂ ``lateral``.
        panel_shift: Offset (m) of the avoid scenes' panel along ``width`` from the start→goal segment.
        panel_height: Panel height (m) in the avoid scenes.
        sides: Signs of ``lateral`` the avoid scenes' goals are drawn from (one per episode).
        panel_fraction: Where the panel stands on the start→goal segment (fraction of the way).
    """

    hand: str
    q0: tuple
    low: tuple
    high: tuple
    goal_low: tuple
    goal_high: tuple
    lateral: tuple = (0.0, 1.0, 0.0)
    width: tuple = (1.0, 0.0, 0.0)
    panel_shift: float = 0.0
    panel_height: float = 0.30
    sides: tuple = (-1.0, 1.0)
    panel_fraction: float = 0.5


ROBOT_SETUPS: dict[str, RobotSetup] = {
    "panda": RobotSetup("panda_hand_tcp", (0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8),
                        (0.2, -0.55, 0.1), (0.8, 0.55, 0.85), (0.3, -0.35, 0.2), (0.6, 0.35, 0.6)),
    # UR5, avoid scenes: goals towards −y only. Towards +y they would lie 0.85 m from the base, at
    # the edge of its reach (the hand pressed on the panel there: 0–25 % scripted). Its forearm runs
    # 10 cm on the −y side of the tool, so the panel stands a little further on (0.55 of the way) to
    # clear it at the start. Measured: scripted 50/50 static and 20/20 moving, straight 0/25 and 0/10.
    "ur5": RobotSetup("tool0", (0.0, -1.2, 1.4, -1.5, -1.5, 0.3),
                      (0.25, -0.45, 0.1), (0.8, 0.55, 0.75), (0.35, -0.3, 0.15), (0.7, 0.45, 0.5),
                      sides=(-1.0,), panel_fraction=0.55),
}


@dataclass(frozen=True)
class Scenario:
    """Which terms an environment's stack has.

    Attributes:
        name: Scenario name (``reach``, ``reach_gaze``, ``reach_gaze_avoid``, ``reach_gaze_avoid_moving``).
        gaze: The wrist camera must look at an inspection point.
        obstacles: ``"none"``, ``"static"`` or ``"moving"``.
    """

    name: str
    gaze: bool
    obstacles: str

    @property
    def avoid(self) -> bool:
        """True when the scene has obstacles (and the stack an avoidance term)."""
        return self.obstacles != "none"


SCENARIOS: dict[str, Scenario] = {
    "reach": Scenario("reach", gaze=False, obstacles="none"),
    "reach_gaze": Scenario("reach_gaze", gaze=True, obstacles="none"),
    "reach_gaze_avoid": Scenario("reach_gaze_avoid", gaze=True, obstacles="static"),
    "reach_gaze_avoid_moving": Scenario("reach_gaze_avoid_moving", gaze=True, obstacles="moving"),
}

#: Panel thickness (along ``lateral``) and width (along ``width``), m; the height is per robot.
PANEL_THICKNESS = 0.04
PANEL_WIDTH = 0.26


def panel_size(setup: "RobotSetup") -> np.ndarray:
    """Full side lengths (m) of the avoid scenes' panel in its own frame (lateral, width, up)."""
    return np.array([PANEL_THICKNESS, PANEL_WIDTH, setup.panel_height])
#: Distance (m) from the start to the goal along ``lateral`` in the avoid scenes (before noise).
AVOID_REACH = 0.48
#: Moving panel: amplitude (m) and period (s) of its slide along ``width``.
PANEL_AMPLITUDE = 0.10
PANEL_PERIOD = 4.0


@dataclass
class SceneSample:
    """One episode's geometry (m, world).

    Attributes:
        goal: Where the hand must go.
        inspect: Point the camera must look at (gaze scenarios; else the goal).
        panel_centre: Centre of the panel at t = 0 (avoid scenarios; else None).
        panel_rotation: Panel orientation (columns: lateral, width, z).
        panel_phase: Phase (rad) of the moving panel's slide.
        moving: Whether the panel slides.
    """

    goal: np.ndarray
    inspect: np.ndarray
    panel_centre: np.ndarray | None = None
    panel_rotation: np.ndarray | None = None
    panel_phase: float = 0.0
    moving: bool = False

    def panel_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Panel centre (m) and velocity (m/s) at time t (s)."""
        if self.panel_centre is None:
            raise ValueError("this scene has no panel")
        if not self.moving:
            return self.panel_centre.copy(), np.zeros(3)
        w = 2.0 * np.pi / PANEL_PERIOD
        axis = self.panel_rotation[:, 1]
        offset = PANEL_AMPLITUDE * np.sin(w * t + self.panel_phase)
        speed = PANEL_AMPLITUDE * w * np.cos(w * t + self.panel_phase)
        return self.panel_centre + offset * axis, speed * axis


def sample_scene(scenario: Scenario, setup: RobotSetup, start: np.ndarray, rng: np.random.Generator) -> SceneSample:
    """Draw one episode's goal, inspection point and panel.

    Args:
        scenario: The environment's scenario.
        setup: The robot's setup (workspace box, lateral and width axes).
        start: Hand position at ``q0`` (m, world).
        rng: The env's generator (``env.np_random``).
    """
    lateral, width, up = np.asarray(setup.lateral), np.asarray(setup.width), np.array([0.0, 0.0, 1.0])
    if not scenario.avoid:
        # Goals at least 10 cm from the start.
        for _ in range(100):
            goal = rng.uniform(setup.goal_low, setup.goal_high)
            if np.linalg.norm(goal - start) > 0.10:
                break
        inspect = _inspection_point(goal, lateral, width, rng) if scenario.gaze else goal.copy()
        return SceneSample(goal, inspect)
    side = float(rng.choice(setup.sides))
    goal = (start + side * (AVOID_REACH + rng.uniform(-0.03, 0.05)) * lateral
            + rng.uniform(-0.05, 0.05) * width + rng.uniform(-0.08, 0.04) * up)
    centre = (start + setup.panel_fraction * (goal - start) + (setup.panel_shift + rng.uniform(-0.02, 0.02)) * width
              + rng.uniform(-0.03, 0.03) * up)
    rotation = np.column_stack([lateral, np.cross(up, lateral), up])  # right-handed: thin along lateral
    inspect = _inspection_point(goal, side * lateral, width, rng)
    moving = scenario.obstacles == "moving"
    return SceneSample(goal, inspect, centre, rotation, float(rng.uniform(0.0, 2.0 * np.pi)) if moving else 0.0,
                       moving)


def _inspection_point(goal, ahead, width, rng) -> np.ndarray:
    """A point on the table below and beyond the goal (m): the camera looks down at it."""
    return (goal + rng.uniform(0.0, 0.08) * np.asarray(ahead) + rng.uniform(-0.08, 0.08) * np.asarray(width)
            + np.array([0.0, 0.0, -goal[2] + 0.02]))
