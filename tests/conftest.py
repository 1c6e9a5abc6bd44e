"""Shared fixtures: robots are loaded once per session (URDF parsing is the slow part)."""

from __future__ import annotations

import os

# Headless figures whatever the caller's environment (the suite runs the same with or without a display).
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# The property tests draw the same examples on every run: CI must not depend on the draw. New examples come
# from the stress run, or locally from `--hypothesis-profile=explore`.
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("default")

import taskstack as ts  # noqa: E402
from taskstack.precompile import precompile  # noqa: E402


#: Files whose tests are independent of each other (no module-scoped fixture) and long in total: pytest-xdist
#: spreads their tests over the workers. Every other file stays on one worker (its module fixtures run once).
SPREAD_FILES = {"test_envs.py", "test_policies_sb3.py", "test_collision.py", "test_joint_bounds.py",
                "test_shipped_models.py", "test_env_limits.py", "test_collision_second_order.py"}


#: Files with the longest tests or groups (module fixtures that train, sweep or stress), longest first. The suite
#: runs them first, so that the two workers end together (longest-processing-time-first scheduling); with
#: collection order, the tiny Ray sweep (a 45 s fixture) started last and ran alone at the end.
LONG_FIRST = ("test_sweep.py", "test_stress.py", "test_shipped_models.py", "test_policies_sb3.py",
              "test_demo_priorities.py", "test_reproduce_thesis.py", "test_demo_reach_gaze_avoid.py")


def pytest_collection_modifyitems(config, items):
    """Group the tests of each file not in :data:`SPREAD_FILES` (``--dist loadgroup``) and put the files of
    :data:`LONG_FIRST` first (``--no-loadscope-reorder`` keeps this order; xdist would sort by test count)."""
    for item in items:
        if item.path.name not in SPREAD_FILES:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    rank = {name: k for k, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable: file order otherwise


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile the kernels once, in parallel, before the first test (a no-op when this machine has them):
    on a fresh machine the suite would otherwise compile them one after the other inside its tests."""
    precompile(progress=True)


@pytest.fixture(scope="session")
def ur5() -> ts.RobotModel:
    return ts.load_robot("ur5")


@pytest.fixture(scope="session")
def panda() -> ts.RobotModel:
    return ts.load_robot("panda")


@pytest.fixture(params=["ur5", "panda"])
def robot(request) -> ts.RobotModel:
    """UR5 and Panda: every semantic test runs on both."""
    return request.getfixturevalue(request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20191205)
