"""The stress run (taskstack.envs.stress): a short version must show no failure and cover the whole mix, and every
detector must fire on an injected fault (a detector that cannot fire is a check that cannot fail).

The short version: 27 kinematic episodes (every robot × strict, soft, switching), env episodes of at most 4 steps
(every id, the residual ones included, with each of its robots and action modes, the stack modes in a pairwise
design — every pair of robot, action mode and stack mode per id — and every action pattern), 1 make/close cycle
per id. The full run's figures are in the README (``python scripts/stress.py``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import taskstack as ts
from taskstack.envs import stress
from taskstack.policies.residual import RESIDUAL_IDS

ENV_IDS = {**stress.default_env_ids(), **{env_id: ("references",) for env_id in RESIDUAL_IDS}}
#: Env episodes per id: enough for every pairwise (robot, action mode, stack mode) of an id and every pattern.
ENV_EPISODES = max(len(stress.PATTERNS), 2 * len(stress.env_robots()))
SHORT = stress.StressConfig(seed=0, episodes=27, env_episodes=ENV_EPISODES, env_steps=4, cycles=1, env_ids=ENV_IDS,
                            env_combos="pairwise")
#: A kinematic episode of seed 0 on the UR5 (soft stack) whose capsule obstacle, pushed by the tasks, comes
#: 4 cm inside d_s while its avoidance level reports slack: an infeasible scene.
INFEASIBLE_SCENE = 37


@pytest.fixture(scope="module")
def summary():
    return stress.run(SHORT)


def test_the_short_run_has_no_failure(summary):
    bad = {name: n for name, n in summary["failures"].items() if n}
    examples = {part: summary[part]["examples"] for part in ("kinematic", "env", "cycles")}
    assert not bad, f"failures {bad}; examples {examples}"


def test_the_short_run_covers_every_robot_mode_shape_id_and_pattern(summary):
    k, e, c = summary["kinematic"], summary["env"], summary["cycles"]
    cov = k["coverage"]
    assert set(cov["robots"]) == set(ts.KNOWN_ROBOTS)
    assert set(cov["controllers"]) == set(stress.CONTROLLERS)
    assert set(cov["phase_modes"]) == {"strict", "soft"}
    assert set(cov["starts"]) == set(stress.START_KINDS)
    assert set(cov["targets"]) == set(stress.TARGET_KINDS)
    assert set(cov["tasks"]) == set(stress.TASK_KINDS)
    assert set(cov["shapes"]) >= set(stress.SHAPE_KINDS)
    assert set(cov["dt_decades"]) == {"1e-3", "1e-2"}
    assert k["episodes"] == SHORT.episodes and k["control_steps"] >= 20 * SHORT.episodes
    assert k["reference_checks"] >= SHORT.episodes and k["feasible_episodes"] > 0
    env_cov = e["coverage"]
    assert set(env_cov["ids"]) == set(ENV_IDS) and all(n == SHORT.env_episodes for n in env_cov["ids"].values())
    assert set(env_cov["patterns"]) == set(stress.PATTERNS)
    assert set(env_cov["robots"]) == set(stress.env_robots())
    assert set(env_cov["action_modes"]) == {"references", "joint"}
    assert set(env_cov["modes"]) == {"strict", "soft"}
    assert e["control_steps"] > 0 and set(e["margin_m"]["panel"]) >= {"feasible", "no_avoidance"}
    assert c["cycles"] == SHORT.cycles * len(ENV_IDS) and set(c["rss_growth_mb"]) == set(ENV_IDS)


@pytest.mark.parametrize("actions", [("references", "joint"), ("references",)])
def test_the_pairwise_design_meets_every_pair_and_the_full_one_every_triple(actions):
    robots, modes = stress.env_robots(), ("strict", "soft")
    full = stress._env_combos(actions, "all")
    assert sorted(full) == sorted((r, a, m) for r in robots for a in actions for m in modes)
    pairwise = stress._env_combos(actions, "pairwise")
    assert len(pairwise) == len(set(pairwise)) == len(robots) * len(actions) and set(pairwise) <= set(full)
    assert {(r, a) for r, a, _ in pairwise} == {(r, a) for r in robots for a in actions}
    if len(actions) == 2:  # an id with both action modes meets every robot and every action mode in both stack modes
        assert {(r, m) for r, _, m in pairwise} == {(r, m) for r in robots for m in modes}
        assert {(a, m) for _, a, m in pairwise} == {(a, m) for a in actions for m in modes}
    else:
        assert {m for *_, m in pairwise} == set(modes)
    with pytest.raises(ValueError, match="env_combos"):
        stress.StressConfig(env_combos="triples")


def test_the_figures_are_the_sum_of_independent_episodes_whatever_the_processes():
    """A run in a worker process gives what the episodes give one by one, in any order: each episode is drawn
    from its own seed, so the figures do not depend on how the run is split."""
    run = stress.run(stress.StressConfig(seed=3, episodes=3, env_episodes=0, cycles=0, jobs=2))
    merged = stress._empty_kinematic()
    for i in (2, 0, 1):
        merged = stress._merge(merged, stress.kinematic_episode(3, i))
    strip = lambda figures: {k: v for k, v in figures.items() if k != "examples"}  # noqa: E731
    assert strip(run["kinematic"]) == strip(merged)


# --------------------------------------------------------------------------- the detectors fire
def _levels(out, change):
    """``out`` with its (active stack's) level reports passed through ``change(k, report)``."""
    if hasattr(out, "stack"):
        return out._replace(stack=_levels(out.stack, change))
    return out._replace(levels=[change(k, r) for k, r in enumerate(out.levels)])


@pytest.mark.parametrize("index", [1, 10, 19])  # the UR5: strict, soft, switching
def test_nan_in_qdd_is_counted(index):
    figures = stress.kinematic_episode(0, index, patch=lambda out: out._replace(qdd=out.qdd * math.nan))
    assert figures["non_finite"] == 1


def test_an_exception_is_counted_by_type():
    def boom(out):
        raise FloatingPointError("injected")

    assert stress.kinematic_episode(0, 1, patch=boom)["exceptions"] == {"FloatingPointError": 1}


def test_a_qdd_outside_the_joint_bounds_is_counted():
    figures = stress.kinematic_episode(0, 3, patch=lambda out: out._replace(qdd=out.qdd + 1e3))
    assert figures["bound_violations"]["acceleration_rows"] == figures["control_steps"] > 0
    assert figures["bound_violations"]["velocity"] > 0


@pytest.mark.parametrize("index", [1, 10, 19])
def test_a_level_falsely_reported_infeasible_is_counted(index):
    """Level 1 claims ``infeasible`` at every step: the reference solves it, so each step is a false claim."""
    fake = lambda out: _levels(out, lambda k, r: r._replace(status=ts.SolveStatus.INFEASIBLE) if k == 0 else r)
    figures = stress.kinematic_episode(0, index, patch=fake)
    assert figures["feasible_reported_infeasible"] == figures["control_steps"] > 0
    assert figures["level_statuses"]["infeasible"] >= figures["control_steps"]


@pytest.mark.parametrize("index", [1, 10, 19])
def test_an_optimal_level_with_a_wrong_residual_is_counted(index):
    fake = lambda out: _levels(out, lambda k, r: r._replace(residual=r.residual + 1e3))
    assert stress.kinematic_episode(0, index, patch=fake)["false_optimal_residual"] == 1


@pytest.mark.parametrize("index", [1, 10, 19])
def test_a_level_claiming_a_residual_below_the_reference_is_still_a_false_optimum(index):
    """The reference counts as stalled (``reference_suboptimal``) only when the stack's *q̈* proves it, not
    because a report claims less: a report claiming half its residual minus 1 is a false optimum."""
    fake = lambda out: _levels(out, lambda k, r: r._replace(residual=0.5 * r.residual - 1.0))
    figures = stress.kinematic_episode(0, index, patch=fake)
    assert figures["false_optimal_residual"] == 1 and figures["reference_suboptimal"] == 0


def test_a_scene_below_the_safety_distance_counts_once_its_reports_claim_feasibility():
    honest = stress.kinematic_episode(0, INFEASIBLE_SCENE)
    assert honest["episodes_with_obstacles"] == 1 and honest["feasible_episodes"] == 0
    assert min(m["infeasible"] for m in honest["margin_m"].values()) < -stress.MARGIN_TOLERANCE
    assert honest["feasible_below_margin"] == 0

    def claim_feasible(out):  # zero slack reported, and no avoidance rows for the applied q̈ to miss
        out = _levels(out, lambda k, r: r._replace(slack=0.0) if r.name == "avoid" else r)
        stack = out.stack if hasattr(out, "stack") else out
        rows = stack.inequalities["avoid"]
        empty = ts.LinearInequality(rows.C[:0], rows.lower[:0], rows.upper[:0])
        stack = stack._replace(inequalities=dict(stack.inequalities, avoid=empty))
        return out._replace(stack=stack) if hasattr(out, "stack") else stack

    lying = stress.kinematic_episode(0, INFEASIBLE_SCENE, patch=claim_feasible)
    assert lying["feasible_episodes"] == 1 and lying["feasible_below_margin"] == 1


def test_an_optimal_level_whose_rows_the_qdd_violates_is_counted():
    def shift_rows(out):  # the avoidance rows moved 1e6 m/s² above what the stack's q̈ gives
        stack = out.stack if hasattr(out, "stack") else out
        rows = stack.inequalities["avoid"]
        moved = ts.LinearInequality(rows.C, rows.C @ stack.qdd + 1e6, rows.upper)
        stack = stack._replace(inequalities=dict(stack.inequalities, avoid=moved))
        return out._replace(stack=stack) if hasattr(out, "stack") else stack

    honest = stress.kinematic_episode(0, INFEASIBLE_SCENE)
    shifted = stress.kinematic_episode(0, INFEASIBLE_SCENE, patch=shift_rows)
    assert honest["false_optimal_rows"] == 0 and shifted["false_optimal_rows"] > 0


class _Corrupt(gym.Wrapper):
    """NaN in the observation, limit excess and a non-optimal level in info, the hand on the panel."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs = dict(obs, observation=np.where(np.arange(obs["observation"].size) == 0, np.nan, obs["observation"]))
        info = dict(info, joint_speed_ratio_max=1.5, joint_position_excess_rad=0.01, min_distance_m=0.0,
                    qp_status={**info["qp_status"], "reach": "max_iterations"})
        return obs, reward, terminated, truncated, info


def test_the_env_detectors_fire():
    env = gym.make("TaskStack/ReachGazeAvoid-v0")
    try:
        honest = stress.env_episode(env, 0, "TaskStack/ReachGazeAvoid-v0", 0, "random", max_steps=3)
        figures = stress.env_episode(_Corrupt(env), 0, "TaskStack/ReachGazeAvoid-v0", 0, "random", max_steps=3)
    finally:
        env.close()
    assert honest["non_finite"] == 0 and honest["feasible_below_margin"] == 0
    assert honest["margin_m"]["panel"]["feasible"] > 0.0  # the panel starts far: the reports are feasible
    assert figures["env_steps"] == 3 and figures["non_finite"] == 3
    assert figures["limit_violations"] == {"speed": 3, "position": 3}
    assert figures["qp_statuses"]["max_iterations"] == 3
    assert figures["feasible_below_margin"] == 1  # min_distance 0 in a feasible episode: 5 cm below d_s


def test_an_env_exception_is_counted_by_type():
    class Raising(gym.Wrapper):
        def step(self, action):
            raise OverflowError("injected")

    env = gym.make("TaskStack/Reach-v0")
    try:
        figures = stress.env_episode(Raising(env), 0, "TaskStack/Reach-v0", 0, "plus")
    finally:
        env.close()
    assert figures["exceptions"] == {"OverflowError": 1}


def test_a_connection_left_open_by_close_is_counted(monkeypatch):
    import pybullet as p

    from taskstack.envs.world import PyBulletWorld

    left_open = set()  # close() and, at garbage collection, __del__ call the patched close
    monkeypatch.setattr(PyBulletWorld, "close", lambda self: left_open.add(self._client))
    try:
        figures = stress.run(stress.StressConfig(seed=0, episodes=0, env_episodes=0, cycles=2,
                                                 env_ids={"TaskStack/Reach-v0": ("references",)}))
    finally:
        for client in left_open:
            p.disconnect(physicsClientId=client)
    assert len(left_open) == 3  # the warm-up and two cycles
    assert figures["cycles"]["leaked_connections"] >= 2 and figures["failures"]["cycles.leaked_connections"] >= 2
