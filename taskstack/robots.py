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
from typing import Iterable, Sequence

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


@dataclass(frozen=True)
class RobotSpec:
    """Where an example-robot-data arm lives and how it is used by default.

    Attributes:
        urdf: URDF path relative to ``share/example-robot-data/robots``.
        end_frame: Default end-effector frame name (used by demos).
        locked_joints: Joints locked by default (fingers, grippers).
        srdf: SRDF path relative to the same directory, if the robot ships one.
    """

    urdf: str
    end_frame: str
    locked_joints: tuple[str, ...] = ()
    srdf: str | None = None


#: Arms of example-robot-data known by name.
KNOWN_ROBOTS: dict[str, RobotSpec] = {
    "ur3": RobotSpec("ur_description/urdf/ur3_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf"),
    "ur5": RobotSpec("ur_description/urdf/ur5_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf"),
    "ur10": RobotSpec("ur_description/urdf/ur10_robot.urdf", "tool0", srdf="ur_description/srdf/ur5.srdf"),
    "panda": RobotSpec(
        "panda_description/urdf/panda.urdf",
        "panda_hand_tcp",
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        srdf="panda_description/srdf/panda.srdf",
    ),
    "xarm7": RobotSpec("xarm_description/urdf/xarm7.urdf", "link_eef", srdf="xarm_description/srdf/xarm7.srdf"),
    "z1": RobotSpec(
        "z1_description/urdf/z1.urdf", "gripperStator", locked_joints=("jointGripper",), srdf="z1_description/srdf/z1.srdf"
    ),
    "so100": RobotSpec("so_arm_description/urdf/so100.urdf", "gripper", locked_joints=("gripper",)),
    "so101": RobotSpec("so_arm_description/urdf/so101.urdf", "gripper_frame_link", locked_joints=("gripper",)),
    "kinova": RobotSpec(
        "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", srdf="kinova_description/srdf/kinova.srdf"
    ),
}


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
        package_dirs: Sequence[Path],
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

        Joints with infinite or very wide limits (continuous joints, ±2π) are drawn in [-π, π].
        """
        lo = self.model.lowerPositionLimit.copy()
        hi = self.model.upperPositionLimit.copy()
        wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo > 2 * np.pi)
        lo[wide], hi[wide] = -np.pi, np.pi
        span = hi - lo
        lo, hi = lo + margin * span, hi - margin * span
        if self.model.nq == self.model.nv:
            return rng.uniform(lo, hi)
        # Unbounded (e.g. continuous) joints: integrate a random tangent vector from neutral.
        return pin.integrate(self.model, self.neutral(), rng.uniform(-np.pi, np.pi, self.model.nv))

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
