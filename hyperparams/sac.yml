# RL Zoo (rl_zoo3) hyperparameters of SAC + HER for the TaskStack environments.
#
#   python -m rl_zoo3.train --algo sac --env TaskStack/ReachGazeAvoid-v0 --gym-packages taskstack.envs \
#       --conf-file hyperparams/sac.yml --vec-env subproc --num-threads 1 --seed 0 -f logs/zoo
#
# (see scripts/train.py's docstring for the full set of commands.) The values are the ones of
# taskstack.policies.sb3.SAC_DEFAULTS (the repo's own trainer, scripts/train.py), commented there:
# RL Zoo's FetchReach HER setting (lr 1e-3, batch 256, gamma 0.95, tau 0.05), a 128-128 MLP,
# 1000 warm-up transitions and one gradient step per two collected transitions. No `normalize`: the observations are O(1)
# SI quantities and an unnormalized model is self-contained in its zip.
# `monitor_kwargs` logs `is_success` (RL Zoo only does that by itself for gym-robotics/panda-gym).
# Strings in policy_kwargs / replay_buffer_class / replay_buffer_kwargs / monitor_kwargs are
# eval()'d by rl_zoo3 (its ExperimentManager has HerReplayBuffer in scope).
# n_timesteps are budgets (~15-70 min on one core), not measured convergence points.

TaskStack/Reach-v0: &taskstack-sac
  n_timesteps: !!float 5e4
  policy: 'MultiInputPolicy'
  n_envs: 1
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.95
  tau: 0.05
  ent_coef: 'auto'
  learning_starts: 1000
  train_freq: 2
  gradient_steps: 1
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[128, 128])"
  monitor_kwargs: "dict(info_keywords=('is_success',))"

TaskStack/ReachGaze-v0:
  <<: *taskstack-sac
  n_timesteps: !!float 2e5
  n_envs: 2

TaskStack/ReachGazeAvoid-v0:
  <<: *taskstack-sac
  n_timesteps: !!float 2e5

TaskStack/ReachGazeAvoidMoving-v0:
  <<: *taskstack-sac
  n_timesteps: !!float 3e5
  n_envs: 2

# The residual agent (taskstack.policies.residual: SAC corrects the scripted policy's action; the README's
# flagship). No HER: relabelling the goal would change the scripted action the stored correction
# was added to. Needs `--gym-packages taskstack.policies.residual` (which also registers the TaskStack ids).
TaskStackResidual/ReachGazeAvoid-v0:
  <<: *taskstack-sac
  n_timesteps: !!float 2e5
  buffer_size: 200000
  replay_buffer_class: null
  replay_buffer_kwargs: "dict()"
