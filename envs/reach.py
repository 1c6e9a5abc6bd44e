"""``TaskStack/Reach-v0``: the agent picks the reach reference, the QP does the low-level reach in PyBullet.

One env step is one high-level decision: the action sets the reference point
of a :class:`~taskstack.PositionTask` on the hand (inside a workspace box),
then ``control_steps`` control steps of the strict stack [reach] > [posture]
(joint bounds hard) run from the *measured* PyBullet state, each with
``control_dt / physics_dt`` physics substeps of computed torque
(:mod:`envs.tracking`).

* Action: ``Box(-1, 1, (3,))`` — the reference point, scaled into the
  workspace box (out-of-range actions are clipped; NaN/inf or a wrong shape
  raise ``ValueError``).
* Observation: ``Dict(observation, achieved_goal, desired_goal)`` (goal-conditioned,
  HER-ready): ``observation`` = hand position (m), hand velocity (m/s), q (rad), v (rad/s);
  ``achieved_goal`` = hand position; ``desired_goal`` = the goal (m).
* Reward: dense ``−‖achieved − desired‖`` (m) or sparse ``−1`` until within
  ``distance_threshold``; :meth:`ReachEnv.compute_reward` is vectorized over batches.
* Episodes terminate on success (hand within ``distance_threshold`` of the goal)
  and truncate at the registered ``max_episode_steps``.
* ``env.unwrapped.dt`` is the simulated time of one env step (s).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import taskstack as ts

from .tracking import TrackedExecution
from .world import PyBulletWorld

#: Default configuration (rad) and workspace box (m, world) per robot.
ROBOT_SETUP = {
    "panda": {"hand": "panda_hand_tcp", "q0": [0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8],
              "low": [0.25, -0.35, 0.15], "high": [0.65, 0.35, 0.65]},
    "ur5": {"hand": "tool0", "q0": [0.0, -1.2, 1.4, -1.5, -1.5, 0.3],
            "low": [-0.35, 0.25, 0.15], "high": [0.35, 0.65, 0.65]},
}


class ReachEnv(gym.Env):
    """Goal-conditioned reaching with the taskstack QP as the low-level controller.

    Args:
        robot: ``"panda"`` (default) or ``"ur5"``.
        mode: Stack mode, ``"strict"`` (default) or ``"soft"``.
        reward_type: ``"dense"`` (default) or ``"sparse"``.
        render_mode: ``None``, ``"rgb_array"`` (headless) or ``"human"`` (PyBullet GUI).
        control_dt: Control period (s), default 0.01 (100 Hz).
        control_steps: Control steps per env step, default 10 (``dt`` = 0.1 s).
        physics_dt: PyBullet time step (s), default 0.001.
        distance_threshold: Success radius (m), default 0.02.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, robot: str = "panda", mode: str = "strict", reward_type: str = "dense",
                 render_mode: str | None = None, control_dt: float = 0.01, control_steps: int = 10,
                 physics_dt: float = 0.001, distance_threshold: float = 0.02):
        if robot not in ROBOT_SETUP:
            raise ts.UnknownRobotError(robot, ROBOT_SETUP, hint="robots with a reach setup")
        if reward_type not in ("dense", "sparse"):
            raise ValueError(f"unknown reward_type {reward_type!r}; valid: 'dense', 'sparse'")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        setup = ROBOT_SETUP[robot]
        self.render_mode = render_mode
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        self.control_dt = float(control_dt)
        self.control_steps = int(control_steps)
        self.dt = self.control_dt * self.control_steps
        self.robot = ts.load_robot(robot)
        self.q0 = np.asarray(setup["q0"], dtype=float)
        self.low = np.asarray(setup["low"], dtype=float)
        self.high = np.asarray(setup["high"], dtype=float)
        self.hand = setup["hand"]
        self._hand_id = self.robot.frame_id(self.hand)
        self.reach = ts.PositionTask(self.robot, self.hand, 0.5 * (self.low + self.high), kp=25.0, name="reach")
        posture = ts.PostureTask(self.robot, self.q0, kp=1.0, name="posture")
        self.stack = ts.TaskStack(self.robot, [[self.reach], [posture]],
                                  hard=[ts.JointBounds(self.robot, self.control_dt)], mode=mode)
        self.world = PyBulletWorld(self.robot, render_mode=render_mode, time_step=physics_dt)
        self.execution = TrackedExecution(self.stack, self.world, self.control_dt)
        nv = self.robot.nv
        obs_dim = 6 + self.robot.nq + nv
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.goal = 0.5 * (self.low + self.high)
        self._last_status = []

    # ------------------------------------------------------------------ helpers
    def _hand_state(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        kin = self.robot.update(q, v)
        fs = kin.frame(self._hand_id)
        return fs.position.copy(), fs.rotation.dot(fs.velocity[:3])

    def _obs(self) -> dict:
        q, v = self.world.measured_state()
        p, pd = self._hand_state(q, v)
        return {"observation": np.concatenate([p, pd, q, v]), "achieved_goal": p, "desired_goal": self.goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Reward for (batches of) goals: dense −distance (m), sparse −1/0; consistent with :meth:`step`."""
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        if self.reward_type == "sparse":
            return -(d > self.distance_threshold).astype(np.float64)
        return -d

    # --------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.goal = self.np_random.uniform(self.low, self.high)
        self.execution.reset(self.q0)
        self.stack.reset_solvers()  # warm starts would carry the last episode into this one
        self._last_status = []
        obs = self._obs()
        self.reach.set_target(obs["achieved_goal"])
        return obs, self._info(obs)

    def _info(self, obs) -> dict:
        d = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        q, _ = self.world.measured_state()
        return {"reach_error_m": d, "is_success": d < self.distance_threshold,
                "qp_status": [str(s) for s in self._last_status],
                "tracking_error_rad": self.execution.tracking_error(q)}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        action = np.clip(action, -1.0, 1.0)
        reference = self.low + 0.5 * (action + 1.0) * (self.high - self.low)
        self.reach.set_target(reference)
        statuses = []
        for _ in range(self.control_steps):
            q, v = self.world.measured_state()
            statuses.append(self.execution.control_step(q, v).status)
        self._last_status = [next((st for st in statuses if st is not ts.SolveStatus.OPTIMAL), ts.SolveStatus.OPTIMAL)]
        obs = self._obs()
        info = self._info(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, bool(info["is_success"]), False, info

    def render(self):
        """An RGB frame (``rgb_array``); the GUI draws itself in ``human`` mode."""
        if self.render_mode == "rgb_array":
            return self.world.render(width=320, height=240)
        return None

    def close(self):
        """Disconnect PyBullet; safe to call twice."""
        if hasattr(self, "world"):
            self.world.close()
