# RL Zoo (rl_zoo3) hyperparameters of PPO for the TaskStack environments.
#
#   python -m rl_zoo3.train --algo ppo --env TaskStack/ReachGazeAvoid-v0 --gym-packages taskstack.envs \
#       --conf-file hyperparams/ppo.yml --vec-env subproc --num-threads 1 --seed 0 -f logs/zoo
#
# The values are the ones of taskstack.policies.sb3.PPO_DEFAULTS (commented there): 2048 transitions per
# update in total (n_steps is per env: 1024 x 2 envs), minibatches of 64, 10 epochs, gamma 0.98
# (a ~50-step = one-episode horizon), GAE 0.95, clip 0.2, no entropy bonus, separate 256-256
# actor and critic. No `normalize` (O(1) SI observations, self-contained model zips).
# `monitor_kwargs` logs `is_success` (RL Zoo only does that by itself for gym-robotics/panda-gym).
# n_timesteps are budgets, not measured convergence points.

TaskStack/Reach-v0: &taskstack-ppo
  n_timesteps: !!float 2e5
  policy: 'MultiInputPolicy'
  n_envs: 2
  n_steps: 1024
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  monitor_kwargs: "dict(info_keywords=('is_success',))"

TaskStack/ReachGaze-v0:
  <<: *taskstack-ppo
  n_timesteps: !!float 5e5

TaskStack/ReachGazeAvoid-v0:
  <<: *taskstack-ppo
  n_timesteps: !!float 5e5

TaskStack/ReachGazeAvoidMoving-v0:
  <<: *taskstack-ppo
  n_timesteps: !!float 1e6
