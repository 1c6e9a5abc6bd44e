"""Bad input to a TaskStack: clear exceptions at construction, statuses (never NaN) at solve time.

docs/design.md#design-stack: "Every solve reports a status (optimal, infeasible,
max-iterations, error, non-finite input) and never hands a NaN to the robot."
Construction errors are :class:`ts.InvalidParameterError` whose message names
the problem (the offending level, task or mode).
"""

from __future__ import annotations

import numpy as np
import pytest

import taskstack as ts
from _support import FixedRows, FixedTask

SOLVERS = ["dual_active_set", "proxqp", "quadprog", "daqp"]
MODES = ["strict", "soft"]


class FakeRobot:
    def __init__(self, nv: int):
        self.nv, self.name, self.kinematics = nv, f"fake{nv}", None


NV = 3
ROBOT = FakeRobot(NV)
NO_KINEMATICS = object()


def reach(name="reach", b=(1.0, 2.0, 3.0)):
    return FixedTask(np.eye(NV), b, name=name)


def contradictory_hard_rows():
    """q̈_0 ≥ 1 and q̈_0 ≤ −1: two terms, each satisfiable, together impossible."""
    return [FixedRows([[1.0, 0.0, 0.0]], [1.0], [np.inf], name="at_least_1"),
            FixedRows([[1.0, 0.0, 0.0]], [-np.inf], [-1.0], name="at_most_minus_1")]


# =========================================================================== construction
def test_empty_stack_is_rejected():
    """TaskStack: a stack needs at least one level."""
    with pytest.raises(ts.InvalidParameterError, match="at least one level"):
        ts.TaskStack(ROBOT, [])


@pytest.mark.parametrize("empty", [ts.Level, list], ids=["Level()", "[]"])
def test_level_without_tasks_is_rejected_naming_the_level(empty):
    """TaskStack: a level with neither tasks nor inequality terms is an error naming that level."""
    with pytest.raises(ts.InvalidParameterError, match="level 2 has no tasks"):
        ts.TaskStack(ROBOT, [reach(), empty()])


def test_the_same_task_object_in_two_levels_is_rejected_naming_it():
    """TaskStack: each task may appear once (a task on two levels would fight itself)."""
    task = reach("twice")
    with pytest.raises(ts.InvalidParameterError, match="'twice' appears twice"):
        ts.TaskStack(ROBOT, [task, [reach("other"), task]])


def test_two_tasks_with_the_same_name_are_rejected_naming_it():
    """TaskStack: names identify tasks in terms, logs and reports, so they must be unique."""
    with pytest.raises(ts.InvalidParameterError, match="'dup' appears twice"):
        ts.TaskStack(ROBOT, [reach("dup"), reach("dup", b=(0.0, 0.0, 0.0))])


def test_an_inequality_term_both_on_a_level_and_hard_is_rejected_naming_it():
    """TaskStack: an inequality term is either a level's (with slack) or hard (always holds), not both."""
    rows = FixedRows(np.eye(NV), -np.ones(NV), np.ones(NV), name="box")
    with pytest.raises(ts.InvalidParameterError, match="'box' appears twice"):
        ts.TaskStack(ROBOT, [[reach(), rows]], hard=[rows])


def test_unknown_mode_is_rejected_listing_the_valid_modes():
    """TaskStack(mode=...) and step-time ``mode=`` accept only "strict" and "soft"."""
    with pytest.raises(ts.InvalidParameterError, match=r"unknown mode 'lexicographic'.*strict, soft"):
        ts.TaskStack(ROBOT, [reach()], mode="lexicographic")
    stack = ts.TaskStack(ROBOT, [reach()])
    with pytest.raises(ts.InvalidParameterError, match=r"unknown mode 'Strict'.*strict, soft"):
        stack.solve(NO_KINEMATICS, mode="Strict")


# =========================================================================== contradictory hard constraints
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("solver", SOLVERS)
def test_contradictory_hard_constraints_never_report_optimal_and_give_finite_qdd(solver, mode):
    """docs/design.md#design-stack: hard constraints hold in every QP — when they cannot, the step is not OPTIMAL and q̈ is finite."""
    out = ts.TaskStack(ROBOT, [reach()], hard=contradictory_hard_rows(), mode=mode, solver=solver).solve(NO_KINEMATICS)
    assert out.status is not ts.SolveStatus.OPTIMAL
    assert not out.ok
    assert np.all(np.isfinite(out.qdd))
    assert all(lvl.status is not ts.SolveStatus.OPTIMAL for lvl in out.levels)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("solver", ["dual_active_set", "proxqp", "quadprog", "daqp"])
def test_contradictory_hard_constraints_are_reported_infeasible(solver, mode):
    """docs/design.md#design-stack: the status says *why* — q̈_0 ≥ 1 with q̈_0 ≤ −1 is INFEASIBLE (not max-iterations)."""
    out = ts.TaskStack(ROBOT, [reach()], hard=contradictory_hard_rows(), mode=mode, solver=solver).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.INFEASIBLE
    assert np.all(np.isfinite(out.qdd))


# =========================================================================== non-finite input
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("bad", [np.nan, np.inf], ids=["nan", "inf"])
def test_non_finite_task_target_reports_non_finite_input_and_finite_qdd(mode, bad):
    """docs/design.md#design-stack: a NaN (or inf) in a task's b is reported as NON_FINITE_INPUT; q̈ stays finite."""
    out = ts.TaskStack(ROBOT, [reach(b=(bad, 0.0, 0.0))], mode=mode).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.NON_FINITE_INPUT
    assert np.all(np.isfinite(out.qdd))


@pytest.mark.parametrize("mode", MODES)
def test_nan_in_a_hard_bound_reports_non_finite_input(mode):
    """docs/design.md#design-stack: a NaN bound of a hard row is reported as NON_FINITE_INPUT, q̈ finite."""
    hard = FixedRows([[1.0, 0.0, 0.0]], [np.nan], [np.inf], name="nan_row")
    out = ts.TaskStack(ROBOT, [reach()], hard=[hard], mode=mode).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.NON_FINITE_INPUT
    assert np.all(np.isfinite(out.qdd))


@pytest.mark.parametrize("mode", MODES)
def test_nan_in_a_level_inequality_bound_reports_non_finite_input(mode):
    """docs/design.md#design-stack: a NaN bound of a level's inequality term must be reported, not silently ignored."""
    rows = FixedRows([[1.0, 0.0, 0.0]], [np.nan], [np.inf], name="nan_row")
    out = ts.TaskStack(ROBOT, [[rows], reach()], mode=mode).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.NON_FINITE_INPUT
    assert np.all(np.isfinite(out.qdd))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("where", ["level", "hard"])
@pytest.mark.parametrize("bad", [np.nan, np.inf], ids=["nan", "inf"])
def test_non_finite_inequality_row_reports_non_finite_input(mode, where, bad):
    """docs/design.md#design-stack: a NaN or inf *coefficient* of an inequality row (not only a bound) is reported as
    NON_FINITE_INPUT, on a level and as a hard row; q̈ stays finite."""
    rows = FixedRows([[1.0, bad, 0.0]], [-1.0], [1.0], name="bad_row")
    levels, hard = ([[rows], reach()], []) if where == "level" else ([reach()], [rows])
    out = ts.TaskStack(ROBOT, levels, hard=hard, mode=mode).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.NON_FINITE_INPUT
    assert np.all(np.isfinite(out.qdd))


def test_nan_in_a_lower_level_keeps_what_the_levels_above_achieved():
    """StackOutput.qdd: "if level k fails, the solution of the levels above it is kept" (strict mode).

    Level 1 is a healthy task on q̈_0; level 2 has a NaN target. The step
    reports NON_FINITE_INPUT, level 1 stays OPTIMAL, and q̈ is the level-1-only
    solution.
    """
    high = FixedTask([[1.0, 0.0, 0.0]], [2.0], name="high")
    broken = reach("broken", b=(0.0, np.nan, 0.0))
    out = ts.TaskStack(ROBOT, [high, broken]).solve(NO_KINEMATICS)
    alone = ts.TaskStack(ROBOT, [FixedTask([[1.0, 0.0, 0.0]], [2.0], name="high")]).solve(NO_KINEMATICS)
    assert out.status is ts.SolveStatus.NON_FINITE_INPUT
    assert out.levels[0].status is ts.SolveStatus.OPTIMAL
    assert out.levels[1].status is ts.SolveStatus.NON_FINITE_INPUT
    np.testing.assert_allclose(out.qdd, alone.qdd, atol=1e-9)
