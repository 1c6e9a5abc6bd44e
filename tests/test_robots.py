"""Robot loading: every known example-robot-data arm, reduced models, and URDF paths."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path, PurePosixPath

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

#: Controlled velocity DoF of each known arm (grippers and fingers locked by default).
EXPECTED_NV = {
    "ur3": 6,
    "ur5": 6,
    "ur10": 6,
    "panda": 7,
    "xarm7": 7,
    "z1": 6,
    "so100": 5,
    "so101": 5,
    "kinova": 6,
}


@pytest.fixture(scope="module", params=sorted(ts.KNOWN_ROBOTS))
def known_robot(request) -> ts.RobotModel:
    return ts.load_robot(request.param)


def test_every_known_robot_has_an_expected_dof_count():
    """The table above covers exactly the robots of ts.KNOWN_ROBOTS (a new robot needs an expectation)."""
    assert set(EXPECTED_NV) == set(ts.KNOWN_ROBOTS)


def test_known_robot_loads_with_expected_nv(known_robot):
    """Each known robot loads by name and controls the expected number of velocity DoF."""
    assert known_robot.name in ts.KNOWN_ROBOTS
    assert known_robot.nv == EXPECTED_NV[known_robot.name]
    assert known_robot.model.nv == known_robot.nv
    assert len(known_robot.joint_names) == known_robot.model.njoints - 1


def test_known_robot_end_frame_exists(known_robot):
    """The default end-effector frame is a frame of the controlled model and has a valid id."""
    end = known_robot.end_frame
    assert end == ts.KNOWN_ROBOTS[known_robot.name].end_frame
    assert end in known_robot.frame_names
    assert known_robot.model.frames[known_robot.frame_id(end)].name == end


def test_known_robot_end_frame_moves_with_the_joints(known_robot, rng):
    """The end frame is downstream of the controlled joints: two random configurations place it differently."""
    fid = known_robot.frame_id(known_robot.end_frame)
    data = known_robot.model.createData()
    positions = []
    for _ in range(2):
        q = known_robot.random_configuration(rng, margin=0.1)
        pin.framesForwardKinematics(known_robot.model, data, q)
        positions.append(data.oMf[fid].translation.copy())
    assert np.linalg.norm(positions[0] - positions[1]) > 1e-3


def test_known_robot_urdf_lies_in_installed_example_robot_data(known_robot):
    """The URDF is a file of the installed example-robot-data distribution (found via importlib.metadata)."""
    dist = importlib.metadata.distribution("example-robot-data")
    root = Path(str(dist.locate_file(""))).resolve()
    urdf = known_robot.urdf_path.resolve()
    assert urdf.is_file()
    relative = PurePosixPath(urdf.relative_to(root).as_posix())
    assert relative in {PurePosixPath(str(f)) for f in dist.files}


def test_example_robot_data_share_resolves_package_uris():
    """example_robot_data_share() is the directory that package://example-robot-data/... resolves against."""
    share = ts.example_robot_data_share()
    assert (share / "example-robot-data" / "robots").is_dir()
    assert ts.load_robot("ur5").urdf_path.is_relative_to(share / "example-robot-data" / "robots")


def test_panda_locks_its_fingers_by_default(panda):
    """The Panda's two finger joints are locked: the full model has 9 DoF, the controlled one 7."""
    assert set(panda.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert panda.full_model.nv == 9
    assert panda.nv == 7
    assert not set(panda.locked_joints) & set(panda.joint_names)


def test_locked_configuration_sets_the_locked_joint_position():
    """A locked joint is frozen at the given position (m for the Panda's prismatic finger)."""
    robot = ts.load_robot("panda", locked_configuration={"panda_finger_joint1": 0.03})
    np.testing.assert_allclose(robot.locked_joints["panda_finger_joint1"], [0.03])


def test_controlled_joints_reduce_the_model():
    """controlled_joints keeps only those joints (in model order); every other joint is locked."""
    keep = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"]
    robot = ts.load_robot("ur5", controlled_joints=keep)
    assert robot.nv == 3
    assert robot.joint_names == keep
    assert set(robot.locked_joints) == {"wrist_1_joint", "wrist_2_joint", "wrist_3_joint"}
    assert "tool0" in robot.frame_names


def test_reduced_model_keeps_the_kinematics_of_the_full_model():
    """With the wrist locked at neutral, tool0 is where the full model puts it for the same arm joints."""
    keep = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"]
    reduced = ts.load_robot("ur5", controlled_joints=keep)
    full = reduced.full_model
    q_arm = np.array([0.3, -1.0, 1.2])
    q_full = pin.neutral(full)
    q_full[:3] = q_arm
    d_full, d_red = full.createData(), reduced.model.createData()
    pin.framesForwardKinematics(full, d_full, q_full)
    pin.framesForwardKinematics(reduced.model, d_red, q_arm)
    np.testing.assert_allclose(
        d_red.oMf[reduced.frame_id("tool0")].homogeneous, d_full.oMf[full.getFrameId("tool0")].homogeneous, atol=1e-12
    )


def test_locked_joints_reduce_the_model():
    robot = ts.load_robot("ur5", locked_joints=["wrist_3_joint"])
    assert robot.nv == 5
    assert "wrist_3_joint" not in robot.joint_names


@pytest.mark.parametrize("as_path", [False, True], ids=["str", "Path"])
def test_load_by_urdf_path(ur5, as_path):
    """A URDF path (str or Path) loads the same arm as its name; the robot is named after the file."""
    path = ur5.urdf_path if as_path else str(ur5.urdf_path)
    robot = ts.load_robot(path)
    assert robot.name == "ur5_robot"
    assert robot.nv == ur5.nv
    assert robot.joint_names == ur5.joint_names
    assert robot.end_frame is None
    q = np.array([0.2, -1.0, 1.1, -0.5, 0.4, 0.3])
    d1, d2 = robot.model.createData(), ur5.model.createData()
    pin.framesForwardKinematics(robot.model, d1, q)
    pin.framesForwardKinematics(ur5.model, d2, q)
    np.testing.assert_allclose(d1.oMf[robot.frame_id("tool0")].homogeneous, d2.oMf[ur5.frame_id("tool0")].homogeneous)


def test_urdf_path_has_no_default_locks(panda):
    """Loaded by path, the Panda keeps its fingers (no spec, no default locks); they can be locked explicitly."""
    by_path = ts.load_robot(panda.urdf_path)
    assert by_path.nv == 9
    locked = ts.load_robot(panda.urdf_path, locked_joints=list(panda.locked_joints))
    assert locked.nv == 7


def test_random_configurations_of_a_robot_with_continuous_joints_respect_the_limits(rng):
    """The Kinova (joints 1, 4, 6 continuous): bounded joints inside their limits shrunk by the margin, continuous
    pairs on the unit circle with angles spread over the whole circle."""
    kinova = ts.load_robot("kinova")
    bounded = kinova.bounded_coordinates()
    lo, hi = kinova.lower_position_limit[bounded], kinova.upper_position_limit[bounded]
    margin = 0.1
    qs = np.array([kinova.random_configuration(rng, margin=margin) for _ in range(300)])
    inner_lo, inner_hi = lo + margin * (hi - lo), hi - margin * (hi - lo)
    assert np.all(qs[:, bounded] >= inner_lo) and np.all(qs[:, bounded] <= inner_hi)
    # the draws fill the shrunk range (uniform, 300 draws: every quarter of it is hit)
    frac = (qs[:, bounded] - inner_lo) / (inner_hi - inner_lo)
    assert np.all([np.histogram(frac[:, j], bins=4, range=(0, 1))[0].min() > 30 for j in range(frac.shape[1])])
    angles = np.array([kinova.angles(q) for q in qs])
    continuous = [j.idx_v for j in kinova.model.joints[1:] if j.nq == 2]
    assert len(continuous) == 3 and all(pin.isNormalized(kinova.model, q, 1e-12) for q in qs)
    spread = angles[:, continuous]
    assert np.all(np.abs(spread) <= np.pi * (1 - margin) + 1e-12) and np.all(spread.max(0) - spread.min(0) > 4.0)


def test_robot_configuration_helpers(robot, rng):
    """neutral() and random_configuration() have the model's nq and respect the position limits."""
    assert robot.neutral().shape == (robot.nq,)
    q = robot.random_configuration(rng, margin=0.05)
    assert q.shape == (robot.nq,)
    assert np.all(q >= robot.lower_position_limit) and np.all(q <= robot.upper_position_limit)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_a_frame_state_read_before_an_update_keeps_its_values(name, rng):
    """``Kinematics.frame`` hands out arrays that no later update writes into: a FrameState kept across
    updates still holds the state it was read at (its position is a view of a placement copy)."""
    robot = ts.load_robot(name)
    kin = robot.kinematics
    fid = robot.frame_id(robot.model.frames[-1].name)
    for _ in range(5):
        q1, q2 = robot.random_configuration(rng), robot.random_configuration(rng)
        v = rng.normal(size=robot.nv)
        kin.update(q1, v)
        first = kin.frame(fid)
        kept = [np.array(a, copy=True) for a in first]
        kin.update(q2, -v)
        second = kin.frame(fid)
        for a, b in zip(first, kept):
            assert np.array_equal(a, b)
        assert not np.allclose(second.position, first.position)
