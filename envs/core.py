"""The TaskStack environments: a high-level policy picks references and switches, the QP reaches.

One class, :class:`TaskStackEnv`, serves every registered id; its
``scenario`` (:mod:`taskstack.envs.scenes`) says which terms the stack has:

=====================================  ==========================================================
``TaskStack/Reach-v0``                 reach > posture
``TaskStack/ReachGaze-v0``             reach, gaze (two orderings), posture
``TaskStack/ReachAvoid-v0``            avoidance of a static panel > reach (> posture), no gaze
``TaskStack/ReachGazeAvoid-v0``        avoidance of a static panel, reach, gaze (three orderings)
``TaskStack/ReachGazeAvoidMoving-v0``  the same with the panel sliding along its width
=====================================  ==========================================================

The scenario declares the terms, the phases (priority orderings) and the references action's layout
(``env.unwrapped.action_layout``, name → slice, beside ``observation_layout``); the stacks of its phases
are built by :func:`taskstack.envs.stacks.build_stacks`. Every id takes every robot with a
:class:`taskstack.robots.RobotSetup` (:data:`taskstack.envs.scenes.ENV_ROBOTS`), its scenes scaled to it.

**Stepping.** One env step is one high-level decision. Inside it,
``control_steps`` control steps of the taskstack controller run from the
*measured* PyBullet state, each with ``control_dt / physics_dt`` physics
substeps (:mod:`taskstack.envs.tracking`). Defaults: physics, joint PD and inverse
dynamics at 200 Hz (5 ms), the QP at 20 Hz (50 ms), 2 control steps per env
step, so ``env.unwrapped.dt`` = 0.1 s of simulated time per step. The QP rate
is the throughput knob: ``control_dt=0.02, control_steps=5`` runs it at 50 Hz
for about 2× the wall time per env step (``scripts/bench_env.py`` measures both). With ``control="torque"`` (default) the torque is
computed torque from the QP's q̈ plus a joint PD on references restarted at
the measured state every control step (the motion the QP's bounds were
computed for); ``control="position"`` hands the references to PyBullet's
position motors instead. Every stack has two hard terms: the joint bounds
(:class:`taskstack.JointBounds`: position with braking, velocity,
acceleration) and the torque limits (:class:`taskstack.torque_limits.TorqueLimits`:
the q̈ the URDF efforts can deliver).

**Action** (``action_mode="references"``, the default): a flat
``Box(-1, 1)`` of the blocks of ``action_layout``
(:meth:`taskstack.envs.scenes.Scenario.action_layout`):

* ``reference`` (3) — the reach reference, scaled into the workspace box (m, world), or with
  ``reference="goal_offset"`` an offset of ``±REFERENCE_OFFSET`` = 0.4 m per axis
  from the goal (clipped to the box);
* ``gaze_offset`` (3) — gaze scenarios: the gaze target's offset from the inspection point,
  ``±GAZE_OFFSET`` (m) per axis;
* ``phase_scores`` (P) — scenarios with several phases: one switch score per phase; the phase with the
  highest score is active (a change of phase is blended over ``blend_time`` s).
  Phases are priority orderings (hard joint bounds in all of them)::

      ReachGaze:   "reach>gaze", "gaze>reach"
      Avoid:       "avoid>reach>gaze", "avoid>gaze>reach", "gaze>avoid>reach"

``action_mode="joint"`` bypasses the QP: the action (layout ``{"joint_step": slice(0, nv)}``) is a bounded
joint position target change, ``Δq = JOINT_STEP · a`` (rad, one entry per joint; a continuous joint's
target turns along its circle, ``pin.integrate``) per env step, reached by
a joint PD whose q̈ is clipped into the same joint bounds and tracked by the
same computed-torque loop (the RL baseline without the task stack).
Out-of-range actions are clipped; NaN/inf or a wrong shape raise ``ValueError``,
entries that are not real numbers (complex, bool, strings) ``TypeError``.

**Observation**: ``Dict(observation, achieved_goal, desired_goal)``. The
``observation`` vector is hand position (m) and velocity (m/s), q (rad; nq entries, a continuous joint's
as its ``(cos θ, sin θ)`` pair, :mod:`taskstack.envs.world`), v (rad/s; nv entries); then, in gaze
scenarios, the inspection point (m), the camera's optical axis (unit, world) and the gaze angle error (rad); in avoid
scenarios the panel's centre (m), velocity (m/s) and half extents along the world axes (m) and
the smallest robot–obstacle distance (m, capped at 1); and the active phase
one-hot when there are several (``env.unwrapped.observation_layout`` maps
names to slices); entries are clipped to ±10. ``achieved_goal`` is the hand position and
``desired_goal`` the goal (m).

**Reward** (:meth:`TaskStackEnv.compute_reward`, vectorized, HER-ready):
dense ``−‖achieved − desired‖ (m) − GAZE_WEIGHT·gaze error (rad)`` or sparse
``−1`` until success, minus ``COLLISION_PENALTY`` (100) in the step that ends
the episode by a collision.
Gaze error, hand speed and collision come from ``info``, so relabelled goals
get consistent rewards.

**Episodes** terminate on success (hand within ``distance_threshold`` of the
goal and slower than ``success_speed``, and, with gaze, the gaze error below
``gaze_threshold_deg``) or on a
collision (robot–obstacle distance ≤ 0, or a moving link touching the floor),
and truncate at the registered ``max_episode_steps`` (50 steps = 5 s).

**Info** (the state at the end of the step unless said otherwise):

* ``reach_error_m`` (m), ``hand_speed_m_s`` (m/s), ``gaze_error_deg`` (deg; 0 without gaze),
  ``min_distance_m`` (smallest robot–obstacle distance, m; 1000 without obstacles);
* ``collision`` (bool: robot–obstacle distance ≤ 0 or a floor contact, at a control step of the
  episode so far), ``floor_collision`` (bool: the floor part of it);
* ``qp_status`` (per level, the worst status of the step's control steps), ``qp_slack`` (per level, the
  largest slack of its inequality rows over the step's control steps, in the rows' units: 0 when every row
  held; an avoidance level above 0 could not keep ``d_s``, whatever its status), ``phase``;
* ``tracking_error_rad``: ‖q_ref ⊖ q‖∞ (rad), how far the last control period ended from where
  its q̈ should have taken the arm (:mod:`taskstack.envs.tracking`);
* ``joint_speed_ratio_max`` (unitless): the largest ``|v_i| / v_max,i`` over the joints and over
  the measured states after every physics substep of the step (≤ 1 within the URDF velocity
  limits; at reset, that of the reset state);
* ``joint_position_excess_rad`` (rad): the largest distance of a joint beyond its URDF position
  limits over the same substeps (0 within the limits);
* ``is_success``.

Obstacles are collision-free marker bodies in PyBullet: the QP keeps the arm
away from them, and a collision is measured (fcl distance ≤ 0), not simulated.
The floor is a marker for the robot too (:mod:`taskstack.envs.world`): the QP does not
know it, and touching it ends the episode as a collision.

**Bad input** raises at the call that takes it: a keyword argument of the wrong type
(``TypeError``) or value (``ValueError``, the valid choices listed; an unknown ``solver``
:class:`taskstack.UnknownSolverError`), a bad action (above); ``step`` before the first
``reset`` raises ``gymnasium.error.ResetNeeded`` (also unwrapped), and ``reset``, ``step``,
``render`` after ``close`` raise ``gymnasium.error.ClosedEnvironmentError``.
"""

from __future__ import annotations

import math
import numbers

import gymnasium as gym
import numpy as np
import pinocchio as pin
from gymnasium import spaces

import taskstack as ts
from taskstack import TorqueLimits
from taskstack.collision import CollisionDistance, Obstacle
from taskstack.robots import KNOWN_ROBOTS, robot_setup
from taskstack.solvers import check_solver

from .scenes import ENV_ROBOTS, SCENARIOS, SceneSample, panel_size, sample_scene
from .stacks import (FLOOR_INFLUENCE_DISTANCE, FLOOR_SAFETY_DISTANCE, POSTURE_WEIGHT, STACK_EPSILON,  # noqa: F401
                     build_stacks, floor_guard, floor_links)
from .tracking import CONTROL_MODES, JointTargetController, LimitExcess, TrackedExecution, substep_position_gap
from .world import PyBulletWorld

ACTION_MODES = ("references", "joint")
#: Where the references action puts the reach reference: anywhere in the workspace box, or at a
#: bounded offset (±REFERENCE_OFFSET m per axis) from the goal (zero action: the goal itself).
REFERENCES = ("workspace", "goal_offset")
REFERENCE_OFFSET = 0.4
#: Observation entries are clipped to ±OBSERVATION_BOUND (m, m/s, rad, rad/s; reached only by a blown-up simulation).
OBSERVATION_BOUND = 10.0
REWARD_TYPES = ("dense", "sparse")
STACK_MODES = ("strict", "soft")
#: Gaze-target offset range (m per axis) of the references action.
GAZE_OFFSET = 0.10
#: Largest joint-target change (rad) per env step of the joint action.
JOINT_STEP = 0.15
#: Dense-reward weight of the gaze error (m per rad): 5° of gaze error costs like 8.7 cm of reach error.
#: (With 0.1 a SAC agent near the goal left the gaze target offsets wherever they were: 5° cost 9 mm.)
GAZE_WEIGHT = 1.0
#: Penalty of the step that ends an episode by a collision. It must exceed what staying alive can cost,
#: or an agent learns to end its episodes on the panel (SAC did, in 3 steps, with a penalty of 1):
#: a dense step costs at most ~1.4 in practice (< 1.2 m to the goal, gaze errors of a few tenths of a rad;
#: π at worst), so the discounted rest of an episode is below 1.4 / (1 − γ) = 70 for γ ≤ 0.98 (50 steps:
#: below 70 undiscounted too).
COLLISION_PENALTY = 100.0
#: (POSTURE_WEIGHT, STACK_EPSILON and the floor's distances live with the stacks: taskstack.envs.stacks.)
#: Smallest robot–obstacle distance (m) at the start configuration (scenes closer are redrawn).
START_CLEARANCE = 0.08
#: Joint acceleration limit (rad/s²) of the joint bounds (URDFs carry none; taskstack's default).
ACCELERATION_LIMIT = 10.0
#: Search radius (m) of the floor-contact check (:meth:`taskstack.envs.world.PyBulletWorld.floor_distance`).
FLOOR_SEARCH = 0.01
#: Safety and influence distances (m) of the avoidance term (the design document, section 2.6).
SAFETY_DISTANCE = 0.05
INFLUENCE_DISTANCE = 0.15


def check_action(action, space: spaces.Box) -> np.ndarray:
    """``action`` as float64 clipped into ``space``'s bounds.

    Raises:
        TypeError: entries that are not real numbers (complex, bool, strings, objects): a complex
            action would otherwise lose its imaginary part silently.
        ValueError: a shape other than ``space.shape``, or a NaN/inf entry (the message shows the action).
    """
    raw = np.asarray(action)
    if raw.dtype.kind not in "fiu":
        raise TypeError(f"action must hold real numbers (float or int), got dtype {raw.dtype}: {action!r}")
    action = raw.astype(np.float64)
    if action.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {action.shape}")
    if not np.all(np.isfinite(action)):
        raise ValueError(f"action must be finite, got {action}")
    return np.clip(action, space.low, space.high)


def _check_positive(name: str, value, unit: str, allow_zero: bool = False) -> float:
    """``value`` as a float, a finite real number > 0 (≥ 0 with ``allow_zero``) in ``unit``.

    Raises:
        TypeError: not a real number (a bool is not one here).
        ValueError: not finite, or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number ({unit}), got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        raise ValueError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0 ({unit}), got {value!r}")
    return value


def _check_count(name: str, value) -> int:
    """``value`` as a positive int (integral floats such as 2.0 accepted, bools not).

    Raises:
        TypeError: not a number; ValueError: not a positive integer.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a positive integer, got {value!r}")
    x = float(value)
    if not (math.isfinite(x) and x.is_integer() and x >= 1):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value) if isinstance(value, numbers.Integral) else int(x)  # an Integral exactly, a float once whole


def _check_render_size(render_size) -> tuple[int, int]:
    """``(width, height)`` as two ints ≥ 1 (pixels).

    Raises:
        TypeError: not a pair of integers; ValueError: a size < 1.
    """
    try:
        width, height = render_size
    except (TypeError, ValueError):
        raise TypeError(f"render_size must be (width, height) in pixels, got {render_size!r}") from None
    for value in (width, height):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError(f"render_size must be two integers (pixels), got {render_size!r}")
        if value < 1:
            raise ValueError(f"render_size must be two integers >= 1 (pixels), got {render_size!r}")
    return int(width), int(height)


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(map(repr, choices))}")


class TaskStackEnv(gym.Env):
    """Goal-conditioned PyBullet environment with the taskstack QP as low-level controller.

    Args:
        scenario: One of :data:`taskstack.envs.scenes.SCENARIOS` (set by the registered id).
        robot: A robot with a :class:`taskstack.robots.RobotSetup` (:data:`taskstack.envs.scenes.ENV_ROBOTS`):
            ``"panda"`` (default) or ``"ur5"``; giving another arm a setup record adds it.
        mode: Stack mode, ``"strict"`` (default, eq. 1.9) or ``"soft"`` (eq. 1.10).
        reward_type: ``"dense"`` (default) or ``"sparse"``.
        action_mode: ``"references"`` (default) or ``"joint"``.
        control: ``"torque"`` (default, computed torque) or ``"position"`` (PyBullet position motors).
        render_mode: ``None``, ``"rgb_array"`` (headless TinyRenderer) or ``"human"`` (GUI).
        physics_dt: PyBullet time step (s), default 0.005 (the joint PD and inverse dynamics run at this rate).
        control_dt: QP control period (s), a multiple of ``physics_dt``; default 0.05.
        control_steps: Control steps per env step, default 2 (``dt`` = 0.1 s).
        distance_threshold: Success radius of the hand (m), default 0.02.
        gaze_threshold_deg: Success bound of the gaze error (deg), default 5.
        success_speed: Success needs the hand slower than this (m/s), default 0.1: passing
            through the goal at speed is not reaching it.
        reference: ``"workspace"`` (default): the action's first 3 entries scale into the
            workspace box; ``"goal_offset"``: they are an offset of ``±REFERENCE_OFFSET`` m per
            axis from the goal (clipped to the box), so that the zero action aims at the goal.
        blend_time: Blend time (s) of a phase switch, default 0.1.
        render_size: (width, height) of ``rgb_array`` frames, default (320, 240).
        solver: QP back-end of the stacks (:func:`taskstack.make_backend` names), default
            ``taskstack.DEFAULT_SOLVER`` (the compiled exact dual active set).

    Raises:
        ValueError: an unknown choice (the message lists the valid ones), bad rates (``control_dt``
            not a multiple of ``physics_dt``), a non-positive tolerance or render size.
        TypeError: a number, size or solver of the wrong type (a bool is not a number here).
        taskstack.UnknownRobotError: a robot without an environment setup.
        taskstack.UnknownSolverError: a solver name :func:`taskstack.available_solvers` does not list.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, scenario: str = "reach", robot: str = "panda", mode: str = "strict",
                 reward_type: str = "dense", action_mode: str = "references", control: str = "torque",
                 render_mode: str | None = None, physics_dt: float = 0.005, control_dt: float = 0.05,
                 control_steps: int = 2, distance_threshold: float = 0.02, gaze_threshold_deg: float = 5.0,
                 blend_time: float = 0.1, render_size: tuple[int, int] = (320, 240), solver: str = ts.DEFAULT_SOLVER,
                 success_speed: float = 0.1, reference: str = "workspace"):
        _check_choice("scenario", scenario, SCENARIOS)
        if robot not in ENV_ROBOTS:
            raise ts.UnknownRobotError(robot, ENV_ROBOTS, hint="robots with an environment setup (a RobotSetup)")
        _check_choice("mode", mode, STACK_MODES)
        _check_choice("reward_type", reward_type, REWARD_TYPES)
        _check_choice("action_mode", action_mode, ACTION_MODES)
        _check_choice("reference", reference, REFERENCES)
        _check_choice("control", control, CONTROL_MODES)
        _check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        physics_dt = _check_positive("physics_dt", physics_dt, "s")
        control_dt = _check_positive("control_dt", control_dt, "s")
        success_speed = _check_positive("success_speed", success_speed, "m/s")
        distance_threshold = _check_positive("distance_threshold", distance_threshold, "m")
        gaze_threshold_deg = _check_positive("gaze_threshold_deg", gaze_threshold_deg, "deg")
        blend_time = _check_positive("blend_time", blend_time, "s", allow_zero=True)
        control_steps = _check_count("control_steps", control_steps)
        substeps = round(control_dt / physics_dt)
        if substeps < 1 or abs(substeps * physics_dt - control_dt) > 1e-9:
            # Checked here too (TrackedExecution does): before a PyBullet client is opened for nothing.
            raise ValueError(f"control_dt={control_dt} s must be a multiple of physics_dt={physics_dt} s")
        render_size = _check_render_size(render_size)
        check_solver(solver)
        self.solver = solver
        self.scenario = SCENARIOS[scenario]
        #: The robot's setup record (home posture, camera, workspace, scene scale) and its tool frame.
        self.setup = robot_setup(robot)
        self.hand = KNOWN_ROBOTS[robot].end_frame
        self.robot_name = robot
        self.mode = mode
        self.reward_type = reward_type
        self.action_mode = action_mode
        self.reference = reference
        self.render_mode = render_mode
        self.render_size = render_size
        self.distance_threshold = float(distance_threshold)
        self.gaze_threshold_deg = float(gaze_threshold_deg)
        self.success_speed = float(success_speed)
        self.control_dt = float(control_dt)
        self.control_steps = int(control_steps)
        #: Simulated time of one env step (s).
        self.dt = self.control_dt * self.control_steps
        self.low = np.asarray(self.setup.workspace.low, dtype=float)
        self.high = np.asarray(self.setup.workspace.high, dtype=float)

        self.robot = ts.load_robot(robot)
        self.q0 = self.robot.configuration(self.setup.home)
        self._hand_id = self.robot.frame_id(self.hand)
        self.start = self.robot.update(self.q0).frame(self._hand_id).position.copy()
        #: What the execution steps: the switching controller (references mode) or the joint PD (joint mode).
        self._controller: ts.SwitchingController | JointTargetController
        self._build_controller(blend_time, physics_dt)
        self.world = PyBulletWorld(self.robot, render_mode=render_mode, time_step=physics_dt)
        self.execution = TrackedExecution(self._controller, self.world, self.control_dt, control=control)
        self._build_spaces()
        self.scene: SceneSample = SceneSample(self.start.copy(), self.start.copy())
        self._time = 0.0
        self._last_status: dict[str, str] = {}
        self._last_slack: dict[str, float] = {}
        self._collision = False
        self._floor_collision = False
        self._excess = LimitExcess(0.0, 0.0)
        self._closed = False
        self._needs_reset = True

    # ----------------------------------------------------------------- set-up
    def _build_controller(self, blend_time: float, physics_dt: float) -> None:
        robot, sc = self.robot, self.scenario
        self.reach = ts.PositionTask(robot, self.hand, self.start, kp=25.0, name="reach")
        self.posture = ts.PostureTask(robot, self.q0, kp=1.0, name="posture")
        self.gaze = ts.GazeTask(robot, self.start + [0.1, 0.0, -0.3], kp=25.0, name="gaze") if sc.gaze else None
        self.panel = None
        self.avoid = None
        self.meter = None
        if sc.avoid:
            self.panel_size = panel_size(self.setup)
            self.panel = Obstacle.box(self.panel_size, pin.SE3(np.eye(3), self.start + [0.0, 0.0, 1.0]), name="panel")
            self.avoid = CollisionDistance(robot, [self.panel], self_collision=False, safety_distance=SAFETY_DISTANCE,
                                           influence_distance=INFLUENCE_DISTANCE, name="avoid")
            # Robot–obstacle distances for info and the collision flag (the avoidance term's own pairs).
            self.meter = self.avoid
        # The floor is an obstacle of every stack, above every task: the links that can move towards it (those
        # past the first joint, which turns about the vertical) keep their capsules off it.
        self.floor_guard = floor_guard(robot)
        self.phases = sc.phases
        terms = {"reach": self.reach, "gaze": self.gaze, "avoid": self.avoid}
        # The margin keeps the joints as far inside their URDF limits as the physics' substeps can carry them
        # past the QP's one-step Euler prediction in one period (taskstack.envs.tracking.substep_position_gap): without
        # it a joint braking onto its limit crossed it (up to 1.9 mrad), and PyBullet's joint-limit
        # constraint kicked the neighbouring joints past their speed limits.
        self.joint_bounds = ts.JointBounds(robot, self.control_dt, acceleration_limit=ACCELERATION_LIMIT,
                                           position_margin=substep_position_gap(self.control_dt, physics_dt,
                                                                                ACCELERATION_LIMIT))
        self.torque_limits = TorqueLimits(robot)
        stacks = build_stacks(robot, self.phases, terms, self.posture, self.floor_guard,
                              [self.joint_bounds, self.torque_limits], mode=self.mode, solver=self.solver,
                              epsilon=STACK_EPSILON)
        self.stacks = stacks
        if self.action_mode == "joint":
            # Targets stay 0.05 rad inside the URDF limits: the PD's overshoot must not reach them (a continuous
            # joint's (cos, sin) coordinates have no limits).
            bounded = robot.bounded_coordinates()
            self._joint_lower = np.where(bounded, robot.lower_position_limit + 0.05, -np.inf)
            self._joint_upper = np.where(bounded, robot.upper_position_limit - 0.05, np.inf)
            self._controller = JointTargetController(robot, self.q0, bounds=self.joint_bounds)
            self.switching = None
        else:
            transitions = [ts.Transition("*", p, ts.Command(p), blend=blend_time) for p in self.phases]
            self.switching = ts.SwitchingController(robot, stacks, transitions, initial=self.phases[0],
                                                    dt=self.control_dt)
            self._controller = self.switching

    def _build_spaces(self) -> None:
        nq, nv, sc = self.robot.nq, self.robot.nv, self.scenario
        fields = [("hand_position", 3), ("hand_velocity", 3), ("q", nq), ("v", nv)]
        if sc.gaze:
            fields += [("inspect", 3), ("camera_axis", 3), ("gaze_error", 1)]
        if sc.avoid:
            fields += [("panel_centre", 3), ("panel_velocity", 3), ("panel_half_extents", 3), ("min_distance", 1)]
        if len(self.phases) > 1:
            fields.append(("phase", len(self.phases)))
        #: Where each quantity sits in the ``observation`` vector (name → slice); units in the module docstring.
        self.observation_layout: dict[str, slice] = {}
        start = 0
        for name, size in fields:
            self.observation_layout[name] = slice(start, start + size)
            start += size
        obs_dim = start
        bound = OBSERVATION_BOUND
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-bound, bound, (obs_dim,), np.float64),
            "achieved_goal": spaces.Box(-bound, bound, (3,), np.float64),
            "desired_goal": spaces.Box(-bound, bound, (3,), np.float64),
        })
        #: Where each block sits in the action vector (name → slice): the scenario's references blocks
        #: (:meth:`taskstack.envs.scenes.Scenario.action_layout`), or ``joint_step`` in the joint action mode.
        self.action_layout: dict[str, slice] = ({"joint_step": slice(0, nv)} if self.action_mode == "joint"
                                                else sc.action_layout())
        n_act = max(block.stop for block in self.action_layout.values())
        self.action_space = spaces.Box(-1.0, 1.0, (n_act,), np.float32)

    def _joint_controller(self) -> JointTargetController:
        """The joint PD of the joint action mode (a RuntimeError in the references mode: a bug of the caller)."""
        if not isinstance(self._controller, JointTargetController):
            raise RuntimeError(f"the {self.action_mode!r} action mode has no joint target controller")
        return self._controller

    def _switching(self) -> ts.SwitchingController:
        """The switching controller of the references action mode (a RuntimeError in the joint mode)."""
        if self.switching is None:
            raise RuntimeError(f"the {self.action_mode!r} action mode has no switching controller")
        return self.switching

    @property
    def phase(self) -> str:
        """Active phase (priority ordering); ``"joint"`` in the joint action mode."""
        return self.switching.phase if self.switching is not None else "joint"

    # ------------------------------------------------------------------ scene
    def _move_obstacles(self, t: float) -> None:
        if self.panel is None or (t > 0.0 and not self.scene.moving):
            return
        centre, velocity = self.scene.panel_state(t)
        self.panel.set_pose(pin.SE3(self.scene.panel_rotation, centre))
        self.panel.set_velocity(velocity)

    # ------------------------------------------------------------ observation
    def _measure(self):
        q, v = self.world.measured_state()
        kin = self.robot.update(q, v)
        fs = kin.frame(self._hand_id)
        return q, v, kin, fs.position.copy(), fs.rotation.dot(fs.velocity[:3])

    def _observe(self) -> tuple[dict, dict]:
        q, v, kin, hand, hand_vel = self._measure()
        parts = [hand, hand_vel, q, v]
        gaze_err = 0.0
        if self.gaze is not None:
            # The error is measured against the inspection point, not the (offset) target the camera aims at.
            gaze_err = self.gaze.gaze_angle(kin, self.scene.inspect)
            _, axis, _ = self.gaze.camera_pose(kin)
            parts += [self.scene.inspect, axis, [gaze_err]]
        self._floor_collision = self._floor_collision or self.world.floor_distance(FLOOR_SEARCH) <= 0.0
        self._collision = self._collision or self._floor_collision
        min_d = np.inf
        if self.panel is not None:
            min_d = self._panel_distance(kin)
            parts += [self.panel.position, self.panel.linear_velocity, self._panel_half_extents, [min(min_d, 1.0)]]
            self._collision = self._collision or min_d <= 0.0
        if len(self.phases) > 1:
            parts.append(np.asarray([p == self.phase for p in self.phases], dtype=float))
        vector = np.clip(np.concatenate(parts), -OBSERVATION_BOUND, OBSERVATION_BOUND)
        obs = {"observation": vector, "achieved_goal": hand,
               "desired_goal": self.scene.goal.copy()}
        reach_err = float(np.linalg.norm(hand - self.scene.goal))
        gaze_deg = float(np.degrees(gaze_err))
        speed = float(np.linalg.norm(hand_vel))
        success = (reach_err < self.distance_threshold and speed < self.success_speed
                   and gaze_deg < self.gaze_threshold_deg and not self._collision)
        info = {"reach_error_m": reach_err, "hand_speed_m_s": speed, "gaze_error_deg": gaze_deg,
                "min_distance_m": min(min_d, 1e3), "collision": bool(self._collision),
                "floor_collision": bool(self._floor_collision),
                "qp_status": dict(self._last_status), "qp_slack": dict(self._last_slack), "phase": self.phase,
                "tracking_error_rad": self.execution.tracking_error(q), "is_success": bool(success),
                "joint_speed_ratio_max": self._excess.speed_ratio,
                "joint_position_excess_rad": self._excess.position_excess_rad}
        return obs, info

    def _panel_distance(self, kin) -> float:
        """Smallest robot–panel distance (m) at the kinematics ``kin`` (the avoid scenarios' meter)."""
        if self.meter is None:
            raise RuntimeError(f"the {self.scenario.name!r} scenario has no panel distance meter")
        return float(self.meter.distance(kin))

    # ----------------------------------------------------------------- reward
    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Reward of (batches of) goals, consistent with :meth:`step` (module docstring).

        Args:
            achieved_goal, desired_goal: (..., 3) hand positions and goals (m).
            info: One info dict, or an array/list of them (one per goal, as SB3's HER passes).
        """
        achieved, desired = np.asarray(achieved_goal, dtype=float), np.asarray(desired_goal, dtype=float)
        d = np.linalg.norm(achieved - desired, axis=-1)
        gaze_deg = self._info_values(info, "gaze_error_deg", d.shape)
        collision = self._info_values(info, "collision", d.shape)
        if self.reward_type == "sparse":
            speed = self._info_values(info, "hand_speed_m_s", d.shape)
            success = ((d < self.distance_threshold) & (speed < self.success_speed)
                       & (gaze_deg < self.gaze_threshold_deg) & (collision == 0))
            reward = -(~success).astype(float)
        else:
            reward = -d - GAZE_WEIGHT * np.radians(gaze_deg)
        reward = reward - COLLISION_PENALTY * collision
        return float(reward) if reward.ndim == 0 else reward

    @staticmethod
    def _info_values(info, key: str, shape) -> np.ndarray:
        if info is None:
            return np.zeros(shape)
        if isinstance(info, dict):
            return np.full(shape, float(info.get(key, 0.0)))
        values = np.array([float(i.get(key, 0.0)) for i in np.ravel(np.asarray(info, dtype=object))])
        return values.reshape(shape)

    # --------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: a new scene from the env's generator, the robot at rest at ``q0``.

        Raises:
            gymnasium.error.ClosedEnvironmentError: after :meth:`close`.
            ValueError: ``options`` other than ``None`` or empty (this env takes none).
        """
        self._check_open("reset")
        if options:
            raise ValueError(f"TaskStackEnv.reset takes no options, got {options!r}")
        super().reset(seed=seed)
        self.scene = self._sample_clear_scene()
        self._time = 0.0
        self._collision = False
        self._floor_collision = False
        self._last_status = {}
        self._last_slack = {}
        self._move_obstacles(0.0)
        if self.panel is not None:
            rotation = self.scene.panel_rotation
            if rotation is None:
                raise RuntimeError(f"the {self.scenario.name!r} scene sampler drew a panel scene without a rotation")
            # Half extents along the world axes (the panels are axis-aligned: |R| h is exact).
            self._panel_half_extents = np.abs(rotation).dot(0.5 * self.panel_size)
            self.world.sync_obstacles([self.panel])
        self.execution.reset(self.q0)
        self._excess = self.execution.last_excess
        for stack in self.stacks.values():
            stack.reset_solvers()  # warm starts would carry the last episode into this one
        if self.switching is not None:
            self.switching.reset()
        else:
            self._joint_controller().set_target(self.q0)
        self.reach.set_target(self.start)
        self.world.set_point_marker("goal", self.scene.goal, rgba=(0.2, 0.8, 0.3, 0.9))
        if self.gaze is not None:
            self.gaze.set_gaze_target(self.scene.inspect)
            self.world.set_point_marker("inspect", self.scene.inspect, radius=0.015, rgba=(0.2, 0.4, 0.9, 0.9))
        self._needs_reset = False
        return self._observe()

    def _sample_clear_scene(self) -> SceneSample:
        """A scene whose obstacles keep ``START_CLEARANCE`` from the robot at ``q0`` (redrawn until they do)."""
        for _ in range(100):
            scene = sample_scene(self.scenario, self.setup, self.start, self.np_random)
            if self.panel is None:
                return scene
            self.scene = scene
            self._move_obstacles(0.0)
            if self._panel_distance(self.robot.update(self.q0)) >= START_CLEARANCE:
                return scene
        raise RuntimeError(f"no {self.scenario.name} scene with {START_CLEARANCE} m start clearance in 100 draws "
                           f"for robot {self.robot_name!r}: its setup does not fit the scene geometry")

    def _apply_action(self, action: np.ndarray) -> None:
        layout = self.action_layout
        if self.action_mode == "joint":
            lo, hi = self._joint_lower, self._joint_upper
            joints = self._joint_controller()
            step = JOINT_STEP * action[layout["joint_step"]]
            if self.robot.nq == self.robot.nv:
                target = joints.target + step
            else:  # continuous joints: the step moves along their unit circle
                target = pin.integrate(self.robot.model, joints.target, step)
            joints.set_target(np.clip(target, lo, hi))
            return
        reference = action[layout["reference"]]
        if self.reference == "goal_offset":
            self.reach.set_target(np.clip(self.scene.goal + REFERENCE_OFFSET * reference, self.low, self.high))
        else:
            self.reach.set_target(self.low + 0.5 * (reference + 1.0) * (self.high - self.low))
        if "gaze_offset" in layout:
            if self.gaze is None:
                raise RuntimeError(f"the action layout has a gaze_offset block but the {self.scenario.name!r} "
                                   f"scenario has no gaze task")
            self.gaze.set_gaze_target(self.scene.inspect + GAZE_OFFSET * action[layout["gaze_offset"]])
        if "phase_scores" in layout:
            switching = self._switching()
            best = self.phases[int(np.argmax(action[layout["phase_scores"]]))]
            if best != switching.phase:
                switching.command(best)

    def step(self, action):
        """One high-level decision: set references/switches, run ``control_steps`` control steps.

        Raises:
            gymnasium.error.ClosedEnvironmentError: after :meth:`close`.
            gymnasium.error.ResetNeeded: before the first :meth:`reset` (the unwrapped env has no
                ``OrderEnforcing`` wrapper to say so).
            TypeError, ValueError: a bad action (:func:`check_action`).
        """
        self._check_open("step")
        if self._needs_reset:
            raise gym.error.ResetNeeded("call reset() before step(): the episode has not started")
        self._apply_action(check_action(action, self.action_space))
        worst: dict[str, str] = {}
        slack: dict[str, float] = {}
        excess = LimitExcess(0.0, 0.0)
        for _ in range(self.control_steps):
            self._move_obstacles(self._time)
            q, v = self.world.measured_state()
            out = self.execution.control_step(q, v)
            excess = excess.worst(self.execution.last_excess)
            for level, status, level_slack in self._level_statuses(out):
                if worst.get(level, "optimal") == "optimal":
                    worst[level] = status
                slack[level] = max(slack.get(level, 0.0), level_slack)
            self._time += self.control_dt
            self._floor_collision = self._floor_collision or self.world.floor_distance(FLOOR_SEARCH) <= 0.0
            if self.avoid is not None and not self._collision:
                # The state this control step started from (the QP updated the kinematics there; the joint
                # mode has no QP). Pairs outside the influence distance cannot touch: the avoidance term's
                # own rows suffice.
                kin = self.robot.kinematics if self.switching is not None else self.robot.update(q, v)
                _, d, _ = self.avoid.rates(kin)
                self._collision = bool(d.size) and float(d.min()) <= 0.0
        self._move_obstacles(self._time)
        if self.panel is not None:
            self.world.sync_obstacles([self.panel])
        self._last_status = worst
        self._last_slack = slack
        self._excess = excess
        obs, info = self._observe()
        reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        terminated = bool(info["is_success"] or info["collision"])
        return obs, float(reward), terminated, False, info

    @staticmethod
    def _level_statuses(out):
        stack = getattr(out, "stack", None)
        if stack is None:
            return [("joint", str(out.status), 0.0)]
        return [(lvl.name, str(lvl.status), float(lvl.slack)) for lvl in stack.levels]

    def render(self):
        """An RGB frame (``rgb_array``, headless TinyRenderer); ``human`` mode draws itself.

        Raises:
            gymnasium.error.ClosedEnvironmentError: after :meth:`close`.
        """
        self._check_open("render")
        if self.render_mode == "rgb_array":
            width, height = self.render_size
            # A three-quarter view from the goal's side of the arm (mirrored with the goal): the panel
            # does not hide the hand going over it.
            side = 1.0 if self.scene.goal[1] >= self.start[1] else -1.0
            scale = self.setup.scene_scale  # the view scales with the scene
            return self.world.render(width=width, height=height, target=(scale * 0.4, 0.0, scale * 0.4),
                                     distance=scale * 1.25, yaw=90.0 + side * 55.0, pitch=-25.0)
        return None

    def _check_open(self, call: str) -> None:
        if getattr(self, "_closed", False):
            raise gym.error.ClosedEnvironmentError(
                f"{call}() on a closed TaskStack env: close() disconnected its PyBullet client; make a new env")

    def close(self):
        """Disconnect PyBullet; safe to call twice. ``reset``, ``step`` and ``render`` raise afterwards."""
        self._closed = True
        if hasattr(self, "world"):
            self.world.close()
