"""Bad input is rejected early, with the right exception type and a message that names the culprit.

Every exception of taskstack derives from ``ts.TaskStackError``; names that
must be one of a finite set (robots, frames, joints, solvers) raise an
``Unknown*Error`` listing the valid choices; bad values and shapes raise
``ts.InvalidParameterError`` naming the parameter.
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

NAN3 = [np.nan, 0.0, 0.0]
INF3 = [np.inf, 0.0, 0.0]


@pytest.fixture
def position_task(ur5):
    return ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4])


@pytest.fixture
def controller(ur5):
    return ts.SoftController(ur5, [ts.PostureTask(ur5, np.zeros(6))])


# --------------------------------------------------------------------------- robots
def test_unknown_robot_name_lists_known_robots():
    """An unknown robot name raises UnknownRobotError naming it and listing known robots such as 'ur5' and 'panda'."""
    with pytest.raises(ts.UnknownRobotError) as info:
        ts.load_robot("ur55")
    message = str(info.value)
    assert "'ur55'" in message
    assert "ur5" in message and "panda" in message


def test_unknown_robot_error_is_a_taskstack_error_and_a_key_error():
    """Unknown* errors can be caught as TaskStackError (and as KeyError, like a failed lookup)."""
    with pytest.raises(ts.TaskStackError):
        ts.load_robot("no_such_robot")
    with pytest.raises(KeyError):
        ts.load_robot("no_such_robot")


@pytest.mark.parametrize("path", ["missing_robot.urdf", "sub/dir/robot", "/no/such/file.urdf"])
def test_nonexistent_urdf_path_says_file_not_found(tmp_path, path):
    """A path (a .urdf name, or anything with a directory) to a file that does not exist: AssetNotFoundError
    (a FileNotFoundError) saying "not found", naming the path — not "unknown robot" — and listing the names."""
    missing = path if path.startswith("/") else str(tmp_path / path)
    with pytest.raises(ts.AssetNotFoundError) as info:
        ts.load_robot(missing)
    message = str(info.value)
    assert "not found" in message and missing in message and "panda" in message
    assert isinstance(info.value, FileNotFoundError)


def test_unknown_locked_joint_is_rejected(ur5):
    """load_robot(locked_joints=...) with a misspelt joint raises UnknownJointError naming it and suggesting the right one."""
    with pytest.raises(ts.UnknownJointError) as info:
        ts.load_robot("ur5", locked_joints=["elbow_jiont"])
    assert "'elbow_jiont'" in str(info.value)
    assert "did you mean 'elbow_joint'" in str(info.value)


def test_unknown_controlled_joint_is_rejected():
    """load_robot(controlled_joints=...) with an unknown joint raises UnknownJointError naming it."""
    with pytest.raises(ts.UnknownJointError, match="wrist_9_joint"):
        ts.load_robot("ur5", controlled_joints=["shoulder_pan_joint", "wrist_9_joint"])


def test_locked_and_controlled_joints_together_are_rejected():
    """Giving both controlled_joints and locked_joints is ambiguous: InvalidParameterError."""
    with pytest.raises(ts.InvalidParameterError, match="controlled_joints"):
        ts.load_robot("ur5", controlled_joints=["elbow_joint"], locked_joints=["wrist_1_joint"])


# --------------------------------------------------------------------------- frames and joints in tasks
@pytest.mark.parametrize(
    "build",
    [
        lambda r: ts.PositionTask(r, "tool9", [0.0, 0.0, 0.0]),
        lambda r: ts.PoseTask(r, "tool9", pin.SE3.Identity()),
        lambda r: ts.SE3Task(r, "tool9", pin.SE3.Identity()),
    ],
    ids=["PositionTask", "PoseTask", "SE3Task"],
)
def test_unknown_frame_names_it_and_suggests_close_match(ur5, build):
    """A misspelt frame raises UnknownFrameError naming the bad frame and suggesting 'tool0'."""
    with pytest.raises(ts.UnknownFrameError) as info:
        build(ur5)
    message = str(info.value)
    assert "'tool9'" in message
    assert "did you mean 'tool0'" in message


def test_unknown_mask_frame_is_rejected(ur5):
    """A mask_frame given by an unknown robot frame name raises UnknownFrameError naming it."""
    with pytest.raises(ts.UnknownFrameError, match="wrist_9_link"):
        ts.PositionTask(ur5, "tool0", [0.0, 0.0, 0.0], mask_frame="wrist_9_link")


def test_unknown_posture_joint_is_rejected(ur5):
    """PostureTask(joints=...) with an unknown joint raises UnknownJointError naming it."""
    with pytest.raises(ts.UnknownJointError, match="elbow_jiont"):
        ts.PostureTask(ur5, joints=["elbow_jiont"])


def test_locked_joint_is_not_a_posture_joint(panda):
    """A joint that is locked (the Panda's finger) is not controlled: UnknownJointError saying it is locked."""
    with pytest.raises(ts.UnknownJointError) as info:
        ts.PostureTask(panda, joints=["panda_finger_joint1"])
    assert "panda_finger_joint1" in str(info.value)
    assert "locked" in str(info.value)


# --------------------------------------------------------------------------- solvers
@pytest.mark.parametrize(
    "build",
    [lambda r: ts.make_backend("osqpp"), lambda r: ts.SoftController(r, [ts.PostureTask(r)], solver="osqpp"),
     lambda r: ts.TaskStack(r, [ts.PostureTask(r)], solver="osqpp")],
    ids=["make_backend", "SoftController", "TaskStack"],
)
def test_unknown_solver_lists_valid_solvers(ur5, build):
    """An unknown QP back-end raises UnknownSolverError naming it and listing proxqp, quadprog and daqp — at
    construction, not at the first step."""
    with pytest.raises(ts.UnknownSolverError) as info:
        build(ur5)
    message = str(info.value)
    assert "'osqpp'" in message
    for name in ("proxqp", "quadprog", "daqp"):
        assert name in message


# --------------------------------------------------------------------------- non-finite references
@pytest.mark.parametrize("bad", [NAN3, INF3], ids=["nan", "inf"])
def test_position_target_must_be_finite(position_task, bad):
    """PositionTask.set_target with NaN/inf raises InvalidParameterError naming 'target position'."""
    with pytest.raises(ts.InvalidParameterError, match="target position"):
        position_task.set_target(bad)


def test_position_target_velocity_must_be_finite(position_task):
    """A NaN target velocity is rejected by name."""
    with pytest.raises(ts.InvalidParameterError, match="target velocity"):
        position_task.set_target([0.3, 0.1, 0.4], velocity=NAN3)


def test_position_target_is_validated_at_construction(ur5):
    """The target passed to the constructor goes through the same check."""
    with pytest.raises(ts.InvalidParameterError, match="target position"):
        ts.PositionTask(ur5, "tool0", NAN3)


def test_rejected_target_keeps_previous_reference(position_task):
    """A rejected set_target leaves the previous reference untouched (no half-applied NaN)."""
    before = position_task.reference[0].copy()
    with pytest.raises(ts.InvalidParameterError):
        position_task.set_target(NAN3)
    np.testing.assert_array_equal(position_task.reference[0], before)


@pytest.mark.parametrize(
    "target",
    [pin.SE3(np.eye(3), np.array(NAN3)), np.full((4, 4), np.nan)],
    ids=["SE3", "matrix"],
)
def test_pose_target_must_be_finite(ur5, target):
    """A PoseTask target with NaN raises InvalidParameterError naming 'target'."""
    with pytest.raises(ts.InvalidParameterError, match="target"):
        ts.PoseTask(ur5, "tool0", target)


def test_se3_target_must_be_finite(ur5):
    """An SE3Task target with inf raises InvalidParameterError naming 'target'."""
    with pytest.raises(ts.InvalidParameterError, match="target"):
        ts.SE3Task(ur5, "tool0", pin.SE3(np.eye(3), np.array(INF3)))


def test_se3_target_twist_must_be_finite(ur5):
    """A NaN reference twist raises InvalidParameterError naming 'twist'."""
    task = ts.SE3Task(ur5, "tool0", pin.SE3.Identity())
    with pytest.raises(ts.InvalidParameterError, match="twist"):
        task.set_target(pin.SE3.Identity(), twist=[0.0, 0.0, 0.0, np.nan, 0.0, 0.0])


def test_set_reference_must_be_finite(position_task):
    """TaskPoints.set_reference with NaN raises InvalidParameterError naming 'reference positions'."""
    with pytest.raises(ts.InvalidParameterError, match="reference positions"):
        position_task.set_reference([[0.0, np.nan, 0.0]])


def test_set_reference_accelerations_must_be_finite(position_task):
    with pytest.raises(ts.InvalidParameterError, match="reference accelerations"):
        position_task.set_reference([[0.0, 0.0, 0.0]], accelerations=[INF3])


# --------------------------------------------------------------------------- wrong shapes
def test_position_target_wrong_shape(position_task):
    """A 2-vector target raises InvalidParameterError naming the parameter and the expected shape (3,)."""
    with pytest.raises(ts.InvalidParameterError, match=re.escape("target position must have shape (3,)")):
        position_task.set_target([0.0, 0.0])


def test_set_reference_wrong_number_of_points(position_task):
    """Two references for a one-point task raise InvalidParameterError naming the expected shape (1, 3)."""
    with pytest.raises(ts.InvalidParameterError, match=re.escape("reference positions must have shape (1, 3)")):
        position_task.set_reference(np.zeros((2, 3)))


def test_se3_twist_wrong_shape(ur5):
    task = ts.SE3Task(ur5, "tool0", pin.SE3.Identity())
    with pytest.raises(ts.InvalidParameterError, match=re.escape("twist must have shape (6,)")):
        task.set_target(pin.SE3.Identity(), twist=np.zeros(3))


def test_se3_target_wrong_shape(ur5):
    """A 3x4 matrix is not a pose."""
    with pytest.raises(ts.InvalidParameterError, match="target"):
        ts.SE3Task(ur5, "tool0", np.zeros((3, 4)))


def test_pose_target_must_have_a_rotation(ur5):
    """A 4x4 matrix whose upper-left block is not a rotation is rejected."""
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(ts.InvalidParameterError, match="rotation"):
        ts.PoseTask(ur5, "tool0", bad)


@pytest.mark.parametrize("cls", [ts.PoseTask, ts.PoseSplitTask])
def test_pose_task_rejects_a_bare_rotation_as_target(ur5, cls):
    """A pose task needs a full pose; a 3x3 rotation (no translation) is rejected, not read as 'origin (0, 0, 0)'."""
    with pytest.raises(ts.InvalidParameterError, match=cls.__name__):
        cls(ur5, "tool0", np.eye(3))


def test_orientation_task_accepts_a_bare_rotation_as_target(ur5):
    """An orientation task needs no position: a 3x3 rotation is a complete target."""
    R = pin.exp3(np.array([0.1, 0.2, 0.3]))
    task = ts.OrientationTask(ur5, "tool0", R)
    np.testing.assert_allclose(task.target.rotation, R)


def test_posture_reference_wrong_shape(ur5):
    with pytest.raises(ts.InvalidParameterError, match=re.escape("q_ref must have shape (6,)")):
        ts.PostureTask(ur5, np.zeros(5))


def test_posture_gain_vector_wrong_length(ur5):
    with pytest.raises(ts.InvalidParameterError, match="kp"):
        ts.PostureTask(ur5, kp=np.ones(4))


# --------------------------------------------------------------------------- gains, weights, epsilon
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"kp": -1.0}, "kp"),
        ({"kp": np.diag([1.0, -1.0, 1.0])}, "kp"),
        ({"kd": -2.0}, "kd"),
        ({"weight": -1.0}, "weight"),
        ({"weight": [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "weight"),
        ({"kp": [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "kp"),
        ({"kp": np.nan}, "kp"),
    ],
    ids=["negative-kp", "indefinite-kp", "negative-kd", "negative-weight", "indefinite-weight", "asymmetric-kp", "nan-kp"],
)
def test_task_point_gains_and_weights_must_be_psd(ur5, kwargs, name):
    """Negative, indefinite, non-symmetric or non-finite task-point gains/weights raise InvalidParameterError naming them."""
    with pytest.raises(ts.InvalidParameterError, match=name):
        ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], **kwargs)


def test_task_point_gain_message_reports_the_bad_eigenvalue(ur5):
    """The PSD check says which eigenvalue is negative (the bad value)."""
    with pytest.raises(ts.InvalidParameterError, match="smallest eigenvalue -3"):
        ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], kp=np.diag([1.0, -3.0, 1.0]))


@pytest.mark.parametrize(
    "kwargs, name",
    [({"kp": -3.0}, "kp"), ({"kd": -1.0}, "kd"), ({"weight": -np.eye(6)}, "weight")],
    ids=["kp", "kd", "weight"],
)
def test_se3_gains_and_weight_must_be_nonnegative(ur5, kwargs, name):
    with pytest.raises(ts.InvalidParameterError, match=name):
        ts.SE3Task(ur5, "tool0", pin.SE3.Identity(), **kwargs)


def test_se3_gain_message_contains_the_value(ur5):
    with pytest.raises(ts.InvalidParameterError, match=r"kp.*-3\.0"):
        ts.SE3Task(ur5, "tool0", pin.SE3.Identity(), kp=-3.0)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"kp": -1.0}, "kp"), ({"kd": [1.0, 1.0, -1.0, 1.0, 1.0, 1.0]}, "kd"), ({"weight": [1, 1, 1, -1, 1, 1]}, "weight")],
    ids=["kp", "kd", "weight"],
)
def test_posture_gains_and_weights_must_be_nonnegative(ur5, kwargs, name):
    with pytest.raises(ts.InvalidParameterError, match=name):
        ts.PostureTask(ur5, **kwargs)


def test_line_axis_must_be_nonzero(ur5):
    with pytest.raises(ts.InvalidParameterError, match="axis"):
        ts.LineTask(ur5, "tool0", [0.3, 0.1, 0.4], [0.0, 0.0, 0.0])


def test_mask_frame_rotation_must_be_a_rotation(ur5):
    with pytest.raises(ts.InvalidParameterError, match="mask_frame"):
        ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], mask_frame=2.0 * np.eye(3))


@pytest.mark.parametrize("epsilon", [-1e-3, 0.0], ids=["negative", "zero"])
def test_controller_epsilon_must_be_positive(ur5, epsilon):
    """The regularization ε must be > 0 (it keeps the Hessian positive definite): InvalidParameterError naming 'epsilon' and the value."""
    with pytest.raises(ts.InvalidParameterError, match=rf"epsilon.*{epsilon}"):
        ts.SoftController(ur5, [ts.PostureTask(ur5)], epsilon=epsilon)


def test_stack_epsilon_must_be_positive(ur5):
    with pytest.raises(ts.InvalidParameterError, match="epsilon"):
        ts.TaskStack(ur5, [ts.PostureTask(ur5)], epsilon=-1.0)


def test_controller_task_weight_must_be_nonnegative(ur5):
    """A negative task weight raises InvalidParameterError naming the task."""
    task = ts.PostureTask(ur5, name="posture")
    with pytest.raises(ts.InvalidParameterError, match="posture"):
        ts.SoftController(ur5, [task], weights=[-1.0])


def test_controller_weights_must_name_existing_tasks(ur5):
    task = ts.PostureTask(ur5, name="posture")
    with pytest.raises(ts.InvalidParameterError, match="postrue"):
        ts.SoftController(ur5, [task], weights={"postrue": 2.0})


# --------------------------------------------------------------------------- controller inputs
@pytest.mark.parametrize(
    "q, v, name",
    [
        (np.full(6, np.nan), np.zeros(6), "q"),
        (np.zeros(6), [0.0, 0.0, np.inf, 0.0, 0.0, 0.0], "v"),
        (np.zeros(5), np.zeros(6), "q"),
        (np.zeros(6), np.zeros(7), "v"),
    ],
    ids=["nan-q", "inf-v", "short-q", "long-v"],
)
def test_controller_step_rejects_bad_state(controller, q, v, name):
    """controller.step with a non-finite or wrongly shaped q/v raises InvalidParameterError naming q or v."""
    with pytest.raises(ts.InvalidParameterError, match=rf"^{name} must"):
        controller.step(q, v)


def test_simulate_rejects_non_finite_start(controller):
    with pytest.raises(ts.InvalidParameterError, match="^q must be finite"):
        ts.simulate(controller, np.full(6, np.nan), duration=0.1)


def test_duplicate_task_names_are_rejected(ur5):
    """Two tasks named 'a' in one controller raise InvalidParameterError naming the duplicate."""
    tasks = [ts.PostureTask(ur5, name="a"), ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], name="a")]
    with pytest.raises(ts.InvalidParameterError, match="'a'"):
        ts.SoftController(ur5, tasks)


def test_empty_task_list_is_rejected(ur5):
    with pytest.raises(ts.InvalidParameterError, match="at least one task"):
        ts.SoftController(ur5, [])


def test_task_built_for_another_robot_is_rejected(ur5, panda):
    """A Panda task (nv = 7) in a UR5 controller (nv = 6) is rejected, naming the task."""
    task = ts.PostureTask(panda, name="panda_posture")
    with pytest.raises(ts.InvalidParameterError, match="panda_posture"):
        ts.SoftController(ur5, [task])


# --------------------------------------------------------------------------- switching
def test_an_unknown_command_is_refused_at_the_call(ur5):
    """SwitchingController.command with a name no Command condition listens to: UnknownCommandError naming it
    and listing the commands that exist; nothing is posted (the next step stays in its phase)."""
    stacks = {p: ts.TaskStack(ur5, [ts.PostureTask(ur5, name=f"posture {p}")]) for p in ("a", "b")}
    ctrl = ts.SwitchingController(ur5, stacks, [ts.Transition("a", "b", ts.Command("go"))], initial="a", dt=0.01)
    with pytest.raises(ts.UnknownCommandError) as info:
        ctrl.command("no_such_phase")
    assert "'no_such_phase'" in str(info.value) and "go" in str(info.value)
    assert isinstance(info.value, ts.TaskStackError)
    q = np.zeros(6)
    assert ctrl.step(q, q).phase == "a"
    ctrl.command("go")
    assert ctrl.step(q, q).phase == "b"


@pytest.mark.parametrize("seed", range(20))
def test_vector_check_refuses_every_non_finite_entry_and_accepts_huge_finite_ones(seed):
    """The hot-loop check of q and v (``as_vector``'s fast path tests the sum): a NaN or ±inf at any position is
    refused with the parameter's name; huge finite entries are accepted, and the result is always a copy."""
    from taskstack._validation import as_vector

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    x = rng.normal(size=n) * 10.0 ** rng.integers(-3, 3)
    got = as_vector("q", x, n)
    assert np.array_equal(got, x) and got is not x
    huge = x.copy()
    huge[rng.integers(n)] = 1e300 * rng.choice([-1.0, 1.0])
    assert np.array_equal(as_vector("q", huge, n), huge)
    for bad in (np.nan, np.inf, -np.inf):
        y = x.copy()
        y[rng.integers(n)] = bad
        with pytest.raises(ts.InvalidParameterError, match="q must be finite"):
            as_vector("q", y, n)


# --------------------------------------------------------------------------- the finiteness check of every array
@pytest.mark.parametrize("seed", range(40))
def test_as_array_refuses_every_non_finite_entry_and_copies_every_finite_array(seed):
    """``as_array``'s fast path (a sum that must be finite) against ``np.isfinite`` on every entry: vectors on
    both sides of the short-vector cut-off, matrices, finite values whose sum overflows (the full check then
    decides), and one NaN or ±inf at a random place."""
    from taskstack._validation import as_array

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 70)),) if seed % 3 else (int(rng.integers(1, 6)), int(rng.integers(1, 6)))
    scale = 1e308 if seed % 4 == 0 else 10.0 ** rng.uniform(-3, 3)
    value = rng.uniform(-1.0, 1.0, shape) * scale
    bad = value.copy()
    bad.flat[int(rng.integers(bad.size))] = (np.nan, np.inf, -np.inf)[seed % 3]
    with np.errstate(over="ignore", invalid="ignore"):  # numpy's overflow warnings of the huge sums
        out = as_array("x", value, shape)
        with pytest.raises(ts.InvalidParameterError, match="x must be finite"):
            as_array("x", bad, shape)
    assert out is not value and np.array_equal(out, value)
