"""Closed-loop safety of the collision rows against every obstacle shape, static and moving.

Random scenes on the Panda and the UR5: a sphere, capsule or box obstacle on or near the straight
path of the hand to a reach target, static or moving (up to 0.5 m/s, boxes and capsules also
rotating), the strict stack ``[avoid (obstacle and self pairs)] > [reach] > [posture]`` with hard
joint bounds, 100 Hz on the kinematic double integrator. Whenever the avoidance level reports zero
slack at every step (avoidance feasible), the distance never goes below ``d_s − 5 mm``; scenes in
which it does not hold the level reports the slack it needed.

:func:`run_scenes` is also the bigger run (``python -c "from tests.test_collision_closed_loop import
main; main()"``).
"""

from __future__ import annotations

import numpy as np
import pytest
import pinocchio as pin

import taskstack as ts
from taskstack.collision import CollisionDistance, Obstacle

DT = 0.01
D_S = 0.05
#: The one-step test's domain: accelerations up to ACC rad / δt² (rad/s²), joint speeds up to SPEED rad/s.
ACC, SPEED = 0.02, 1.5
#: Robot → (hand frame, start configuration (rad), workspace box for the targets (m)).
SETUPS = {
    "panda": ("panda_hand", np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
              (np.array([0.2, -0.5, 0.15]), np.array([0.75, 0.5, 0.8]))),
    "ur5": ("tool0", np.array([0.0, -1.2, 1.4, -1.5, -1.5, 0.3]),
            (np.array([-0.7, -0.7, 0.05]), np.array([0.7, 0.7, 0.8]))),
}
KINDS = ("sphere", "capsule", "box")


def random_obstacle(rng, kind, centre) -> Obstacle:
    rot = pin.exp3(rng.normal(size=3))
    if kind == "sphere":
        return Obstacle.sphere(rng.uniform(0.03, 0.07), centre)
    if kind == "capsule":
        return Obstacle.capsule(rng.uniform(0.02, 0.05), rng.uniform(0.1, 0.3), (centre, rot))
    return Obstacle.box(rng.uniform(0.04, 0.2, 3), (centre, rot))


def make_scene(robot, rng, kind, moving, dt=DT, period=None):
    """A reach target and an obstacle near the straight path; None if the scene is not feasible at the start.
    ``dt``: control period (s); ``period``: the avoidance term's ``dt`` (None: continuous-time rows only)."""
    hand_frame, q0, (lo, hi) = SETUPS[robot.name]
    kin = robot.update(q0)
    hand0 = kin.frame(robot.frame_id(hand_frame)).position.copy()
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    target = hand0 + direction * rng.uniform(0.3, 0.5)
    if np.any(target < lo) or np.any(target > hi):
        return None
    path = target - hand0
    side = np.cross(path, rng.normal(size=3))
    side /= np.linalg.norm(side)
    obstacle = random_obstacle(rng, kind, hand0 + rng.uniform(0.4, 0.65) * path + side * rng.uniform(0.0, 0.06))
    if moving:
        lin = rng.normal(size=3)
        lin *= rng.uniform(0.05, 0.5) / np.linalg.norm(lin)
        ang = rng.normal(size=3) * rng.uniform(0.0, 1.0) if kind != "sphere" else None
        obstacle.set_velocity(lin, ang)
    avoid = CollisionDistance(robot, [obstacle], self_collision=clear_self_pairs(robot), safety_distance=D_S,
                              dt=period, name="avoid")
    # Feasible at the start: every pair clear of d_s, and the target itself away from the obstacle.
    if avoid.distance(kinematics(robot, q0)) < D_S + 0.01:
        return None
    if np.linalg.norm(target - obstacle.position) < obstacle.shape.bounding_radius + D_S + 0.1:
        return None
    reach = ts.PositionTask(robot, hand_frame, target, kp=10.0)
    stack = ts.TaskStack(robot, [[avoid], [reach], [ts.PostureTask(robot, q0, kp=1.0)]],
                         hard=[ts.JointBounds(robot, dt)])
    return stack, avoid, obstacle, q0


_CLEAR: dict[str, list] = {}


def clear_self_pairs(robot) -> list[tuple[str, str]]:
    """The robot's self-collision pairs that start at least d_s + 1 cm apart (the others start infeasible)."""
    if robot.name not in _CLEAR:
        term = CollisionDistance(robot, [], self_collision=True, safety_distance=D_S)
        d = term.distances(kinematics(robot, SETUPS[robot.name][1]))
        close = {term.pair_names[p] for p in np.flatnonzero(d < D_S + 0.01)}
        _CLEAR[robot.name] = [pair for pair in term.self_pairs if pair not in close]
    return _CLEAR[robot.name]


def kinematics(robot, q, v=None):
    kin = ts.Kinematics(robot.model)
    kin.update(q, np.zeros(robot.nv) if v is None else v)
    return kin


def hold(model, q, v, qdd, dt):
    """One control period of constant q̈ integrated exactly (a zero-order hold): q ⊕ (v δt + ½ q̈ δt²), v + q̈ δt."""
    return pin.integrate(model, q, dt * v + 0.5 * dt * dt * qdd), v + dt * qdd


def run_scene(robot, stack, avoid, obstacle, q0, steps, dt=DT, integrate=ts.integrate):
    """Closest approach minus d_s (m) over the run, and whether the avoidance level had zero slack throughout."""
    q, v = q0.copy(), np.zeros(robot.nv)
    margin, feasible = np.inf, True
    for _ in range(steps):
        out = stack.step(q, v)
        level = out.levels[0]
        feasible &= level.status == ts.SolveStatus.OPTIMAL and level.slack == 0.0
        margin = min(margin, avoid.distance(robot.kinematics) - D_S)
        q, v = integrate(robot.model, q, v, out.qdd, dt)
        if obstacle.is_moving:
            obstacle.step(dt)
    return min(margin, avoid.distance(robot.update(q)) - D_S), feasible


def run_scenes(robot, n_scenes, seed, steps=150):
    """``n_scenes`` random scenes (kinds and static/moving in turn): list of (kind, moving, margin m, feasible)."""
    rng = np.random.default_rng(seed)
    results = []
    while len(results) < n_scenes:
        kind, moving = KINDS[len(results) % 3], (len(results) // 3) % 2 == 1
        scene = make_scene(robot, rng, kind, moving)
        if scene is None:
            continue
        results.append((kind, moving, *run_scene(robot, *scene, steps)))
    return results


def test_distance_holds_in_feasible_scenes(robot):
    """12 random scenes per robot (sphere, capsule, box; static and moving): in every scene where the avoidance
    level had zero slack throughout, the closest approach is at least d_s − 5 mm."""
    results = run_scenes(robot, 12, seed=7 if robot.name == "panda" else 8)
    feasible = [r for r in results if r[3]]
    assert len(feasible) >= 8  # the scenes mostly are feasible: the check is not vacuous
    for kind, moving, margin, _ in feasible:
        assert margin >= -0.005, (robot.name, kind, moving, margin)


def run_periods(robot, n_scenes, seed):
    """Scenes at control periods 0.05–0.1 s, the period given to the avoidance term, each run with semi-implicit
    Euler and with a zero-order hold: list of (dt, integrator, margin m, feasible)."""
    rng = np.random.default_rng(seed)
    results = []
    while len(results) < 2 * n_scenes:
        dt = float(rng.choice([0.05, 0.07, 0.1]))
        kind, moving = KINDS[len(results) % 3], bool(rng.random() < 0.5)
        state = rng.bit_generator.state
        for name, integrate in (("euler", ts.integrate), ("hold", hold)):
            rng.bit_generator.state = state  # the same scene for both integrators
            scene = make_scene(robot, rng, kind, moving, dt=dt, period=dt)
            if scene is None:
                break
            results.append((dt, name, *run_scene(robot, *scene, int(np.ceil(1.5 / dt)), dt=dt, integrate=integrate)))
    return results


def test_distance_holds_at_large_control_periods_with_the_period_given(robot):
    """Control periods of 0.05–0.1 s (k_d δt ≥ 1 at the default gains), 10 random scenes per robot, each under
    semi-implicit Euler and under exact integration of constant q̈. With the period given to the avoidance
    term, every scene with zero slack throughout keeps d ≥ d_s − 5 mm (these scenes approach slowly; the
    one-period test below is the one that the continuous-time rows alone fail)."""
    seed = 31 if robot.name == "panda" else 32
    with_period = run_periods(robot, 10, seed)
    feasible = [r for r in with_period if r[3]]
    assert len(feasible) >= 8, with_period
    for dt, name, margin, _ in feasible:
        assert margin >= -0.005, (robot.name, dt, name, margin)


def one_period(robot, rng, dt, period):
    """One control step from a random state next to a sphere (e = d − d_s of 0–2 cm, joint speeds up to 1.5 rad/s,
    accelerations up to 0.02 rad / δt², the reach target behind the sphere): (e before, e after under semi-implicit Euler, e after under a zero-order
    hold, avoidance slack). ``period``: give the avoidance term the control period."""
    hand_frame, q_mid, _ = SETUPS[robot.name]
    q = q_mid + rng.uniform(-0.3, 0.3, robot.nv)
    v = rng.uniform(-SPEED, SPEED, robot.nv)
    kin = robot.update(q, v)
    hand = kin.frame(robot.frame_id(hand_frame)).position.copy()
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    radius = 0.05
    sphere = Obstacle.sphere(radius, hand + direction * (radius + D_S + 0.12))  # pushed in below
    avoid = CollisionDistance(robot, [sphere], safety_distance=D_S, influence_distance=D_S + 0.1, dt=dt if period else None)
    e0 = avoid.distance(robot.update(q, v)) - D_S
    sphere.set_pose(pin.SE3(np.eye(3), sphere.position - direction * (e0 - rng.uniform(0.0, 0.02))))
    reach = ts.PositionTask(robot, hand_frame, sphere.position + direction * 0.2, kp=100.0)
    stack = ts.TaskStack(robot, [[avoid], [reach]], hard=[ts.JointBounds(robot, dt, acceleration_limit=ACC / dt**2)])
    out = stack.step(q, v)
    e = avoid.distance(robot.update(q, v)) - D_S
    after = [avoid.distance(robot.update(*step(robot.model, q, v, out.qdd, dt))) - D_S for step in (ts.integrate, hold)]
    return e, *after, out.levels[0].slack


def test_one_control_period_never_crosses_the_safety_distance_with_the_period_given(robot):
    """200 random states per robot next to a sphere, control periods 0.02–0.1 s, the task pulling into it, joint
    displacements per step up to 0.15 rad from v and 0.02 rad from q̈. With the period given, every step whose avoidance level has zero
    slack ends with e⁺ ≥ min(e, 0) − 0.5 mm, under semi-implicit Euler and under exact integration of constant q̈
    (measured: at most 0.02 mm). In a harsher domain (0.1 rad from q̈ and 2 rad/s) it still misses by up to
    9 mm, against 72 mm without: the bound is a second-order model of the step. Without it (continuous-time rows only), some of the same steps cross
    by more than 1 mm."""
    rng = np.random.default_rng(5 if robot.name == "panda" else 6)
    crossed_without, checked = 0, 0
    for case in range(200):
        dt = float(rng.uniform(0.02, 0.1))
        state = rng.bit_generator.state
        e, euler, held, slack = one_period(robot, rng, dt, period=True)
        rng.bit_generator.state = state
        e_, euler_, held_, slack_ = one_period(robot, rng, dt, period=False)
        if slack == 0.0:
            checked += 1
            assert min(euler, held) >= min(e, 0.0) - 5e-4, (case, dt, e, euler, held)
        if slack_ == 0.0 and min(euler_, held_) < min(e_, 0.0) - 1e-3:
            crossed_without += 1
    assert checked >= 100, checked
    assert crossed_without > 0


def main(n_scenes: int = 150, seed: int = 2025) -> None:
    """The bigger run: per robot and kind (static / moving), scenes, feasible scenes and the worst margin (mm)."""
    for name in SETUPS:
        robot = ts.load_robot(name)
        results = run_scenes(robot, n_scenes, seed)
        for kind in KINDS:
            for moving in (False, True):
                sel = [r for r in results if r[0] == kind and r[1] == moving]
                ok = [r[2] for r in sel if r[3]]
                bad = sum(m < -0.005 for m in ok)
                worst = 1e3 * min(ok) if ok else float("nan")
                worst_all = 1e3 * min(r[2] for r in sel) if sel else float("nan")
                print(f"{name:6s} {kind:8s} {'moving' if moving else 'static':7s} scenes {len(sel):4d} feasible "
                      f"{len(ok):4d} below d_s-5mm {bad:3d} worst feasible {worst:7.2f} mm (all {worst_all:7.2f} mm)")


if __name__ == "__main__":
    main()


def _avoid_pose_posture(witness_gap):
    """Panda, strict: avoidance (spheres, a box, a capsule and all self pairs) > pose > posture, joint bounds
    hard — five obstacles around the arm, the hand's target beside them."""
    robot = ts.load_robot("panda")
    q0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8])
    kin = robot.update(q0)
    hand = kin.frame(robot.frame_id("panda_hand"))
    elbow = kin.frame(robot.frame_id("panda_link4")).position
    obstacles = [
        Obstacle.sphere(0.05, hand.position + np.array([0.0, 0.15, 0.05])),
        Obstacle.sphere(0.08, hand.position + np.array([0.12, -0.12, 0.0])),
        Obstacle.box([0.1, 0.1, 0.1], pin.SE3(np.eye(3), elbow + np.array([0.0, 0.18, 0.0]))),
        Obstacle.capsule(0.04, 0.3, pin.SE3(np.eye(3), elbow + np.array([0.15, -0.1, 0.1]))),
        Obstacle.sphere(0.1, np.array([0.0, 0.0, 1.3])),
    ]
    avoid = CollisionDistance(robot, obstacles, self_collision=True, witness_gap=witness_gap)
    target = pin.SE3(hand.rotation, hand.position + np.array([0.1, 0.25, -0.05]))
    pose = ts.PoseTask(robot, "panda_hand", target, length=0.1, kp=10.0)
    posture = ts.PostureTask(robot, q0, kp=1.0)
    stack = ts.TaskStack(robot, [[avoid], [pose], [posture]], hard=[ts.JointBounds(robot, dt=0.01)])
    return robot, q0, stack


@pytest.mark.parametrize("witness_gap", [0.0, 0.03])
def test_the_compiled_level_step_settles_every_level_of_an_avoidance_closed_loop(witness_gap):
    """The avoidance level of this loop is a least-norm QP (H = εI): the dual active set's violation
    tolerance, relative to its normalized rows, let rows through by more than the certificate accepts in
    about 1 % of the steps, and those levels went to daqp (about 100 µs each). Its tight second pass settles
    them: over 1000 closed-loop steps no level leaves the compiled step, and every step is optimal."""
    robot, q, stack = _avoid_pose_posture(witness_gap)
    v = np.zeros(robot.nv)
    for _ in range(1000):
        out = stack.step(q, v)
        assert out.status is ts.SolveStatus.OPTIMAL
        assert {lvl.method for lvl in out.levels} <= {"closed_form", "dual_active_set", "none"}
        q, v = ts.integrate(robot.model, q, v, out.qdd, 0.01)
    assert stack.statistics.external_solves == 0 and stack.statistics.fallbacks == 0
