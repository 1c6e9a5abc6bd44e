"""Gymnasium environments stepped in PyBullet on top of taskstack (the environment issue).

* :mod:`envs.world` — the thin PyBullet wrapper (robot from the same URDF as
  taskstack's model, torque control, obstacle markers, headless rendering);
* :mod:`envs.tracking` — computed-torque execution of the QP's q̈ from the
  measured state;
* ``TaskStack/Reach-v0`` (:mod:`envs.reach`) — the agent picks the reach
  reference, the QP reaches.

Registered on ``import envs`` (or ``gym.register_envs(envs)``); then
``gym.make("TaskStack/Reach-v0")``, or ``gym.make("envs:TaskStack/Reach-v0")``
which imports this package itself. Importing is cheap: PyBullet, Pinocchio
models and URDFs are loaded only by ``make``.
"""

import gymnasium as _gym

#: Registered ids and their defaults: one loop, as in panda-gym.
ENV_IDS = {
    "TaskStack/Reach-v0": {"entry_point": "envs.reach:ReachEnv", "max_episode_steps": 50},
}

for _env_id, _spec in ENV_IDS.items():
    if _env_id not in _gym.registry:
        _gym.register(id=_env_id, **_spec)
