#!/usr/bin/env python
"""The project's stress run: seeded randomized episodes and their figures (taskstack.envs.stress).

Kinematic episodes on every known robot (strict, soft and switching stacks, random / singular /
at-limit starts, targets inside, at the edge of and far outside reach or moving fast, gains up to
1e4, dt from 1 ms to 0.1 s, static and moving obstacles), env episodes of every registered id
(the residual ids included) with random and adversarial action patterns, and make/close cycles of
every id. What each figure means: the module docstring of ``taskstack.envs.stress``.

Usage::

    python scripts/stress.py                                   # the full run, a table
    python scripts/stress.py --episodes 300 --env-episodes 20 --cycles 20 --jobs 2
    python scripts/stress.py --json --out stress.json          # the summary as JSON (stdout and a file)

Exit status 1 if any failure count is non-zero (NaN, exceptions, bound violations, false
``optimal``, feasible levels reported infeasible, feasible scenes below d_s − 5 mm, measured limit
violations, leaks).
"""

from __future__ import annotations

import argparse
import json
import sys

from _common import add_document_arguments, json_safe, quiet_native_output


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10_000, help="kinematic episodes (default 10000)")
    parser.add_argument("--env-episodes", type=int, default=1_000, help="env episodes per id (default 1000)")
    parser.add_argument("--cycles", type=int, default=200, help="make/close cycles per id (default 200)")
    parser.add_argument("--kinematic-steps", type=int, default=None,
                        help="at most this many control steps per kinematic episode (default: as drawn, 20-200)")
    parser.add_argument("--env-steps", type=int, default=None,
                        help="at most this many env steps per env episode (default: until it ends)")
    parser.add_argument("--env-combos", choices=("all", "pairwise"), default="all",
                        help="an id's env episodes cycle through every robot x action mode x stack mode (all, the "
                             "default) or every robot x action mode with alternating stack modes (pairwise: half "
                             "the envs to make, a short run's knob)")
    parser.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    add_document_arguments(parser, "JSON summary")
    args = parser.parse_args(argv)

    with quiet_native_output(1, 2):  # PyBullet's build banner, printed from C on import
        from taskstack.envs import stress
        from taskstack.policies.residual import RESIDUAL_IDS
    env_ids = stress.default_env_ids()
    # The residual ids by their module-qualified form, so that worker processes (--jobs) register them on make;
    # the residual policy takes no joint mode.
    env_ids.update({f"taskstack.policies.residual:{env_id}": ("references",) for env_id in RESIDUAL_IDS})
    try:
        config = stress.StressConfig(seed=args.seed, episodes=args.episodes, env_episodes=args.env_episodes,
                                     cycles=args.cycles, kinematic_steps=args.kinematic_steps,
                                     env_steps=args.env_steps, env_combos=args.env_combos, env_ids=env_ids,
                                     jobs=args.jobs)
    except ValueError as exc:
        parser.error(str(exc))
    if args.json:
        with quiet_native_output(1):  # stdout carries the JSON document only; the progress bar is on stderr
            summary = stress.run(config, progress=not args.no_progress)
    else:
        summary = stress.run(config, progress=not args.no_progress)
    document = json.dumps(json_safe(summary), indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(document + "\n", encoding="utf-8")
    print(document if args.json else stress.format_summary(summary))
    return 1 if any(summary["failures"].values()) else 0


if __name__ == "__main__":
    sys.exit(main())
