"""The task base class (taskstack.tasks.base): a term states e, ė, J, J̇v, ẍ_ref; the base derives the rest.

Specification (docs/design.md#design-task-terms): a :class:`KinematicTask` returns
``A = J`` and ``b = ẍ_ref − K_p e − K_d ė − J̇ v`` with the weight ``W`` and a factor
``√W`` (``√Wᵀ √W = W``; the shared identity when ``W = I``), gains and weights
validated in the constructor. Checked here:

* the migrated PostureTask gives, on random states, exactly the rows of its former
  hand-written ``compute`` (reproduced below as the reference), and SE3Task and
  TaskPoints the weights and default damping of their former code;
* a user's term of a few lines (the module docstring's example, executed from the
  docstring; a frame-origin task) gives the rows of an independent implementation
  (the compiled task-point kernel of PositionTask);
* bad gains, weights and task kinematics raise InvalidParameterError naming them,
  and a rejected reference leaves the previous one in place.
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack._validation import as_psd_matrix, psd_sqrt
from taskstack.tasks import base
from taskstack.tasks.base import KinematicTask, TaskKinematics, identity_weight, is_identity_weight

N_STATES = 8


@pytest.fixture(scope="module")
def kinova() -> ts.RobotModel:
    return ts.load_robot("kinova")


def random_states(robot, rng, n=N_STATES):
    return [(robot.random_configuration(rng, margin=0.1), rng.uniform(-1.0, 1.0, robot.nv)) for _ in range(n)]


def random_spd(rng, m, scale=1.0):
    g = rng.uniform(-1.0, 1.0, (m, m))
    return scale * (g @ g.T + 0.5 * np.eye(m))


def assert_rows_equal(new: ts.LeastSquaresTerm, old: ts.LeastSquaresTerm, atol=1e-12) -> None:
    for field in ("A", "b", "W", "sqrt_W", "error", "error_rate"):
        np.testing.assert_allclose(getattr(new, field), getattr(old, field), rtol=0, atol=atol, err_msg=field)


# =========================================================================== PostureTask: before/after
def old_posture_term(robot, idx, kp, kd, w, q_ref, v_ref, a_ref, q, v) -> ts.LeastSquaresTerm:
    """PostureTask.compute as hand-written before the base class derived it (verbatim formulas)."""
    m = len(idx)
    S = np.eye(robot.nv)[idx]
    W, sqrt_W = np.diag(w), np.diag(np.sqrt(w))
    if np.all(w == 1.0):
        W = sqrt_W = identity_weight(m)
    e = pin.difference(robot.model, q_ref, q)[idx]
    ed = (v - v_ref)[idx]
    b = -kp * e - kd * ed + a_ref[idx]
    return ts.LeastSquaresTerm(S, b, W, sqrt_W, e, ed)


@pytest.mark.parametrize("robot_name", ["ur5", "panda", "kinova"])
def test_posture_rows_are_those_of_the_former_hand_written_code(request, rng, robot_name):
    """Random joint subsets, per-joint gains (given or default 2√kp), weights (unit or random) and moving
    references: A, b, W, √W, error and error_rate equal the former code's to 1e-12 (continuous joints too)."""
    robot = request.getfixturevalue(robot_name)
    names = list(robot.model.names)[1:]
    for trial in range(6):
        chosen = list(rng.choice(names, size=rng.integers(1, len(names) + 1), replace=False))
        idx = np.concatenate([np.arange(robot.joint_index_v(j), robot.joint_index_v(j) + robot.model.joints[
            robot.model.getJointId(j)].nv) for j in chosen])
        m = len(idx)
        kp = rng.uniform(0.5, 10.0, m)
        kd = None if trial % 2 else rng.uniform(0.1, 5.0, m)
        w = np.ones(m) if trial % 3 == 0 else rng.uniform(0.0, 2.0, m)
        task = ts.PostureTask(robot, kp=kp, kd=kd, weight=w, joints=chosen)
        q_ref, v_ref, a_ref = (robot.random_configuration(rng), rng.uniform(-1, 1, robot.nv),
                               rng.uniform(-2, 2, robot.nv))
        task.set_target(q_ref, v_ref, a_ref)
        kin = ts.Kinematics(robot.model)
        for q, v in random_states(robot, rng, n=3):
            kin.update(q, v)
            new = task.compute(kin)
            old = old_posture_term(robot, idx, kp, 2.0 * np.sqrt(kp) if kd is None else kd, w, q_ref, v_ref, a_ref, q, v)
            assert_rows_equal(new, old)
            assert is_identity_weight(new.W) == is_identity_weight(old.W)


# =========================================================================== SE3Task and TaskPoints: shared parts
@pytest.mark.parametrize("kind", ["unit", "scalar", "vector", "matrix"])
def test_se3_weight_is_that_of_the_former_code(ur5, rng, kind):
    """SE3Task's W equals the former ``as_psd_matrix`` (shared identity for I); its √W is a factor of W
    (for a full matrix, the former ``psd_sqrt`` factor itself)."""
    weight = {"unit": 1.0, "scalar": 2.5, "vector": rng.uniform(0.0, 2.0, 6), "matrix": random_spd(rng, 6)}[kind]
    task = ts.SE3Task(ur5, "tool0", pin.SE3.Identity(), kp=4.0, weight=weight)
    W_old = as_psd_matrix("weight", weight, 6)
    np.testing.assert_allclose(task.W, W_old, rtol=0, atol=1e-12)
    np.testing.assert_allclose(task.sqrt_W.T @ task.sqrt_W, W_old, rtol=0, atol=1e-12)
    assert is_identity_weight(task.W) == (kind == "unit") == is_identity_weight(task.sqrt_W)
    if kind == "matrix":
        np.testing.assert_array_equal(task.sqrt_W, psd_sqrt(W_old))
    assert task.kd == 2.0 * np.sqrt(4.0)


def test_task_point_default_damping_and_weights_are_those_of_the_former_code(ur5, rng):
    """Default K_d = 2 (U √Λ Uᵀ) per point (the former sqrtm_psd), for TaskPoints and PoseSplitTask; the shared
    identity for unit weights, a rebuilt weight for a robot-frame mask."""
    kp = np.stack([random_spd(rng, 3, 4.0) for _ in range(3)])
    task = ts.TaskPoints(ur5, "tool0", rng.uniform(-0.2, 0.2, (3, 3)), kp=kp)

    def former(k):
        w, u = np.linalg.eigh(k)
        return 2.0 * ((u * np.sqrt(np.clip(w, 0.0, None))) @ u.T)

    np.testing.assert_array_equal(task.kd, np.stack([former(k) for k in kp]))
    split = ts.PoseSplitTask(ur5, "tool0", pin.SE3.Identity(), kp=kp[0], position_kp=kp[1])
    np.testing.assert_array_equal(split.kd[:3], np.stack([former(kp[0])] * 3))
    np.testing.assert_array_equal(split.kd[3], former(kp[1]))

    kin = ur5.update(ur5.neutral() + 0.3)
    unit = ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4]).compute(kin)
    assert is_identity_weight(unit.W) and is_identity_weight(unit.sqrt_W)
    masked = ts.PositionTask(ur5, "tool0", [0.3, 0.1, 0.4], mask_frame="tool0").compute(kin)
    assert not is_identity_weight(masked.W)
    np.testing.assert_allclose(masked.W, np.eye(3), rtol=0, atol=1e-12)


# =========================================================================== a user's term
def docstring_example() -> type:
    """The term of taskstack.tasks.base's module docstring, executed from the docstring itself."""
    block = re.search(r"\n(    class JointCentreTask.*?)\n(?=\S)", base.__doc__, re.S).group(1)
    source = "\n".join(line[4:] for line in block.splitlines())
    namespace = {"KinematicTask": KinematicTask, "TaskKinematics": TaskKinematics, "np": np}
    exec(compile(source, "taskstack.tasks.base docstring", "exec"), namespace)
    return namespace["JointCentreTask"]


def test_docstring_example_term_gives_the_pd_rows_and_runs_in_a_stack(panda, rng):
    """The docstring's 8-line term: A = I, b = −K_p (q − centre) − K_d v, W the shared identity; it runs as
    level 2 of a strict stack under a position task."""
    JointCentreTask = docstring_example()
    kp, kd = rng.uniform(1.0, 4.0, panda.nv), rng.uniform(0.5, 2.0, panda.nv)
    task = JointCentreTask(panda, kp=kp, kd=kd, name="centre")
    centre = 0.5 * (panda.lower_position_limit + panda.upper_position_limit)
    kin = ts.Kinematics(panda.model)
    for q, v in random_states(panda, rng):
        kin.update(q, v)
        term = task.compute(kin)
        np.testing.assert_array_equal(term.A, np.eye(panda.nv))
        np.testing.assert_allclose(term.b, -kp * (q - centre) - kd * v, rtol=0, atol=1e-12)
        assert is_identity_weight(term.W)
    hand = ts.PositionTask(panda, "panda_hand_tcp", [0.4, 0.1, 0.5], kp=4.0, name="hand")
    out = ts.TaskStack(panda, [hand, task]).step(panda.neutral() + 0.2, np.zeros(panda.nv))
    assert out.ok and set(out.terms) == {"hand", "centre"}


class FrameOriginTask(KinematicTask):
    """A user's term: the origin of a robot frame F tracks a world point (what PositionTask does)."""

    def __init__(self, robot, frame, target, **gains):
        super().__init__(robot.nv, 3, **gains)
        self.frame_id, self.target = robot.frame_id(frame), np.asarray(target, dtype=float)

    def task_kinematics(self, kin):
        fs = kin.frame(self.frame_id)  # body quantities of F; R_F maps them to the world
        R = fs.rotation
        return TaskKinematics(fs.position - self.target, R @ fs.velocity[:3], R @ fs.jacobian[:3],
                              R @ fs.classical_drift[:3])


@pytest.mark.parametrize("gains", ["scalar", "per-row", "matrix"])
def test_user_frame_origin_term_gives_the_rows_of_the_task_point_kernel(robot, rng, gains):
    """A 10-line KinematicTask for a frame origin equals PositionTask (the compiled task-point kernel, an
    independent implementation) in A, b, W, error and error_rate to 1e-12, with any gain form."""
    frame = robot.end_frame
    kin = ts.Kinematics(robot.model)
    for q, v in random_states(robot, rng):
        kp = {"scalar": 4.0, "per-row": rng.uniform(1.0, 9.0, 3), "matrix": random_spd(rng, 3, 4.0)}[gains]
        kd = {"scalar": 3.0, "per-row": rng.uniform(0.5, 5.0, 3), "matrix": random_spd(rng, 3, 2.0)}[gains]
        weight = random_spd(rng, 3)
        target = rng.uniform(-0.5, 0.5, 3)
        user = FrameOriginTask(robot, frame, target, kp=kp, kd=kd, weight=weight)
        as_matrix = (lambda k: np.diag(k) if np.ndim(k) == 1 else k)
        reference = ts.PositionTask(robot, frame, target, kp=as_matrix(kp), kd=as_matrix(kd), weight=weight)
        kin.update(q, v)
        new, ref = user.compute(kin), reference.compute(kin)
        for field in ("A", "b", "W", "error", "error_rate"):
            np.testing.assert_allclose(getattr(new, field), getattr(ref, field), rtol=0,
                                       atol=1e-12 * max(1.0, np.abs(getattr(ref, field)).max()), err_msg=field)
        np.testing.assert_allclose(new.sqrt_W.T @ new.sqrt_W, weight, rtol=0, atol=1e-12)


def test_per_row_and_diagonal_matrix_gains_give_the_same_rows(ur5, rng):
    """kp as an m-vector (element-wise) and as diag(kp) (matrix product) give the same b; default kd of a
    diagonal matrix is the diagonal of 2√kp."""
    kp = rng.uniform(1.0, 9.0, 3)
    per_row = FrameOriginTask(ur5, "tool0", [0.3, 0.1, 0.4], kp=kp)
    matrix = FrameOriginTask(ur5, "tool0", [0.3, 0.1, 0.4], kp=np.diag(kp))
    np.testing.assert_allclose(matrix.kd, np.diag(2.0 * np.sqrt(kp)), rtol=0, atol=1e-12)
    kin = ts.Kinematics(ur5.model)
    for q, v in random_states(ur5, rng):
        kin.update(q, v)
        np.testing.assert_allclose(per_row.compute(kin).b, matrix.compute(kin).b, rtol=0, atol=1e-12)


# =========================================================================== bad input
@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"kp": -2.0}, r"kp.*-2"),
        ({"kp": [1.0, -1.0, 1.0]}, r"kp.*-1"),
        ({"kd": np.nan}, r"kd.*nan"),
        ({"kp": np.ones(4)}, r"kp.*shape \(4,\)"),
        ({"kp": [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, r"kp.*symmetric"),
        ({"kd": -np.eye(3)}, r"kd.*positive semi-definite"),
        ({"weight": np.ones((3, 4))}, r"weight.*shape \(3, 4\)"),
        ({"weight": [1.0, np.inf, 1.0]}, r"weight.*inf"),
        ({"weight": "heavy"}, r"weight.*'heavy'"),
    ],
    ids=["negative-kp", "negative-row-kp", "nan-kd", "long-kp", "asymmetric-kp", "negative-definite-kd",
         "wrong-shape-weight", "inf-weight", "text-weight"],
)
def test_kinematic_task_rejects_bad_gains_and_weights(ur5, kwargs, pattern):
    """The constructor raises InvalidParameterError naming the parameter and the bad value."""
    with pytest.raises(ts.InvalidParameterError, match=pattern):
        FrameOriginTask(ur5, "tool0", [0.3, 0.1, 0.4], **kwargs)


def test_kinematic_task_needs_a_row(ur5):
    class Empty(KinematicTask):
        def task_kinematics(self, kin):  # pragma: no cover - never reached
            raise AssertionError

    with pytest.raises(ts.InvalidParameterError, match="dim=0"):
        Empty(ur5.nv, 0)


@pytest.mark.parametrize("field", ["error", "error_rate", "jacobian", "drift", "reference_acceleration"])
def test_wrongly_shaped_task_kinematics_is_named_at_the_first_compute(ur5, field):
    """A subclass returning a wrongly shaped TaskKinematics field fails at its first compute, naming the field."""
    good = {"error": np.zeros(2), "error_rate": np.zeros(2), "jacobian": np.zeros((2, ur5.nv)),
            "drift": np.zeros(2), "reference_acceleration": np.zeros(2)}
    bad = {"error": np.zeros(3), "error_rate": np.zeros((2, 1)), "jacobian": np.zeros((ur5.nv, 2)),
           "drift": np.zeros(3), "reference_acceleration": np.zeros((2, 2))}

    class Wrong(KinematicTask):
        def task_kinematics(self, kin):
            return TaskKinematics(**{**good, field: bad[field]})

    with pytest.raises(ts.InvalidParameterError, match=rf"Wrong\.task_kinematics: {field} must"):
        Wrong(ur5.nv, 2).compute(ur5.update(ur5.neutral()))


# =========================================================================== references: all or nothing
def _rejecting_calls(robot):
    """(task, good call, bad call): the bad call's last argument is wrongly shaped or non-finite."""
    pose = pin.SE3(pin.exp3(np.array([0.1, 0.2, 0.3])), np.array([0.3, 0.1, 0.4]))
    return {
        "PositionTask": (ts.PositionTask(robot, robot.end_frame, [0.3, 0.1, 0.4]),
                         lambda t: t.set_target([0.2, 0.2, 0.2]), lambda t: t.set_target([0.1, 0.1, 0.1], [0.0, 1.0])),
        "PoseTask": (ts.PoseTask(robot, robot.end_frame, pose), lambda t: t.set_target(pose),
                     lambda t: t.set_target(pin.SE3.Identity(), [0.0, 0.0, np.nan])),
        "DirectionTask": (ts.DirectionTask(robot, robot.end_frame, [0.0, 0.0, 1.0]),
                          lambda t: t.set_target([1.0, 0.0, 0.0]), lambda t: t.set_target([0.0, 1.0, 0.0], [1.0, 2.0])),
        "SE3Task": (ts.SE3Task(robot, robot.end_frame, pose), lambda t: t.set_target(pose),
                    lambda t: t.set_target(pin.SE3.Identity(), np.zeros(6), np.zeros(5))),
        "PostureTask": (ts.PostureTask(robot), lambda t: t.set_target(robot.neutral() + 0.1),
                        lambda t: t.set_target(robot.neutral(), None, np.full(robot.nv, np.nan))),
        "CoMTask": (ts.tasks.CoMTask(robot), lambda t: t.set_target([0.1, 0.0, 0.3]),
                    lambda t: t.set_target([0.0, 0.0, 0.5], [0.0, 0.0, 1.0], [np.inf, 0.0, 0.0])),
    }


@pytest.mark.parametrize("kind", ["PositionTask", "PoseTask", "DirectionTask", "SE3Task", "PostureTask", "CoMTask"])
def test_rejected_reference_leaves_the_previous_one(robot, kind):
    """A set_target whose velocity or acceleration is bad raises and changes nothing: every array or pose
    attribute of the task (targets, directions, point references) and the term are bit-identical."""
    task, good, bad = _rejecting_calls(robot)[kind]
    good(task)
    kin = robot.update(robot.neutral() + 0.2, np.full(robot.nv, 0.1))
    before, state = task.compute(kin), _reference_state(task)
    with pytest.raises(ts.InvalidParameterError):
        bad(task)
    after = _reference_state(task)
    assert after.keys() == state.keys()
    for key, value in state.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    assert_rows_equal(task.compute(kin), before, atol=0.0)


def _reference_state(task) -> dict:
    """Copies of the task's array and pose attributes."""
    out = {}
    for key, value in vars(task).items():
        if isinstance(value, pin.SE3):
            out[key] = value.homogeneous.copy()
        elif isinstance(value, np.ndarray):
            out[key] = value.copy()
    return out
