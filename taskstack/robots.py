"""Robot models: example-robot-data arms by name, or any URDF by path.

The URDFs of example-robot-data 6 ship inside the installed distribution, under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots``; their
``package://example-robot-data/...`` URIs resolve against
``<site-packages>/cmeel.prefix/share``. :func:`example_robot_data_share` finds
that directory from the installed distribution's metadata, so loading works
from a wheel install and from a checkout alike.

Controlled joints: a robot may lock some joints (the Panda's fingers by
default) with ``pin.buildReducedModel``; the reduced model is what every task
and the QP see, so ``nv`` is the number of controlled velocity DoF.
"""

from __future__ import annotations

import importlib.metadata
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from ._validation import as_vector
from .exceptions import (
    AssetNotFoundError,
    InvalidParameterError,
    UnknownFrameError,
    UnknownJointError,
    UnknownRobotError,
)
from .kinematics import Kinematics


class CameraSpec(NamedTuple):
    """Where a robot's wrist camera sits (the data of :class:`taskstack.tasks.gaze.CameraMount`).

    Attributes:
        frame: Parent frame of the camera (a frame of the controlled model).
        position: Camera origin in ``frame`` (m).
        rpy: Roll, pitch, yaw (rad, ``pin.rpy`` convention) of the camera in ``frame``; its optical axis is the
            camera's z axis. ``(0, 0, 0)`` (default): the optical axis is ``frame``'s z axis.
    """

    frame: str
    position: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


class Workspace(NamedTuple):
    """Boxes (m, the robot's base frame = the world of the environments) a robot works in.

    Attributes:
        low, high: Corners of the box the reach reference lives in.
        goal_low, goal_high: Corners of the box of free-space goals (inside the first, where the hand can
            reach a point and look down at the table from it).
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    goal_low: tuple[float, float, float]
    goal_high: tuple[float, float, float]


@dataclass(frozen=True)
class RobotSetup:
    """How a task (the environments, the demos) uses an arm: everything an arm needs to join every env id.

    The tool frame is the robot's :attr:`RobotSpec.end_frame`; the environments derive every length of their
    scenes from ``workspace`` and ``scene_scale`` (``taskstack.envs.scenes``).

    Attributes:
        home: Start posture, one joint angle (rad) per controlled joint in model order (a continuous joint's
            angle too; :meth:`RobotModel.configuration` turns them into ``q``). The tool is above the
            table, its approach axis pointing down.
        camera: The wrist camera (its optical axis along the tool's approach axis).
        workspace: The reference and goal boxes.
        scene_scale: Length scale of the robot's scenes relative to the Panda's (1): panel, goal distances and
            the moving panel's stroke scale with it.
        panel_fraction: Where the avoid scenes' panel stands on the start→goal segment (fraction of the way,
            in (0, 1); default 0.5). The UR5's 0.55 keeps the panel 8 cm from its forearm at the start.

    Raises:
        InvalidParameterError: non-finite or empty boxes, a goal box outside the reference box, or a
            scale that is not finite and > 0, or a panel fraction outside (0, 1).
    """

    home: tuple[float, ...]
    camera: CameraSpec
    workspace: Workspace
    scene_scale: float = 1.0
    panel_fraction: float = 0.5

    def __post_init__(self):
        if not np.all(np.isfinite(self.home)):
            raise InvalidParameterError(f"home posture must be finite joint angles (rad), got {self.home!r}")
        if not isinstance(self.camera, CameraSpec):
            raise InvalidParameterError(f"camera must be a CameraSpec(frame, position, rpy), got {self.camera!r}")
        low, high, goal_low, goal_high = (np.asarray(b, dtype=float) for b in self.workspace)
        if any(b.shape != (3,) or not np.all(np.isfinite(b)) for b in (low, high, goal_low, goal_high)):
            raise InvalidParameterError(f"workspace boxes must be 3 finite coordinates (m), got {self.workspace!r}")
        if not (np.all(low < high) and np.all(goal_low < goal_high)
                and np.all(low <= goal_low) and np.all(goal_high <= high)):
            raise InvalidParameterError(f"workspace needs low < high and the goal box inside it, got {self.workspace!r}")
        if not (np.isfinite(self.scene_scale) and self.scene_scale > 0):
            raise InvalidParameterError(f"scene_scale must be finite and > 0, got {self.scene_scale!r}")
        if not 0.0 < self.panel_fraction < 1.0:
            raise InvalidParameterError(f"panel_fraction must lie in (0, 1), got {self.panel_fraction!r}")


@dataclass(frozen=True)
class RobotSpec:
    """Where an example-robot-data arm lives and how it is used by default.

    Attributes:
        urdf: URDF path relative to ``share/example-robot-data/robots``.
        end_frame: Default end-effector (tool) frame name (used by demos and the environments).
        locked_joints: Joints locked by default (fingers, grippers).
        srdf: SRDF path relative to the same directory, if the robot ships one.
        setup: Home posture, wrist camera, workspace and scene scale (:class:`RobotSetup`), if the robot has
            them: such a robot has a default camera (:func:`taskstack.default_camera`) and joins every
            environment id (:data:`SETUP_ROBOTS`).
    """

    urdf: str
    end_frame: str
    locked_joints: tuple[str, ...] = ()
    srdf: str | None = None
    setup: RobotSetup | None = None


#: Arms of example-robot-data known by name. A :class:`RobotSetup` is all an arm needs to join the environments
#: (and its test parameter: the tests parametrize over :data:`SETUP_ROBOTS`).
KNOWN_ROBOTS: dict[str, RobotSpec] = {
    "ur3": RobotSpec("ur_description/urdf/ur3_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf"),
    # UR5: its avoid scenes' goals lie on the -y side only (on the +y side they leave the workspace box,
    # taskstack.envs.scenes.avoid_sides); the panel at 55 % of the way keeps 8 cm from the forearm at the start.
    # Home: the tool at (0.525, 0.175, 0.30) m, pointing down as from the former home (0, -1.2, 1.4, -1.5, -1.5,
    # 0.3), whose tool stood at (0.608, 0.115, 0.303). From there the avoid goals lay ~0.71 m from the base axis,
    # near the end of the reach with the tool down: the arm arrived stretched, and the avoidance level held its
    # elbow at d_s beside the panel's near end, the hand 2-7 cm off the goal (4 of 60 static and 10 of 60 moving
    # scripted scenes failed, dev seeds 0-59; the moving panel pushed the elbow towards the floor). From here they
    # lie ~0.61 m away and the elbow stays bent above the panel (0 of the 120 failed; nearby starts 116-120).
    # Smaller scene scales (0.7, 0.8) fail every scene: the panel then holds the forearm, which lies ~10 cm on the
    # tool's -y side.
    "ur5": RobotSpec(
        "ur_description/urdf/ur5_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf",
        setup=RobotSetup(
            home=(0.108, -1.354, 1.613, -1.568, -1.472, 0.405),
            camera=CameraSpec("tool0", (0.0, 0.06, 0.02)),
            workspace=Workspace((0.25, -0.45, 0.1), (0.8, 0.55, 0.75), (0.35, -0.3, 0.15), (0.7, 0.45, 0.5)),
            panel_fraction=0.55,
        ),
    ),
    "ur10": RobotSpec("ur_description/urdf/ur10_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf"),
    "panda": RobotSpec(
        "panda_description/urdf/panda.urdf",
        "panda_hand_tcp",
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        srdf="panda_description/srdf/panda.srdf",
        setup=RobotSetup(
            home=(0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8),
            camera=CameraSpec("panda_hand", (0.05, 0.0, 0.04)),  # on the hand, along the gripper's approach axis
            workspace=Workspace((0.2, -0.55, 0.1), (0.8, 0.55, 0.85), (0.3, -0.35, 0.2), (0.6, 0.35, 0.6)),
        ),
    ),
    # xArm7: the tool 0.4 m ahead of and above the base, approach axis down, every joint >= 27 % of its range
    # from its limits; the Panda's boxes and scenes.
    "xarm7": RobotSpec(
        "xarm_description/urdf/xarm7.urdf", "link_eef", srdf="xarm_description/srdf/xarm7.srdf",
        setup=RobotSetup(
            home=(0.0, -0.25, 0.0, 0.91, 0.0, 1.16, 0.0),
            camera=CameraSpec("link_eef", (0.06, 0.0, 0.02)),
            workspace=Workspace((0.2, -0.55, 0.1), (0.8, 0.55, 0.85), (0.3, -0.35, 0.2), (0.6, 0.35, 0.6)),
        ),
    ),
    # Z1: a smaller arm (scenes at 0.6 of the Panda's); it points its tool down only below ~0.29 m (joint 4
    # is limited to ±87°); its approach axis is gripperStator's x, so the camera is pitched onto it.
    "z1": RobotSpec(
        "z1_description/urdf/z1.urdf", "gripperStator", locked_joints=("jointGripper",), srdf="z1_description/srdf/z1.srdf",
        setup=RobotSetup(
            home=(0.0, 1.821, -1.238, 0.988, 0.0, 0.0),
            camera=CameraSpec("gripperStator", (0.0, 0.0, 0.06), (0.0, 1.5707963267948966, 0.0)),
            workspace=Workspace((0.15, -0.45, 0.06), (0.65, 0.45, 0.6), (0.25, -0.25, 0.1), (0.45, 0.25, 0.35)),
            scene_scale=0.6,
        ),
    ),
    "so100": RobotSpec("so_arm_description/urdf/so100.urdf", "gripper", locked_joints=("gripper",)),
    "so101": RobotSpec("so_arm_description/urdf/so101.urdf", "gripper_frame_link", locked_joints=("gripper",)),
    # Kinova Jaco2 j2s6s200: joints 1, 4 and 6 continuous. Home: the tool 0.45 m ahead of the base at 0.4 m,
    # pointing down, the forearm level 0.26 m above it; joint 6 turned by π/2 so that the fingers spread along
    # the panel's width (across, they came within 3–6 cm of the panel at the start); the camera 6 cm radially
    # outward of the tool. Scene scale 0.7: at the goal the forearm passes over the panel's top edge, and its
    # capsule (4.5 cm) keeps 0.264 − 0.15·s − 0.045 − d_s of room there, 2 cm at s = 1 (21 of 30 scripted scenes
    # failed, dev seeds 0–29; 5 at 0.8, none at 0.7 and 0.6). Below about 0.6 the panel stands closer to the
    # hand than the start clearance. Free-space goal box: with the tool down, the wrist reaches only within
    # ~0.71 m of the shoulder; the Panda's box reaches 0.91 m there (23 of 100 ReachGaze scenes failed), this
    # one's far corner 0.67 m.
    "kinova": RobotSpec(
        "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", srdf="kinova_description/srdf/kinova.srdf",
        setup=RobotSetup(
            home=(-1.549, 3.487, 1.924, 0.0, 4.72, 1.5707963267948966),
            camera=CameraSpec("j2s6s200_end_effector", (0.0, -0.06, 0.0), (0.0, 1.5707963267948966, 0.0)),
            workspace=Workspace((0.2, -0.55, 0.1), (0.8, 0.55, 0.85), (0.3, -0.3, 0.15), (0.5, 0.3, 0.35)),
            scene_scale=0.7,
        ),
    ),
}

#: The known robots with a :class:`RobotSetup`, in table order: every environment id takes each of them.
SETUP_ROBOTS: tuple[str, ...] = tuple(name for name, spec in KNOWN_ROBOTS.items() if spec.setup is not None)


def robot_setup(name: str) -> RobotSetup:
    """The :class:`RobotSetup` of a known robot.

    Raises:
        UnknownRobotError: ``name`` has no setup (the message lists those that do).
    """
    spec = KNOWN_ROBOTS.get(name) if isinstance(name, str) else None
    if spec is None or spec.setup is None:
        raise UnknownRobotError(name, SETUP_ROBOTS, hint="robots with a setup (home posture, camera, workspace)")
    return spec.setup


def example_robot_data_share() -> Path:
    """Return the ``share`` directory that ``package://example-robot-data/...`` URIs resolve against.

    Found from the installed ``example-robot-data`` distribution (cmeel layout:
    ``<site-packages>/cmeel.prefix/share``); falls back to scanning
    ``sys.path`` for the same layout.

    Raises:
        AssetNotFoundError: if example-robot-data is not installed.
    """
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(str(dist.locate_file("cmeel.prefix/share"))))
    except importlib.metadata.PackageNotFoundError:
        pass
    candidates += [Path(p) / "cmeel.prefix" / "share" for p in sys.path if p]
    for share in candidates:
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    raise AssetNotFoundError(
        "example-robot-data is not installed (no cmeel.prefix/share/example-robot-data/robots found); "
        "install it with `pip install example-robot-data`"
    )


def robot_description_path(name: str) -> Path:
    """Absolute URDF path of a known example-robot-data arm.

    Raises:
        UnknownRobotError: ``name`` is not in :data:`KNOWN_ROBOTS`.
        AssetNotFoundError: the URDF is missing from the installed package.
    """
    if name not in KNOWN_ROBOTS:
        raise UnknownRobotError(name, KNOWN_ROBOTS, hint="or pass the path of a URDF file")
    path = example_robot_data_share() / "example-robot-data" / "robots" / KNOWN_ROBOTS[name].urdf
    if not path.is_file():
        raise AssetNotFoundError(f"URDF of robot {name!r} not found at {path}")
    return path


class RobotModel:
    """A fixed-base robot arm: a (reduced) Pinocchio model plus its kinematics buffer.

    Use :func:`load_robot` to build one. Positions are in m, angles in rad,
    joint velocities in rad/s (m/s for prismatic joints), accelerations in
    rad/s² (m/s²).

    Attributes:
        name: Robot name (``"ur5"``) or the URDF file stem.
        urdf_path: Path of the URDF that was loaded.
        package_dirs: Directories that ``package://`` URIs resolve against.
        model: The reduced ``pin.Model`` that tasks and the QP use.
        full_model: The model with every URDF joint, before locking.
        locked_joints: Names of locked joints and the positions they are locked at.
        kinematics: The per-step :class:`~taskstack.kinematics.Kinematics` buffer.
        end_frame: Default end-effector frame (None for an arbitrary URDF).
        srdf_path: SRDF path if the robot ships one, else None.
    """

    def __init__(
        self,
        name: str,
        urdf_path: Path,
        full_model: pin.Model,
        model: pin.Model,
        locked_joints: dict[str, np.ndarray],
        package_dirs: Sequence[str | os.PathLike],
        end_frame: str | None = None,
        srdf_path: Path | None = None,
    ):
        self.name = name
        self.urdf_path = Path(urdf_path)
        self.full_model = full_model
        self.model = model
        self.locked_joints = dict(locked_joints)
        self.package_dirs = [Path(p) for p in package_dirs]
        self.end_frame = end_frame
        self.srdf_path = srdf_path
        self.kinematics = Kinematics(model)
        # Frame lookup by name; where a body and a joint frame share a name, the body wins.
        rank = {pin.FrameType.OP_FRAME: 0, pin.FrameType.BODY: 1, pin.FrameType.FIXED_JOINT: 2, pin.FrameType.JOINT: 3}
        self._frame_ids: dict[str, int] = {}
        for i, f in enumerate(model.frames):
            prev = self._frame_ids.get(f.name)
            if prev is None or rank.get(f.type, 4) < rank.get(model.frames[prev].type, 4):
                self._frame_ids[f.name] = i

    # ----------------------------------------------------------------- sizes
    @property
    def nq(self) -> int:
        """Number of configuration coordinates of the controlled model."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Number of velocity DoF of the controlled model (size of q̈)."""
        return self.model.nv

    @property
    def joint_names(self) -> list[str]:
        """Names of the controlled joints, in model order (universe excluded)."""
        return list(self.model.names)[1:]

    @property
    def frame_names(self) -> list[str]:
        """Names of all frames of the controlled model."""
        return [f.name for f in self.model.frames]

    # ----------------------------------------------------------------- limits
    @property
    def lower_position_limit(self) -> np.ndarray:
        """URDF lower position limits of the controlled joints (rad or m), shape (nq,)."""
        return self.model.lowerPositionLimit.copy()

    @property
    def upper_position_limit(self) -> np.ndarray:
        """URDF upper position limits of the controlled joints (rad or m), shape (nq,)."""
        return self.model.upperPositionLimit.copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        """URDF velocity limits (rad/s or m/s), shape (nv,)."""
        return self.model.velocityLimit.copy()

    @property
    def effort_limit(self) -> np.ndarray:
        """URDF effort limits (N·m or N), shape (nv,)."""
        return self.model.effortLimit.copy()

    # ------------------------------------------------------------------ names
    def frame_id(self, name: str) -> int:
        """Index of frame ``name`` in the controlled model.

        Raises:
            UnknownFrameError: listing the model's frames.
        """
        fid = self._frame_ids.get(name) if isinstance(name, str) else None
        if fid is None:
            raise UnknownFrameError(name, self._frame_ids, hint=f"robot {self.name!r}")
        return fid

    def joint_index_v(self, name: str) -> int:
        """Index of the first velocity coordinate of controlled joint ``name`` in v (and q̈).

        Raises:
            UnknownJointError: listing the controlled joints (locked ones are not valid here).
        """
        if not isinstance(name, str) or not self.model.existJointName(name):
            hint = f"robot {self.name!r}"
            if name in self.locked_joints:
                hint += f"; {name!r} is locked"
            raise UnknownJointError(name, self.joint_names, hint=hint)
        return self.model.joints[self.model.getJointId(name)].idx_v

    # ---------------------------------------------------------- configurations
    def neutral(self) -> np.ndarray:
        """Neutral configuration of the controlled model, shape (nq,)."""
        return pin.neutral(self.model)

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """Uniformly random configuration inside the position limits shrunk by ``margin`` (fraction of the range).

        A 1-DoF joint's angle (rad or m) is uniform in its limits; joints with infinite or very wide limits
        (±2π and more) and continuous joints (whose ``(cos θ, sin θ)`` pair has no limits) get an angle
        uniform in [-π, π], shrunk alike. Robots with other joint kinds (nq > 2 per joint) get a random tangent
        step of up to ±π from the neutral configuration.
        """
        model = self.model
        lo = model.lowerPositionLimit.copy()
        hi = model.upperPositionLimit.copy()
        if model.nq != model.nv:
            if any(joint.nq > 2 for joint in model.joints[1:]):
                return pin.integrate(model, self.neutral(), rng.uniform(-np.pi, np.pi, model.nv))
            # One angle per velocity coordinate: a 1-DoF joint's limits, a continuous joint's circle.
            index = self.bounded_q_index()
            bounded = index >= 0
            lo_v, hi_v = np.full(model.nv, -np.inf), np.full(model.nv, np.inf)
            lo_v[bounded], hi_v[bounded] = lo[index[bounded]], hi[index[bounded]]
            lo, hi = lo_v, hi_v
        wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo > 2 * np.pi)
        lo[wide], hi[wide] = -np.pi, np.pi
        span = hi - lo
        lo, hi = lo + margin * span, hi - margin * span
        if model.nq == model.nv:
            return rng.uniform(lo, hi)
        return self.configuration(rng.uniform(lo, hi))

    def configuration(self, angles) -> np.ndarray:
        """``q`` (shape (nq,)) of joint angles ``angles`` (rad or m, one per velocity coordinate, shape (nv,)).

        A 1-DoF joint's coordinate is its angle; a continuous joint (nq = 2, pinocchio's unit-circle
        ``RUBX/Y/Z``) gets ``(cos θ, sin θ)``. With only 1-DoF joints, ``q`` is ``angles`` itself.

        Raises:
            InvalidParameterError: not nv finite values, or a joint kind without an angle (nq > 2).
        """
        angles = as_vector("joint angles", angles, self.nv)
        if self.model.nq == self.model.nv:
            return angles.copy()
        q = np.empty(self.nq)
        for joint in self.model.joints[1:]:
            a = angles[joint.idx_v : joint.idx_v + joint.nv]
            if joint.nq == joint.nv:
                q[joint.idx_q : joint.idx_q + joint.nq] = a
            elif joint.nq == 2 and joint.nv == 1:
                q[joint.idx_q : joint.idx_q + 2] = np.cos(a[0]), np.sin(a[0])
            else:
                raise InvalidParameterError(f"robot {self.name!r}: joint {joint.shortname()} (nq={joint.nq}, "
                                            f"nv={joint.nv}) has no joint angle")
        return q

    def angles(self, q) -> np.ndarray:
        """Joint angles (rad or m, shape (nv,)) of a configuration ``q``: the inverse of :meth:`configuration`
        (a continuous joint's angle in (−π, π]).

        Raises:
            InvalidParameterError: not nq finite values, or a joint kind without an angle.
        """
        q = as_vector("q", q, self.nq)
        if self.model.nq == self.model.nv:
            return q.copy()
        angles = np.empty(self.nv)
        for joint in self.model.joints[1:]:
            c = q[joint.idx_q : joint.idx_q + joint.nq]
            if joint.nq == joint.nv:
                angles[joint.idx_v : joint.idx_v + joint.nv] = c
            elif joint.nq == 2 and joint.nv == 1:
                angles[joint.idx_v] = np.arctan2(c[1], c[0])
            else:
                raise InvalidParameterError(f"robot {self.name!r}: joint {joint.shortname()} (nq={joint.nq}, "
                                            f"nv={joint.nv}) has no joint angle")
        return angles

    def bounded_q_index(self) -> np.ndarray:
        """Per velocity coordinate (int, shape (nv,)), the index in ``q`` of its 1-DoF joint's coordinate, the one
        the URDF position limits bound; −1 for a continuous joint (its ``(cos θ, sin θ)`` pair has no limits)
        and for other multi-coordinate joints."""
        index = np.full(self.nv, -1)
        for joint in self.model.joints[1:]:
            if joint.nq == 1 and joint.nv == 1:
                index[joint.idx_v] = joint.idx_q
        return index

    def bounded_coordinates(self) -> np.ndarray:
        """Mask (bool, shape (nq,)) of the configuration coordinates of 1-DoF joints, the ones the URDF position
        limits bound (:meth:`bounded_q_index`); a continuous joint's ``(cos θ, sin θ)`` pair is False."""
        mask = np.zeros(self.nq, dtype=bool)
        index = self.bounded_q_index()
        mask[index[index >= 0]] = True
        return mask

    def check_configuration(self, q, v=None) -> tuple[np.ndarray, np.ndarray]:
        """Validate (q, v) shapes and finiteness; return them as float arrays (v defaults to zeros)."""
        q = as_vector("q", q, self.nq)
        v = np.zeros(self.nv) if v is None else as_vector("v", v, self.nv)
        return q, v

    def update(self, q, v=None) -> Kinematics:
        """Run the one kinematics update of a control step (see :meth:`Kinematics.update`)."""
        self.kinematics.update(q, np.zeros(self.nv) if v is None else v)
        return self.kinematics

    def __repr__(self) -> str:
        locked = f", locked={list(self.locked_joints)}" if self.locked_joints else ""
        return f"RobotModel({self.name!r}, nq={self.nq}, nv={self.nv}{locked})"


def _rename_clashing_joint_frames(model: pin.Model, joints: Iterable[str]) -> None:
    """Rename locked joints whose name is also a body frame's (so100's ``gripper``).

    ``pin.buildReducedModel`` looks frames up by name and refuses ambiguous
    ones; the locked joint disappears from the reduced model anyway, so its
    joint frame is renamed ``<name>__joint`` beforehand.
    """
    for j in joints:
        clashes = [f for f in model.frames if f.name == j and f.type != pin.FrameType.JOINT]
        if not clashes:
            continue
        jid = model.getJointId(j)
        model.names[jid] = f"{j}__joint"
        for i, f in enumerate(model.frames):
            if f.name == j and f.type == pin.FrameType.JOINT:
                f.name = f"{j}__joint"
                model.frames[i] = f


def load_robot(
    robot: str | os.PathLike,
    *,
    controlled_joints: Iterable[str] | None = None,
    locked_joints: Iterable[str] | None = None,
    locked_configuration: dict[str, float] | None = None,
    package_dirs: Sequence[str | os.PathLike] | None = None,
) -> RobotModel:
    """Load an arm by example-robot-data name or URDF path and reduce it to the controlled joints.

    Args:
        robot: A name of :data:`KNOWN_ROBOTS` (``"ur5"``, ``"panda"``, ``"xarm7"``,
            ``"z1"``, ``"so100"``, ...) or a path to a URDF file.
        controlled_joints: Joints to control; every other joint is locked.
            Mutually exclusive with ``locked_joints``.
        locked_joints: Joints to lock. Default: the robot's default locks
            (the Panda's fingers), none for a URDF path.
        locked_configuration: Position (rad or m) at which to lock a joint;
            default is the joint's neutral position (clipped into its limits).
        package_dirs: Directories to resolve ``package://`` URIs; default is
            the example-robot-data share directory.

    Raises:
        UnknownRobotError: neither a known name nor a path (lists the known names).
        AssetNotFoundError: a path (it ends in ``.urdf`` or has a directory) to a file that does not exist.
        UnknownJointError: a controlled or locked joint the URDF does not have.
        InvalidParameterError: both ``controlled_joints`` and ``locked_joints`` given.
    """
    spec: RobotSpec | None = None
    robot_str = os.fspath(robot)
    if robot_str in KNOWN_ROBOTS:
        spec = KNOWN_ROBOTS[robot_str]
        urdf_path = robot_description_path(robot_str)
        name = robot_str
    else:
        urdf_path = Path(robot_str).expanduser()
        looks_like_a_path = urdf_path.suffix.lower() == ".urdf" or os.sep in robot_str or "/" in robot_str
        if looks_like_a_path and not urdf_path.is_file():
            raise AssetNotFoundError(f"URDF file not found: {robot_str!r} (resolved to {urdf_path.resolve()}); "
                                     f"or use a known robot name: {', '.join(sorted(KNOWN_ROBOTS))}")
        if urdf_path.suffix.lower() != ".urdf" or not urdf_path.is_file():
            raise UnknownRobotError(
                robot_str, KNOWN_ROBOTS, hint="or pass the path of an existing .urdf file"
            )
        name = urdf_path.stem
    if package_dirs is None:
        try:
            package_dirs = [example_robot_data_share()]
        except AssetNotFoundError:
            package_dirs = []
    full = pin.buildModelFromUrdf(str(urdf_path))
    all_joints = list(full.names)[1:]

    if controlled_joints is not None and locked_joints is not None:
        raise InvalidParameterError("give either controlled_joints or locked_joints, not both")
    if controlled_joints is not None:
        controlled = list(controlled_joints)
        for j in controlled:
            if j not in all_joints:
                raise UnknownJointError(j, all_joints, hint=f"robot {name!r}")
        locked = [j for j in all_joints if j not in controlled]
    else:
        locked = list(spec.locked_joints if (locked_joints is None and spec) else (locked_joints or []))
        for j in locked:
            if j not in all_joints:
                raise UnknownJointError(j, all_joints, hint=f"robot {name!r}")

    q_full = pin.neutral(full)
    q_full = np.clip(q_full, full.lowerPositionLimit, full.upperPositionLimit)
    for j, value in (locked_configuration or {}).items():
        if j not in locked:
            raise UnknownJointError(j, locked, hint="locked_configuration names a joint that is not locked")
        jm = full.joints[full.getJointId(j)]
        if jm.nq != 1:
            raise InvalidParameterError(f"locked_configuration of joint {j!r} needs a single value, it has nq={jm.nq}")
        q_full[jm.idx_q] = float(value)

    locked_values = {}
    for j in locked:
        jm = full.joints[full.getJointId(j)]
        locked_values[j] = q_full[jm.idx_q : jm.idx_q + jm.nq].copy()
    if locked:
        locked_ids = [full.getJointId(j) for j in locked]
        _rename_clashing_joint_frames(full, locked)
        model = pin.buildReducedModel(full, locked_ids, q_full)
    else:
        model = full.copy()
    if model.nv == 0:
        raise InvalidParameterError(f"robot {name!r}: every joint is locked, nothing left to control")

    srdf = None
    if spec and spec.srdf:
        candidate = example_robot_data_share() / "example-robot-data" / "robots" / spec.srdf
        srdf = candidate if candidate.is_file() else None
    end_frame = spec.end_frame if spec else None
    return RobotModel(name, urdf_path, full, model, locked_values, package_dirs, end_frame, srdf)
