#!/usr/bin/env python
"""Benchmark the registered TaskStack environments: random-action env steps per second and reset time.

For each selected id and configuration, in one process: ``gym.make`` (timed,
``make_s``), ``reset(seed=0)``, ``env.action_space.seed(0)``, a few untimed
warm-up steps, then ``--repeats`` times:

* reset, then time ``--steps`` random-action env steps back to back,
  resetting on terminated/truncated (those resets count inside the step
  timing) → ``steps_per_s`` (env steps per wall-clock second);
* time ``--resets`` separate ``env.reset()`` calls → their median ``reset_ms``.

Reported values are medians over the repeats. ``sim_s_per_wall_s`` =
``steps_per_s · env.unwrapped.dt`` is simulated seconds per wall-clock second,
the number to compare across control rates.

``--compare`` also runs panda-gym's ``PandaReach-v3`` (PyBullet, 0.04 s
simulated per env step) with random actions in the same process, its timed
steps taking turns with each id's in blocks of 50 env steps so that the
host's speed affects both alike, and reports ``ratio`` = the id's simulated s
per wall s / PandaReach-v3's ("× PandaReach"): above 1, the TaskStack id
simulates more time per wall-clock second. The target:
``TaskStack/ReachGazeAvoid-v0`` at least ``TARGET_RATIO`` = 1 × PandaReach-v3
(``meets_target``, with ``--compare`` only: an absolute rate depends on the
host). panda-gym installs with the project's ``[bench]`` extra. The output
records the CPU model, load average and library versions.

Configurations (``--config``, repeatable; keyword arguments of ``gym.make``):
    default   the registered defaults: physics 200 Hz, QP 20 Hz, 2 control steps (0.1 s per env step)
    qp50hz    control_dt=0.02 s, control_steps=5: QP at 50 Hz, still 0.1 s per env step
    soft      mode="soft": one weighted QP per control step instead of a strict hierarchy
    no_blend  blend_time=0.0 s: phase switches are not blended
    joint     action_mode="joint": no QP, the action is a joint target change

Usage::

    python scripts/bench_env.py                                  # all ids, default config, table
    python scripts/bench_env.py --compare                        # ... and the ratio to PandaReach-v3
    python scripts/bench_env.py --compare --json                 # the JSON document only
    python scripts/bench_env.py --id ReachGazeAvoid-v0 --config default --config qp50hz --out bench_env.json

Timings are wall-clock on a shared machine: compare ratios and medians of
repeated runs, never single numbers.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Callable, Sequence

import gymnasium as gym
from tqdm import tqdm

from taskstack import envs
from _common import add_document_arguments, emit_document, json_safe, machine_setup, quiet_native_output, setup_line

#: Benchmark configurations: name → extra keyword arguments of ``gym.make`` (times in s).
CONFIGS: dict[str, dict] = {
    "default": {},
    "qp50hz": {"control_dt": 0.02, "control_steps": 5},
    "soft": {"mode": "soft"},
    "no_blend": {"blend_time": 0.0},
    "joint": {"action_mode": "joint"},
}

#: The id the target applies to.
TARGET_ID = "TaskStack/ReachGazeAvoid-v0"
#: The peer run by ``--compare``: panda-gym's reach task, random actions.
PEER_ID = "PandaReach-v3"
#: Target for TARGET_ID: simulated s per wall s at least this many times PandaReach-v3's, same run.
TARGET_RATIO = 1.0
#: Distributions whose versions the output records.
VERSIONS = ("taskstack", "numpy", "numba", "pin", "pybullet", "gymnasium", "panda-gym")

NAMESPACE = "TaskStack/"
WARMUP_STEPS = 10
#: With ``--compare``: env steps per turn of the id and PandaReach-v3.
BLOCK_STEPS = 50

_clock = time.perf_counter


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


class EnvTimer:
    """One environment under random actions: made (timed), reset with seed 0, warmed up.

    Args:
        env_id: Registered id.
        kwargs: Extra keyword arguments of ``gym.make``.
        sim_dt: Simulated time of one env step (s), read from the unwrapped env.
        warmup: Untimed random-action steps after the first reset.

    Attributes:
        env: The environment; ``dt_s`` its simulated time per env step (s); ``make_s`` the time of
            ``gym.make`` (s); ``episode_resets`` the resets inside timed steps so far.
    """

    def __init__(self, env_id: str, kwargs: dict, sim_dt: Callable[[gym.Env], float], warmup: int = WARMUP_STEPS):
        t0 = _clock()
        with quiet_native_output(1):  # panda-gym's connection prints its options from C
            self.env = gym.make(env_id, **kwargs)
        self.make_s = _clock() - t0
        self.dt_s = float(sim_dt(self.env.unwrapped))
        self.episode_resets = 0
        self.env.reset(seed=0)
        self.env.action_space.seed(0)
        for _ in range(warmup):
            self._step()

    def _step(self) -> bool:
        _, _, terminated, truncated, _ = self.env.step(self.env.action_space.sample())
        if terminated or truncated:
            self.env.reset()
            return True
        return False

    def run(self, steps: int) -> float:
        """Time ``steps`` random-action steps (episode resets included); returns wall seconds."""
        t0 = _clock()
        for _ in range(steps):
            self.episode_resets += self._step()
        return _clock() - t0

    def time_resets(self, resets: int) -> float:
        """Median time of ``resets`` separate ``env.reset()`` calls (ms); NaN for none."""
        times = []
        for _ in range(resets):
            t0 = _clock()
            self.env.reset()
            times.append((_clock() - t0) * 1e3)
        return statistics.median(times) if times else float("nan")

    def close(self) -> None:
        self.env.close()


def _taskstack_dt(base) -> float:
    return base.dt


def _panda_gym_dt(base) -> float:
    return base.sim.dt  # timestep × n_substeps


def _require_panda_gym() -> None:
    try:
        with quiet_native_output(1, 2):  # an import: its only output is PyBullet's banner
            import panda_gym  # noqa: F401  (registers PandaReach-v3)
    except ImportError as exc:
        raise SystemExit('--compare needs panda-gym: pip install panda-gym (or the project\'s extra: '
                         'pip install -e ".[bench]")') from exc


def bench_one(env_id: str, kwargs: dict, steps: int, repeats: int, resets: int,
              warmup: int = WARMUP_STEPS, compare: bool = False, block: int = BLOCK_STEPS) -> dict:
    """Benchmark one id with one set of ``gym.make`` keyword arguments (and PandaReach-v3 if ``compare``).

    Each repeat resets the env(s) and times ``steps`` steps of the id and (``compare``) ``steps``
    steps of PandaReach-v3, taking turns in blocks of ``block`` steps so that the host's speed
    affects both alike, then times ``resets`` resets of the id.

    Args:
        env_id: Registered id (full, with the ``TaskStack/`` namespace).
        kwargs: Extra keyword arguments of ``gym.make``.
        steps: Timed random-action env steps per repeat (episode resets included in the timing).
        repeats: Timing repeats; the reported numbers are medians over them.
        resets: Separately timed ``env.reset()`` calls per repeat.
        warmup: Untimed random-action steps after the first reset.
        compare: Also time PandaReach-v3 (needs panda-gym imported).
        block: Steps per turn with ``compare``.

    Returns:
        ``steps_per_s`` (env steps per wall s), ``sim_s_per_wall_s``, ``reset_ms`` (median reset, ms),
        ``make_s`` (s), ``dt_s``, ``control_dt_s``, ``physics_dt_s`` (s), ``episode_resets`` (resets
        during the timed steps, all repeats), the per-repeat values and the kwargs used; ``peer``
        (PandaReach-v3's ``id``, ``steps_per_s``, ``sim_s_per_wall_s``, ``dt_s``, ``make_s``,
        ``episode_resets``, ``steps_per_s_repeats``) and ``ratio`` = ``sim_s_per_wall_s /
        peer.sim_s_per_wall_s``, both None without ``compare``.
    """
    ours = EnvTimer(env_id, kwargs, _taskstack_dt, warmup)
    peer = None
    try:
        peer = EnvTimer(PEER_ID, {}, _panda_gym_dt, warmup) if compare else None
        timers = [ours] if peer is None else [ours, peer]
        steps_per_s, peer_steps_per_s, reset_ms = [], [], []
        for _ in range(repeats):
            wall = [0.0] * len(timers)
            for timer in timers:
                timer.env.reset()
            for start in range(0, steps, block):
                for i, timer in enumerate(timers):
                    wall[i] += timer.run(min(block, steps - start))
            steps_per_s.append(steps / wall[0])
            if peer is not None:
                peer_steps_per_s.append(steps / wall[1])
            reset_ms.append(ours.time_resets(resets))
        base = ours.env.unwrapped
        sps = statistics.median(steps_per_s)
        result = {
            "id": env_id,
            "kwargs": dict(kwargs),
            "steps_per_s": sps,
            "sim_s_per_wall_s": sps * ours.dt_s,
            "reset_ms": statistics.median(reset_ms),
            "make_s": ours.make_s,
            "dt_s": ours.dt_s,
            "control_dt_s": float(base.control_dt),
            "physics_dt_s": float(base.world.time_step),
            "steps": steps,
            "repeats": repeats,
            "resets": resets,
            "episode_resets": ours.episode_resets,
            "steps_per_s_repeats": steps_per_s,
            "reset_ms_repeats": reset_ms,
            "peer": None,
            "ratio": None,
        }
        if peer is not None:
            peer_sps = statistics.median(peer_steps_per_s)
            result["peer"] = {"id": PEER_ID, "steps_per_s": peer_sps, "sim_s_per_wall_s": peer_sps * peer.dt_s,
                              "dt_s": peer.dt_s, "make_s": peer.make_s, "episode_resets": peer.episode_resets,
                              "steps_per_s_repeats": peer_steps_per_s}
            result["ratio"] = result["sim_s_per_wall_s"] / result["peer"]["sim_s_per_wall_s"]
        return result
    finally:
        ours.close()
        if peer is not None:
            peer.close()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--id", action="append", type=resolve_id, metavar="ID",
                        help="environment id, e.g. ReachGazeAvoid-v0 or TaskStack/ReachGazeAvoid-v0 "
                             "(repeatable; default all registered ids)")
    parser.add_argument("--config", action="append", choices=list(CONFIGS),
                        help="configuration (repeatable; default: default)")
    parser.add_argument("--compare", action="store_true",
                        help=f"also time panda-gym's {PEER_ID} (random actions), alternating, and report the ratio")
    parser.add_argument("--steps", type=int, default=500, help="timed env steps per repeat (default 500)")
    parser.add_argument("--repeats", type=int, default=3, help="timing repeats, medians reported (default 3)")
    parser.add_argument("--resets", type=int, default=20, help="separately timed resets per repeat (default 20)")
    add_document_arguments(parser)
    args = parser.parse_args(argv)
    for name in ("steps", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.resets < 0:
        parser.error(f"--resets must be >= 0, got {args.resets}")
    return args


def print_table(doc: dict) -> None:
    """Readable table of the results, with the machine setup and, with ``--compare``, the ratio."""
    print(setup_line(doc["setup"]))
    p = doc["params"]
    line = (f"{p['steps']} random-action steps × {p['repeats']} repeats, {p['resets']} timed resets per repeat "
            f"(medians over repeats)")
    if p["compare"]:
        line += (f"; {PEER_ID} timed alternately in the same run; × PandaReach = sim s per wall s / "
                 f"{PEER_ID}'s (> 1: more simulated time per wall second); target {TARGET_ID[len(NAMESPACE):]} "
                 f"≥ {TARGET_RATIO:g} × PandaReach")
    print(line)
    head = f"{'id':<28}{'config':<10}{'steps/s':>9}{'sim s/s':>9}{'reset ms':>10}{'make s':>8}"
    if p["compare"]:
        head += f"{'Reach-v3 sim s/s':>17}{'× PandaReach':>13}  target"
    print(head)
    for env_id, by_config in doc["results"].items():
        for config, r in by_config.items():
            row = (f"{env_id[len(NAMESPACE):]:<28}{config:<10}{r['steps_per_s']:>9.1f}{r['sim_s_per_wall_s']:>9.2f}"
                   f"{r['reset_ms']:>10.2f}{r['make_s']:>8.2f}")
            if r["ratio"] is not None:
                target = "" if "meets_target" not in r else ("yes" if r["meets_target"] else "NO")
                row += f"{r['peer']['sim_s_per_wall_s']:>17.2f}{r['ratio']:>13.2f}  {target}"
            print(row)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the benchmark; returns the JSON document (``setup``, ``params``, ``results[id][config]``)."""
    args = parse_args(argv)
    from taskstack.precompile import precompile

    precompile()  # compile before timing (stderr; a no-op once done on this machine)
    with quiet_native_output(1, 2):  # an import: its only output is PyBullet's build-time banner
        import pybullet  # noqa: F401
    if args.compare:
        _require_panda_gym()
    ids = list(dict.fromkeys(args.id or envs.ENV_IDS))
    configs = list(dict.fromkeys(args.config or ["default"]))
    runs = [(i, c) for i in ids for c in configs]
    results: dict[str, dict[str, dict]] = {i: {} for i in ids}
    setup = machine_setup(VERSIONS)
    bar = tqdm(runs, desc="bench_env", unit="run", file=sys.stderr, disable=args.no_progress)
    for env_id, config in bar:
        bar.set_postfix_str(f"{env_id[len(NAMESPACE):]} {config}")
        r = bench_one(env_id, CONFIGS[config], args.steps, args.repeats, args.resets, compare=args.compare)
        r["config"] = config
        if env_id == TARGET_ID and args.compare:
            r["meets_target"] = bool(r["ratio"] >= TARGET_RATIO)
        results[env_id][config] = r
    bar.close()
    setup["load_average_end"] = machine_setup(())["load_average"]
    doc = json_safe({
        "setup": setup,
        "params": {"steps": args.steps, "repeats": args.repeats, "resets": args.resets,
                   "warmup": WARMUP_STEPS, "configs": {c: CONFIGS[c] for c in configs},
                   "compare": args.compare, "peer": PEER_ID if args.compare else None,
                   "block": BLOCK_STEPS if args.compare else None,
                   "ratio": f"sim_s_per_wall_s / {PEER_ID}'s (above 1: more simulated time per wall second)",
                   "target": {"id": TARGET_ID, "ratio_at_least": TARGET_RATIO}},
        "results": results,
    })
    emit_document(doc, args.out, args.json, print_table)
    return doc


if __name__ == "__main__":
    main()
    sys.exit(0)
