"""SB3 agents and seeded evaluation (policies/sb3.py, policies/evaluation.py, scripts/evaluate.py).

CI-sized: PPO and SAC + HER smoke-train a few thousand steps and round-trip through save/load;
the scripted baseline meets its spec on fixed seeds; the evaluation CLI prints valid JSON; two
SubprocVecEnv workers train. The tests check semantics (files, shapes, bounds, equal
predictions, success/collision counts), never learning progress or speed.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")
torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from taskstack import envs  # noqa: E402,F401  (registers the ids)
from taskstack.policies.evaluation import RandomPolicy, evaluate_policy, resolve_env_id  # noqa: E402
from taskstack.policies.scripted import ScriptedPolicy  # noqa: E402
from taskstack.policies.sb3 import load_model, make_vec_env, read_config, train  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG_KEYS = {"algo", "env_id", "env_kwargs", "hyperparams", "seed", "n_envs", "total_timesteps", "versions",
               "wall_time_s"}
SUMMARY_KEYS = {"env_id", "n_episodes", "seed", "success_rate", "mean_return", "std_return", "collisions",
                "collision_rate", "mean_time_to_success_s", "median_time_to_success_s", "mean_episode_steps",
                "mean_final_reach_error_m", "episode_success", "episode_return", "episode_steps"}


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _obs_batch(env_id: str, seeds, **env_kwargs) -> list[dict]:
    env = gym.make(env_id, **env_kwargs)
    try:
        return [env.reset(seed=s)[0] for s in seeds]
    finally:
        env.close()


def _check_action(model, obs: dict, space: gym.spaces.Box) -> np.ndarray:
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == space.shape
    assert np.all(np.isfinite(action))
    assert np.all(action >= space.low - 1e-6) and np.all(action <= space.high + 1e-6)
    return action


def test_resolve_env_id():
    assert resolve_env_id("ReachGazeAvoid-v0") == "TaskStack/ReachGazeAvoid-v0"
    assert resolve_env_id("TaskStack/Reach-v0") == "TaskStack/Reach-v0"
    assert resolve_env_id("taskstack.envs:TaskStack/Reach-v0") == "taskstack.envs:TaskStack/Reach-v0"


def test_ppo_smoke_train_save_load(tmp_path):
    out = tmp_path / "ppo"
    path = train("ppo", "TaskStack/Reach-v0", 512, n_envs=1, seed=3, out_dir=out, eval_freq=256,
                 n_eval_episodes=2, checkpoint_freq=256, progress_bar=False, log_formats=("csv",), verbose=0,
                 n_steps=256, batch_size=64, n_epochs=2)
    assert path == out / "final_model.zip" and path.is_file()
    assert (out / "best_model.zip").is_file() and (out / "evaluations.npz").is_file()
    assert sorted(p.name for p in (out / "checkpoints").glob("*.zip"))  # at least one checkpoint
    assert (out / "monitor" / "0.monitor.csv").is_file()
    progress = (out / "progress.csv").read_text().splitlines()
    assert len(progress) >= 2 and "rollout/success_rate" in progress[0] and "eval/success_rate" in progress[0]
    with np.load(out / "evaluations.npz") as ev:
        assert ev["results"].shape[1] == 2  # n_eval_episodes per evaluation

    cfg = json.loads((out / "config.json").read_text())
    assert CONFIG_KEYS <= cfg.keys()
    assert cfg["algo"] == "ppo" and cfg["env_id"] == "TaskStack/Reach-v0" and cfg["seed"] == 3
    assert cfg["n_envs"] == 1 and cfg["total_timesteps"] == 512 and cfg["status"] == "done"
    assert cfg["hyperparams"]["n_steps"] == 256 and cfg["hyperparams"]["gamma"] == 0.98
    assert cfg["hyperparams"]["policy"] == "MultiInputPolicy"
    assert "stable_baselines3" in cfg["versions"] and cfg["wall_time_s"] > 0
    assert read_config(out / "checkpoints" / "x.zip")["algo"] == "ppo"  # found one folder up

    model = load_model(path)
    assert type(model).__name__ == "PPO"
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    for obs in _obs_batch("TaskStack/Reach-v0", [0, 1]):
        _check_action(model, obs, space)
    # evaluate_policy runs an SB3 model on the raw Dict observations
    summary = evaluate_policy(model, "Reach-v0", n_episodes=2, seed=1000)
    assert SUMMARY_KEYS <= summary.keys() and 0.0 <= summary["success_rate"] <= 1.0


def test_sac_her_smoke_train_save_load_same_predictions(tmp_path):
    from stable_baselines3 import SAC, HerReplayBuffer

    out = tmp_path / "sac"
    env_id = "TaskStack/ReachGazeAvoid-v0"
    path = train("sac", env_id, 400, n_envs=1, seed=5, out_dir=out, eval_freq=400, n_eval_episodes=1,
                 checkpoint_freq=0, progress_bar=False, log_formats=("csv",), verbose=0, learning_starts=200)
    assert path.is_file() and (out / "best_model.zip").is_file()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "sac" and cfg["env_id"] == env_id
    assert cfg["hyperparams"]["replay_buffer_class"].endswith("HerReplayBuffer")
    assert cfg["hyperparams"]["replay_buffer_kwargs"] == {"n_sampled_goal": 4, "goal_selection_strategy": "future"}
    assert cfg["hyperparams"]["learning_starts"] == 200

    # The same model, loaded with an env (a HerReplayBuffer, ready to train on) and without one
    # (inference only), predicts the same deterministic actions.
    venv = make_vec_env(env_id, 1, seed=0, vec="dummy")
    try:
        with_env = load_model(path, env=venv)
        assert isinstance(with_env, SAC) and isinstance(with_env.replay_buffer, HerReplayBuffer)
        no_env = load_model(path)
        assert isinstance(no_env, SAC)
        space = gym.spaces.Box(-1.0, 1.0, (9,), np.float32)
        for obs in _obs_batch(env_id, [0, 1, 2]):
            a = _check_action(with_env, obs, space)
            b = _check_action(no_env, obs, space)
            np.testing.assert_array_equal(a, b)
    finally:
        venv.close()


@pytest.mark.parametrize("robot", ["panda", "ur5"])
@pytest.mark.parametrize("env_id", ["TaskStack/ReachGazeAvoid-v0", "TaskStack/ReachGazeAvoidMoving-v0"])
def test_scripted_policy_meets_spec_on_fixed_seeds(env_id, robot):
    """Spec: the scripted baseline succeeds in >= 95 % of seeded episodes and never collides, on the Panda and
    on the UR5 (whose home posture keeps the avoid goals within its reach: taskstack.robots, the UR5's record)."""
    env = gym.make(env_id, robot=robot)
    try:
        summary = evaluate_policy(ScriptedPolicy(env), env_id, n_episodes=20, seed=0, env=env)
    finally:
        env.close()
    assert summary["n_episodes"] == 20 and summary["episode_seed"] == list(range(20))
    assert summary["collisions"] == 0 and not any(summary["episode_collision"])
    assert summary["success_rate"] >= 0.95, summary
    # time to success is simulated time: steps × dt, within the 50-step (5 s) episode
    assert 0.0 < summary["mean_time_to_success_s"] <= 5.0
    ok_steps = [n for n, ok in zip(summary["episode_steps"], summary["episode_success"]) if ok]
    assert math.isclose(summary["mean_time_to_success_s"], 0.1 * np.mean(ok_steps))


def test_evaluation_is_reproducible_and_json_safe():
    env_id = "TaskStack/Reach-v0"
    env = gym.make(env_id)
    try:
        a = evaluate_policy(RandomPolicy(env, seed=7), env_id, n_episodes=2, seed=11, env=env)
        b = evaluate_policy(RandomPolicy(env, seed=7), env_id, n_episodes=2, seed=11, env=env)
    finally:
        env.close()
    for key in ("episode_return", "episode_steps", "episode_success", "success_rate"):
        assert a[key] == b[key]
    json.dumps(a, allow_nan=False)  # strict JSON (None instead of NaN)
    if a["success_rate"] == 0:
        assert a["mean_time_to_success_s"] is None


def test_evaluate_cli_random_prints_json(tmp_path):
    out = tmp_path / "report.json"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "evaluate.py"), "--policy", "random", "--env",
                           "ReachGazeAvoid-v0", "--episodes", "2", "--json", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert SUMMARY_KEYS <= report.keys()
    assert report["env_id"] == "TaskStack/ReachGazeAvoid-v0" and report["n_episodes"] == 2
    assert 0.0 <= report["success_rate"] <= 1.0 and report["policy"] == "random"
    assert json.loads(out.read_text()) == report


def test_evaluate_cli_passes_env_options_to_the_env():
    """``--robot ur5 --stack-mode soft`` reach ``gym.make`` and the report, and the scripted policy drives that env."""
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "evaluate.py"), "--policy", "scripted", "--env",
                           "ReachGazeAvoid-v0", "--robot", "ur5", "--stack-mode", "soft", "--episodes", "2",
                           "--json"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["env_kwargs"] == {"robot": "ur5", "mode": "soft"}
    assert report["success_rate"] == 1.0 and report["collisions"] == 0, report
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "evaluate.py"), "--policy", "scripted",
                          "--robot", "kuka"], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert bad.returncode != 0 and "panda" in bad.stderr and "ur5" in bad.stderr


def test_evaluate_cli_records_the_first_episode_as_a_gif(tmp_path):
    """``--gif``: one frame at reset and one per env step of episode ``--seed``, the same episode as the report's first."""
    from PIL import Image

    gif = tmp_path / "scripted.gif"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "evaluate.py"), "--policy", "scripted", "--env",
                           "ReachGazeAvoid-v0", "--episodes", "1", "--seed", "1000", "--json", "--gif", str(gif)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["gif"]["frames"] == report["episode_steps"][0] + 1
    assert report["gif"]["is_success"] == report["episode_success"][0]
    with Image.open(gif) as im:
        assert im.size == (320, 240) and im.n_frames > 5  # Pillow may merge identical frames
        assert im.info["duration"] == 100  # 0.1 s per env step: real time


def test_record_episode_needs_an_rgb_array_env():
    from taskstack.policies.evaluation import record_episode

    env = gym.make("TaskStack/Reach-v0")
    try:
        with pytest.raises(ValueError, match="rgb_array"):
            record_episode(RandomPolicy(env), env, seed=0)
    finally:
        env.close()


def test_env_kwargs_option_parses_literals_and_rejects_bad_items():
    import argparse

    from taskstack.policies.evaluation import add_env_arguments, env_kwargs_from_args

    parser = argparse.ArgumentParser()
    add_env_arguments(parser)
    args = parser.parse_args(["--robot", "ur5", "--env-kwargs", "blend_time=0.2", "observe_base=False", "solver=daqp"])
    assert env_kwargs_from_args(args) == {"blend_time": 0.2, "observe_base": False, "solver": "daqp", "robot": "ur5"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        env_kwargs_from_args(parser.parse_args(["--env-kwargs", "blend_time"]))


def test_cli_help():
    for script in ("train.py", "evaluate.py"):
        proc = subprocess.run([sys.executable, str(REPO / "scripts" / script), "--help"], capture_output=True,
                              text=True, cwd=REPO, timeout=60)
        assert proc.returncode == 0 and "usage" in proc.stdout, proc.stderr
    assert "rl_zoo3.train" in proc.stdout or "rl_zoo3.train" in (REPO / "scripts" / "train.py").read_text()


def test_train_hyperparams_parsing():
    from _support import load_script

    mod = load_script("train.py")
    parsed = mod.parse_hyperparams(["gamma=0.9", "batch_size=128", "ent_coef=auto",
                                    "policy_kwargs=dict(net_arch=[64, 64])", "replay_buffer_class=None"])
    assert parsed == {"gamma": 0.9, "batch_size": 128, "ent_coef": "auto",
                      "policy_kwargs": "dict(net_arch=[64, 64])", "replay_buffer_class": None}


def test_two_subproc_envs_train_ppo(tmp_path):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env("Reach-v0", n_envs=2, seed=0)
    try:
        assert isinstance(venv, SubprocVecEnv) and venv.num_envs == 2
        obs = venv.reset()
        assert obs["observation"].shape[0] == 2
        assert not np.allclose(obs["desired_goal"][0], obs["desired_goal"][1])  # seeds 0 and 1 differ
    finally:
        venv.close()
    out = tmp_path / "ppo2"
    path = train("ppo", "Reach-v0", 200, n_envs=2, seed=0, out_dir=out, eval_freq=0, checkpoint_freq=0,
                 progress_bar=False, log_formats=("csv",), verbose=0, n_steps=64, batch_size=64, n_epochs=1)
    cfg = json.loads((out / "config.json").read_text())
    assert path.is_file() and cfg["n_envs"] == 2 and cfg["num_timesteps"] >= 200
    assert {p.name for p in (out / "monitor").glob("*.monitor.csv")} == {"0.monitor.csv", "1.monitor.csv"}


def test_default_hyperparams_and_overrides():
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.buffers import DictReplayBuffer

    from taskstack.policies.sb3 import PPO_ROLLOUT, SAC_DEFAULTS, _resolve_hyperparams

    ppo = _resolve_hyperparams("ppo", {}, n_envs=2)
    assert ppo["policy"] == "MultiInputPolicy" and ppo["n_steps"] * 2 == PPO_ROLLOUT  # same update for any n_envs
    sac = _resolve_hyperparams("sac", {"replay_buffer_kwargs": "dict(n_sampled_goal=2)"})
    assert sac["replay_buffer_class"] is HerReplayBuffer
    assert sac["replay_buffer_kwargs"] == {"n_sampled_goal": 2, "goal_selection_strategy": "future"}
    for key in ("gamma", "batch_size", "policy_kwargs", "train_freq", "gradient_steps"):  # not overridden: defaults
        assert sac[key] == SAC_DEFAULTS[key], key
    plain = _resolve_hyperparams("sac", {"replay_buffer_class": "DictReplayBuffer"})
    assert plain["replay_buffer_class"] is DictReplayBuffer and "replay_buffer_kwargs" not in plain
    assert "replay_buffer_kwargs" not in _resolve_hyperparams("sac", {"replay_buffer_class": None})
