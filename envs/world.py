"""A thin PyBullet world around one fixed-base arm of taskstack.

One physics client per world: ``DIRECT`` unless ``render_mode="human"``
(never a GUI in tests or CI). The robot is the example-robot-data URDF that
taskstack's :class:`~taskstack.robots.RobotModel` was built from, its
``package://`` URIs resolved through the installed example-robot-data share
directory, with a fixed base. The controlled joints are mapped by name to
PyBullet joint indices; locked joints (the Panda's fingers) are held at
their lock positions. PyBullet's default velocity motors are disabled on
the controlled joints so that torques act alone.

Joint coordinates: the world takes and returns the controlled joints' state in
taskstack's (pinocchio's) coordinates, ``q`` of shape (nq,) and ``v`` of shape
(nv,), in model order. A 1-DoF joint (revolute: rad, prismatic: m) is the same
number in both. A continuous joint (URDF ``continuous``; pinocchio's
unit-circle joint, 2 coordinates and 1 velocity) is one revolute joint without
limits in PyBullet, whose joint state is an angle θ (rad, unbounded: it counts
whole turns); its ``q`` pair is ``(cos θ, sin θ)`` and its velocity θ̇ (rad/s)
is the same in both. The conversions are :meth:`taskstack.robots.RobotModel.angles`
and :meth:`~taskstack.robots.RobotModel.configuration`. Robots whose joints are
all 1-DoF take a path without conversion (q is PyBullet's joint state itself).
Other joint kinds (spherical, planar, free) are rejected.

Obstacles of a :mod:`taskstack.collision` scene are mirrored as bodies
(collision-free markers: the QP avoids them, the physics does not need to
push back), and :meth:`PyBulletWorld.sync_obstacles` copies their poses.
The floor (the plane z = 0) is such a marker for the robot too: no link
collides with it, and :meth:`PyBulletWorld.floor_distance` measures how close
the moving links are (PyBullet's closest points of their collision shapes).
A rigid floor made contact an uncontrolled input: a link striking it took an
impulse that spun the arm's joints up to 3.3× their speed limits (a UR5
wrist joint went from 0.47× to 1.9× its limit within one 5 ms substep),
which no controller acting on the measured state can prevent; touching the
floor is measured instead (the environments end the episode on it as on any
collision).

Units: rad, rad/s, N·m; PyBullet's time step in s.
"""

from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np
import pinocchio as pin

from taskstack.exceptions import InvalidParameterError
from taskstack.robots import RobotModel, example_robot_data_share

RENDER_MODES = (None, "rgb_array", "human")


def _pybullet():
    """The ``pybullet`` module, imported lazily (``from taskstack import envs`` must stay cheap); its first
    import prints a build-time banner from C to stderr, which goes to /dev/null instead."""
    import sys

    if "pybullet" not in sys.modules:
        from taskstack._quiet import quiet_native_output

        with quiet_native_output(2):
            import pybullet  # noqa: F401
    import pybullet

    return pybullet


class PyBulletWorld:
    """PyBullet client with the robot (fixed base), an optional floor, and obstacle markers.

    Args:
        robot: The taskstack robot; its URDF is loaded.
        render_mode: ``None``/``"rgb_array"`` (``DIRECT``) or ``"human"`` (GUI).
        time_step: Physics step (s), default 1 ms.
        gravity: Gravity vector (m/s²) in the world frame.
        floor: Add a static ground plane at z = 0 (collision-free for the robot; see :meth:`floor_distance`).

    Attributes:
        body: PyBullet body id of the robot.
        joint_indices: PyBullet joint index of each controlled joint, in taskstack's v order.
        moving_links: PyBullet link indices that move with some joint (the links not welded to the base).

    Raises:
        InvalidParameterError: unknown render mode, a controlled joint PyBullet does not list,
            or a controlled joint that is neither 1-DoF nor continuous (module docstring).
    """

    def __init__(self, robot: RobotModel, *, render_mode: str | None = None, time_step: float = 1e-3,
                 gravity=(0.0, 0.0, -9.81), floor: bool = True):
        if render_mode not in RENDER_MODES:
            raise InvalidParameterError(f"unknown render_mode {render_mode!r}; valid: {RENDER_MODES}")
        unsupported = [f"{name} ({joint.shortname()}: nq={joint.nq}, nv={joint.nv})"
                       for name, joint in zip(robot.joint_names, robot.model.joints[1:])
                       if (joint.nq, joint.nv) not in ((1, 1), (2, 1))]
        if unsupported:
            raise InvalidParameterError(f"robot {robot.name!r}: the joints {unsupported} have no PyBullet joint state; "
                                        "only 1-DoF joints (nq = nv = 1) and continuous joints (nq = 2, nv = 1) "
                                        "are mapped to PyBullet")
        #: Velocity indices of the continuous joints (empty: every q coordinate is PyBullet's joint state itself).
        self._continuous = np.array([joint.idx_v for joint in robot.model.joints[1:] if joint.nq == 2], dtype=int)
        if render_mode == "human" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # PyBullet's GUI client calls exit() when it cannot reach a display: fail clearly instead.
            raise InvalidParameterError('render_mode="human" needs a display (DISPLAY is not set); '
                                        'use render_mode="rgb_array" for headless rendering')
        p = _pybullet()
        self._p = p
        self.robot = robot
        self.render_mode = render_mode
        self.time_step = float(time_step)
        self._client = p.connect(p.GUI if render_mode == "human" else p.DIRECT)
        self._closed = False
        cid = self.client
        p.setAdditionalSearchPath(str(example_robot_data_share()), physicsClientId=cid)
        p.setGravity(*gravity, physicsClientId=cid)
        p.setTimeStep(self.time_step, physicsClientId=cid)
        self.floor = None
        if floor:
            plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
            self.floor = p.createMultiBody(0, plane, physicsClientId=cid)
        flags = p.URDF_USE_INERTIA_FROM_FILE
        if render_mode is None:
            # Nothing is drawn: skip the visual meshes (parsing the .dae files is ~0.4 s of a 0.4 s load).
            flags |= p.URDF_IGNORE_VISUAL_SHAPES
        from taskstack._quiet import quiet_native_output

        with quiet_native_output(1, 2):  # Bullet's importer warns from C about links without inertia (fixed below)
            self.body = p.loadURDF(str(robot.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        by_name = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=cid)):
            info = p.getJointInfo(self.body, j, physicsClientId=cid)
            by_name[info[1].decode()] = j
        missing = [n for n in robot.joint_names if n not in by_name]
        if missing:
            raise InvalidParameterError(f"PyBullet's model of {robot.urdf_path.name} has no joints {missing}; "
                                        f"it lists {sorted(by_name)}")
        self.joint_indices = [by_name[n] for n in robot.joint_names]
        self._match_model(robot)
        self.moving_links = self._moving_links()
        self._moving = frozenset(self.moving_links)
        if self.floor is not None:
            # The floor is a marker for the robot: no link collides with it (module docstring).
            for link in range(-1, p.getNumJoints(self.body, physicsClientId=cid)):
                p.setCollisionFilterPair(self.body, self.floor, link, -1, 0, physicsClientId=cid)
        self._locked = [(by_name[n], float(q[0])) for n, q in robot.locked_joints.items() if n in by_name]
        # Torque control: switch off the default velocity motors of the controlled joints.
        p.setJointMotorControlArray(self.body, self.joint_indices, p.VELOCITY_CONTROL,
                                    forces=[0.0] * len(self.joint_indices), physicsClientId=cid)
        for j, value in self._locked:
            p.resetJointState(self.body, j, value, 0.0, physicsClientId=cid)
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=value, force=1e3,
                                    physicsClientId=cid)
        self._effort_high = np.asarray(robot.effort_limit, dtype=float)
        self._effort_low = -self._effort_high
        self._markers: dict[int, int] = {}
        self._points: dict[str, int] = {}

    def _moving_links(self) -> list[int]:
        """Links whose chain to the base has a non-fixed joint (PyBullet's link i hangs on joint i)."""
        p, cid = self._p, self.client
        parents, moves = {}, {}
        for j in range(p.getNumJoints(self.body, physicsClientId=cid)):
            info = p.getJointInfo(self.body, j, physicsClientId=cid)
            parents[j], moves[j] = info[16], info[2] != p.JOINT_FIXED

        def moving(j):
            return j >= 0 and (moves[j] or moving(parents[j]))

        return [j for j in parents if moving(j)]

    # ------------------------------------------------------------------ state
    def reset(self, q, v=None) -> None:
        """Put the controlled joints at (q, v) and the locked ones at their lock positions, at rest.

        Args:
            q: Configuration, shape (nq,) (module docstring: rad or m per 1-DoF joint, ``(cos θ, sin θ)`` per
                continuous joint, whose PyBullet angle becomes θ in (−π, π]).
            v: Joint velocities (rad/s or m/s), shape (nv,); default zeros.

        Raises:
            InvalidParameterError: a wrong shape, a non-finite value, or a continuous joint's pair off the
                unit circle (``abs(‖(c, s)‖ − 1) > 1e-6``: it names no angle).
        """
        q, v = self.robot.check_configuration(q, v)
        if self._continuous.size:
            if not pin.isNormalized(self.robot.model, q, 1e-6):
                raise InvalidParameterError(f"q={q} is not a configuration of robot {self.robot.name!r}: the "
                                            "(cos, sin) pair of a continuous joint must have norm 1")
            q = self.robot.angles(q)
        for j, qi, vi in zip(self.joint_indices, q, v):
            self._p.resetJointState(self.body, j, float(qi), float(vi), physicsClientId=self.client)
        for j, value in self._locked:  # the held joints too: a reset must not depend on the past
            self._p.resetJointState(self.body, j, value, 0.0, physicsClientId=self.client)

    def _joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's joint positions (rad or m; a continuous joint's angle, unbounded) and velocities, shape (nv,)."""
        states = self._p.getJointStates(self.body, self.joint_indices, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def measured_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) of the controlled joints as PyBullet has them: q of shape (nq,) in taskstack's coordinates
        (module docstring: rad or m, ``(cos θ, sin θ)`` of a continuous joint's angle θ), v (rad/s or m/s) of
        shape (nv,)."""
        q, v = self._joint_states()
        if self._continuous.size:
            q = self.robot.configuration(q)
        return q, v

    def apply_torques(self, tau) -> None:
        """Joint torques (N·m) for the next physics steps, clipped to the URDF effort limits."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.robot.nv,) or not math.isfinite(tau.sum()):  # the sum is finite iff every entry is
            raise InvalidParameterError(f"torques must be {self.robot.nv} finite values, got {tau}")
        tau = np.minimum(np.maximum(tau, self._effort_low), self._effort_high)  # runs every physics step
        self._p.setJointMotorControlArray(self.body, self.joint_indices, self._p.TORQUE_CONTROL,
                                          forces=tau.tolist(), physicsClientId=self.client)

    def apply_position_targets(self, q, v=None) -> None:
        """PyBullet position motors on the controlled joints, forces up to the effort limits.

        Args:
            q: Target configuration, shape (nq,), in taskstack's coordinates (module docstring).
            v: Target velocities (rad/s or m/s), shape (nv,); default zeros.

        A continuous joint's target angle is put within π of its present PyBullet angle: the motor drives the
        angle error θ* − θ without wrapping it, so a target across ±π would send the joint the long way round.
        """
        q, v = self.robot.check_configuration(q, v)
        if self._continuous.size:
            q = self.robot.angles(q)
            c = self._continuous
            now = self._joint_states()[0][c]
            turn = q[c] - now
            q[c] = now + (turn - 2.0 * np.pi * np.round(turn / (2.0 * np.pi)))  # θ + (θ* − θ wrapped into [−π, π])
        self._p.setJointMotorControlArray(self.body, self.joint_indices, self._p.POSITION_CONTROL,
                                          targetPositions=q.tolist(), targetVelocities=v.tolist(),
                                          forces=self.robot.effort_limit.tolist(), physicsClientId=self.client)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` time steps."""
        for _ in range(int(n)):
            self._p.stepSimulation(physicsClientId=self.client)

    def link_pose(self, link: str) -> pin.SE3:
        """World pose of a URDF link's frame as PyBullet computes it."""
        p = self._p
        for j in range(p.getNumJoints(self.body, physicsClientId=self.client)):
            if p.getJointInfo(self.body, j, physicsClientId=self.client)[12].decode() == link:
                st = p.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=self.client)
                pos, quat = st[4], st[5]  # URDF link frame (not the inertial frame)
                return pin.SE3(pin.Quaternion(quat[3], *quat[:3]).toRotationMatrix(), np.array(pos))
        raise InvalidParameterError(f"PyBullet body has no link {link!r}")

    def floor_distance(self, max_distance: float = 1.0) -> float:
        """Smallest distance (m) between a moving link's collision shapes and the floor; ≤ 0 when touching.

        Args:
            max_distance: Search radius (m), > 0; returned when no moving link is closer (a small radius
                is cheaper: PyBullet reports fewer points).

        Raises:
            InvalidParameterError: the world has no floor, or ``max_distance`` is not finite and > 0.
        """
        if self.floor is None:
            raise InvalidParameterError("this world was made with floor=False: it has no floor distance")
        if not (isinstance(max_distance, (int, float)) and math.isfinite(max_distance) and max_distance > 0):
            raise InvalidParameterError(f"max_distance must be finite and > 0 (m), got {max_distance!r}")
        points = self._p.getClosestPoints(self.body, self.floor, float(max_distance), physicsClientId=self.client)
        return min((pt[8] for pt in points if pt[3] in self._moving), default=float(max_distance))

    def _match_model(self, robot: RobotModel) -> None:
        """Make PyBullet's multibody the controller's model: no joint damping (pinocchio's dynamics, which the
        computed torque inverts, has none; the xArm7's URDF damping of 2–10 N·m·s/rad made its light links
        unstable at a 5 ms step), and links without URDF inertial data nearly massless (1e-6 kg, as in
        pinocchio, where they have none; PyBullet gives them 1 kg and 1 kg·m²)."""
        import xml.etree.ElementTree as ET

        p, cid = self._p, self.client
        bare = {link.get("name") for link in ET.parse(str(robot.urdf_path)).getroot().findall("link")
                if link.find("inertial") is None}
        for j in range(p.getNumJoints(self.body, physicsClientId=cid)):
            p.changeDynamics(self.body, j, jointDamping=0.0, physicsClientId=cid)
            if p.getJointInfo(self.body, j, physicsClientId=cid)[12].decode() in bare:
                p.changeDynamics(self.body, j, mass=1e-6, localInertiaDiagonal=[1e-9] * 3, physicsClientId=cid)

    # -------------------------------------------------------------- obstacles
    def sync_obstacles(self, obstacles: Sequence) -> None:
        """Create (first call) and move marker bodies for :class:`taskstack.collision.Obstacle` s."""
        p, cid = self._p, self.client
        for ob in obstacles:
            marker = self._markers.get(id(ob))
            pose = ob.shape_pose
            if marker is None:
                marker = p.createMultiBody(0, -1, self._visual(ob.shape), physicsClientId=cid)
                self._markers[id(ob)] = marker
            quat = pin.Quaternion(pose.rotation)
            p.resetBasePositionAndOrientation(marker, pose.translation.tolist(),
                                              [quat.x, quat.y, quat.z, quat.w], physicsClientId=cid)

    def _visual(self, shape) -> int:
        """A PyBullet visual shape for a taskstack primitive (capsule and cylinder axes are z in both)."""
        p, cid, color = self._p, self.client, [0.9, 0.3, 0.2, 0.8]
        if shape.kind == "sphere":
            return p.createVisualShape(p.GEOM_SPHERE, radius=shape.radius, rgbaColor=color, physicsClientId=cid)
        if shape.kind == "box":
            return p.createVisualShape(p.GEOM_BOX, halfExtents=[0.5 * s for s in shape.size], rgbaColor=color,
                                       physicsClientId=cid)
        geom = p.GEOM_CAPSULE if shape.kind == "capsule" else p.GEOM_CYLINDER
        return p.createVisualShape(geom, radius=shape.radius, length=shape.length, rgbaColor=color,
                                   physicsClientId=cid)

    def set_point_marker(self, name: str, position, radius: float = 0.02, rgba=(0.2, 0.8, 0.3, 0.9)) -> None:
        """Show a point (a goal, an inspection point) as a collision-free sphere at ``position`` (m, world).

        The first call with a ``name`` creates the body; later calls move it.
        """
        p, cid = self._p, self.client
        pos = np.asarray(position, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise InvalidParameterError(f"marker {name!r} position must be 3 finite values (m), got {position!r}")
        body = self._points.get(name)
        if body is None:
            shape = p.createVisualShape(p.GEOM_SPHERE, radius=float(radius), rgbaColor=list(rgba), physicsClientId=cid)
            body = self._points[name] = p.createMultiBody(0, -1, shape, pos.tolist(), physicsClientId=cid)
        else:
            p.resetBasePositionAndOrientation(body, pos.tolist(), [0.0, 0.0, 0.0, 1.0], physicsClientId=cid)

    def point_marker_position(self, name: str) -> np.ndarray:
        """Position (m) of a point marker made by :meth:`set_point_marker`."""
        if name not in self._points:
            raise InvalidParameterError(f"no point marker {name!r}; markers: {sorted(self._points)}")
        pos, _ = self._p.getBasePositionAndOrientation(self._points[name], physicsClientId=self.client)
        return np.array(pos)

    def marker_position(self, obstacle) -> np.ndarray:
        """Position (m) of an obstacle's marker body."""
        pos, _ = self._p.getBasePositionAndOrientation(self._markers[id(obstacle)], physicsClientId=self.client)
        return np.array(pos)

    # -------------------------------------------------------------- rendering
    def render(self, width: int = 320, height: int = 240, target=(0.3, 0.0, 0.4), distance: float = 1.6,
               yaw: float = 50.0, pitch: float = -30.0) -> np.ndarray:
        """An RGB image (height, width, 3) uint8 from TinyRenderer (headless, shadows off).

        Raises:
            InvalidParameterError: the world was made with ``render_mode=None`` (no visual shapes loaded).
        """
        if self.render_mode is None:
            raise InvalidParameterError('this world was made with render_mode=None; use render_mode="rgb_array"')
        p = self._p
        view = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, 0.0, 2)
        proj = p.computeProjectionMatrixFOV(60.0, width / height, 0.05, 10.0)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, shadow=0, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    # ------------------------------------------------------------------ close
    @property
    def client(self) -> int:
        """The physics client id. Every method that talks to PyBullet reads it, so a closed world says so
        instead of PyBullet's "Not connected to physics server".

        Raises:
            RuntimeError: the world was closed.
        """
        if self._closed:
            raise RuntimeError("this PyBulletWorld is closed (its physics client was disconnected); make a new one")
        return self._client

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def close(self) -> None:
        """Disconnect the physics client; calling it again does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self._p.disconnect(physicsClientId=self._client)
            except self._p.error:  # already gone (e.g. the GUI window was closed by the user)
                pass

    def __del__(self):
        if not getattr(self, "_closed", True):
            self.close()
