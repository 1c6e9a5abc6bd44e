"""Gymnasium environments stepped in PyBullet on top of taskstack.

* :mod:`taskstack.envs.world` — the thin PyBullet wrapper (robot from the same URDF as
  taskstack's model, torque or position control, obstacle markers, headless rendering);
* :mod:`taskstack.envs.tracking` — computed-torque execution of the QP's q̈ from the
  measured state, and the measured joint-limit excess of every physics substep;
* :mod:`taskstack.envs.scenes` — scenarios (terms, phases, action layout) and per-episode scene sampling,
  scaled to each robot's setup record (pure numpy);
* :mod:`taskstack.envs.stacks` — the levels of a scenario's phases (shared with the demo);
* :mod:`taskstack.envs.core` — :class:`~taskstack.envs.core.TaskStackEnv`, every registered id:
  the agent picks references and switches, the QP reaches.

Registered on ``from taskstack import envs`` (or ``gym.register_envs(envs)``); then
``gym.make("TaskStack/ReachGazeAvoid-v0")``, or
``gym.make("taskstack.envs:TaskStack/ReachGazeAvoid-v0")`` which imports this package
itself (RL Zoo: ``--gym-packages taskstack.envs``). Importing is cheap: PyBullet,
Pinocchio models and URDFs are loaded only by ``make``.

Keyword arguments of ``gym.make`` (all ids): ``robot`` (:data:`taskstack.envs.scenes.ENV_ROBOTS`: the robots
of :data:`taskstack.robots.KNOWN_ROBOTS` with a :class:`~taskstack.robots.RobotSetup`),
``mode`` ("strict", "soft"), ``reward_type`` ("dense", "sparse"),
``action_mode`` ("references", "joint"), ``reference`` ("workspace", "goal_offset"),
``control`` ("torque", "position"), ``render_mode``, the rates ``physics_dt``,
``control_dt``, ``control_steps``, and the success tolerances ``distance_threshold``,
``gaze_threshold_deg``, ``success_speed`` (see :class:`taskstack.envs.core.TaskStackEnv`).
"""

import gymnasium as _gym

#: Registered ids and their settings, registered in one loop (as panda-gym does).
#: 50 steps of 0.1 s: 5 s of simulated time per episode.
ENV_IDS = {
    "TaskStack/Reach-v0": {"scenario": "reach"},
    "TaskStack/ReachGaze-v0": {"scenario": "reach_gaze"},
    "TaskStack/ReachAvoid-v0": {"scenario": "reach_avoid"},
    "TaskStack/ReachGazeAvoid-v0": {"scenario": "reach_gaze_avoid"},
    "TaskStack/ReachGazeAvoidMoving-v0": {"scenario": "reach_gaze_avoid_moving"},
}
MAX_EPISODE_STEPS = 50

for _env_id, _kwargs in ENV_IDS.items():
    if _env_id not in _gym.registry:
        _gym.register(id=_env_id, entry_point="taskstack.envs.core:TaskStackEnv", kwargs=dict(_kwargs),
                      max_episode_steps=MAX_EPISODE_STEPS)
