"""Scenarios and scene sampling of the TaskStack environments.

Pure numpy: no PyBullet, no Pinocchio. A :class:`Scenario` declares an environment's task
terms, its phases (priority orderings of the terms) and the layout of its references action
(:meth:`Scenario.action_layout`); a :class:`SceneSample` is one episode's geometry, drawn by
:func:`sample_scene` from the env's seeded generator, so that ``reset(seed=s)`` fixes it.

A robot joins the scenes through its :class:`taskstack.robots.RobotSetup` (home posture, workspace, scene
scale; :data:`ENV_ROBOTS`): every length below is the Panda's (scale 1) and scales with the robot's
``scene_scale``; the side(s) of the start its avoid goals lie on are those whose goals all fall inside its
workspace box (:func:`avoid_sides`).

The avoid scenes are built to trap reactive avoidance: a panel (a thin box,
:func:`panel_size`) stands across the middle of the straight segment from the
hand's start to the goal. Sent straight to the goal, the reach task presses
the hand against the panel's face, where the distance inequality
(the design document, section 2.6) stops it and the tangential pull is close to zero: a local
minimum. A reference routed over the panel's top edge (or around a side)
gets there. In the moving variant the panel slides back and forth along its
width, so the gap beside it opens and closes.

All positions are in the world frame (m), the robot's base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taskstack.robots import SETUP_ROBOTS, RobotSetup

#: The robots every environment id takes: those with a :class:`taskstack.robots.RobotSetup`.
ENV_ROBOTS: tuple[str, ...] = SETUP_ROBOTS
#: Task-term names a scenario may declare; a phase orders some of them, highest priority first.
TERMS = ("avoid", "reach", "gaze")
OBSTACLES = ("none", "static", "moving")


@dataclass(frozen=True)
class Scenario:
    """An environment's task terms, phases and obstacles.

    Attributes:
        name: Scenario name (``reach``, ``reach_gaze``, ``reach_avoid``, ``reach_gaze_avoid``, ...).
        terms: The task terms of the stack (:data:`TERMS`; always ``reach``; ``avoid`` iff there are obstacles).
        phases: Priority orderings of ``terms`` (``"avoid>reach>gaze"``: each names every term once, highest
            first); the first is the initial one. The hard joint bounds and torque limits are above all of them,
            the floor in the avoidance level or above every level (:func:`taskstack.envs.stacks.phase_levels`).
        obstacles: ``"none"``, ``"static"`` or ``"moving"``.

    Raises:
        ValueError: an unknown term or obstacle kind, no ``reach``, ``avoid`` without obstacles (or obstacles
            without it), no phase, or a phase that is not an ordering of exactly ``terms``.
    """

    name: str
    terms: tuple[str, ...]
    phases: tuple[str, ...]
    obstacles: str = "none"

    def __post_init__(self):
        unknown = [t for t in self.terms if t not in TERMS]
        if unknown or "reach" not in self.terms or len(set(self.terms)) != len(self.terms):
            raise ValueError(f"scenario {self.name!r}: terms must be distinct names of {TERMS} including 'reach', "
                             f"got {self.terms!r}")
        if self.obstacles not in OBSTACLES:
            raise ValueError(f"scenario {self.name!r}: unknown obstacles {self.obstacles!r}; valid: {OBSTACLES}")
        if ("avoid" in self.terms) != (self.obstacles != "none"):
            raise ValueError(f"scenario {self.name!r}: the 'avoid' term goes with obstacles (and obstacles with it), "
                             f"got terms {self.terms!r} and obstacles {self.obstacles!r}")
        if not self.phases:
            raise ValueError(f"scenario {self.name!r} needs at least one phase")
        for phase in self.phases:
            if sorted(phase.split(">")) != sorted(self.terms):
                raise ValueError(f"scenario {self.name!r}: phase {phase!r} must order exactly the terms "
                                 f"{self.terms!r} ('>'-separated, highest priority first)")

    @property
    def gaze(self) -> bool:
        """True when the stack has the gaze term (the wrist camera looks at an inspection point)."""
        return "gaze" in self.terms

    @property
    def avoid(self) -> bool:
        """True when the scene has obstacles (and the stack an avoidance term)."""
        return "avoid" in self.terms

    def action_layout(self) -> dict[str, slice]:
        """Where each block sits in the references action (name → slice), in this order:

        * ``reference`` (3): the reach reference;
        * ``gaze_offset`` (3, with the gaze term): the gaze target's offset from the inspection point;
        * ``phase_scores`` (one per phase, with more than one phase): the phase with the highest score is active.
        """
        sizes = [("reference", 3)]
        if self.gaze:
            sizes.append(("gaze_offset", 3))
        if len(self.phases) > 1:
            sizes.append(("phase_scores", len(self.phases)))
        layout, start = {}, 0
        for name, size in sizes:
            layout[name] = slice(start, start + size)
            start += size
        return layout


#: Phases of the gaze scenarios with and without avoidance.
GAZE_PHASES = ("reach>gaze", "gaze>reach")
AVOID_GAZE_PHASES = ("avoid>reach>gaze", "avoid>gaze>reach", "gaze>avoid>reach")

SCENARIOS: dict[str, Scenario] = {
    "reach": Scenario("reach", ("reach",), ("reach",)),
    "reach_gaze": Scenario("reach_gaze", ("reach", "gaze"), GAZE_PHASES),
    "reach_avoid": Scenario("reach_avoid", ("avoid", "reach"), ("avoid>reach",), obstacles="static"),
    "reach_gaze_avoid": Scenario("reach_gaze_avoid", ("avoid", "reach", "gaze"), AVOID_GAZE_PHASES, obstacles="static"),
    "reach_gaze_avoid_moving": Scenario("reach_gaze_avoid_moving", ("avoid", "reach", "gaze"), AVOID_GAZE_PHASES,
                                        obstacles="moving"),
}

# Scene geometry at scale 1 (the Panda's), m; a robot's scene multiplies every length by its scene_scale.
#: Avoid scenes: the start→goal direction (either sign), the panel's width axis, and up (world).
LATERAL = (0.0, 1.0, 0.0)
WIDTH = (1.0, 0.0, 0.0)
UP = (0.0, 0.0, 1.0)
#: Panel thickness (along ``LATERAL``), width (along ``WIDTH``) and height.
PANEL_THICKNESS = 0.04
PANEL_WIDTH = 0.26
PANEL_HEIGHT = 0.30
#: Distance from the start to the goal along ``LATERAL`` in the avoid scenes, and its spread along the three axes.
AVOID_REACH = 0.48
AVOID_SPREAD = {"lateral": (-0.03, 0.05), "width": (-0.05, 0.05), "up": (-0.08, 0.04)}
#: Spread of the panel's centre about the start→goal midpoint (along width, up).
PANEL_SPREAD = {"width": (-0.02, 0.02), "up": (-0.03, 0.03)}
#: Moving panel: amplitude (m, scaled) and period (s) of its slide along its width.
PANEL_AMPLITUDE = 0.10
PANEL_PERIOD = 4.0
#: Free-space goals (reach, reach_gaze) lie at least this far from the start.
GOAL_MIN_DISTANCE = 0.10
#: Inspection point: beyond the goal (along the way there) and across, on the table.
INSPECT_SPREAD = {"ahead": (0.0, 0.08), "width": (-0.08, 0.08)}
#: Height (m, not scaled) of the inspection points above the table (the floor, z = 0).
INSPECT_HEIGHT = 0.02


def panel_size(setup: RobotSetup) -> np.ndarray:
    """Full side lengths (m) of the avoid scenes' panel in its own frame (lateral, width, up)."""
    s = setup.scene_scale
    return np.array([s * PANEL_THICKNESS, s * PANEL_WIDTH, s * PANEL_HEIGHT])


def _spread(scale: float, a: float, b: float) -> tuple[float, float]:
    return scale * a, scale * b


def avoid_sides(setup: RobotSetup, start) -> tuple[float, ...]:
    """Signs of ``LATERAL`` the avoid scenes' goals are drawn from: those sides of ``start`` (the hand at
    ``home``, m) on which every goal :func:`sample_scene` can draw lies inside the workspace box.

    Raises:
        ValueError: no side fits (the scene does not fit the workspace at this scale).
    """
    s, start = setup.scene_scale, np.asarray(start, dtype=float)
    low, high = np.asarray(setup.workspace.low), np.asarray(setup.workspace.high)
    sides = []
    for side in (-1.0, 1.0):
        ranges = [(side * s * (AVOID_REACH + AVOID_SPREAD["lateral"][0]),
                   side * s * (AVOID_REACH + AVOID_SPREAD["lateral"][1]), LATERAL),
                  (*_spread(s, *AVOID_SPREAD["width"]), WIDTH), (*_spread(s, *AVOID_SPREAD["up"]), UP)]
        lo, hi = start.copy(), start.copy()
        for a, b, axis in ranges:
            ends = np.stack([a * np.asarray(axis), b * np.asarray(axis)])
            lo, hi = lo + ends.min(axis=0), hi + ends.max(axis=0)
        if np.all(lo >= low) and np.all(hi <= high):
            sides.append(side)
    if not sides:
        raise ValueError(f"no avoid scene fits the workspace {setup.workspace} from the start {start} at scene "
                         f"scale {s}: goals {s * AVOID_REACH} m to either side along {LATERAL} leave the box")
    return tuple(sides)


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
        panel_amplitude: Amplitude (m) of the moving panel's slide.
    """

    goal: np.ndarray
    inspect: np.ndarray
    panel_centre: np.ndarray | None = None
    panel_rotation: np.ndarray | None = None
    panel_phase: float = 0.0
    moving: bool = False
    panel_amplitude: float = PANEL_AMPLITUDE

    def panel_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Panel centre (m) and velocity (m/s) at time t (s)."""
        if self.panel_centre is None or self.panel_rotation is None:
            raise ValueError("this scene has no panel")
        if not self.moving:
            return self.panel_centre.copy(), np.zeros(3)
        w = 2.0 * np.pi / PANEL_PERIOD
        axis = self.panel_rotation[:, 1]
        offset = self.panel_amplitude * np.sin(w * t + self.panel_phase)
        speed = self.panel_amplitude * w * np.cos(w * t + self.panel_phase)
        return self.panel_centre + offset * axis, speed * axis


def sample_scene(scenario: Scenario, setup: RobotSetup, start: np.ndarray, rng: np.random.Generator) -> SceneSample:
    """Draw one episode's goal, inspection point and panel.

    Args:
        scenario: The environment's scenario.
        setup: The robot's setup (workspace boxes, scene scale).
        start: Hand position at the home posture (m, world).
        rng: The env's generator (``env.np_random``).

    Raises:
        ValueError: an avoid scenario whose goals fit on neither side (:func:`avoid_sides`).
    """
    s = setup.scene_scale
    lateral, width, up = np.asarray(LATERAL), np.asarray(WIDTH), np.asarray(UP)
    if not scenario.avoid:
        # Goals at least GOAL_MIN_DISTANCE (scaled) from the start.
        for _ in range(100):
            goal = rng.uniform(setup.workspace.goal_low, setup.workspace.goal_high)
            if np.linalg.norm(goal - start) > s * GOAL_MIN_DISTANCE:
                break
        inspect = _inspection_point(goal, lateral, width, s, rng) if scenario.gaze else goal.copy()
        return SceneSample(goal, inspect)
    side = float(rng.choice(avoid_sides(setup, start)))
    goal = (start + side * (s * AVOID_REACH + rng.uniform(*_spread(s, *AVOID_SPREAD["lateral"]))) * lateral
            + rng.uniform(*_spread(s, *AVOID_SPREAD["width"])) * width + rng.uniform(*_spread(s, *AVOID_SPREAD["up"])) * up)
    centre = (start + setup.panel_fraction * (goal - start) + rng.uniform(*_spread(s, *PANEL_SPREAD["width"])) * width
              + rng.uniform(*_spread(s, *PANEL_SPREAD["up"])) * up)
    rotation = np.column_stack([lateral, np.cross(up, lateral), up])  # right-handed: thin along lateral
    inspect = _inspection_point(goal, side * lateral, width, s, rng) if scenario.gaze else goal.copy()
    moving = scenario.obstacles == "moving"
    return SceneSample(goal, inspect, centre, rotation, float(rng.uniform(0.0, 2.0 * np.pi)) if moving else 0.0,
                       moving, s * PANEL_AMPLITUDE)


def _inspection_point(goal, ahead, width, scale, rng) -> np.ndarray:
    """A point on the table below and beyond the goal (m): the camera looks down at it."""
    return (goal + rng.uniform(*_spread(scale, *INSPECT_SPREAD["ahead"])) * np.asarray(ahead)
            + rng.uniform(*_spread(scale, *INSPECT_SPREAD["width"])) * np.asarray(width)
            + np.array([0.0, 0.0, -goal[2] + INSPECT_HEIGHT]))
