"""Torque limits as rows on q̈ (envs/torque_limits.py), checked against Pinocchio's RNEA."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack import TorqueLimits


def test_rows_are_the_inverse_dynamics(robot, rng):
    """C q̈ + h(q, v) (the rows' CRBA mass matrix and non-linear effects) equals RNEA(q, v, q̈) at random
    states, and the bounds are ±share·τ_max − h."""
    term = TorqueLimits(robot, share=0.8)
    data = robot.model.createData()
    for _ in range(20):
        q = robot.random_configuration(rng)
        v = rng.uniform(-1.0, 1.0, robot.nv) * robot.velocity_limit
        qdd = rng.uniform(-10.0, 10.0, robot.nv)
        rows = term.compute(robot.update(q, v))
        tau = pin.rnea(robot.model, data, q, v, qdd)
        h = pin.rnea(robot.model, data, q, v, np.zeros(robot.nv))
        np.testing.assert_allclose(rows.C.dot(qdd) + h, tau, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rows.upper, 0.8 * robot.effort_limit - h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rows.lower, -0.8 * robot.effort_limit - h, rtol=1e-12, atol=1e-12)


def test_a_stack_with_the_rows_commands_only_deliverable_torques(panda, rng):
    """A stiff posture task far from the arm's configuration asks for more than the Panda's efforts: with
    the rows hard, every optimal q̈ needs at most share·τ_max (RNEA), and without them some do not."""
    share = 0.9
    bounds = ts.JointBounds(panda, 0.05)
    data = panda.model.createData()
    worst = {True: 0.0, False: 0.0}
    solved = {True: 0, False: 0}
    for _ in range(15):
        q = panda.random_configuration(rng, margin=0.3)
        v = rng.uniform(-0.5, 0.5, panda.nv) * panda.velocity_limit
        target = panda.random_configuration(rng, margin=0.3)
        for with_rows in (True, False):
            hard = [bounds, TorqueLimits(panda, share=share)] if with_rows else [bounds]
            stack = ts.TaskStack(panda, [ts.PostureTask(panda, target, kp=400.0)], hard=hard)
            out = stack.step(q, v)
            if out.status is not ts.SolveStatus.OPTIMAL:
                continue
            solved[with_rows] += 1
            tau = pin.rnea(panda.model, data, q, v, out.qdd)
            worst[with_rows] = max(worst[with_rows], float(np.max(np.abs(tau) / panda.effort_limit)))
    assert solved[True] >= 12, solved  # the rows leave the QP feasible (the arm is never far from viable here)
    assert worst[True] <= share + 1e-6
    assert worst[False] > 1.0  # the scenario does test something


@pytest.mark.parametrize("share", [0.0, -0.5, 1.5, float("nan")])
def test_a_share_outside_zero_one_is_rejected(panda, share):
    with pytest.raises(ts.InvalidParameterError, match="share"):
        TorqueLimits(panda, share=share)
