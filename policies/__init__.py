"""High-level policies (scripted state machines, Stable-Baselines3 agents) for the envs.

* :mod:`taskstack.policies.scripted` — :class:`~taskstack.policies.scripted.ViaPointRouter` (reach reference around
  spheres) and :class:`~taskstack.policies.scripted.ScriptedPolicy`, the scripted baseline of the
  ``TaskStack/*`` environments (references action mode; SB3-style ``predict``);
* :mod:`taskstack.policies.evaluation` — :func:`~taskstack.policies.evaluation.evaluate_policy`: N seeded episodes of
  any policy with an SB3-style ``predict`` → success rate, return, collisions, time to success
  (JSON-safe dict); :class:`~taskstack.policies.evaluation.RandomPolicy`. No torch needed;
* :mod:`taskstack.policies.residual` — :class:`~taskstack.policies.residual.ResidualScriptedEnv`: an agent's action is a
  bounded correction of the scripted one (ids ``TaskStackResidual/ReachGazeAvoid(Moving)-v0``);
* :mod:`taskstack.policies.sb3` — PPO and SAC + HER with documented defaults: ``make_vec_env``
  (Monitor-wrapped, SubprocVecEnv for ``n_envs > 1``), ``build_model``, ``train`` (eval and
  checkpoint callbacks, CSV/TensorBoard logs, ``config.json``), ``load_model``. Needs
  stable-baselines3 and torch (``pip install -e ".[rl]"``);
* :mod:`taskstack.policies.sweep` — multi-seed sweeps of named training configurations on Ray Tune
  (resumable, local or on a cluster), each trial evaluated on the held-out scenes
  :data:`~taskstack.policies.sweep.HELD_OUT_SEEDS`; :mod:`taskstack.policies.aggregate` — IQM and mean success over
  seeds with stratified-bootstrap intervals (rliable), learning curves with bands. Need
  ``pip install -e ".[rl,sweep]"``.

CLIs: ``scripts/train.py``, ``scripts/evaluate.py``, ``scripts/sweep.py``; RL Zoo hyperparameters in ``hyperparams/``.
Layering: ``policies`` imports ``envs`` and ``taskstack``, never the reverse; importing this package
imports neither torch nor SB3.
"""
