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
        return goal if self.mode == "direct" else self.via
