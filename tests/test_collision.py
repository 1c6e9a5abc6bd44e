"""Collision avoidance (docs/design.md#design-collision): shapes, pairs, the distance term, and closed-loop safety.

This file is the specification of ``taskstack.collision``:

* **Geometry.** Distances between spheres and capsules from python-fcl and
  from the term's compiled closed form equal independent analytic values
  (computed here, not by the library); the capsule–box closed form equals a
  dense search, penetration depths equal fcl's, and the term's narrow phase
  equals an independent bounded-least-squares distance.
  Fitted link capsules enclose the URDF collision meshes.
* **Pairs.** Self-collision pairs leave out rigidly attached and adjacent
  links, pairs touching at the neutral configuration, and the SRDF's disabled
  pairs; they keep e.g. Panda link1–link6 and hand–link2.
* **The row.** For every pair with ``d < d_influence`` the term gives
  ``nᵀ(J_{w_a} − J_{w_b}) q̈ ≥ −nᵀ(a_a − a_b − a_obst) − k_d ḋ − k_p (d − d_s)``:
  the row is the gradient of d (finite differences), ``row·v`` is ḋ, obstacle
  motion enters ḋ and d̈, and d̈ at q̈ = 0 equals a second finite difference.
  At contact and in penetration the row keeps a direction.
* **Closed loop.** In 60 random reach scenes with a sphere near the straight
  path, the hand never comes closer than ``d_s − 5 mm``; self-collision pairs
  keep the arm off itself.
* **Bad input** raises clear exceptions.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest
from _support import row_bound

import taskstack as ts
from taskstack.collision import (
    CollisionDistance,
    Obstacle,
    Shape,
    fcl_distance,
    fit_capsule,
    link_distance,
    robot_collision_model,
    select_self_collision_pairs,
    shape_distance,
    srdf_disabled_pairs,
)
from test_collision_second_order import reference_distance

#: A comfortable Panda start (rad): the hand in front of the robot, no self pair within 0.16 m.
Q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
DT = 0.01


def random_rotation(rng) -> np.ndarray:
    return pin.exp3(rng.normal(size=3))


def kinematics(robot, q, v=None) -> ts.Kinematics:
    """A fresh kinematics buffer at (q, v) (the term caches per buffer and update)."""
    kin = ts.Kinematics(robot.model)
    kin.update(q, np.zeros(robot.nv) if v is None else v)
    return kin


# --------------------------------------------------------------------------- analytic references
def point_segment_distance(p, a, b) -> float:
    """Distance from point p to segment [a, b] (orthogonal projection, clamped)."""
    ab = b - a
    t = 0.0 if ab.dot(ab) == 0 else float(np.clip((p - a).dot(ab) / ab.dot(ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def segment_segment_distance(p1, q1, p2, q2) -> float:
    """Distance between segments [p1, q1] and [p2, q2] (D. Sunday's dist3D_Segment_to_Segment).

    Written independently of the library (which uses Ericson's formulation): the
    unconstrained minimizer is clamped edge by edge with explicit numerators and
    denominators.
    """
    u, v, w = q1 - p1, q2 - p2, p1 - p2
    a, b, c, d, e = u.dot(u), u.dot(v), v.dot(v), u.dot(w), v.dot(w)
    D = a * c - b * b
    sD = tD = D
    if D < 1e-14:
        sN, sD, tN, tD = 0.0, 1.0, e, c
    else:
        sN, tN = b * e - c * d, a * e - b * d
        if sN < 0.0:
            sN, tN, tD = 0.0, e, c
        elif sN > sD:
            sN, tN, tD = sD, e + b, c
    if tN < 0.0:
        tN = 0.0
        if -d < 0.0:
            sN = 0.0
        elif -d > a:
            sN = sD
        else:
            sN, sD = -d, a
    elif tN > tD:
        tN = tD
        if -d + b < 0.0:
            sN = 0.0
        elif -d + b > a:
            sN = sD
        else:
            sN, sD = -d + b, a
    sc = 0.0 if abs(sN) < 1e-14 else sN / sD
    tc = 0.0 if abs(tN) < 1e-14 else tN / tD
    return float(np.linalg.norm(w + sc * u - tc * v))


def capsule_segment(shape: Shape, pose: pin.SE3):
    """End points of a capsule's segment at world pose (pose includes the shape placement)."""
    axis = pose.rotation[:, 2] * 0.5 * shape.length
    return pose.translation - axis, pose.translation + axis


def random_shape_pose(rng, kind):
    pose = pin.SE3(random_rotation(rng), rng.uniform(-0.3, 0.3, 3))
    if kind == "sphere":
        return Shape.sphere(rng.uniform(0.01, 0.1)), pose
    return Shape.capsule(rng.uniform(0.01, 0.1), rng.uniform(0.02, 0.4)), pose


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("kinds", [("sphere", "sphere"), ("sphere", "capsule"), ("capsule", "sphere"),
                                   ("capsule", "capsule")])
def test_distances_equal_analytic_values(kinds):
    """fcl and the compiled closed form (shape_distance, the collision term's narrow phase) give the analytic
    sphere–sphere, sphere–capsule and capsule–capsule distance (random poses, separated shapes), with witness
    points on the surfaces and w_a − w_b = d n."""
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 150:
        (sa, pa), (sb, pb) = random_shape_pose(rng, kinds[0]), random_shape_pose(rng, kinds[1])
        A = capsule_segment(sa, pa) if sa.kind == "capsule" else (pa.translation, pa.translation)
        B = capsule_segment(sb, pb) if sb.kind == "capsule" else (pb.translation, pb.translation)
        if sa.kind == "sphere" and sb.kind == "sphere":
            core = float(np.linalg.norm(pa.translation - pb.translation))
        elif sa.kind == "sphere":
            core = point_segment_distance(pa.translation, *B)
        elif sb.kind == "sphere":
            core = point_segment_distance(pb.translation, *A)
        else:
            core = segment_segment_distance(*A, *B)
        expected = core - sa.radius - sb.radius
        if expected < 1e-3:
            continue
        checked += 1
        for prox in (fcl_distance(sa, pa, sb, pb), shape_distance(sa, pa, sb, pb)):
            assert prox.distance == pytest.approx(expected, abs=1e-9)
            assert np.allclose(prox.witness_a - prox.witness_b, prox.distance * prox.normal, atol=1e-9)
            assert np.linalg.norm(prox.normal) == pytest.approx(1.0)
            assert point_segment_distance(prox.witness_a, *A) == pytest.approx(sa.radius, abs=1e-9)
            assert point_segment_distance(prox.witness_b, *B) == pytest.approx(sb.radius, abs=1e-9)


def axis_pose(axis, centre) -> pin.SE3:
    """A pose whose z axis is ``axis`` (unit), at ``centre``."""
    x = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(axis, x), axis]), centre)


def test_capsule_box_closed_form_equals_dense_search():
    """The compiled sphere/capsule–box distance (exact segment–box closest points) equals a dense search over the
    segment (to its resolution), the box witness lies on the box, w_a − w_b = d n, and fcl (GJK on capsule–box)
    agrees within its ~1e-3 m tolerance."""
    rng = np.random.default_rng(3)
    rho = 0.01
    s = np.linspace(-1.0, 1.0, 4001)
    checked = 0
    for k in range(300):
        c = rng.uniform(-0.4, 0.4, 3)
        u = rng.normal(size=3) * rng.uniform(0.0, 0.2)
        if k < 30:
            u[:] = 0.0  # points (spheres)
        elif k < 60:
            u = np.array([0.1, 0.0, 0.0])  # axis-aligned segments (faces parallel)
        rot = np.eye(3) if 30 <= k < 80 else random_rotation(rng)
        box = Shape.box(rng.uniform(0.04, 0.4, 3))
        box_pose = pin.SE3(rot, rng.uniform(-0.1, 0.1, 3))
        half = 0.5 * np.asarray(box.size)
        length = np.linalg.norm(u)
        cap = Shape.sphere(rho) if length == 0 else Shape.capsule(rho, 2 * length)
        cap_pose = pin.SE3(np.eye(3), c) if length == 0 else axis_pose(u / length, c)
        prox = shape_distance(cap, cap_pose, box, box_pose)
        pts = (c + s[:, None] * u - box_pose.translation).dot(rot)
        dense = np.sqrt(((pts - np.clip(pts, -half, half)) ** 2).sum(axis=1)).min()
        if dense < 1e-6:
            continue  # the segment meets the box: penetration (tested against fcl below)
        got = prox.distance + rho
        assert dense - 2e-4 * length - 1e-12 <= got <= dense + 1e-12
        assert np.all(np.abs((prox.witness_b - box_pose.translation).dot(rot)) <= half + 1e-12)  # on the box
        assert np.allclose(prox.witness_a - prox.witness_b, prox.distance * prox.normal, atol=1e-12)
        if 60 <= k < 120 and got > 0.01 and length > 1e-3:
            assert fcl_distance(cap, cap_pose, box, box_pose).distance == pytest.approx(prox.distance, abs=3e-3)
        checked += 1
    assert checked > 200


def test_penetration_depth_equals_fcl():
    """In penetration the compiled depth of sphere/capsule–box and box–box pairs (separating axis theorem) equals
    python-fcl's signed distance (EPA, ~1e-4 m for capsules; fcl's own box–box), with w_a − w_b = d n."""
    rng = np.random.default_rng(21)
    checked = {"sphere": 0, "capsule": 0, "box": 0}
    for trial in range(300):
        kind = ("sphere", "capsule", "box")[trial % 3]
        sa = {"sphere": Shape.sphere(rng.uniform(0.01, 0.05)),
              "capsule": Shape.capsule(rng.uniform(0.01, 0.05), rng.uniform(0.05, 0.3)),
              "box": Shape.box(rng.uniform(0.03, 0.2, 3))}[kind]
        sb = Shape.box(rng.uniform(0.05, 0.3, 3))
        pa = pin.SE3(random_rotation(rng), rng.uniform(-0.15, 0.15, 3))
        pb = pin.SE3(random_rotation(rng), rng.uniform(-0.05, 0.05, 3))
        prox = shape_distance(sa, pa, sb, pb)
        if prox.distance > -1e-3:
            continue
        ref = fcl_distance(sa, pa, sb, pb)
        assert prox.distance == pytest.approx(ref.distance, abs=1e-12 if kind == "box" else 2e-4)
        assert np.allclose(prox.witness_a - prox.witness_b, prox.distance * prox.normal, atol=1e-12)
        assert np.linalg.norm(prox.normal) == pytest.approx(1.0)
        checked[kind] += 1
    assert min(checked.values()) >= 30, checked


def test_term_narrow_phase_equals_independent_distances(panda):
    """The term's compiled narrow phase gives, for every pair of random scenes (sphere/capsule/box obstacles,
    self pairs), the distance of an independent closed form (bounded least squares over the cores; 1e-9 m)
    for separated pairs and python-fcl's depth in penetration, and w_a − w_b = d n."""
    rng = np.random.default_rng(12)
    cm = robot_collision_model(panda)
    checked = penetrating = boxes = 0
    for _ in range(30):
        q = panda.random_configuration(rng, 0.1)
        kin = kinematics(panda, q, rng.normal(size=panda.nv))
        obstacles = scene_near_hand(panda, rng, q)
        term = CollisionDistance(panda, obstacles, self_collision=True)
        term.compute(kin)
        poses = {o.name: (o.shape, o.shape_pose) for o in obstacles}
        for link in cm.links:
            fs = kin.frame(panda.frame_id(link))
            shape = cm.shapes(link)[0]
            poses[link] = (shape, pin.SE3(fs.rotation, fs.position) * shape.placement)
        for rep in term.pair_reports(kin, all_pairs=True):
            (sa, pa), (sb, pb) = poses[rep.body_a], poses[rep.body_b]
            assert np.allclose(rep.witness_a - rep.witness_b, rep.distance * rep.normal, atol=1e-12)
            if rep.distance > 1e-6:
                assert rep.distance == pytest.approx(reference_distance(sa, pa, sb, pb)[0], abs=1e-9)
            elif not rep.fallback:
                assert rep.distance == pytest.approx(fcl_distance(sa, pa, sb, pb).distance, abs=2e-4)
                penetrating += 1
            checked += 1
            boxes += "box" in (sa.kind, sb.kind)
    assert checked > 1000 and penetrating >= 30 and boxes >= 100


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_fitted_capsules_enclose_the_urdf_collision_geometry(name, request):
    """Every link with URDF collision geometry gets primitive shapes (meshes: a PCA capsule) that contain
    every mesh vertex and every primitive's corners, expressed in the link frame."""
    robot = request.getfixturevalue(name)
    cm = robot_collision_model(robot)
    geom = pin.buildGeomFromUrdf(robot.full_model, str(robot.urdf_path), pin.GeometryType.COLLISION,
                                 package_dirs=[str(p) for p in robot.package_dirs])
    assert set(cm.links) == {robot.full_model.frames[o.parentFrame].name for o in geom.geometryObjects}
    for obj in geom.geometryObjects:
        frame = robot.full_model.frames[obj.parentFrame]
        place = frame.placement.inverse() * obj.placement
        g = obj.geometry
        if hasattr(g, "vertices"):
            local = np.asarray(g.vertices())
        elif hasattr(g, "halfSide"):
            local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * np.asarray(g.halfSide)
        else:
            continue
        pts = local.dot(np.asarray(place.rotation).T) + place.translation
        inside = np.zeros(len(pts), dtype=bool)
        for shape in cm.shapes(frame.name):
            inside |= shape.contains(pts, tol=1e-7)
        assert inside.all(), f"{frame.name}: {np.count_nonzero(~inside)} points outside its shapes"
    assert all(s.kind in ("capsule", "sphere", "box", "cylinder") for shapes in cm.links.values() for s in shapes)
    assert robot_collision_model(robot).links == cm.links  # cached, stable


def test_collision_model_overrides_and_fit():
    """Shapes can be overridden or removed per link; an unknown link names the valid ones; fit_capsule encloses."""
    panda = ts.load_robot("panda")
    ball = Shape.sphere(0.2)
    cm = robot_collision_model(panda, {"panda_hand": ball, "panda_link0": None})
    assert cm.shapes("panda_hand") == (ball,) and "panda_link0" not in cm.links
    with pytest.raises(ts.UnknownFrameError, match="panda_hnd"):
        robot_collision_model(panda, {"panda_hnd": ball})
    with pytest.raises(ts.UnknownFrameError, match="panda_link3"):
        cm.shapes("nope")
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [0.3, 0.05, 0.02]
    cap = fit_capsule(pts)
    assert cap.kind == "capsule" and cap.contains(pts, tol=1e-9).all()
    assert abs(cap.placement.rotation[:, 2].dot([1.0, 0.0, 0.0])) > 0.99  # along the principal axis


# --------------------------------------------------------------------------- pairs
def test_self_collision_pairs_follow_the_rules(panda):
    """Rigid (same joint) and adjacent links are excluded, also across the fixed/locked joints of the
    hand; SRDF-disabled pairs are excluded; link1–link6 and hand–link2 are kept."""
    sel = select_self_collision_pairs(panda)
    kept = {frozenset(p) for p in sel.pairs}
    assert frozenset(("panda_link1", "panda_link6")) in kept
    assert frozenset(("panda_hand", "panda_link2")) in kept
    assert sel.reason("panda_link7", "panda_hand") == "rigid"
    assert sel.reason("panda_hand", "panda_leftfinger") == "rigid"
    assert sel.reason("panda_link2", "panda_link3") == "adjacent"
    assert sel.reason("panda_link6", "panda_hand") == "adjacent"  # across the fixed joint link7–link8–hand
    disabled = srdf_disabled_pairs(panda.srdf_path)
    assert frozenset(("panda_link3", "panda_link5")) in disabled
    assert sel.reason("panda_link3", "panda_link5") == "SRDF"
    for a, b in sel.pairs:
        assert frozenset((a, b)) not in disabled
        ja = panda.model.frames[panda.frame_id(a)].parentJoint
        jb = panda.model.frames[panda.frame_id(b)].parentJoint
        assert ja != jb and panda.model.parents[ja] != jb and panda.model.parents[jb] != ja
    # Without the SRDF, pairs touching at the neutral configuration are the ones dropped on top.
    raw = select_self_collision_pairs(panda, srdf=False)
    assert len(raw.pairs) > len(sel.pairs)
    cm = robot_collision_model(panda)
    for (a, b), why in raw.excluded.items():
        if why.startswith("touching"):
            assert link_distance(panda, cm, a, b, pin.neutral(panda.model)) <= 1e-3 or "SRDF state" in why
    for a, b in raw.pairs:
        assert link_distance(panda, cm, a, b, pin.neutral(panda.model)) > 1e-3


def test_ur5_collision_model_and_pairs(ur5):
    """The UR5 works too: fitted shapes, SRDF-honoured self pairs, and a control step with obstacles."""
    sel = select_self_collision_pairs(ur5)
    assert sel.reason("upper_arm_link", "forearm_link") in ("adjacent", "SRDF")
    assert frozenset(("base_link", "forearm_link")) in {frozenset(p) for p in sel.pairs}
    q = np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3])
    kin = kinematics(ur5, q, np.full(6, 0.2))
    tool = kin.frame(ur5.frame_id("tool0")).position
    term = CollisionDistance(ur5, [Obstacle.sphere(0.05, tool + [0.12, 0, 0]), Obstacle.box([0.1] * 3, tool + [0, 0.2, 0])],
                             self_collision=True)
    rows = term.compute(kin)
    assert rows.C.shape[0] >= 1 and np.all(np.isfinite(rows.C)) and np.all(np.isfinite(rows.lower))
    stack = ts.TaskStack(ur5, [[term], [ts.PostureTask(ur5, q)]], hard=[ts.JointBounds(ur5, DT)])
    assert stack.step(q, np.zeros(6)).ok


# --------------------------------------------------------------------------- the row
def scene_near_hand(robot, rng, q, with_box=True):
    kin = kinematics(robot, q)
    hand = kin.frame(robot.frame_id("panda_hand")).position
    elbow = kin.frame(robot.frame_id("panda_link4")).position
    obstacles = [Obstacle.sphere(0.05, hand + rng.normal(size=3) * 0.12),
                 Obstacle.capsule(0.03, 0.25, (elbow + rng.normal(size=3) * 0.12, random_rotation(rng)))]
    if with_box:
        obstacles.append(Obstacle.box([0.1, 0.2, 0.15], (hand + rng.normal(size=3) * 0.15, random_rotation(rng))))
    return obstacles


def distances_at(term, robot, q):
    return term.distances(kinematics(robot, q))


def test_distance_jacobian_and_rate_equal_finite_differences(panda):
    """For robot–obstacle (sphere, capsule, box) and self pairs within influence and not in contact, the
    row is ∂d/∂q and row·v is ḋ (central differences of the exact distances, relative tolerance 1e-4)."""
    rng = np.random.default_rng(11)
    h = 1e-6
    n_obstacle = n_self = 0
    for _ in range(12):
        q = panda.random_configuration(rng, 0.1)
        v = rng.normal(size=panda.nv)
        term = CollisionDistance(panda, scene_near_hand(panda, rng, q), self_collision=True, influence_distance=0.3)
        rows = term.compute(kinematics(panda, q, v))
        ids, d, ddot = term.rates(kinematics(panda, q, v))
        grad = np.empty((panda.nv, term.n_pairs))
        for i in range(panda.nv):
            e = np.zeros(panda.nv)
            e[i] = h
            grad[i] = (distances_at(term, panda, pin.integrate(panda.model, q, e))
                       - distances_at(term, panda, pin.integrate(panda.model, q, -e))) / (2 * h)
        fd_rate = (distances_at(term, panda, pin.integrate(panda.model, q, h * v))
                   - distances_at(term, panda, pin.integrate(panda.model, q, -h * v))) / (2 * h)
        for k, p in enumerate(ids[:term.n_closest]):  # the pairs' closest points (then other witnesses)
            if d[k] < 5e-3:
                continue
            scale = max(1e-2, np.abs(grad[:, p]).max())
            assert np.allclose(rows.C[k], grad[:, p], rtol=1e-4, atol=1e-4 * scale), term.pair_names[p]
            assert ddot[k] == pytest.approx(fd_rate[p], rel=1e-4, abs=1e-6)
            assert ddot[k] == pytest.approx(rows.C[k].dot(v), abs=1e-12)
            if term.pair_kinds[p] == "self":
                n_self += 1
            else:
                n_obstacle += 1
    assert n_obstacle >= 30 and n_self >= 5


def test_rows_are_the_task_point_formula(panda):
    """The row is nᵀ(J_a − J_b) with J the task-point Jacobian (eq. 3.2) of a point fixed to each link at its
    witness point (equally at its core point), and, to first order, the drift is nᵀ(a_a − a_b) with a the
    task-point drift at the core points (p = w ± ρ n)."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(8):
        q, v = panda.random_configuration(rng, 0.1), rng.normal(size=panda.nv)
        kin = kinematics(panda, q, v)
        term = CollisionDistance(panda, scene_near_hand(panda, rng, q, with_box=False), self_collision=True,
                                 influence_distance=0.3, second_order=False)
        rows = term.compute(kin)
        reports = {(r.body_a, r.body_b): r for r in term.pair_reports(kin)}
        for k, p in enumerate(term.active_pairs[:term.n_closest]):
            link_a, body_b = term.pair_names[p]
            rep = reports[(link_a, body_b)]
            n = rep.normal

            def point_terms(link, w):
                fs = kin.frame(panda.frame_id(link))
                tp = ts.TaskPoints(panda, link, fs.rotation.T.dot(w - fs.position)[None])
                _, _, A, drift = tp.point_kinematics(kin)
                return n.dot(A), n.dot(drift[0])

            rho_a = term.collision_model.shapes(link_a)[0].radius
            Ja, aa = point_terms(link_a, rep.witness_a)
            Ja_core, aa_core = point_terms(link_a, rep.witness_a + rho_a * n)
            if term.pair_kinds[p] == "self":
                rho_b = term.collision_model.shapes(body_b)[0].radius
                Jb, _ = point_terms(body_b, rep.witness_b)
                _, ab_core = point_terms(body_b, rep.witness_b - rho_b * n)
            else:
                Jb, ab_core = np.zeros(panda.nv), 0.0
            assert np.allclose(rows.C[k], Ja - Jb, atol=1e-12)
            assert np.allclose(Ja_core, Ja, atol=1e-12)
            expected = -(aa_core - ab_core) - term.kd * (Ja - Jb).dot(v) - term.kp * (rep.distance - term.safety_distance)
            assert rows.lower[k] == pytest.approx(expected, abs=1e-9)
            checked += 1
    assert checked >= 20


def test_the_barrier_stops_every_approach_the_damper_overshoots():
    """The comparison system d̈ = bound(e, ḋ) of one pair, integrated finely (semi-implicit Euler, 2e-5 s)
    from 2000 random states (e₀ in (1 mm, 10 cm), closing at up to 3 m/s, k_p from 1 to 1e4, k_d critically,
    over- and underdamped): e never goes below 0 (to 2e-5 m, the integrator's error at 3 m/s), while the
    damper alone crosses d_s from many of them. The kernel's braking part equals the formula on those
    states, and the bound is continuous where the braking part takes over."""
    from taskstack.collision._kernels import braking_deceleration

    rng = np.random.default_rng(7)
    n = 2000
    kp = 10 ** rng.uniform(0, 4, n)
    kd = 2 * np.sqrt(kp) * rng.choice([1.0, 2.0, 0.5], n) * rng.uniform(0.9, 1.1, n) ** (rng.random(n) > 0.3)
    e0, rate0 = rng.uniform(1e-3, 0.1, n), -rng.uniform(0.0, 3.0, n)
    kernel = np.array([max(-kd[k] * rate0[k] - kp[k] * e0[k], braking_deceleration(e0[k], rate0[k], kp[k], kd[k]))
                       for k in range(n)])
    np.testing.assert_allclose(kernel, row_bound(e0, rate0, kp, kd), rtol=1e-12, atol=1e-12)
    lowest = {}
    for braking in (True, False):
        e, r, low = e0.copy(), rate0.copy(), e0.copy()
        dt = 2e-5
        for _ in range(int(0.3 / dt)):
            a = row_bound(e, r, kp, kd) if braking else -kd * r - kp * e
            r = r + a * dt
            e = e + r * dt
            np.minimum(low, e, out=low)
        lowest[braking] = low
    assert lowest[True].min() >= -2e-5, lowest[True].min()
    assert np.count_nonzero(lowest[False] < -1e-3) > 200
    # continuity where the braking part takes over (critically damped: at −ḋ = √k_p e)
    kp1, kd1, e1 = 100.0, 20.0, 0.05
    at = -np.sqrt(kp1) * e1
    for r1 in (at * (1 - 1e-9), at * (1 + 1e-9)):
        bound = max(-kd1 * r1 - kp1 * e1, braking_deceleration(e1, r1, kp1, kd1))
        assert bound == pytest.approx(-kd1 * at - kp1 * e1, rel=1e-6)


def test_second_order_drift_equals_finite_differences(panda):
    """With the normal's rotation and the witness points' sliding (second_order=True, the default), the
    row's d̈ at q̈ = 0 equals the second central difference of d along (q, v), also with a moving,
    rotating obstacle; the first-order drift alone misses it by up to several m/s²."""
    rng = np.random.default_rng(2)
    h = 1e-4
    worst_first = 0.0
    checked = 0
    for _trial in range(10):
        q, v = panda.random_configuration(rng, 0.1), rng.normal(size=panda.nv) * 0.7
        obstacles = scene_near_hand(panda, rng, q, with_box=False)
        lin, ang = rng.normal(size=3) * 0.3, rng.normal(size=3)
        moving = obstacles[1]  # the capsule: its angular velocity moves its surface
        moving.set_velocity(lin, ang)
        pose0 = moving.pose

        def d_at(t):
            moving.set_pose((pose0.translation + t * lin, pin.exp3(t * ang).dot(pose0.rotation)))
            out = distances_at(term, panda, pin.integrate(panda.model, q, t * v))
            moving.set_pose(pose0)
            return out

        for second in (False, True):
            term = CollisionDistance(panda, obstacles, self_collision=True, influence_distance=0.3, second_order=second)
            kin = kinematics(panda, q, v)
            rows = term.compute(kin)
            ids, d, ddot = term.rates(kin)
            d2_model = -(rows.lower - row_bound(d - term.safety_distance, ddot, term.kp, term.kd))
            d2_fd = (d_at(h) - 2 * d_at(0.0) + d_at(-h)) / h ** 2
            for k, p in enumerate(ids[:term.n_closest]):
                if d[k] < 5e-3:
                    continue
                err = abs(d2_model[k] - d2_fd[p])
                if second:
                    assert err <= 1e-3 * max(1.0, abs(d2_fd[p])), (term.pair_names[p], d2_model[k], d2_fd[p])
                    checked += 1
                else:
                    worst_first = max(worst_first, err)
    assert checked >= 30
    assert worst_first > 0.5  # the correction matters


def test_obstacle_velocity_enters_the_rate(panda):
    """ḋ includes −nᵀ(v_o + ω_o × (w_b − o)): moving the obstacle by its velocity over ±h changes d by ±h ḋ
    with the robot at rest; the obstacle's rotation moves the surface of an off-centre shape."""
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(10):
        q = panda.random_configuration(rng, 0.1)
        kin0 = kinematics(panda, q)
        hand = kin0.frame(panda.frame_id("panda_hand")).position
        shape = Shape.capsule(0.03, 0.2, pin.SE3(random_rotation(rng), np.array([0.05, 0.0, 0.0])))
        obstacle = Obstacle(shape, (hand + rng.normal(size=3) * 0.12, random_rotation(rng)))
        lin, ang = rng.normal(size=3) * 0.5, rng.normal(size=3) * 2.0
        obstacle.set_velocity(lin, ang)
        term = CollisionDistance(panda, [obstacle], influence_distance=0.3)
        ids, d, ddot = term.rates(kinematics(panda, q))
        pose0 = obstacle.pose
        h = 1e-6

        def d_at(t):
            obstacle.set_pose((pose0.translation + t * lin, pin.exp3(t * ang).dot(pose0.rotation)))
            out = distances_at(term, panda, q)
            obstacle.set_pose(pose0)
            return out

        fd = (d_at(h) - d_at(-h)) / (2 * h)
        for k, p in enumerate(ids[:term.n_closest]):
            if d[k] > 5e-3:
                assert ddot[k] == pytest.approx(fd[p], rel=1e-4, abs=1e-7)
                checked += 1
        assert np.allclose(term.compute(kinematics(panda, q)).C.dot(np.zeros(panda.nv)), 0.0)
    assert checked >= 10


def test_row_keeps_a_direction_at_contact_and_in_penetration(panda):
    """Touching, penetrating and deep (cores meeting) contacts, and a capsule core inside a box, all give
    rows with a useful norm, pointing along the last valid normal once the pair had one."""
    kin = kinematics(panda, Q0)
    hand = kin.frame(panda.frame_id("panda_hand"))
    hand_shape = robot_collision_model(panda).shapes("panda_hand")[0]
    core_centre = hand.position + hand.rotation.dot(hand_shape.placement.translation)
    out_dir = hand.rotation.dot(hand_shape.placement.rotation[:, 0])  # perpendicular to the hand's axis
    ball = Obstacle.sphere(0.04, core_centre + out_dir * 0.3)
    box = Obstacle.box([0.4, 0.4, 0.4], core_centre + out_dir * 2.0)
    term = CollisionDistance(panda, [ball, box], links=["panda_hand"])
    rows = term.compute(kin)
    assert rows.C.shape[0] == 0
    separated = None
    for gap in (0.1, 0.02, 0.0, -0.03, -(hand_shape.radius + 0.04)):  # the last one: centre on the core
        ball.set_pose(core_centre + out_dir * (hand_shape.radius + 0.04 + gap))
        kin = kinematics(panda, Q0, np.full(panda.nv, 0.1))
        rows = term.compute(kin)
        (rep,) = [r for r in term.pair_reports(kin) if r.body_b == ball.name]
        assert rep.distance == pytest.approx(gap, abs=1e-9)
        assert term.n_closest == 1 and np.linalg.norm(rows.C[0]) > 0.05
        assert np.all(np.isfinite(rows.lower))
        if gap > 0:
            separated = rep.normal
        else:
            assert rep.normal.dot(separated) > 0.99  # keeps pushing the hand out the way it came
    ball.set_pose(core_centre + out_dir * 3.0)
    box.set_pose(core_centre)  # the hand's core inside the box: penetration depth (separating axes)
    kin = kinematics(panda, Q0)
    rows = term.compute(kin)
    (rep,) = [r for r in term.pair_reports(kin) if r.body_b == box.name]
    assert rep.distance < 0 and term.n_closest == 1 and np.linalg.norm(rows.C[0]) > 0.05


def test_distance_and_reports(panda):
    """distance() is the exact minimum over all pairs, also when no pair is within influence; the reports
    name each pair and mark the active ones."""
    rng = np.random.default_rng(9)
    q = Q0
    obstacles = scene_near_hand(panda, rng, q)
    term = CollisionDistance(panda, obstacles, self_collision=True)
    kin = kinematics(panda, q)
    assert term.distance(kin) == pytest.approx(term.distances(kin).min())
    far = CollisionDistance(panda, [Obstacle.sphere(0.1, [2.0, 2.0, 2.0])])
    assert far.compute(kin).C.shape == (0, panda.nv)
    assert far.distance(kin) == pytest.approx(far.distances(kin).min()) and far.distance(kin) > 1.5
    reports = term.pair_reports(kin, all_pairs=True)
    assert len(reports) == term.n_pairs
    assert {r.kind for r in reports} == {"obstacle", "self"}
    active = [r for r in reports if r.active]
    assert len(active) == term.n_closest <= term.compute(kin).C.shape[0]
    assert all(r.distance < term.influence_distance for r in active)
    assert all(r.distance >= term.influence_distance for r in reports if not r.active)


def test_evaluation_is_reused_at_the_same_state_and_redone_when_anything_moves(panda, monkeypatch):
    """An update at an unchanged (q, v) reuses the last evaluation (the env measures the robot for its
    observation, then again for the next control step); a new q, v or obstacle pose redoes it."""
    rng = np.random.default_rng(4)
    obstacles = scene_near_hand(panda, rng, Q0)
    term = CollisionDistance(panda, obstacles, self_collision=True)
    calls = []
    evaluate = term._evaluate_state
    monkeypatch.setattr(term, "_evaluate_state", lambda kin: calls.append(1) or evaluate(kin))
    v = np.full(panda.nv, 0.1)
    first = term.compute(panda.update(Q0, v))
    n = len(calls)
    assert n >= 1
    again = term.compute(panda.update(Q0.copy(), v.copy()))  # a new update, the same state
    assert len(calls) == n and again.C is first.C
    moved = term.compute(panda.update(Q0, 1.01 * v))
    assert len(calls) == n + 1 and not np.array_equal(moved.lower, first.lower)
    obstacles[0].set_pose(position=obstacles[0].position + [0.0, 0.0, 0.01])
    term.compute(panda.update(Q0, 1.01 * v))
    assert len(calls) == n + 2


def test_term_is_usable_hard_in_a_level_and_soft(panda):
    """The same rows work as a hard constraint, as level 1 of the strict hierarchy and in soft mode; with a
    reachable target behind the obstacle, the hard and level-1 rows hold at the solution."""
    kin = kinematics(panda, Q0)
    hand = kin.frame(panda.frame_id("panda_hand")).position
    target = hand + np.array([0.0, 0.3, 0.0])
    for mode in ("hard", "level", "soft"):
        ball = Obstacle.sphere(0.04, hand + np.array([0.0, 0.13, 0.0]))
        term = CollisionDistance(panda, [ball], name="avoid")
        pos = ts.PositionTask(panda, "panda_hand", target, kp=10.0)
        posture = ts.PostureTask(panda, Q0, kp=1.0)
        bounds = ts.JointBounds(panda, DT)
        if mode == "hard":
            stack = ts.TaskStack(panda, [[pos], [posture]], hard=[bounds, term])
        elif mode == "level":
            stack = ts.TaskStack(panda, [[term], [pos], [posture]], hard=[bounds])
        else:
            stack = ts.TaskStack(panda, [[term], [pos], [posture]], hard=[bounds], mode="soft")
        q, v = Q0.copy(), np.zeros(panda.nv)
        for _ in range(60):
            out = stack.step(q, v)
            assert out.ok
            rows = out.inequalities["avoid"]
            if mode != "soft" and rows.C.shape[0]:
                # Up to the QP solver's tolerance (proxqp, eps_abs ~1e-5 on equilibrated rows).
                assert np.all(rows.C.dot(out.qdd) >= rows.lower - 1e-4 * np.maximum(1.0, np.abs(rows.lower)))
            q, v = ts.integrate(panda.model, q, v, out.qdd, DT)
        assert term.distance(panda.update(q)) > term.safety_distance - 0.01


# --------------------------------------------------------------------------- closed loop
def _reach_scene(rng, hand0):
    """A reach target 0.3–0.5 m from the hand (in the workspace in front of the robot) and a sphere on, or
    at most 6 cm off, the straight path to it; None if the target falls outside the workspace box."""
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    target = hand0 + direction * rng.uniform(0.3, 0.5)
    if not (0.2 < target[0] < 0.75 and abs(target[1]) < 0.5 and 0.15 < target[2] < 0.8):
        return None
    path = target - hand0
    side = np.cross(path, rng.normal(size=3))
    side /= np.linalg.norm(side)
    radius = rng.uniform(0.03, 0.07)
    centre = hand0 + rng.uniform(0.4, 0.65) * path + side * rng.uniform(0.0, 0.06)
    return target, radius, centre


HORIZON = 2.0  # s per avoidance scene
#: The scenes use the default back-end (the compiled dual active set); the constraint's guarantee does not
#: depend on the back-end (tests/test_collision_closed_loop.py and the stress run cover the other shapes).
SCENE_SOLVER = ts.DEFAULT_SOLVER
#: Random sphere scenes of the test below (hard rows on even scenes, a level on odd ones).
N_SCENES = 60


def test_avoidance_keeps_the_safety_distance_in_random_sphere_scenes(panda):
    """60 random static scenes: a sphere near the straight reach path of the hand; collision rows hard
    (even scenes) or on level 1 (odd), the hand's position on the next level, posture last, joint bounds
    hard; at most 2 s at 100 Hz, stopping once the arm has settled (target reached, or blocked). The robot
    never comes closer than d_s − 5 mm to the obstacle.

    The reach gain (k_p = 10 /s²) keeps the approach within what the joints' 10 rad/s² can brake: with
    far more aggressive reaches the rows and the joint bounds can become jointly infeasible (hard mode)
    or traded against each other (slack, level mode), and a few mm more are lost.
    """
    start = time.perf_counter()
    rng = np.random.default_rng(2024)
    kin0 = kinematics(panda, Q0)
    hand0 = kin0.frame(panda.frame_id("panda_hand")).position.copy()
    # The links' capsules at the start, to discard scenes whose obstacle already touches the arm.
    cores = []
    for link, shapes in robot_collision_model(panda).links.items():
        fs = kin0.frame(panda.frame_id(link))
        for shape in shapes:
            a, b = capsule_segment(shape, pin.SE3(fs.rotation, fs.position) * shape.placement) \
                if shape.kind == "capsule" else (fs.position,) * 2
            cores.append((a, b, shape.radius))
    bounds = ts.JointBounds(panda, DT)
    posture = ts.PostureTask(panda, Q0, kp=1.0)
    d_s = 0.05
    worst, scenes, steps, settled = np.inf, 0, 0, 0
    while scenes < N_SCENES:
        scene = _reach_scene(rng, hand0)
        if scene is None:
            continue
        target, radius, centre = scene
        # Feasible scenes only: safe at the start, and the target itself away from the obstacle.
        if np.linalg.norm(target - centre) < radius + d_s + 0.1 or \
                min(point_segment_distance(centre, a, b) - r for a, b, r in cores) - radius < d_s + 0.01:
            continue
        term = CollisionDistance(panda, [Obstacle.sphere(radius, centre)], safety_distance=d_s, name="avoid")
        assert term.distance(kin0) >= d_s + 0.01 - 1e-9
        pos = ts.PositionTask(panda, "panda_hand", target, kp=10.0)
        if scenes % 2 == 0:
            stack = ts.TaskStack(panda, [[pos], [posture]], hard=[bounds, term], solver=SCENE_SOLVER)
        else:
            stack = ts.TaskStack(panda, [[term], [pos], [posture]], hard=[bounds], solver=SCENE_SOLVER)
        q, v = Q0.copy(), np.zeros(panda.nv)
        closest = np.inf
        for k in range(int(HORIZON / DT)):
            out = stack.step(q, v)
            assert np.all(np.isfinite(out.qdd))
            closest = min(closest, term.distance(panda.kinematics))
            q, v = ts.integrate(panda.model, q, v, out.qdd, DT)
            steps += 1
            # Done once the hand has reached the target, or has come to rest (blocked behind the obstacle).
            term_out = out.terms[pos.name]
            hand_speed = np.linalg.norm(term_out.error_rate)
            if (np.linalg.norm(term_out.error) < 0.01 and hand_speed < 0.02) or (k > 50 and hand_speed < 0.002):
                settled += 1
                break
        closest = min(closest, term.distance(panda.update(q)))
        assert closest >= term.safety_distance - 0.005, f"scene {scenes}: closest {closest:.4f} m"
        worst = min(worst, closest)
        scenes += 1
    elapsed = time.perf_counter() - start
    print(f"\n{N_SCENES} avoidance scenes: {steps} control steps in {elapsed:.1f} s, closest approach {worst:.4f} m, "
          f"{settled} settled early")


def test_self_collision_pairs_keep_the_arm_off_itself(panda):
    """Reach targets that pull the hand into the arm's own body (near the base and the shoulder): with the
    self-collision rows on level 1 the arm stops short and no self pair comes closer than d_s − 5 mm."""
    rng = np.random.default_rng(8)
    term = CollisionDistance(panda, [], self_collision=True, name="self")
    assert term.distance(kinematics(panda, Q0)) > term.safety_distance
    bounds = ts.JointBounds(panda, DT)
    posture = ts.PostureTask(panda, Q0, kp=1.0)
    targets = [np.array([0.05, 0.0, 0.25]), np.array([0.0, 0.1, 0.45]), np.array([-0.1, -0.1, 0.2]),
               np.array([0.1, 0.05, 0.1])] + [rng.uniform([-0.15, -0.15, 0.05], [0.15, 0.15, 0.5]) for _ in range(4)]
    pulled_in = 0
    for target in targets:
        pos = ts.PositionTask(panda, "panda_hand", target, kp=10.0)
        stack = ts.TaskStack(panda, [[term], [pos], [posture]], hard=[bounds])
        q, v = Q0.copy(), np.zeros(panda.nv)
        closest = np.inf
        for _ in range(int(2.5 / DT)):
            out = stack.step(q, v)
            closest = min(closest, term.distance(panda.kinematics))
            q, v = ts.integrate(panda.model, q, v, out.qdd, DT)
        assert closest >= term.safety_distance - 0.005, f"target {target}: closest {closest:.4f} m"
        pulled_in += closest < term.influence_distance
    assert pulled_in >= 4  # the targets do bring the arm close to itself


# --------------------------------------------------------------------------- bad input
def test_bad_input_gets_clear_exceptions(panda):
    """Unknown links, negative or inconsistent distances, bad gains, non-finite obstacle poses and motions,
    and non-positive shape dimensions raise taskstack errors that name the culprit."""
    ball = Obstacle.sphere(0.05, [0.5, 0.0, 0.5])
    with pytest.raises(ts.UnknownFrameError, match="panda_hnd") as info:
        CollisionDistance(panda, [ball], links=["panda_hnd"])
    assert "panda_hand" in str(info.value)
    with pytest.raises(ts.UnknownFrameError, match="panda_link9"):
        CollisionDistance(panda, [], self_collision=[("panda_link1", "panda_link9")])
    with pytest.raises(ts.InvalidParameterError, match="safety_distance.*-0.01"):
        CollisionDistance(panda, [ball], safety_distance=-0.01)
    with pytest.raises(ts.InvalidParameterError, match="influence_distance.*0.04"):
        CollisionDistance(panda, [ball], safety_distance=0.05, influence_distance=0.04)
    with pytest.raises(ts.InvalidParameterError, match="kp"):
        CollisionDistance(panda, [ball], kp=0.0)
    with pytest.raises(ts.InvalidParameterError, match="witness_gap"):
        CollisionDistance(panda, [ball], witness_gap=-0.01)
    with pytest.raises(ts.InvalidParameterError, match="dt.*0.0"):
        CollisionDistance(panda, [ball], dt=0.0)
    with pytest.raises(ts.InvalidParameterError, match="fixed to the world"):
        CollisionDistance(panda, [ball], links=["panda_link0"])
    with pytest.raises(ts.InvalidParameterError, match="same joint"):
        CollisionDistance(panda, [], self_collision=[("panda_link7", "panda_hand")])
    with pytest.raises(ts.InvalidParameterError, match="Obstacle"):
        CollisionDistance(panda, [Shape.sphere(0.1)])
    with pytest.raises(ts.InvalidParameterError, match="finite"):
        Obstacle.sphere(0.05, [np.nan, 0.0, 0.0])
    with pytest.raises(ts.InvalidParameterError, match="finite"):
        ball.set_pose(position=[0.0, np.inf, 0.0])
    assert np.all(np.isfinite(ball.position))  # a rejected pose leaves the obstacle unchanged
    with pytest.raises(ts.InvalidParameterError, match="rotation"):
        ball.set_pose(([0.0, 0.0, 0.0], 2.0 * np.eye(3)))
    with pytest.raises(ts.InvalidParameterError, match="angular velocity"):
        ball.set_velocity([0.0, 0.0, 0.0], [np.nan, 0.0, 0.0])
    with pytest.raises(ts.InvalidParameterError, match="radius"):
        Obstacle.sphere(-0.05, [0.0, 0.0, 0.0])
    with pytest.raises(ts.InvalidParameterError, match=r"box size\[1\]"):
        Obstacle.box([0.1, 0.0, 0.1])
    with pytest.raises(ts.InvalidParameterError, match="cylinder length"):
        Obstacle.cylinder(0.1, np.inf)
    with pytest.raises(ts.InvalidParameterError, match="kind"):
        Shape("cone", radius=0.1)
    with pytest.raises(ts.InvalidParameterError, match="touch_margin"):
        select_self_collision_pairs(panda, touch_margin=-1.0)
    # Errors are TaskStackErrors (and ValueError / KeyError for generic handlers).
    assert issubclass(ts.InvalidParameterError, ValueError) and issubclass(ts.UnknownFrameError, KeyError)
