#!/usr/bin/env python
"""Benchmark the registered TaskStack environments: random-action env steps per second and reset time.

For each selected id and configuration, in one process: ``gym.make`` (timed,
``make_s``), ``reset(seed=0)``, ``env.action_space.seed(0)``, a few untimed
warm-up steps, then ``--repeats`` times:

* time ``--steps`` random-action env steps back to back, resetting on
  terminated/truncated (those resets count inside the step timing) →
  ``steps_per_s`` (env steps per wall-clock second);
* time ``--resets`` separate ``env.reset()`` calls → their median ``reset_ms``.

Reported values are medians over the repeats. ``sim_s_per_wall_s`` =
``steps_per_s · env.unwrapped.dt`` is simulated seconds per wall-clock second,
the number to compare across control rates.

Reference (the issue): panda-gym's PandaReach-v3 runs about 850–900
random-action steps/s on this machine with 0.04 s simulated per step, i.e.
34–36 simulated s per wall s. Target: ``TaskStack/ReachGazeAvoid-v0`` reaches
at least ``TARGET_SIM_S_PER_WALL_S`` = 34 (``meets_target``).

Configurations (``--config``, repeatable; keyword arguments of ``gym.make``):
    default   the registered defaults: physics 200 Hz, QP 20 Hz, 2 control steps (0.1 s per env step)
    qp50hz    control_dt=0.02 s, control_steps=5: QP at 50 Hz, still 0.1 s per env step
    soft      mode="soft": one weighted QP per control step instead of a strict hierarchy
    no_blend  blend_time=0.0 s: phase switches are not blended
    joint     action_mode="joint": no QP, the action is a joint target change

Usage::

    python scripts/bench_env.py                                  # all ids, default config, table
    python scripts/bench_env.py --json                           # the JSON document only
    python scripts/bench_env.py --id ReachGazeAvoid-v0 --config default --config qp50hz --out bench_env.json

Timings are wall-clock on a shared machine: compare medians of repeated runs,
never single numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs
from _common import json_safe

#: Benchmark configurations: name → extra keyword arguments of ``gym.make`` (times in s).
CONFIGS: dict[str, dict] = {
    "default": {},
    "qp50hz": {"control_dt": 0.02, "control_steps": 5},
    "soft": {"mode": "soft"},
    "no_blend": {"blend_time": 0.0},
    "joint": {"action_mode": "joint"},
}

#: The id the issue's target applies to.
TARGET_ID = "TaskStack/ReachGazeAvoid-v0"
#: panda-gym PandaReach-v3 reference: random-action env steps per wall-clock second on this machine (range).
REFERENCE_STEPS_PER_S = (850.0, 900.0)
#: Simulated time of one PandaReach-v3 env step (s).
REFERENCE_DT_S = 0.04
#: Target for TARGET_ID: simulated s per wall s, the low end of the reference (850 · 0.04 = 34).
TARGET_SIM_S_PER_WALL_S = REFERENCE_STEPS_PER_S[0] * REFERENCE_DT_S

NAMESPACE = "TaskStack/"
WARMUP_STEPS = 10


def resolve_id(name: str) -> str:
    """Map ``"ReachGazeAvoid-v0"`` or ``"TaskStack/ReachGazeAvoid-v0"`` to the registered id.

    Raises:
        argparse.ArgumentTypeError: an unknown id; the message lists the valid ones.
    """
    full = name if name.startswith(NAMESPACE) else NAMESPACE + name
    if full not in envs.ENV_IDS:
        valid = ", ".join(i[len(NAMESPACE):] for i in envs.ENV_IDS)
        raise argparse.ArgumentTypeError(f"unknown id {name!r}; valid ids: {valid} (optionally prefixed {NAMESPACE!r})")
    return full


def machine_setup() -> dict:
    """Platform, Python, CPU count and library versions, for the JSON document and the table header."""
    setup = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
    }
    try:
        from importlib.metadata import version

        setup["pybullet"] = version("pybullet")
    except Exception:  # noqa: BLE001 - versions are informative only
        setup["pybullet"] = None
    return setup


def bench_one(env_id: str, kwargs: dict, steps: int, repeats: int, resets: int,
              warmup: int = WARMUP_STEPS) -> dict:
    """Benchmark one id with one set of ``gym.make`` keyword arguments.

    Args:
        env_id: Registered id (full, with the ``TaskStack/`` namespace).
        kwargs: Extra keyword arguments of ``gym.make``.
        steps: Timed random-action env steps per repeat (episode resets included in the timing).
        repeats: Timing repeats; the reported numbers are medians over them.
        resets: Separately timed ``env.reset()`` calls per repeat.
        warmup: Untimed random-action steps after the first reset.

    Returns:
        ``steps_per_s`` (env steps per wall s), ``sim_s_per_wall_s``, ``reset_ms`` (median reset, ms),
        ``make_s`` (s), ``dt_s``, ``control_dt_s``, ``physics_dt_s`` (s), ``episode_resets`` (resets
        during the timed steps, all repeats), the per-repeat values and the kwargs used.
    """
    clock = time.perf_counter
    t0 = clock()
    env = gym.make(env_id, **kwargs)
    make_s = clock() - t0
    try:
        base = env.unwrapped
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(warmup):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        steps_per_s, reset_ms = [], []
        episode_resets = 0
        for _ in range(repeats):
            env.reset()
            t0 = clock()
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    env.reset()
                    episode_resets += 1
            steps_per_s.append(steps / (clock() - t0))
            times = []
            for _ in range(resets):
                t0 = clock()
                env.reset()
                times.append((clock() - t0) * 1e3)
            reset_ms.append(statistics.median(times) if times else float("nan"))
        dt = float(base.dt)
        sps = statistics.median(steps_per_s)
        return {
            "id": env_id,
            "kwargs": dict(kwargs),
            "steps_per_s": sps,
            "sim_s_per_wall_s": sps * dt,
            "reset_ms": statistics.median(reset_ms),
            "make_s": make_s,
            "dt_s": dt,
            "control_dt_s": float(base.control_dt),
            "physics_dt_s": float(base.world.time_step),
            "steps": steps,
            "repeats": repeats,
            "resets": resets,
            "episode_resets": episode_resets,
            "steps_per_s_repeats": steps_per_s,
            "reset_ms_repeats": reset_ms,
        }
    finally:
        env.close()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--id", action="append", type=resolve_id, metavar="ID",
                        help="environment id, e.g. ReachGazeAvoid-v0 or TaskStack/ReachGazeAvoid-v0 "
                             "(repeatable; default all registered ids)")
    parser.add_argument("--config", action="append", choices=list(CONFIGS),
                        help="configuration (repeatable; default: default)")
    parser.add_argument("--steps", type=int, default=1000, help="timed env steps per repeat (default 1000)")
    parser.add_argument("--repeats", type=int, default=3, help="timing repeats, medians reported (default 3)")
    parser.add_argument("--resets", type=int, default=20, help="separately timed resets per repeat (default 20)")
    parser.add_argument("--json", action="store_true", help="print only the JSON document to stdout")
    parser.add_argument("--out", type=Path, help="also write the JSON document to this file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    args = parser.parse_args(argv)
    for name in ("steps", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    if args.resets < 0:
        parser.error("--resets must be >= 0")
    return args


def _reference_line() -> str:
    lo, hi = REFERENCE_STEPS_PER_S
    return (f"reference: panda-gym PandaReach-v3 {lo:.0f}–{hi:.0f} random-action steps/s × {REFERENCE_DT_S} s "
            f"= {lo * REFERENCE_DT_S:.0f}–{hi * REFERENCE_DT_S:.0f} sim s/s; "
            f"target {TARGET_ID[len(NAMESPACE):]} ≥ {TARGET_SIM_S_PER_WALL_S:.0f} sim s/s")


def print_table(doc: dict) -> None:
    """Readable table of the results, with the reference and the machine setup."""
    s = doc["setup"]
    print(f"setup: {s['platform']}, python {s['python']}, {s['cpu_count']} CPUs, numpy {s['numpy']}, "
          f"pybullet {s['pybullet']}, gymnasium {s['gymnasium']}")
    p = doc["params"]
    print(f"{p['steps']} random-action steps × {p['repeats']} repeats, {p['resets']} timed resets per repeat "
          f"(medians over repeats)")
    print(_reference_line())
    print(f"{'id':<28}{'config':<10}{'steps/s':>9}{'sim s/s':>9}{'reset ms':>10}{'make s':>8}  target")
    for env_id, by_config in doc["results"].items():
        for config, r in by_config.items():
            target = "" if "meets_target" not in r else ("yes" if r["meets_target"] else "NO")
            print(f"{env_id[len(NAMESPACE):]:<28}{config:<10}{r['steps_per_s']:>9.1f}{r['sim_s_per_wall_s']:>9.2f}"
                  f"{r['reset_ms']:>10.2f}{r['make_s']:>8.2f}  {target}")


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the benchmark; returns the JSON document (``setup``, ``reference``, ``params``,
    ``results[id][config]``)."""
    args = parse_args(argv)
    ids = list(dict.fromkeys(args.id or envs.ENV_IDS))
    configs = list(dict.fromkeys(args.config or ["default"]))
    runs = [(i, c) for i in ids for c in configs]
    results: dict[str, dict[str, dict]] = {i: {} for i in ids}
    bar = tqdm(runs, desc="bench_env", unit="run", file=sys.stderr, disable=args.no_progress)
    for env_id, config in bar:
        bar.set_postfix_str(f"{env_id[len(NAMESPACE):]} {config}")
        r = bench_one(env_id, CONFIGS[config], args.steps, args.repeats, args.resets)
        r["config"] = config
        if env_id == TARGET_ID:
            r["meets_target"] = bool(r["sim_s_per_wall_s"] >= TARGET_SIM_S_PER_WALL_S)
        results[env_id][config] = r
    bar.close()
    doc = json_safe({
        "setup": machine_setup(),
        "reference": {
            "env": "panda-gym PandaReach-v3",
            "steps_per_s": list(REFERENCE_STEPS_PER_S),
            "dt_s": REFERENCE_DT_S,
            "sim_s_per_wall_s": [v * REFERENCE_DT_S for v in REFERENCE_STEPS_PER_S],
            "target_id": TARGET_ID,
            "target_sim_s_per_wall_s": TARGET_SIM_S_PER_WALL_S,
        },
        "params": {"steps": args.steps, "repeats": args.repeats, "resets": args.resets,
                   "warmup": WARMUP_STEPS, "configs": {c: CONFIGS[c] for c in configs}},
        "results": results,
    })
    text = json.dumps(doc, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    if args.json:
        print(text)
    else:
        print_table(doc)
    return doc


if __name__ == "__main__":
    main()
    sys.exit(0)
