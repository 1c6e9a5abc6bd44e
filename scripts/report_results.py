#!/usr/bin/env python
"""The README's results: random, scripted and trained agents on one environment, as a table and learning curves.

Every policy meets the same seeded scenes (episode ``i`` from ``reset(seed=SEED + i)``, default
seeds 1000…1049, disjoint from training and from the trainer's eval seeds):

* ``random`` in both action modes (``references`` and ``joint``);
* ``scripted`` (:class:`taskstack.policies.scripted.ScriptedPolicy`, references mode only);
* every ``--run NAME=DIR`` written by ``scripts/train.py`` (its ``best_model.zip`` by default,
  evaluated with the env kwargs of its ``config.json``, so a joint-mode run is evaluated in the
  joint mode).

All rows are evaluated with the same reward (``--reward-type``, default dense), whatever an agent
trained on: the reward does not change the dynamics or the success test, and the mean returns
are then comparable.

Writes ``DIR/results.json`` (every evaluation, :func:`taskstack.policies.evaluation.evaluate_policy`),
``DIR/results.md`` (the table) and ``DIR/learning_curves.png`` (success rate of the periodic
evaluations against env steps, one line per run, with the scripted and random levels).

Usage::

    python scripts/report_results.py --env ReachGazeAvoid-v0 --episodes 50 --out results/rl \\
        --run sac_refs=runs/sac_rga_refs --run sac_joint=runs/sac_rga_joint \\
        --run ppo_refs=runs/ppo_rga_refs --run ppo_joint=runs/ppo_rga_joint
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import json_safe  # noqa: E402


def _run_arg(text: str) -> tuple[str, Path]:
    name, sep, folder = text.partition("=")
    if not sep or not name or not folder:
        raise argparse.ArgumentTypeError(f"--run takes NAME=DIR, got {text!r}")
    path = Path(folder)
    if not (path / "config.json").is_file():
        raise argparse.ArgumentTypeError(f"{folder!r} has no config.json (not a scripts/train.py output folder)")
    return name, path


def evaluate_all(env_id: str, runs: list[tuple[str, Path]], episodes: int, seed: int, model_file: str,
                 progress: bool, reward_type: str = "dense") -> list[dict]:
    """One evaluation per row of the table (random ×2, scripted, each run), all with ``reward_type``."""
    from taskstack.policies.evaluation import evaluate_baselines
    from taskstack.policies.sb3 import evaluate_run

    rows = evaluate_baselines(env_id, episodes, seed, reward_type, progress)
    for name, folder in runs:
        try:
            summary = evaluate_run(folder, episodes, seed, model_file, reward_type, progress)
        except FileNotFoundError as exc:
            raise SystemExit(str(exc)) from None
        rows.append(dict(summary, name=name))
    return rows


def markdown_table(rows: list[dict]) -> str:
    """The README table: one line per policy."""
    head = ("| policy | action mode | training env steps (reward) | success rate | mean return (dense) | collisions "
            "| mean time to success (s) |\n|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        t = r["mean_time_to_success_s"]
        trained = f"{r['train_steps']:,} ({r['train_reward_type']})" if r.get("train_reward_type") else "—"
        lines.append(f"| {r['name']} | {r['action_mode']} | {trained} | {r['success_rate']:.2f} "
                     f"| {r['mean_return']:.2f} | {r['collisions']} / {r['n_episodes']} "
                     f"| {'—' if t is None else f'{t:.2f}'} |")
    return "\n".join(lines) + "\n"


def plot_curves(runs: list[tuple[str, Path]], rows: list[dict], env_id: str, path: Path) -> None:
    """Success rate of the periodic evaluations vs env steps, with the scripted and random levels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taskstack.policies.sb3 import learning_curve

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, folder in runs:
        curve = learning_curve(folder)
        if curve is not None:
            ax.plot(curve[0], curve[1], marker="o", ms=3, label=name)
    by_name = {r["name"]: r for r in rows}
    if "scripted" in by_name:
        ax.axhline(by_name["scripted"]["success_rate"], color="black", ls="--", label="scripted")
    ax.axhline(max(by_name[n]["success_rate"] for n in by_name if n.startswith("random")), color="gray", ls=":",
               label="random")
    ax.axhline(0.9, color="tab:red", lw=0.8, alpha=0.5, label="90 % target")
    ax.set_xlabel("env steps (0.1 s each)")
    ax.set_ylabel("success rate (periodic evaluation)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(f"{env_id}: learning curves (each evaluation: the same seeded scenes)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="ReachGazeAvoid-v0", help="env id, short or full")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=1000, help="episode i is reset with seed + i")
    parser.add_argument("--run", type=_run_arg, action="append", default=[], help="NAME=DIR of a scripts/train.py run")
    parser.add_argument("--model-file", choices=["best", "final"], default="best", help="which model of each run")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--reward-type", choices=["dense", "sparse"], default="dense",
                        help="reward of the evaluation envs (every row; agents may have trained on the other one): "
                             "the mean-return column is then comparable across rows")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    from taskstack.policies.evaluation import resolve_env_id
    from taskstack.policies.sb3 import set_torch_threads

    set_torch_threads(1)
    env_id = resolve_env_id(args.env)
    args.out.mkdir(parents=True, exist_ok=True)
    tic = time.perf_counter()
    rows = evaluate_all(env_id, args.run, args.episodes, args.seed, args.model_file, not args.no_progress,
                        args.reward_type)
    table = markdown_table(rows)
    report = {"env_id": env_id, "episodes": args.episodes, "seed": args.seed, "rows": rows,
              "wall_time_s": time.perf_counter() - tic}
    (args.out / "results.json").write_text(json.dumps(json_safe(report), indent=2))
    (args.out / "results.md").write_text(table)
    plot_curves(args.run, rows, env_id, args.out / "learning_curves.png")
    print(table)
    print(f"seeds {args.seed}…{args.seed + args.episodes - 1}; wrote {args.out} in {report['wall_time_s']:.0f} s")
    return report


if __name__ == "__main__":
    main()
