#!/usr/bin/env python
"""Multi-seed sweeps of the README's RL configurations on Ray Tune, and their aggregate table.

Subcommands (library: :mod:`taskstack.policies.sweep`, :mod:`taskstack.policies.aggregate`):

* ``run`` — named configurations × seeds, each trial one ``taskstack.policies.sb3.train`` run (the code path
  of ``scripts/train.py``) on one CPU and one torch thread, then its ``best_model.zip`` evaluated on
  the 100 held-out scenes (``taskstack.policies.sweep.HELD_OUT_SEEDS``, seeds 2000–2099). By default on an
  embedded local Ray with the machine's cores; ``--address`` joins an existing Ray cluster (the
  sweep folder must then be on a filesystem every node mounts). Rerunning the same command resumes:
  finished trials are skipped, interrupted ones restart. ``--aggregate-out DIR`` aggregates afterwards.
* ``status`` — the trials of a sweep folder, their state and latest periodic evaluation.
* ``aggregate`` — per-trial reports (copied from ``--sweep-dir`` into ``OUT/trials/``, or the ones
  already in ``OUT/trials/``: the table can be re-derived without re-training), the scripted and
  random baselines on the same scenes (``OUT/baselines.json``, evaluated once), then
  ``OUT/aggregate.json``, ``OUT/table.md`` and ``OUT/learning_curves.png``.

Examples::

    # the README's table: 5 configurations, 5/5/3/3/3 seeds, 20k env steps each (resumable)
    python scripts/sweep.py run --sweep-dir runs/sweep --aggregate-out docs/sweep
    python scripts/sweep.py status --sweep-dir runs/sweep          # from another shell, any time
    # the same sweep on a Ray cluster (sweep folder on shared storage)
    python scripts/sweep.py run --sweep-dir /shared/sweep --address auto --aggregate-out docs/sweep
    # re-derive the table and figure from the committed reports only
    python scripts/sweep.py aggregate --out docs/sweep
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the option help, the docstring (examples) verbatim."""


def build_parser() -> argparse.ArgumentParser:
    from taskstack.policies.sweep import CONFIGS, SweepSettings

    d = SweepSettings()
    p = argparse.ArgumentParser(prog="scripts/sweep.py", description=__doc__, formatter_class=_HelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run (or resume) a sweep on Ray Tune", formatter_class=_HelpFormatter)
    run.add_argument("--sweep-dir", type=Path, default=Path("runs/sweep"), help="trial folders, Ray's files, log")
    run.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS), help="configurations")
    run.add_argument("--seeds", type=int, default=None,
                     help="seeds 0..N-1 for every configuration (None: 5 for sac_residual and sac_workspace, 3 else)")
    run.add_argument("--budget", type=int, default=d.budget, help="env steps per trial")
    run.add_argument("--eval-freq", type=int, default=d.eval_freq, help="trainer's evaluation every N env steps")
    run.add_argument("--eval-episodes", type=int, default=d.n_eval_episodes, help="episodes per trainer evaluation")
    run.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq, help="checkpoint every N env steps")
    run.add_argument("--ppo-vec", choices=["dummy", "subproc"], default="dummy",
                     help="VecEnv of the PPO trials' 2 envs (subproc: one process per env; pays off with "
                          "--cpus-per-trial 2, not with one CPU per trial)")
    run.add_argument("--address", default=None, help="Ray cluster to join (e.g. auto); None: a local Ray")
    run.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (None: all cores)")
    run.add_argument("--cpus-per-trial", type=float, default=1.0, help="Ray CPU resource per trial")
    run.add_argument("--max-concurrent", type=int, default=None, help="trials at once (None: as the CPUs allow)")
    run.add_argument("--verbose", type=int, default=1, choices=[0, 1, 2], help="Ray Tune verbosity")
    run.add_argument("--aggregate-out", type=Path, default=None, help="aggregate into this folder afterwards")

    status = sub.add_parser("status", help="trials of a sweep and their latest evaluation",
                            formatter_class=_HelpFormatter)
    status.add_argument("--sweep-dir", type=Path, default=Path("runs/sweep"))

    agg = sub.add_parser("aggregate", help="reports → aggregate.json, table.md, learning_curves.png",
                         formatter_class=_HelpFormatter)
    agg.add_argument("--out", type=Path, required=True, help="output folder (trials/ inside holds the reports)")
    agg.add_argument("--sweep-dir", type=Path, default=None, help="copy the finished trials' reports from here first")
    agg.add_argument("--reps", type=int, default=None, help="bootstrap resamples (None: taskstack.policies.aggregate's 50,000)")
    return p


def _check_positive(parser, **values) -> None:
    for name, value in values.items():
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")


def cmd_run(args, parser) -> int:
    from taskstack.policies.sweep import CONFIGS, SweepSettings, run_sweep, trial_grid

    _check_positive(parser, seeds=args.seeds, budget=args.budget, eval_freq=args.eval_freq,
                    eval_episodes=args.eval_episodes, checkpoint_freq=args.checkpoint_freq,
                    num_cpus=args.num_cpus, max_concurrent=args.max_concurrent)
    settings = SweepSettings(budget=args.budget, eval_freq=args.eval_freq, n_eval_episodes=args.eval_episodes,
                             checkpoint_freq=args.checkpoint_freq)
    configs = [CONFIGS[n]._replace(vec=args.ppo_vec) if CONFIGS[n].algo == "ppo" else CONFIGS[n] for n in args.configs]
    trials = trial_grid(configs, args.seeds)
    try:
        outcome = run_sweep(trials, settings, args.sweep_dir, address=args.address, num_cpus=args.num_cpus,
                            cpus_per_trial=args.cpus_per_trial, max_concurrent=args.max_concurrent,
                            verbose=args.verbose)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    print(f"ran {len(outcome.ran)} trials, skipped {len(outcome.skipped)} finished ones, "
          f"{len(outcome.failed)} failed, {len(outcome.unfinished)} unfinished, in {outcome.wall_time_s:.0f} s")
    if outcome.failed or outcome.unfinished:
        if outcome.failed:
            print("failed: " + ", ".join(outcome.failed) + f" (Ray's error files: {args.sweep_dir}/ray)")
        if outcome.unfinished:
            print("unfinished: " + ", ".join(outcome.unfinished) + " (rerun the same command to resume)")
        return 1
    if args.aggregate_out is not None:
        return aggregate_into(args.aggregate_out, args.sweep_dir, [t.name for t in trials])
    return 0


def cmd_status(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from taskstack.policies.sweep import sweep_status

    rows = sweep_status(args.sweep_dir)
    table = Table(title=f"{args.sweep_dir}: {sum(r.state == 'done' for r in rows)} of {len(rows)} trials done")
    for col in ("trial", "state", "env steps", "latest eval success", "held-out success"):
        table.add_column(col, justify="left" if col in ("trial", "state") else "right")
    for r in rows:
        table.add_row(r.name, r.state, f"{r.timesteps:,}", "—" if r.eval_success is None else f"{r.eval_success:.2f}",
                      "—" if r.heldout_success is None else f"{r.heldout_success:.2f}")
    Console().print(table)
    return 0


def aggregate_into(out: Path, sweep_dir: Path | None, names: list[str] | None = None, reps: int | None = None) -> int:
    """:func:`taskstack.policies.sweep.aggregate_sweep` into ``out``; prints the table."""
    from taskstack.policies.aggregate import markdown_table
    from taskstack.policies.sweep import aggregate_sweep

    try:
        result = aggregate_sweep(out, sweep_dir, names, **({} if reps is None else {"reps": reps}))
    except (FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"error: {exc}") from None
    print(markdown_table(result))
    held = result["heldout"]
    print(f"wrote {out}/aggregate.json, table.md, learning_curves.png ({sum(c['n_seeds'] for c in result['configs'])} "
          f"trials, held-out seeds {held['seed']}…{held['seed'] + held['n_episodes'] - 1})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run":
        return cmd_run(args, parser)
    if args.command == "status":
        return cmd_status(args)
    _check_positive(parser, reps=args.reps)
    return aggregate_into(args.out, args.sweep_dir, reps=args.reps)


if __name__ == "__main__":
    sys.exit(main())
