"""Compile taskstack's kernels ahead of the first control step, in parallel, with progress.

The per-step math runs in numba kernels that compile on their first call (then load from the shared
cache of :mod:`taskstack._kernel_cache` in milliseconds). On a fresh machine that first compilation takes
about a minute of CPU time. :func:`precompile` spreads it over processes — one group of kernels each: the
hierarchy and its QP, the collision distance, the task terms and back-ends — and reports each group as it
finishes; the calling process then loads every kernel from the cache. Run it at the start of a program
(the scripts do), or once on a new machine::

    python -m taskstack.precompile

A marker in the cache of this version and kernel-source content (``<cache>/kernels/<version>/<digest>/ready``)
makes later calls return at once.
"""

from __future__ import annotations

import argparse
import contextlib
import concurrent.futures as futures
import multiprocessing
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ._kernel_cache import kernel_cache_dir

__all__ = ["GROUPS", "precompile", "is_compiled"]


def _marker(version: str) -> Path:
    """The file :func:`precompile` leaves in the cache of this version and these kernel sources."""
    return kernel_cache_dir(version) / "ready"


def is_compiled() -> bool:
    """True if :func:`precompile` completed for this version and these kernel sources on this machine."""
    from . import __version__

    return _marker(__version__).exists()


# --------------------------------------------------------------------------- the groups
def _robot_and_state():
    from .robots import load_robot

    panda = load_robot("panda")
    q = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    v = np.linspace(-0.3, 0.3, panda.nv)
    return panda, q, v


def _stack_parts():
    import pinocchio as pin

    from . import JointBounds, Level, PointHalfSpace, PoseTask, PositionTask, PostureTask

    panda, q, v = _robot_and_state()
    hand = panda.update(q).frame(panda.frame_id("panda_hand_tcp"))
    pose = PoseTask(panda, "panda_hand_tcp", pin.SE3(hand.rotation, hand.position + [0.3, 0.1, -0.2]), kp=50.0)
    elbow = PositionTask(panda, "panda_link4", [0.3, 0.0, 0.5], kp=10.0, name="elbow")
    table = PointHalfSpace(panda, "panda_hand_tcp", [0.0, 0.0, 0.3], [0.0, 0.0, 1.0], name="table")
    bounds = JointBounds(panda, 0.01, acceleration_limit=2.0)  # tight: active rows, the dual active set runs
    levels = [Level([pose]), Level([elbow], inequalities=[table]), Level([PostureTask(panda, q)])]
    return panda, q, v, levels, bounds


def _hierarchy() -> None:
    """The strict and soft stacks (every stage of the compiled level step), the joint bounds and task points."""
    from . import TaskStack

    panda, q, v, levels, bounds = _stack_parts()
    for mode in ("strict", "soft"):
        TaskStack(panda, levels, hard=[bounds], mode=mode).step(q, v)


def _backends() -> None:
    """The path of the other back-ends (a level's QP handed out, its answer certified and applied) and the
    back-ends' own compiled parts (the dual active set on a given H, row equilibration, the certificate)."""
    from . import TaskStack, make_backend

    panda, q, v, levels, bounds = _stack_parts()
    TaskStack(panda, levels, hard=[bounds], solver="daqp").step(q, v)
    n = 4
    make_backend().solve(np.eye(n), np.ones(n), None, None, np.eye(n), -np.ones(n) * 0.1, np.ones(n) * 0.1)


def _collision() -> None:
    """The collision distance over every pair type (spheres, capsules, boxes; robot and self pairs)."""
    import pinocchio as pin

    from .collision import CollisionDistance, Obstacle

    panda, q, v = _robot_and_state()
    hand = panda.update(q).frame(panda.frame_id("panda_hand_tcp")).position
    obstacles = [Obstacle.sphere(0.05, hand + [0.08, 0.0, 0.0]),
                 Obstacle.box([0.1, 0.2, 0.1], pin.SE3(pin.exp3(np.array([0.2, 0.1, 0.3])), hand + [0.0, 0.1, 0.0])),
                 Obstacle.box([0.05, 0.05, 0.3], hand + [0.0, -0.09, 0.0], linear_velocity=[0.0, 0.3, 0.0]),
                 Obstacle.capsule(0.03, 0.2, hand + [-0.1, 0.0, 0.05])]
    term = CollisionDistance(panda, obstacles, self_collision=True, safety_distance=0.05)
    kin = panda.update(q, v)
    term.compute(kin)
    term.distance(kin)


def _collision_and_backends() -> None:
    _collision()
    _backends()


#: The groups of kernels :func:`precompile` compiles, one process each (balanced for two cores: the
#: hierarchy's compiled step alone is about as long as the collision distance and the back-ends together).
GROUPS: dict[str, Callable[[], None]] = {"hierarchy": _hierarchy, "collision and back-ends": _collision_and_backends}


def _run_group(name: str) -> float:
    start = time.perf_counter()
    GROUPS[name]()
    return time.perf_counter() - start


def precompile(jobs: int | None = None, *, progress: bool = True, force: bool = False) -> float:
    """Compile every kernel group (:data:`GROUPS`), in up to ``jobs`` processes, unless already done.

    Args:
        jobs: Processes (default: the CPU count, at most one per group); 1 compiles in this process.
        progress: Print a line when the compilation starts and one per finished group (to stderr).
        force: Compile again even if the marker says it is done.

    Returns:
        Wall time spent (s); 0 if the kernels were already compiled.
    """

    from . import __version__

    marker = _marker(__version__)
    if marker.exists() and not force:
        return 0.0
    with _exclusive(marker.parent / "precompile.lock"):  # another process compiling: wait for it, then reuse
        if marker.exists() and not force:
            return 0.0
        return _compile(marker, jobs, progress)


@contextlib.contextmanager
def _exclusive(path):
    """Hold an exclusive lock on the file ``path`` (POSIX ``flock``; no lock where ``fcntl`` is missing)."""
    try:
        import fcntl
    except ImportError:  # Windows: concurrent first runs compile twice, which is only slower
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _compile(marker, jobs: int | None, progress: bool) -> float:
    """Compile every group and touch ``marker``; returns the wall time (s)."""
    import sys

    jobs = min(len(GROUPS), os.cpu_count() or 1) if jobs is None else max(1, int(jobs))
    start = time.perf_counter()
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (lambda text: None)
    say(f"taskstack: compiling its kernels once for this machine ({len(GROUPS)} groups, {jobs} process(es); "
        f"cached under {marker.parent})")
    if jobs == 1:
        for name in GROUPS:
            say(f"  {name}: {_run_group(name):.1f} s")
    else:
        context = multiprocessing.get_context("spawn")
        with futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            pending = {pool.submit(_run_group, name): name for name in GROUPS}
            for done in futures.as_completed(pending):
                say(f"  {pending[done]}: {done.result():.1f} s")
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()
    elapsed = time.perf_counter() - start
    say(f"taskstack: kernels ready in {elapsed:.1f} s")
    return elapsed


def main(argv=None) -> None:
    """``python -m taskstack.precompile [--jobs N] [--force]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: one per group, up to the CPUs)")
    parser.add_argument("--force", action="store_true", help="compile even if the kernels are marked compiled")
    args = parser.parse_args(argv)
    precompile(args.jobs, force=args.force)


if __name__ == "__main__":
    main()
