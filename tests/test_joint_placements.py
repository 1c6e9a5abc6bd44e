"""``Kinematics.joint_placements`` is ``data.oMi`` as one (njoints, 3, 4) array, on every robot, at every update.

Specification (:meth:`taskstack.kinematics.Kinematics.joint_placements`): entry j is ``[R_j | o_j]`` of joint j
in the world frame at the last update — the zero-copy view of Pinocchio's memory where its layout allows, the
copied placements otherwise; read-only; alive as long as the array is. The reference is a separate
``pin.Data`` run through ``pin.forwardKinematics`` and read as ``SE3.homogeneous``.
"""

from __future__ import annotations

import gc
import zlib

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack.kinematics import Kinematics, _placements_of

N_STATES = 8


def _reference(model: pin.Model, q: np.ndarray) -> np.ndarray:
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    return np.stack([M.homogeneous[:3] for M in data.oMi])


def _random_state(model: pin.Model, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    finite = np.isfinite(lo) & np.isfinite(hi)
    q = np.where(finite, rng.uniform(np.where(finite, lo, -np.pi), np.where(finite, hi, np.pi)), 0.0)
    q = pin.normalize(model, q) if model.nq != model.nv else q
    return q, rng.uniform(-1.0, 1.0, model.nv)


@pytest.mark.parametrize("name", sorted(ts.KNOWN_ROBOTS))
def test_joint_placements_are_the_world_placements_at_every_update(name):
    robot = ts.load_robot(name)
    kin = Kinematics(robot.model)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    first = None
    for _ in range(N_STATES):
        q, v = _random_state(robot.model, rng)
        kin.update(q, v)
        P = kin.joint_placements()
        assert P.shape == (robot.model.njoints, 3, 4)
        np.testing.assert_array_equal(P[0], np.eye(4)[:3])  # the universe
        np.testing.assert_allclose(P, _reference(robot.model, q), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(P, np.stack([M.np[:3] for M in kin.data.oMi]))  # the same doubles
        first = P if first is None else first
        assert P is first  # one array per data: no allocation per update
    assert not first.flags.writeable  # never a write into Pinocchio's memory


def test_the_copying_fallback_gives_the_same_placements():
    robot = ts.load_robot("panda")
    kin = Kinematics(robot.model)
    rng = np.random.default_rng(7)
    kin.update(*_random_state(robot.model, rng))
    view, refs = _placements_of(kin.data, zero_copy=True)
    copy, copy_refs = _placements_of(kin.data, zero_copy=False)
    assert refs == [] and len(copy_refs) == robot.model.njoints  # this Pinocchio's layout allows the view
    np.testing.assert_array_equal(view, copy)
    kin._placements = (kin.data, copy, copy_refs)  # force the fallback on this buffer
    q, v = _random_state(robot.model, rng)
    kin.update(q, v)
    np.testing.assert_allclose(kin.joint_placements(), _reference(robot.model, q), rtol=0, atol=1e-12)


def test_a_new_data_gets_a_new_view():
    robot = ts.load_robot("ur5")
    kin = Kinematics(robot.model)
    rng = np.random.default_rng(3)
    kin.update(*_random_state(robot.model, rng))
    before = kin.joint_placements()
    kin.data = robot.model.createData()
    q, v = _random_state(robot.model, rng)
    kin.update(q, v)
    after = kin.joint_placements()
    assert after is not before
    np.testing.assert_allclose(after, _reference(robot.model, q), rtol=0, atol=1e-12)


def test_the_view_keeps_its_memory_alive():
    robot = ts.load_robot("ur5")
    kin = Kinematics(robot.model)
    q, v = _random_state(robot.model, np.random.default_rng(11))
    kin.update(q, v)
    P = kin.joint_placements()
    data = kin.data
    assert P.base.owner is data  # the view's base (the buffer over the memory) holds the memory's owner
    del kin, data
    gc.collect()
    for _ in range(3):  # other allocations that would reuse freed memory
        Kinematics(robot.model).update(*_random_state(robot.model, np.random.default_rng(12)))
    np.testing.assert_allclose(P, _reference(robot.model, q), rtol=0, atol=1e-12)


def test_joint_placements_before_an_update_is_refused():
    kin = Kinematics(ts.load_robot("ur5").model)
    with pytest.raises(RuntimeError, match="update"):
        kin.joint_placements()


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_frame_states_are_copies_that_later_updates_leave_alone(name):
    """``Kinematics.frame`` reads the placement through views of ``data.oMf``: what it returns must be copies
    (a frame state of an earlier update keeps its values), and a new ``data`` gets new views."""
    robot = ts.load_robot(name)
    kin = Kinematics(robot.model)
    rng = np.random.default_rng(zlib.crc32(name.encode()) + 1)
    fid = robot.frame_id(ts.KNOWN_ROBOTS[name].end_frame)

    def reference(q):
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, q)
        return data.oMf[fid]

    q1, v1 = _random_state(robot.model, rng)
    kin.update(q1, v1)
    first = kin.frame(fid)
    for _ in range(3):
        q, v = _random_state(robot.model, rng)
        kin.update(q, v)
        now = kin.frame(fid)
        np.testing.assert_array_equal(now.position, reference(q).translation)
        np.testing.assert_array_equal(now.rotation, reference(q).rotation)
    np.testing.assert_array_equal(first.position, reference(q1).translation)  # untouched by the later updates
    np.testing.assert_array_equal(first.rotation, reference(q1).rotation)
    kin.data = robot.model.createData()
    kin.update(q1, v1)
    np.testing.assert_array_equal(kin.frame(fid).position, reference(q1).translation)
