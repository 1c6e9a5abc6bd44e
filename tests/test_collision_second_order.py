"""The collision rows' second-order model against finite differences of the distance itself, per pair type.

For every pair type the package produces — sphere, capsule and box on a robot link against sphere,
capsule and box obstacles (static, moving, rotating and accelerating) and against another robot link —
the row's model of the distance along a trajectory ``q(t) = q + v t + ½ q̈ t²`` (random q̈, the obstacle
moving with its velocity and acceleration),

    ḋ = C v − nᵀẇ_obst,    d̈ = C q̈ + drift + c,

equals the first and second central differences (h = 1e-4 s) of the distance computed by an
independent path: the shapes freshly placed at ``t`` and their distance as a bounded linear
least-squares problem over the cores (``scipy.optimize.lsq_linear``, BVLS: a point, a segment
``c + σ u`` with σ ∈ [−1, 1], or a box ``c + R x`` with ``|x_k| ≤ h_k``, minus the swept-sphere
radii). Cases where the active bounds (the closest features) change within ±h are skipped (d is
only C¹ there); the capsule–box feature combinations (segment interior or end × box face, edge
or vertex) are each covered. The rows of the pairs' other witnesses are checked the same way
against their sub-distance (a capsule's end against the other core, the core against a box's
edge, a box's edge against the other box), which is never below the pair's distance.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _support import row_bound
from scipy.optimize import lsq_linear

import taskstack as ts
from taskstack.collision import CollisionDistance, Obstacle, Shape, robot_collision_model

Q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
H = 1e-4  # s, finite-difference step
LINK_A, LINK_B = "panda_hand", "panda_link2"  # the self pair (different, non-adjacent joints)


def random_shape(rng, kind, placement=None):
    if kind == "sphere":
        return Shape.sphere(rng.uniform(0.02, 0.06), placement)
    if kind == "capsule":
        return Shape.capsule(rng.uniform(0.01, 0.05), rng.uniform(0.05, 0.25), placement)
    return Shape.box(rng.uniform(0.03, 0.2, 3), placement)


def core(shape: Shape, pose: pin.SE3):
    """``(c, M, lo, hi, ρ)``: the shape's core ``{c + M x : lo ≤ x ≤ hi}`` (world, m) and its radius."""
    c = np.array(pose.translation)
    R = np.array(pose.rotation)
    if shape.kind == "sphere":
        return c, np.zeros((3, 0)), np.zeros(0), np.zeros(0), shape.radius
    if shape.kind == "capsule":
        return c, R[:, 2:3] * shape.half_length, -np.ones(1), np.ones(1), shape.radius
    h = 0.5 * np.asarray(shape.size)
    return c, R, -h, h, 0.0


def sub_cores(shape: Shape, pose: pin.SE3):
    """The sub-shapes of a shape's core that the term's other witnesses use: a capsule's two ends (points
    with its radius), a box's 12 edges (segments)."""
    c, M, lo, hi, rho = core(shape, pose)
    if shape.kind == "capsule":
        return [(c + end * M[:, 0], np.zeros((3, 0)), np.zeros(0), np.zeros(0), rho) for end in (-1.0, 1.0)]
    if shape.kind == "box":
        edges = []
        for k in range(3):
            j1, j2 = (k + 1) % 3, (k + 2) % 3
            for s1 in (-1.0, 1.0):
                for s2 in (-1.0, 1.0):
                    centre = c + s1 * hi[j1] * M[:, j1] + s2 * hi[j2] * M[:, j2]
                    edges.append((centre, M[:, k:k + 1] * hi[k], -np.ones(1), np.ones(1), 0.0))
        return edges
    return []


def witness_cores(sa, pa, sb, pb):
    """Every sub-distance of the pair as a pair of cores: (sub-shape of a, core of b) and (core of a, sub-shape
    of b); a box's sub-shapes are its edges, a capsule's its ends (the term's witnesses)."""
    A, B = core(sa, pa), core(sb, pb)
    return [(x, B) for x in sub_cores(sa, pa)] + [(A, y) for y in sub_cores(sb, pb)]


def reference_distance(sa, pa, sb, pb):
    """Distance (m) of two separated shapes by bounded least squares over their cores, and the active set."""
    return core_distance(core(sa, pa), core(sb, pb))


def core_distance(A, B):
    """Distance (m) between two cores ``(c, M, lo, hi, ρ)`` (bounded least squares), and the active set."""
    ca, Ma, la, ua, ra = A
    cb, Mb, lb, ub, rb = B
    M = np.hstack([Ma, -Mb])
    if M.shape[1] == 0:
        return float(np.linalg.norm(ca - cb)) - ra - rb, ()
    res = lsq_linear(M, cb - ca, bounds=(np.concatenate([la, lb]), np.concatenate([ua, ub])), method="bvls",
                     tol=1e-15, lsmr_tol=None)
    gap = M.dot(res.x) - (cb - ca)
    return float(np.linalg.norm(gap)) - ra - rb, tuple(res.active_mask)


def link_pose(model, data, robot, link, shape):
    return pin.SE3(data.oMf[robot.frame_id(link)]) * shape.placement


def obstacle_pose_at(pose0: pin.SE3, lin, ang, lin_acc, ang_acc, t) -> pin.SE3:
    """The obstacle frame at time t moving with ȯ, ω, ö, ω̇ (second order in t about the origin o)."""
    rot = pin.exp3(ang * t + 0.5 * ang_acc * t * t).dot(pose0.rotation)
    return pin.SE3(rot, pose0.translation + lin * t + 0.5 * lin_acc * t * t)


def make_scene(robot, rng, kind_a, kind_b, motion):
    """A shape of kind_a on the hand, an obstacle of kind_b near it (moving as ``motion`` says), and a shape of
    kind_b on link2 placed near the hand (a self pair). Returns (term, obstacle, q, v, qdd, motion terms)."""
    q = Q0 + rng.uniform(-0.4, 0.4, robot.nv)
    v = rng.normal(size=robot.nv) * 0.6
    qdd = rng.normal(size=robot.nv) * 3.0
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    hand = pin.SE3(data.oMf[robot.frame_id(LINK_A)])
    link2 = pin.SE3(data.oMf[robot.frame_id(LINK_B)])
    shape_a = random_shape(rng, kind_a, pin.SE3(pin.exp3(rng.normal(size=3)), np.array([0.0, 0.0, 0.05])))
    centre_a = hand * shape_a.placement
    # Something of kind b about 5–20 cm from the hand shape's centre, in a random direction.
    def near():
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        return centre_a.translation + direction * (shape_a.bounding_radius + rng.uniform(0.03, 0.2))

    self_shape = random_shape(rng, kind_b, link2.inverse() * pin.SE3(pin.exp3(rng.normal(size=3)), near()))
    cm = robot_collision_model(robot, {LINK_A: shape_a, LINK_B: self_shape})
    obstacle = Obstacle(random_shape(rng, kind_b), (near(), pin.exp3(rng.normal(size=3))))
    zero = np.zeros(3)
    if motion == "static":
        terms = (zero, zero, zero, zero)
    elif motion == "moving":
        lin = rng.normal(size=3)
        terms = (lin / np.linalg.norm(lin) * rng.uniform(0.0, 0.5), zero, zero, zero)
    else:  # translating, rotating and accelerating
        terms = (rng.normal(size=3) * 0.3, rng.normal(size=3) * 1.5, rng.normal(size=3), rng.normal(size=3) * 3.0)
    obstacle.set_velocity(*terms)
    term = CollisionDistance(robot, [obstacle], links=[LINK_A], self_collision=[(LINK_A, LINK_B)],
                             collision_model=cm, influence_distance=0.5)
    return term, obstacle, q, v, qdd, terms


def model_rates(term, robot, q, v, qdd):
    """Per row: (pair, closest, d, ḋ, d̈ = C q̈ + drift + c, the pair's report) of the term at (q, v)."""
    kin = ts.Kinematics(robot.model)
    kin.update(q, v)
    rows = term.compute(kin)
    ids, d, ddot = term.rates(kin)
    drift = row_bound(d - term.safety_distance, ddot, term.kp, term.kd) - rows.lower
    reports = term.pair_reports(kin)
    return [(int(p), k < term.n_closest, d[k], ddot[k], rows.C[k].dot(qdd) + drift[k], reports[p])
            for k, p in enumerate(ids)]


def poses_along(term, robot, obstacle, q, v, qdd, motion, t):
    """Pair → (shape a, pose a, shape b, pose b) at time t along the trajectory."""
    qt = q + v * t + 0.5 * qdd * t * t  # revolute joints: q(t) in coordinates
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, qt)
    cm = term.collision_model
    sa = cm.shapes(LINK_A)[0]
    pa = link_pose(robot.model, data, robot, LINK_A, sa)
    out = {}
    for p, (_a, b) in enumerate(term.pair_names):
        if b == obstacle.name:
            sb, pb = obstacle.shape, obstacle_pose_at(obstacle.pose, *motion, t) * obstacle.shape.placement
        else:
            sb = cm.shapes(LINK_B)[0]
            pb = link_pose(robot.model, data, robot, LINK_B, sb)
        out[p] = (sa, pa, sb, pb)
    return out


KINDS = ["sphere", "capsule", "box"]


@pytest.mark.parametrize("motion", ["static", "moving", "rotating"])
@pytest.mark.parametrize("kind_a", KINDS)
@pytest.mark.parametrize("kind_b", KINDS)
def test_rate_and_acceleration_equal_finite_differences_of_the_distance(panda, kind_a, kind_b, motion):
    """d (1e-9 m), ḋ and d̈ of every row equal the reference distance and its central differences, for the
    pair type (kind_a on the hand) × (kind_b as an obstacle with the given motion, and on link2)."""
    rng = np.random.default_rng([KINDS.index(kind_a), KINDS.index(kind_b), ["static", "moving", "rotating"].index(motion)])
    checked = {"obstacle": 0, "self": 0, "witness": 0}
    features = set()
    trials = 0
    while min(checked["obstacle"], checked["self"]) < 12 and trials < 150:
        trials += 1
        term, obstacle, q, v, qdd, motion_terms = make_scene(panda, rng, kind_a, kind_b, motion)
        model = model_rates(term, panda, q, v, qdd)
        poses = {t: poses_along(term, panda, obstacle, q, v, qdd, motion_terms, t) for t in (-H, 0.0, H)}
        for p, closest, d, ddot, dd2, report in model:
            if closest:
                ref = [reference_distance(*poses[t][p]) for t in (-H, 0.0, H)]
            else:  # another witness: the sub-distance whose value it has
                subs = [witness_cores(*poses[t][p]) for t in (-H, 0.0, H)]
                values = [core_distance(*pair)[0] for pair in subs[1]]
                j = int(np.argmin(np.abs(np.array(values) - d)))
                assert abs(values[j] - d) < 1e-9, (term.pair_names[p], d, sorted(values)[:4])
                assert d >= report.distance - 1e-12  # a sub-distance is never below the pair's distance
                ref = [core_distance(*subs[i][j]) for i in range(3)]
            (d_m, act_m), (d_0, act_0), (d_p, act_p) = ref
            if d_0 < 2e-3 or not act_m == act_0 == act_p:
                continue  # touching, or the closest features change within ±h (d is only C¹ there)
            assert d == pytest.approx(d_0, abs=1e-9)
            fd1 = (d_p - d_m) / (2 * H)
            fd2 = (d_p - 2 * d_0 + d_m) / H ** 2
            assert ddot == pytest.approx(fd1, rel=1e-5, abs=1e-6), term.pair_names[p]
            assert dd2 == pytest.approx(fd2, rel=2e-3, abs=2e-3), (term.pair_names[p], closest, report.free, dd2, fd2)
            checked[term.pair_kinds[p] if closest else "witness"] += 1
            if closest:
                features.add(report.free)
    assert min(checked["obstacle"], checked["self"]) >= 12, checked
    if "sphere" not in (kind_a, kind_b):  # a sphere's distance has no kinks: it gets no other witnesses
        assert checked["witness"] >= 5, checked
    else:
        assert checked["witness"] == 0, checked
    if {kind_a, kind_b} == {"capsule", "box"}:
        # The segment's end or interior against the box's face, edge or vertex.
        seg_side = 0 if kind_a == "capsule" else 1
        combos = {(f[seg_side], f[1 - seg_side]) for f in features}
        assert {(0, 2), (0, 1), (0, 0), (1, 1)} <= combos, combos
