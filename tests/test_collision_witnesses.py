"""The other local witnesses of a pair: the bound that skips far features loses none of them.

Specification (:func:`taskstack.collision._kernels._witnesses`): every sub-distance of a pair (segment ends and
box edges against the other shape) that comes within ``limit`` gets a row. The compiled kernel skips a feature
whose separation along the pair's normal already exceeds ``limit`` (a lower bound of its sub-distance); the
reference here is the same kernel run as Python with the skip disabled (``_PRUNE_MARGIN`` = inf), which computes
every feature. Over seeded random capsule–box and box–box scenes near contact, both must keep the same witnesses.
A second check, independent of the kernel's geometry: each kept witness's distance is the distance between its
two points, and it is below the limit.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from taskstack.collision import _kernels as K
from taskstack.collision.shapes import Shape
from taskstack.collision.tables import pair_tables, world_cores

N_SCENES = 60


def _random_rotation(rng) -> np.ndarray:
    return pin.exp3(rng.normal(size=3) * rng.uniform(0.0, np.pi))


def _scene(rng, kind: str):
    """Two shapes near contact: a capsule (or a box) against a box, the first placed along a random direction from
    the box at a distance that straddles the witness gap."""
    box = Shape.box(rng.uniform(0.04, 0.3, 3))
    first = Shape.capsule(rng.uniform(0.01, 0.08), rng.uniform(0.05, 0.4)) if kind == "capsule" else \
        Shape.box(rng.uniform(0.04, 0.3, 3))
    pose_b = pin.SE3(_random_rotation(rng), rng.normal(size=3) * 0.1)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    reach = 0.5 * np.linalg.norm(box.size) + (0.5 * np.linalg.norm(first.size) if kind == "box" else
                                               first.half_length + first.radius)
    centre = pose_b.translation + direction * rng.uniform(0.3, 1.0) * reach
    pose_a = pin.SE3(_random_rotation(rng), centre)
    # parallel-to-a-face starts (the kinks the witnesses are for) one scene in three
    if rng.uniform() < 0.33:
        pose_a = pin.SE3(pose_b.rotation @ pin.exp3(np.array([0.0, np.pi / 2, 0.0]) * rng.integers(0, 2)), centre)
    shapes = [first, box]
    I, Kc, _ = pair_tables(shapes, np.array([0]), np.array([1]), np.array([1, 0]), np.array([0]))
    CU, Rt = world_cores(shapes, [pose_a, pose_b])
    return I, Kc, CU, Rt


def _witnesses(I, Kc, CU, Rt, main, limit, compiled: bool):
    buf = np.zeros((K.MAX_WITNESSES, K.N_OUT))
    work = np.empty(18)
    kernel = K._segment_box_witnesses if I[0, K.I_METHOD] == K.M_BOX else K._box_box_witnesses
    args = (0, I, Kc, CU, Rt, main, 0, limit, buf, np.int64(0), work)
    if compiled:
        return buf[:kernel(*args)]
    margin = K._PRUNE_MARGIN
    try:
        K._PRUNE_MARGIN = np.inf  # the Python run reads the module's global: nothing is skipped
        k = kernel.py_func(*args)
    finally:
        K._PRUNE_MARGIN = margin
    return buf[:k]


@pytest.mark.parametrize("kind", ["capsule", "box"])
def test_the_skipped_features_give_no_witness(kind):
    rng = np.random.default_rng(2024 if kind == "capsule" else 2025)
    compared = kept = 0
    for _ in range(N_SCENES):
        I, Kc, CU, Rt = _scene(rng, kind)
        main, status = K.narrow_phase(np.zeros(1, dtype=np.intp), I, Kc, CU, Rt, np.zeros((1, 4)))
        if status[0] != K.S_OK or main[0, K.O_D] <= 0.0:
            continue
        for gap in (0.01, 0.03, 0.1):
            limit = main[0, K.O_D] + gap
            fast = _witnesses(I, Kc, CU, Rt, main, limit, compiled=True)
            full = _witnesses(I, Kc, CU, Rt, main, limit, compiled=False)
            assert fast.shape == full.shape, f"{kind}: {fast.shape[0]} witnesses kept, {full.shape[0]} without the skip"
            np.testing.assert_allclose(fast, full, rtol=0, atol=1e-12)
            for row in fast:  # each witness: its distance is that of its points, within the limit, not below d
                d_points = np.linalg.norm(row[K.O_WA:K.O_WA + 3] - row[K.O_WB:K.O_WB + 3])
                assert row[K.O_D] == pytest.approx(d_points, abs=1e-9)
                assert main[0, K.O_D] - 1e-9 <= row[K.O_D] < limit
            compared += 1
            kept += fast.shape[0]
    assert compared >= N_SCENES  # most scenes are separated and compared at three gaps
    assert kept > 0  # the scenes do have other witnesses
