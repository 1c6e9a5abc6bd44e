"""Evaluate a saved SB3 model, the scripted policy or random actions on N seeded episodes (JSON report).

Episode ``i`` starts from ``env.reset(seed=SEED + i)`` (default seeds 1000, 1001, ...: disjoint
from the training envs' ``seed + rank`` and from the trainer's eval env, ``seed + 10000``), so
every policy evaluated with the same ``--seed`` meets the same scenes. The report
(:func:`taskstack.policies.evaluation.evaluate_policy`) has success_rate, mean/std return, collisions
(episodes with one) and collision_rate, mean/median time to success (s of simulated time, over
the successful episodes; null if none), mean episode steps, mean final reach error (m), and
per-episode lists.

For ``--model``, the env id and env kwargs (e.g. ``action_mode``) come from the ``config.json``
that ``scripts/train.py`` writes next to the model (or one folder up, for ``checkpoints/``);
``--env`` / ``--action-mode`` / ``--reward-type`` override them (needed for RL Zoo models).

Examples::

    python scripts/evaluate.py --policy scripted --env ReachGazeAvoid-v0 --episodes 50 --json
    python scripts/evaluate.py --policy random --env ReachGazeAvoid-v0 --episodes 50 --json
    python scripts/evaluate.py --model runs/sac_rga/best_model.zip --episodes 50 --out results/sac_rga.json
    python scripts/evaluate.py --model models/sac_rga_residual/model.zip --episodes 50 --gif results/residual.gif

``--gif FILE`` also records the first episode (seed ``--seed``, the same scene as the report's
first) from the env's headless ``rgb_array`` renderer: one frame per env step, played in real
time (needs Pillow).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the option help, the docstring (examples) verbatim."""


def _shapes(space):
    """Shapes of a (Dict) space: bounds may change between versions of an env, the layout may not."""
    sub = getattr(space, "spaces", None)
    return {k: _shapes(v) for k, v in sub.items()} if isinstance(sub, dict) else tuple(space.shape)


def _record_gif(policy, env_id: str, env_kwargs: dict, seed: int, deterministic: bool, path: Path) -> dict:
    """Record episode ``seed`` with an ``rgb_array`` env and write it to ``path``; returns a summary."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import write_gif
    from taskstack.policies.evaluation import make_env, record_episode

    env = make_env(env_id, dict(env_kwargs, render_mode="rgb_array"))
    try:
        frames, info = record_episode(policy, env, seed, deterministic)
        dt = float(env.unwrapped.dt)
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_gif(frames, path, fps=1.0 / dt)
    return {"path": str(path), "seed": int(seed), "frames": len(frames), "is_success": bool(info.get("is_success"))}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scripts/evaluate.py", description=__doc__, formatter_class=_HelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", help="a saved SB3 model (.zip; PPO or SAC)")
    who.add_argument("--policy", choices=["scripted", "random"], help="a built-in policy")
    p.add_argument("--env", default=None,
                   help="env id, short or full (None: the model's config.json, else ReachGazeAvoid-v0)")
    p.add_argument("--episodes", type=int, default=50, help="number of episodes")
    p.add_argument("--seed", type=int, default=1000, help="episode i is reset with seed + i")
    from taskstack.policies.evaluation import add_env_arguments

    add_env_arguments(p, "the model's config.json, else the env default")
    p.add_argument("--stochastic", action="store_true", help="sample SB3 actions instead of the mean action")
    p.add_argument("--policy-seed", type=int, default=0, help="seed of the random policy's generator")
    p.add_argument("--threads", type=int, default=1, help="torch threads for --model (<= 0: torch's default)")
    p.add_argument("--json", action="store_true", help="print only the JSON report (no progress bar, no summary)")
    p.add_argument("--out", default=None, help="also write the JSON report to this file")
    p.add_argument("--gif", type=Path, default=None, help="also record the first episode as an animated GIF")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    from taskstack.precompile import precompile

    precompile()  # once per machine: the kernels in parallel, with progress (a no-op afterwards)
    from taskstack.policies.evaluation import RandomPolicy, env_kwargs_from_args, evaluate_policy, make_env, resolve_env_id

    try:
        overrides = env_kwargs_from_args(args)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None

    if args.model is not None:
        from taskstack.policies.sb3 import load_model, make_env_for_model, read_config, set_torch_threads

        set_torch_threads(args.threads if args.threads > 0 else None)
        env_id = args.env if args.env or read_config(args.model) else "ReachGazeAvoid-v0"
        env_id, env_kwargs = make_env_for_model(args.model, env_id, overrides)
        env = make_env(env_id, env_kwargs)
        policy = load_model(args.model)
        if _shapes(policy.observation_space) != _shapes(env.observation_space) or \
                _shapes(policy.action_space) != _shapes(env.action_space):
            env.close()
            raise SystemExit(f"{args.model} was trained on observations {policy.observation_space} and actions "
                             f"{policy.action_space}, but {env_id} {env_kwargs} has {env.observation_space} and "
                             f"{env.action_space}: pass the right --env / --action-mode")
        name = f"model:{args.model}"
    else:
        env_id = resolve_env_id(args.env or "ReachGazeAvoid-v0")
        env_kwargs = overrides
        env = make_env(env_id, env_kwargs)
        if args.policy == "scripted":
            from taskstack.policies.scripted import ScriptedPolicy

            policy = ScriptedPolicy(env)
        else:
            policy = RandomPolicy(env, seed=args.policy_seed)
        name = args.policy
    try:
        report = evaluate_policy(policy, env_id, args.episodes, args.seed, env_kwargs=env_kwargs,
                                 deterministic=not args.stochastic, progress=not args.json, env=env)
    finally:
        env.close()
    report = {"policy": name, **report}
    if args.gif is not None:
        report["gif"] = _record_gif(policy, env_id, env_kwargs, args.seed, not args.stochastic, args.gif)
    text = json.dumps(report, indent=None if args.json else 2, allow_nan=False)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    if args.json:
        print(text)
    else:
        t, med = report["mean_time_to_success_s"], report["median_time_to_success_s"]
        tts = "n/a" if t is None else f"{t:.2f} s (mean), {med:.2f} s (median)"
        err = report["mean_final_reach_error_m"]
        print(f"{name} on {env_id}{' ' + str(env_kwargs) if env_kwargs else ''}: {args.episodes} episodes "
              f"(seeds {args.seed}..{args.seed + args.episodes - 1})\n"
              f"  success rate {report['success_rate']:.1%}, mean return {report['mean_return']:.2f} "
              f"± {report['std_return']:.2f}, collisions {report['collisions']} ({report['collision_rate']:.1%}), "
              f"time to success {tts}, final reach error "
              f"{'n/a' if err is None else f'{err:.3f} m'} (mean)")
        if args.out:
            print(f"  report written to {args.out}")
        if args.gif is not None:
            g = report["gif"]
            print(f"  episode {g['seed']} recorded to {g['path']} ({g['frames']} frames, "
                  f"{'success' if g['is_success'] else 'no success'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
