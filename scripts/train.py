"""Train a Stable-Baselines3 agent (PPO, or SAC + HER) on a TaskStack environment.

A thin CLI over :func:`taskstack.policies.sb3.train` (hyperparameters: ``taskstack.policies.sb3.PPO_DEFAULTS`` /
``SAC_DEFAULTS``, commented there). Everything goes into ``--out``: ``final_model.zip``,
``best_model.zip`` + ``evaluations.npz`` (periodic evaluation on a separately seeded env),
``checkpoints/``, ``monitor/*.monitor.csv``, ``progress.csv`` and TensorBoard events
(``tensorboard --logdir runs``), and ``config.json`` (algo, env, env kwargs, hyperparameters,
seeds, versions, wall time), which ``scripts/evaluate.py --model`` reads.

Examples::

    # SAC + HER on the avoidance task, two SubprocVecEnv workers (~1 h on 2 cores for 2e5 steps)
    python scripts/train.py --algo sac --env ReachGazeAvoid-v0 --steps 200000 --n-envs 2 --out runs/sac_rga

    # PPO on Reach-v0 in the joint action mode (the RL baseline without the task stack)
    python scripts/train.py --algo ppo --env Reach-v0 --steps 200000 --n-envs 2 --action-mode joint \\
        --out runs/ppo_reach_joint

    # override hyperparameters (values are Python literals)
    python scripts/train.py --algo sac --env Reach-v0 --steps 20000 --hyperparams learning_starts=500 \\
        gamma=0.98 "policy_kwargs=dict(net_arch=[64, 64])" --out runs/sac_reach

    # then evaluate on 50 seeded episodes (seeds 1000..1049)
    python scripts/evaluate.py --model runs/sac_rga/best_model.zip --episodes 50

RL Zoo: the same hyperparameters, in rl_zoo3's YAML format, are in ``hyperparams/{ppo,sac}.yml``
(keys ``TaskStack/Reach-v0``, ``ReachGaze-v0``, ``ReachGazeAvoid-v0``, ``ReachGazeAvoidMoving-v0``).
``--gym-packages taskstack.envs`` registers the ids, ``--vec-env subproc`` runs the ``n_envs`` of the YAML
in parallel, ``--num-threads 1`` keeps torch on one thread; env kwargs go through
``--env-kwargs action_mode:"'joint'"`` (rl_zoo3 evaluates each ``key:value``)::

    python -m rl_zoo3.train --algo sac --env TaskStack/ReachGazeAvoid-v0 --gym-packages taskstack.envs \\
        --conf-file hyperparams/sac.yml --vec-env subproc --num-threads 1 --seed 0 -f logs/zoo

    python -m rl_zoo3.train --algo ppo --env TaskStack/Reach-v0 --gym-packages taskstack.envs \\
        --conf-file hyperparams/ppo.yml --vec-env subproc --num-threads 1 --seed 0 -f logs/zoo

RL Zoo's default ``--eval-freq`` is 25000 steps (5 episodes each, ``--eval-episodes``); a tiny
check run that evaluates and updates (verified with rl_zoo3 2.9.2, ~20 s)::

    python -m rl_zoo3.train --algo sac --env TaskStack/ReachGazeAvoid-v0 --gym-packages taskstack.envs \\
        --conf-file hyperparams/sac.yml --vec-env subproc --num-threads 1 --seed 0 -n 600 \\
        --eval-freq 400 --eval-episodes 2 -params learning_starts:200 -f /tmp/zoo_logs

The zoo saves ``logs/zoo/sac/TaskStack-ReachGazeAvoid-v0_1/TaskStack-ReachGazeAvoid-v0.zip``;
``scripts/evaluate.py --model that.zip --env ReachGazeAvoid-v0`` evaluates it (no config.json
there: pass the env and, if not the default, ``--action-mode``).
"""

from __future__ import annotations

import argparse
import ast
import sys


def parse_hyperparams(items: list[str] | None) -> dict:
    """``["gamma=0.98", "policy_kwargs=dict(net_arch=[64, 64])"]`` → a dict of Python values.

    Values are Python literals (``ast.literal_eval``); ``dict(...)`` calls are accepted for the
    ``*_kwargs`` keys, and anything else that is not a literal is kept as a string
    (``replay_buffer_class=HerReplayBuffer``, ``ent_coef=auto``).
    """
    out = {}
    for item in items or []:
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"--hyperparams expects KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        key, text = key.strip(), text.strip()
        if not key.isidentifier():
            raise argparse.ArgumentTypeError(f"bad hyperparameter name {key!r}")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text  # taskstack.policies.sb3 evaluates "dict(...)" kwargs strings and class names like the RL Zoo
        out[key] = value
    return out


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the option help, the docstring (examples) verbatim."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scripts/train.py", description=__doc__, formatter_class=_HelpFormatter)
    p.add_argument("--algo", choices=["ppo", "sac"], default="sac", help="algorithm (SAC uses HerReplayBuffer)")
    p.add_argument("--env", default="ReachGazeAvoid-v0",
                   help="env id, short (ReachGazeAvoid-v0) or full (TaskStack/ReachGazeAvoid-v0)")
    p.add_argument("--steps", type=int, default=200_000, help="total environment steps (over all envs)")
    p.add_argument("--n-envs", type=int, default=1, help="parallel training envs (SubprocVecEnv when > 1)")
    p.add_argument("--vec", choices=["subproc", "dummy"], default="subproc", help="VecEnv type when --n-envs > 1")
    p.add_argument("--seed", type=int, default=0, help="seed of the model and the training envs (seed + rank)")
    p.add_argument("--out", default=None, help="output folder (None: runs/<algo>_<env>_s<seed>)")
    from taskstack.policies.evaluation import add_env_arguments

    add_env_arguments(p)
    p.add_argument("--eval-freq", type=int, default=10_000, help="evaluate every N env steps (<= 0: never)")
    p.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation")
    p.add_argument("--checkpoint-freq", type=int, default=50_000, help="checkpoint every N env steps (<= 0: never)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (<= 0: torch's default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="stdout + CSV logs only")
    p.add_argument("--quiet", action="store_true", help="no SB3 stdout tables")
    p.add_argument("--hyperparams", nargs="+", metavar="KEY=VALUE", default=None,
                   help="override SB3 hyperparameters, e.g. learning_rate=3e-4 batch_size=128 "
                        "\"policy_kwargs=dict(net_arch=[64, 64])\"")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from taskstack.precompile import precompile

    precompile()  # once per machine: the kernels in parallel, with progress (a no-op afterwards)
    from taskstack.policies.evaluation import env_kwargs_from_args, resolve_env_id
    from taskstack.policies.sb3 import train

    env_id = resolve_env_id(args.env)
    try:
        env_kwargs = env_kwargs_from_args(args)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    out = args.out or f"runs/{args.algo}_{env_id.split('/')[-1]}_s{args.seed}"
    formats = ["csv"] if args.quiet else ["stdout", "csv"]
    if not args.no_tensorboard:
        formats.append("tensorboard")
    path = train(args.algo, env_id, args.steps, n_envs=args.n_envs, seed=args.seed, out_dir=out,
                 env_kwargs=env_kwargs, eval_freq=args.eval_freq, n_eval_episodes=args.eval_episodes,
                 checkpoint_freq=args.checkpoint_freq, progress_bar=not args.no_progress, log_formats=formats,
                 vec=args.vec, torch_threads=args.threads if args.threads > 0 else None,
                 verbose=0 if args.quiet else 1, **parse_hyperparams(args.hyperparams))
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
