"""The scripted via-point router (policies/scripted.py) that routes a reach reference around spheres."""

from __future__ import annotations

import numpy as np
import pytest

from taskstack.policies.scripted import SphereRegion, ViaPointRouter

BALL = SphereRegion(np.array([0.5, 0.0, 0.4]), 0.06)
HAND = np.array([0.5, -0.3, 0.4])
GOAL = np.array([0.5, 0.3, 0.4])


def test_a_clear_path_sends_the_goal():
    router = ViaPointRouter(clearance=0.1)
    far = SphereRegion(np.array([0.5, 0.0, 1.0]), 0.06)
    np.testing.assert_array_equal(router.reference(0.0, HAND, GOAL, [far]), GOAL)
    assert router.mode == "direct" and router.events == []


def test_a_blocked_path_sends_a_via_point_beside_the_obstacle_biased_up():
    """The via point sits radius + clearance + margin from the centre, perpendicular to the path, above it."""
    router = ViaPointRouter(clearance=0.1, margin=0.05)
    via = router.reference(0.0, HAND, GOAL, [BALL])
    assert router.mode == "detour" and router.events == [(0.0, "detour")]
    offset = via - BALL.centre
    assert np.linalg.norm(offset) == pytest.approx(BALL.radius + 0.1 + 0.05)
    assert abs(offset.dot(GOAL - HAND)) < 1e-9  # beside, not before or behind
    assert offset[2] > 0.0  # preferred side: up


def test_the_detour_ends_when_the_way_is_clear():
    router = ViaPointRouter(clearance=0.1)
    router.reference(0.0, HAND, GOAL, [BALL])
    above = BALL.centre + np.array([0.0, 0.05, 0.3])  # the hand has gone over the ball
    np.testing.assert_array_equal(router.reference(1.0, above, GOAL, [BALL]), GOAL)
    assert router.mode == "direct" and router.events[-1] == (1.0, "direct")


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="clearance"):
        ViaPointRouter(clearance=-0.1)
    with pytest.raises(ValueError, match="clearance"):
        ViaPointRouter(clearance=np.nan)
