"""Residual high-level policy: an RL agent learns a bounded correction of the scripted policy.

Residual policy learning (Silver et al. 2018; Johannink et al. 2019): the executed action is

    a_env = clip(a_scripted(obs) + s ⊙ a_agent, −1, 1)

with ``a_agent ∈ [−1, 1]`` the agent's action and ``s`` a per-entry scale, one per block of the env's
``action_layout`` (:data:`RESIDUAL_SCALE`): ±0.3 on the reach reference, ±0.5 on the gaze-target offset and
±2 on the switch scores (enough to overrule the scripted phase choice, whose scores are ±1); a scenario
without gaze or without several phases has no such block.
With ``a_agent = 0`` it *is* the scripted policy (:class:`taskstack.policies.scripted.ScriptedPolicy`),
so the agent starts from the baseline and can only be judged on what it adds (time to success).

Near the goal the correction fades out: it is multiplied by ``min(1, ‖p_hand − p_goal‖ / r_fade)``
(``fade_radius`` r_fade, default :data:`FADE_RADIUS` = 0.1 m). The last centimetres need a
reference correction of exactly zero (the success tolerance is 2 cm, the reference correction
spans ±0.3 of the workspace box, i.e. ±8–16 cm), which a squashed-Gaussian SAC policy finds hard
to output; the agent shapes the route, the scripted policy settles.

The scripted policy is a state machine (its leg of the route over the panel is not in the env's
observation), so by default (``observe_base=True``) the agent's ``observation`` vector is the
env's followed by the scripted action ``a_scripted(obs)`` and a one-hot of the scripted leg
(``direct``/``climb``/``across``) and the fade factor: without them the critic would have to guess what its
correction is added to. ``achieved_goal``/``desired_goal`` are unchanged.

Registered ids (on ``import taskstack.policies.residual``, or with the module prefix
``gym.make("taskstack.policies.residual:TaskStackResidual/ReachGazeAvoid-v0")``, which imports it):
``TaskStackResidual/ReachGazeAvoid-v0`` and ``TaskStackResidual/ReachGazeAvoidMoving-v0``, the
TaskStack envs (references action mode, same keyword arguments) wrapped in
:class:`ResidualScriptedEnv`. Episodes, rewards and ``info`` are the wrapped env's.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from taskstack.envs.core import check_action

from .scripted import ScriptedPolicy

#: Scale of the agent's correction per block of the env's ``action_layout``: the reach reference (3), the gaze
#: target's offset (3) and the phase switch scores (one per phase).
RESIDUAL_SCALE = {"reference": 0.3, "gaze_offset": 0.5, "phase_scores": 2.0}
#: Hand–goal distance (m) below which the correction fades linearly to zero at the goal.
FADE_RADIUS = 0.10


class ResidualScriptedEnv(gym.Wrapper):
    """A TaskStack env whose action is a correction added to the scripted policy's action.

    Args:
        env: A ``TaskStack/*`` env in the references action mode (made by ``gym.make``).
        scale: Per-block scales overriding :data:`RESIDUAL_SCALE` (keys: blocks of the env's ``action_layout``).
        observe_base: Append the scripted action, leg one-hot and fade factor to ``observation``
            (see the module docstring); ``False`` gives the env's observation space unchanged.
        fade_radius: r_fade (m); 0 turns the fade off (the correction keeps its full scale).

    Raises:
        ValueError: an env in the joint action mode (the scripted policy does not drive it), a ``scale`` key
            that names no action block, an action block without a scale, an action space that is not a
            ``Box``, or (``observe_base``) an observation space without a ``Box`` ``"observation"`` entry.
    """

    def __init__(self, env: gym.Env, scale: dict | None = None, observe_base: bool = True,
                 fade_radius: float = FADE_RADIUS):
        super().__init__(env)
        if not (np.isfinite(fade_radius) and fade_radius >= 0):
            raise ValueError(f"fade_radius must be finite and >= 0 (m), got {fade_radius!r}")
        self.policy = ScriptedPolicy(env)
        self.observe_base = bool(observe_base)
        self.fade_radius = float(fade_radius)
        layout = self.policy.action_layout
        unknown = sorted(set(scale or {}) - set(RESIDUAL_SCALE))
        if unknown:
            raise ValueError(f"unknown residual scale blocks {unknown}; valid: {', '.join(RESIDUAL_SCALE)}")
        s = dict(RESIDUAL_SCALE, **(scale or {}))
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"the residual policy corrects a Box action, the env's action space is {env.action_space}")
        n = env.action_space.shape[0]
        #: Per-entry scale of the correction (unitless, in action units), block by block of the action layout.
        self.scale = np.zeros(n)
        covered = np.zeros(n, dtype=bool)
        for block, entries in layout.items():
            if block not in s:
                raise ValueError(f"action block {block!r} has no residual scale; scaled blocks: {', '.join(s)}")
            self.scale[entries], covered[entries] = s[block], True
        if not covered.all():
            raise ValueError(f"the action layout {layout} does not cover the {n} action entries")
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
        if self.observe_base:
            outer = env.observation_space
            if not isinstance(outer, gym.spaces.Dict):
                raise ValueError(f"observe_base appends to a Dict observation, the env's observation space is {outer}")
            inner = outer.spaces.get("observation")
            if not isinstance(inner, gym.spaces.Box):
                raise ValueError(f"observe_base appends to the Box 'observation' entry, the env's is {inner}")
            extra = n + len(ScriptedPolicy.MODES) + 1  # scripted action, leg one-hot, fade factor
            low = np.concatenate([inner.low, -np.ones(extra, inner.dtype)])
            high = np.concatenate([inner.high, np.ones(extra, inner.dtype)])
            self.observation_space = gym.spaces.Dict(
                {**outer.spaces, "observation": gym.spaces.Box(low, high, dtype=inner.dtype)})
        #: The scripted action of the current observation (set by :meth:`reset`; ``None`` before it).
        self._base: np.ndarray | None = None
        self._fade = 1.0

    def _augment(self, obs: dict) -> dict:
        """Compute the scripted action (advancing its state machine once) and the fade factor
        for ``obs``; with ``observe_base``, append them and the leg one-hot to ``obs["observation"]``."""
        self._base = self.policy(obs).astype(np.float64)
        if self.fade_radius > 0:
            d = float(np.linalg.norm(np.asarray(obs["achieved_goal"]) - np.asarray(obs["desired_goal"])))
            self._fade = min(1.0, d / self.fade_radius)
        if not self.observe_base:
            return obs
        leg = np.zeros(len(ScriptedPolicy.MODES))
        leg[ScriptedPolicy.MODES.index(self.policy.mode)] = 1.0
        o = obs["observation"]
        return dict(obs, observation=np.concatenate([o, self._base, leg, [self._fade]]).astype(o.dtype))

    def reset(self, **kwargs):
        """Reset the env and the scripted policy's state machine."""
        obs, info = self.env.reset(**kwargs)
        self.policy.reset()
        return self._augment(obs), info

    def step(self, action):
        """Apply ``clip(scripted(obs) + fade · scale · action, −1, 1)``; bad actions raise as in the env."""
        action = check_action(action, self.action_space)
        if self._base is None:
            raise RuntimeError("call reset() before step()")
        executed = np.clip(self._base + self._fade * self.scale * action, -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        return self._augment(obs), reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The wrapped env's (HER relabels through it)."""
        return self.env.unwrapped.compute_reward(achieved_goal, desired_goal, info)


def make_residual_env(scenario_id: str = "TaskStack/ReachGazeAvoid-v0", observe_base: bool = True,
                      fade_radius: float = FADE_RADIUS, **kwargs) -> ResidualScriptedEnv:
    """``gym.make(scenario_id, **kwargs)`` wrapped in :class:`ResidualScriptedEnv` (registry entry point).

    ``observe_base`` and ``fade_radius`` go to the wrapper; every other keyword argument to the TaskStack env."""
    import taskstack.envs  # noqa: F401  (registers the TaskStack ids)

    if kwargs.get("action_mode", "references") != "references":
        raise ValueError("the residual policy corrects the scripted one: action_mode must be 'references'")
    made = gym.make(scenario_id, **kwargs)
    if not isinstance(made, gym.Wrapper):
        raise ValueError(f"gym.make({scenario_id!r}) returned an unwrapped env ({made!r}): the residual env "
                         f"replaces its outer wrapper (the registered TimeLimit)")
    return ResidualScriptedEnv(made.env, observe_base=observe_base,
                               fade_radius=fade_radius)  # the outer TimeLimit is re-added below


RESIDUAL_IDS = {
    "TaskStackResidual/ReachGazeAvoid-v0": "TaskStack/ReachGazeAvoid-v0",
    "TaskStackResidual/ReachGazeAvoidMoving-v0": "TaskStack/ReachGazeAvoidMoving-v0",
}

for _id, _base in RESIDUAL_IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="taskstack.policies.residual:make_residual_env", kwargs={"scenario_id": _base},
                     max_episode_steps=50, disable_env_checker=True)
