"""Scripted reference logic: route a reach reference around spherical obstacles.

Reactive avoidance (a distance inequality in the QP) keeps the arm at a safe
distance but, with the goal straight behind an obstacle, can leave the hand
stuck in a local minimum in front of it, or graze the safety distance. The :class:`ViaPointRouter` is the
small state machine a person would script: while the straight segment from
the hand to the goal passes too close to an obstacle, send the reach task a
via point beside the obstacle (on the side the hand already is, biased
upward), recomputed every step so that it rolls around the obstacle with
the hand; as soon as the way is clear, send the goal itself.

Pure numpy: usable from the kinematic demo, the PyBullet environments and
as the baseline high-level policy.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np


class SphereRegion(NamedTuple):
    """An obstacle as the router sees it: centre (m, world) and radius (m)."""

    centre: np.ndarray
    radius: float


def _segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Distance from p to segment [a, b] and the segment parameter of the closest point."""
    ab = b - a
    L2 = float(ab.dot(ab))
    s = 0.0 if L2 < 1e-12 else float(np.clip((p - a).dot(ab) / L2, 0.0, 1.0))
    return float(np.linalg.norm(a + s * ab - p)), s


class ViaPointRouter:
    """State machine ``direct`` ↔ ``detour`` that picks the reach reference.

    Args:
        clearance: Distance (m) the path must keep from an obstacle's surface;
            the via point sits at ``radius + clearance + margin`` from the centre.
        margin: Extra distance (m) of the via point beyond the clearance.
        up: World direction preferred for going around (default +z).

    Attributes:
        mode: ``"direct"`` or ``"detour"``.
        via: Current via point (m) while in ``detour``.
        events: ``(time, mode)`` transitions, for logs.
    """

    def __init__(self, clearance: float, margin: float = 0.05, up=(0.0, 0.0, 1.0)):
        if not (np.isfinite(clearance) and np.isfinite(margin)) or clearance < 0 or margin < 0:
            raise ValueError(f"clearance and margin must be finite and >= 0, got {clearance}, {margin}")
        self.clearance = float(clearance)
        self.margin = float(margin)
        self.up = np.asarray(up, dtype=float) / np.linalg.norm(up)
        self.reset()

    def reset(self) -> None:
        """Back to ``direct`` with an empty event log."""
        self.mode = "direct"
        self.via: np.ndarray | None = None
        self._blocker: int | None = None
        self.events: list[tuple[float, str]] = []

    def _blocking(self, hand: np.ndarray, goal: np.ndarray, obstacles: Sequence[SphereRegion]) -> int | None:
        worst, idx = np.inf, None
        for i, ob in enumerate(obstacles):
            d, s = _segment_point_distance(hand, goal, ob.centre)
            if d < ob.radius + self.clearance and 0.0 < s < 1.0 and d - ob.radius < worst:
                worst, idx = d - ob.radius, i
        return idx

    def _via_point(self, hand: np.ndarray, goal: np.ndarray, ob: SphereRegion) -> np.ndarray:
        path = goal - hand
        path /= max(np.linalg.norm(path), 1e-9)
        # Side of the obstacle the hand is on, perpendicular to the path, biased upward.
        side = (hand - ob.centre) - path * path.dot(hand - ob.centre)
        side = side / max(np.linalg.norm(side), 1e-9) + self.up
        side -= path * path.dot(side)
        side /= max(np.linalg.norm(side), 1e-9)
        return ob.centre + (ob.radius + self.clearance + self.margin) * side

    def reference(self, time: float, hand, goal, obstacles: Sequence[SphereRegion]) -> np.ndarray:
        """The point (m, world) the reach task should aim at now."""
        hand = np.asarray(hand, dtype=float)
        goal = np.asarray(goal, dtype=float)
        blocker = self._blocking(hand, goal, obstacles)
        if self.mode == "direct":
            if blocker is not None:
                self.mode, self._blocker = "detour", blocker
                self.via = self._via_point(hand, goal, obstacles[blocker])
                self.events.append((time, "detour"))
        elif self.mode == "detour":
            if blocker is None:
                self.mode, self.via, self._blocker = "direct", None, None
                self.events.append((time, "direct"))
            else:  # the via point rolls with the hand (and a moving obstacle) until the way is clear
                self._blocker = blocker
                self.via = self._via_point(hand, goal, obstacles[blocker])
        if self.mode == "direct" or self.via is None:
            return goal
        return self.via


def segment_hits_box(a, b, centre, half_extents) -> bool:
    """Whether the segment [a, b] meets the axis-aligned box ``centre ± half_extents`` (m; slab test)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    lo = np.asarray(centre, dtype=float) - half_extents
    hi = np.asarray(centre, dtype=float) + half_extents
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if a[k] < lo[k] or a[k] > hi[k]:
                return False
            continue
        s0, s1 = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        if s0 > s1:
            s0, s1 = s1, s0
        t0, t1 = max(t0, s0), min(t1, s1)
        if t0 > t1:
            return False
    return True


class ScriptedPolicy:
    """The scripted high-level policy of the TaskStack environments (references action mode).

    A state machine on the observation, the baseline an RL agent has to beat:

    * ``direct``: the reach reference is the goal;
    * ``climb``: entered when the straight segment from the hand to the goal
      passes through the panel inflated by ``clearance``: the reference is a
      via point ``clearance`` above the panel's top edge, in its plane, at the
      hand's position along the panel's width;
    * ``across``: once the hand is within ``tolerance`` of that height, the
      reference is the point at the same height above the goal;
    * back to ``direct`` as soon as the hand has passed the panel's far face by
      ``clearance`` (or the straight segment is clear).

    The action is written block by block into the env's ``action_layout``
    (:meth:`taskstack.envs.scenes.Scenario.action_layout`), so any scenario's term mix works: the
    ``reference`` block always; the ``gaze_offset`` block, if there is one, is left on the inspection
    point (zero offset); with ``phase_scores`` the phase is ``phase`` (default: the env's first,
    avoidance > reach > gaze) until the hand is within ``settle_radius`` of the goal; then
    ``settle_phase`` (gaze above reach, below avoidance): near the goal the arm may rest against the
    panel at d_s or a joint limit, and the camera, last in the first ordering, would be left off target.

    Args:
        env: A ``TaskStack/*`` environment (wrapped or not) in the references action mode.
        clearance: Inflation (m) of the panel for the route: the hand's collision
            capsule (~5 cm), d_s (5 cm) and a margin.
        tolerance: Distance (m) to a via point's height at which the next leg starts.
        phase: Phase to select; default the first of the env's phases.
        settle_phase: Phase near the goal; default ``"avoid>gaze>reach"`` or ``"gaze>reach"``,
            whichever the env has (else ``phase``).
        settle_radius: Hand–goal distance (m) below which ``settle_phase`` is selected.

    Raises:
        ValueError: an env in the joint action mode, or an unknown phase (the message lists them).
    """

    MODES = ("direct", "climb", "across")

    def __init__(self, env, clearance: float = 0.13, tolerance: float = 0.04, phase: str | None = None,
                 settle_phase: str | None = None, settle_radius: float = 0.03):
        u = env.unwrapped
        if u.action_mode != "references":
            raise ValueError(f"the scripted policy drives the 'references' action mode, not {u.action_mode!r}")
        self.low, self.high = u.low.copy(), u.high.copy()
        self.reference_mode = getattr(u, "reference", "workspace")
        self.layout = dict(u.observation_layout)
        #: The env's action layout (name → slice) the action is written into.
        self.action_layout = dict(u.action_layout)
        self.phases = tuple(u.phases)
        self.action_dim = int(u.action_space.shape[0])
        self.has_gaze = "inspect" in self.layout
        self.has_panel = "panel_centre" in self.layout
        self.phase = self.phases[0] if phase is None else phase
        if self.phase not in self.phases:
            raise ValueError(f"unknown phase {self.phase!r}; valid: {', '.join(self.phases)}")
        if settle_phase is None:  # the env's ordering that puts the gaze right below avoidance
            settle_phase = next((p for p in ("avoid>gaze>reach", "gaze>reach") if p in self.phases), self.phase)
        if settle_phase not in self.phases:
            raise ValueError(f"unknown settle_phase {settle_phase!r}; valid: {', '.join(self.phases)}")
        self.settle_phase = settle_phase
        self.settle_radius = float(settle_radius)
        for name, value in (("clearance", clearance), ("tolerance", tolerance), ("settle_radius", settle_radius)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0 (m), got {value!r}")
        self.clearance = float(clearance)
        self.tolerance = float(tolerance)
        self.reset()

    def reset(self) -> None:
        """Back to ``direct`` (call at every episode start)."""
        self.mode = "direct"
        self.switches = 0

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self.mode, self.switches = mode, self.switches + 1

    def reference(self, obs: dict) -> np.ndarray:
        """The reach reference (m, world) for this observation; updates :attr:`mode`."""
        o = obs["observation"]
        hand = o[self.layout["hand_position"]]
        goal = np.asarray(obs["desired_goal"], dtype=float)
        if not self.has_panel:
            return goal
        centre = o[self.layout["panel_centre"]]
        half = o[self.layout["panel_half_extents"]]
        thin = int(np.argmin(half[:2]))  # the panel's thin horizontal axis: the direction of travel
        height = centre[2] + half[2] + self.clearance  # via height (m)
        blocked = segment_hits_box(hand, goal, centre, half + self.clearance)
        side = np.sign(goal[thin] - centre[thin])
        passed = side * (hand[thin] - centre[thin]) > half[thin] + self.clearance
        if self.mode == "direct" and blocked and not passed:
            self._set_mode("climb")
        if self.mode == "climb" and hand[2] > height - self.tolerance:
            self._set_mode("across")
        if self.mode != "direct" and (passed or not blocked):
            self._set_mode("direct")
        if self.mode == "direct":
            return goal
        via = hand.copy() if self.mode == "climb" else goal.copy()
        if self.mode == "climb":
            via[thin] = centre[thin]
        via[2] = height
        return via

    def __call__(self, obs: dict) -> np.ndarray:
        """The env action (float32, in [-1, 1]) for one observation."""
        ref = self.reference(obs)
        blocks = self.action_layout
        action = np.zeros(self.action_dim)
        if self.reference_mode == "goal_offset":
            from taskstack.envs.core import REFERENCE_OFFSET

            action[blocks["reference"]] = np.clip((ref - np.asarray(obs["desired_goal"])) / REFERENCE_OFFSET, -1.0, 1.0)
        else:
            action[blocks["reference"]] = np.clip(2.0 * (ref - self.low) / (self.high - self.low) - 1.0, -1.0, 1.0)
        if "phase_scores" in blocks:  # the selected phase scores 1, the others -1
            near = np.linalg.norm(obs["observation"][self.layout["hand_position"]] - obs["desired_goal"])
            phase = self.settle_phase if near < self.settle_radius else self.phase
            scores = -np.ones(len(self.phases))
            scores[self.phases.index(phase)] = 1.0
            action[blocks["phase_scores"]] = scores
        return action.astype(np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """Stable-Baselines3-style ``predict`` (single observation), so evaluation code treats it as a model."""
        if episode_start is not None and np.any(episode_start):
            self.reset()
        return self(obs), state
