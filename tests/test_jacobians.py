"""Every task term's Jacobian and drift agree with finite differences of its task quantity.

Specification (docs/design.md#design-drifts and #design-task-terms): for a task quantity x(q)
with Jacobian J and drift J̇v,

    ẋ = J v        and        ẍ = J q̈ + J̇ v        along q(t) = q ⊕ (t v + ½ t² q̈), v(t) = v + t q̈.

The finite-difference side is computed here: positions, Jacobians, velocities
and most drifts from Pinocchio placements alone (a separate ``pin.Data``,
configurations moved with ``pin.integrate``, central differences); the
acceleration checks ``ẍ = J q̈ + J̇ v`` differentiate the term's own velocity at
neighbouring states, a velocity that is itself checked against placements.
The analytic side is what ``taskstack`` returns. Relative error
``‖fd − analytic‖ / max(‖analytic‖, 1e-3)`` must stay below 1e-5 (observed:
below 2e-7 over hundreds of random states).

States: 5 random (q, v, q̈) per test case (fixed seed of the ``rng`` fixture), q inside the joint limits with a 10 %
margin, v uniform in ±1 rad/s, q̈ uniform in ±2 rad/s². Frames: UR5 ``tool0``
and ``wrist_2_link``; Panda ``panda_hand_tcp`` and ``panda_link4``.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts

RTOL = 1e-5
#: Step of first-order central differences (rad, s).
H = 1e-6
#: Step of the fourth-order central second difference (s).
H2 = 1e-3
N_STATES = 5
POINT_RANGE = 0.2  # point offsets uniform in ±0.2 m

FRAMES = [("ur5", "tool0"), ("ur5", "wrist_2_link"), ("panda", "panda_hand_tcp"), ("panda", "panda_link4")]


# --------------------------------------------------------------------------- helpers
def rel_err(fd, analytic) -> float:
    fd, analytic = np.asarray(fd), np.asarray(analytic)
    return float(np.linalg.norm(fd - analytic) / max(np.linalg.norm(analytic), 1e-3))


def assert_matches(fd, analytic, what: str) -> None:
    err = rel_err(fd, analytic)
    assert err <= RTOL, f"{what}: relative error {err:.2e} > {RTOL:.0e}\nfd       = {np.asarray(fd)}\nanalytic = {np.asarray(analytic)}"


def central(f, h=H):
    """Central difference of f at t = 0: (f(h) − f(−h)) / 2h."""
    return (np.asarray(f(h)) - np.asarray(f(-h))) / (2 * h)


def second_central(f, h=H2):
    """Second derivative of f at t = 0, fourth-order central stencil (−f₂ + 16 f₁ − 30 f₀ + 16 f₋₁ − f₋₂) / 12h²."""
    f2, f1, f0, fm1, fm2 = (np.asarray(f(k * h)) for k in (2, 1, 0, -1, -2))
    return (-f2 + 16 * f1 - 30 * f0 + 16 * fm1 - fm2) / (12 * h * h)


def along(model, q, v, qdd, t):
    """State at time t of q(t) = q ⊕ (t v + ½ t² q̈), v(t) = v + t q̈."""
    return pin.integrate(model, q, t * v + 0.5 * t * t * qdd), v + t * qdd


def random_spd(rng, scale=1.0):
    g = rng.uniform(-1.0, 1.0, (3, 3))
    return scale * (g @ g.T + 0.5 * np.eye(3))


class Placements:
    """Independent forward kinematics on its own ``pin.Data``: placements only, no velocities."""

    def __init__(self, model, fid):
        self.model, self.fid = model, fid
        self.data = model.createData()

    def __call__(self, q) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, q)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, self.fid))

    def body_twist_fd(self, q, dq):
        """Body twist for the velocity dq: log6(H(q−)⁻¹ H(q+)) / 2h."""
        minus, plus = self(pin.integrate(self.model, q, -H * dq)), self(pin.integrate(self.model, q, H * dq))
        return pin.log6(minus.actInv(plus)).vector / (2 * H)

    def spatial_twist_fd(self, q, dq):
        """Spatial twist for the velocity dq: log6(H(q+) H(q−)⁻¹) / 2h."""
        minus, plus = self(pin.integrate(self.model, q, -H * dq)), self(pin.integrate(self.model, q, H * dq))
        return pin.log6(plus * minus.inverse()).vector / (2 * H)

    def jacobian_fd(self, q, twist_fd):
        """Columns twist_fd(q, e_j) of the Jacobian, one per velocity coordinate."""
        eye = np.eye(self.model.nv)
        return np.column_stack([twist_fd(q, eye[j]) for j in range(self.model.nv)])


def task_positions(placements: Placements, points, relative, q):
    """Task quantity of docs/design.md#design-task-points: p_i = o_F + R_F r_i (absolute), p_i − o_F = R_F r_i (relative); shape (N, 3)."""
    H_F = placements(q)
    x = np.asarray(points) @ H_F.rotation.T
    x[~np.asarray(relative)] += H_F.translation
    return x


def positions_jacobian_fd(case, points, relative, q):
    """(3N × nv) Jacobian of the task positions, one central difference per velocity coordinate."""
    return np.column_stack(
        [
            central(lambda t: task_positions(case.placements, points, relative, pin.integrate(case.model, q, t * e)).ravel())
            for e in np.eye(case.model.nv)
        ]
    )


def positions_drift_fd(case, points, relative, q, v):
    """(N, 3) second time derivative of the task positions along q ⊕ t v (q̈ = 0)."""
    return second_central(lambda t: task_positions(case.placements, points, relative, pin.integrate(case.model, q, t * v)))


def states(robot, rng, n=N_STATES):
    """n random (q, v, q̈) inside the joint limits (10 % margin)."""
    return [
        (robot.random_configuration(rng, margin=0.1), rng.uniform(-1.0, 1.0, robot.nv), rng.uniform(-2.0, 2.0, robot.nv))
        for _ in range(n)
    ]


@pytest.fixture(params=FRAMES, ids=[f"{r}-{f}" for r, f in FRAMES])
def case(request, rng):
    """A robot, one of its frames, an independent placement evaluator and random states."""
    robot_name, frame = request.param
    robot = request.getfixturevalue(robot_name)
    fid = robot.frame_id(frame)
    return SimpleNamespace(
        robot=robot,
        model=robot.model,
        frame=frame,
        fid=fid,
        placements=Placements(robot.model, fid),
        states=states(robot, rng),
        rng=rng,
        kin=ts.Kinematics(robot.model),  # the state under test
        probe=ts.Kinematics(robot.model),  # moved along trajectories for the FD of velocities
    )


def body_velocity_at(case, q, v):
    case.probe.update(q, v)
    return case.probe.frame(case.fid).velocity.copy()


def spatial_velocity_at(case, q, v):
    case.probe.update(q, v)
    return case.probe.spatial_frame(case.fid).velocity.copy()


# ============================================================ Kinematics.frame (pin.LOCAL)
def test_frame_placement_matches_forward_kinematics(case):
    """FrameState.position/rotation and SpatialFrameState.placement are ᴬH_F of an independent FK."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        H_F = case.placements(q)
        fs, st = case.kin.frame(case.fid), case.kin.spatial_frame(case.fid)
        assert_matches(fs.position, H_F.translation, "o_F")
        assert_matches(fs.rotation, H_F.rotation, "R_F")
        assert_matches(st.placement.homogeneous, H_F.homogeneous, "spatial placement")


def test_body_jacobian_columns_are_derivatives_of_placement(case):
    """Column j of the pin.LOCAL Jacobian is the body twist log6(H(q−h e_j)⁻¹ H(q+h e_j)) / 2h."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        J_fd = case.placements.jacobian_fd(q, case.placements.body_twist_fd)
        assert_matches(J_fd, case.kin.frame(case.fid).jacobian, "body Jacobian")


def test_body_velocity_is_body_twist_of_placement(case):
    """FrameState.velocity is the body twist ᴮv = log6(H(q−)⁻¹ H(q+)) / 2h along v (eq. 2.7)."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        assert_matches(case.placements.body_twist_fd(q, v), case.kin.frame(case.fid).velocity, "body twist")


def test_body_drift_is_derivative_of_body_twist_at_zero_acceleration(case):
    """FrameState.drift is d/dt ᴮv along q(t) = q ⊕ t v with q̈ = 0 (eq. 2.20)."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        zero = np.zeros_like(v)
        fd = central(lambda t: body_velocity_at(case, *along(case.model, q, v, zero, t)))
        assert_matches(fd, case.kin.frame(case.fid).drift, "body drift")


def test_body_acceleration_is_jacobian_times_qdd_plus_drift(case):
    """d/dt ᴮv = J q̈ + drift along q(t) = q ⊕ (t v + ½t² q̈), v(t) = v + t q̈."""
    for q, v, qdd in case.states:
        case.kin.update(q, v)
        fs = case.kin.frame(case.fid)
        fd = central(lambda t: body_velocity_at(case, *along(case.model, q, v, qdd, t)))
        assert_matches(fd, fs.jacobian @ qdd + fs.drift, "body acceleration")


def test_classical_drift_is_origin_acceleration_in_frame_and_angular_drift(case):
    """classical_drift = [R_Fᵀ ö_F; α] at q̈ = 0, with ö_F the second derivative of the origin (FD)."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        fs = case.kin.frame(case.fid)
        zero = np.zeros_like(v)
        o_dd = second_central(lambda t: case.placements(along(case.model, q, v, zero, t)[0]).translation)
        alpha = central(lambda t: body_velocity_at(case, *along(case.model, q, v, zero, t)))[3:]
        assert_matches(np.concatenate([fs.rotation.T @ o_dd, alpha]), fs.classical_drift, "classical drift")


def test_classical_drift_is_body_drift_plus_omega_cross_linear_velocity(case):
    """classical_drift = [a_lin + ω × v_lin; α] in terms of the body drift and twist (docs/design.md#design-drifts)."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        fs = case.kin.frame(case.fid)
        a, twist = fs.drift, fs.velocity
        expected = np.concatenate([a[:3] + np.cross(twist[3:], twist[:3]), a[3:]])
        assert_matches(expected, fs.classical_drift, "classical drift formula")


# ============================================================ Kinematics.spatial_frame (pin.WORLD)
def test_spatial_jacobian_columns_are_derivatives_of_placement(case):
    """Column j of the pin.WORLD Jacobian is the spatial twist log6(H(q+h e_j) H(q−h e_j)⁻¹) / 2h."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        J_fd = case.placements.jacobian_fd(q, case.placements.spatial_twist_fd)
        assert_matches(J_fd, case.kin.spatial_frame(case.fid).jacobian, "spatial Jacobian")


def test_spatial_velocity_is_spatial_twist_of_placement(case):
    """SpatialFrameState.velocity is log6(H(q+) H(q−)⁻¹) / 2h along v (eq. 2.12)."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        assert_matches(case.placements.spatial_twist_fd(q, v), case.kin.spatial_frame(case.fid).velocity, "spatial twist")


def test_spatial_velocity_linear_part_is_origin_velocity_minus_omega_cross_origin(case):
    """The spatial twist is [ȯ − ω × o; ω], with ȯ and ω = (Ṙ Rᵀ)^∨ differentiated from the placement."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        H_F = case.placements(q)
        o_dot = central(lambda t: case.placements(pin.integrate(case.model, q, t * v)).translation)
        R_plus = case.placements(pin.integrate(case.model, q, H * v)).rotation
        R_minus = case.placements(pin.integrate(case.model, q, -H * v)).rotation
        omega = pin.log3(R_plus @ R_minus.T) / (2 * H)
        expected = np.concatenate([o_dot - np.cross(omega, H_F.translation), omega])
        assert_matches(expected, case.kin.spatial_frame(case.fid).velocity, "[ȯ − ω×o; ω]")


def test_spatial_drift_is_derivative_of_spatial_twist_at_zero_acceleration(case):
    """SpatialFrameState.drift = ᴬJ̇ v is d/dt of the spatial twist along q ⊕ t v with q̈ = 0."""
    for q, v, _ in case.states:
        case.kin.update(q, v)
        zero = np.zeros_like(v)
        fd = central(lambda t: spatial_velocity_at(case, *along(case.model, q, v, zero, t)))
        assert_matches(fd, case.kin.spatial_frame(case.fid).drift, "spatial drift")


def test_spatial_acceleration_is_jacobian_times_qdd_plus_drift(case):
    """d/dt v_B = ᴬJ q̈ + ᴬJ̇ v along q(t) = q ⊕ (t v + ½t² q̈), v(t) = v + t q̈."""
    for q, v, qdd in case.states:
        case.kin.update(q, v)
        st = case.kin.spatial_frame(case.fid)
        fd = central(lambda t: spatial_velocity_at(case, *along(case.model, q, v, qdd, t)))
        assert_matches(fd, st.jacobian @ qdd + st.drift, "spatial acceleration")


# ============================================================ TaskPoints and the reach tasks (docs/design.md#design-task-points)
def _points(rng, n=3):
    return rng.uniform(-POINT_RANGE, POINT_RANGE, (n, 3))


def _unit(rng):
    u = rng.normal(size=3)
    return u / np.linalg.norm(u)


def _pose(rng):
    return pin.SE3(pin.exp3(rng.uniform(-np.pi, np.pi, 3) / np.sqrt(3)), rng.uniform(-0.5, 0.5, 3))


#: Every task-points term: name -> builder(robot, frame, rng).
TASK_POINT_BUILDERS = {
    "absolute": lambda r, f, g: ts.TaskPoints(r, f, _points(g), kp=3.0),
    "relative": lambda r, f, g: ts.TaskPoints(r, f, _points(g), relative=True, kp=3.0),
    "mixed": lambda r, f, g: ts.TaskPoints(r, f, _points(g, 4), relative=[True, False, True, False], kp=3.0),
    "PositionTask": lambda r, f, g: ts.PositionTask(r, f, g.uniform(-0.5, 0.5, 3), point=_points(g, 1)[0]),
    "LineTask": lambda r, f, g: ts.LineTask(r, f, g.uniform(-0.5, 0.5, 3), _unit(g), point=_points(g, 1)[0]),
    "PlaneTask": lambda r, f, g: ts.PlaneTask(r, f, g.uniform(-0.5, 0.5, 3), _unit(g), point=_points(g, 1)[0]),
    "PositionDirectionTask": lambda r, f, g: ts.PositionDirectionTask(
        r, f, g.uniform(-0.5, 0.5, 3), _unit(g), point=_points(g, 1)[0], axis=_unit(g), length=0.15
    ),
    "PoseTask": lambda r, f, g: ts.PoseTask(r, f, _pose(g), points=_points(g)),
    "OrientationTask": lambda r, f, g: ts.OrientationTask(r, f, _pose(g).rotation, points=_points(g)),
    "PoseSplitTask": lambda r, f, g: ts.PoseSplitTask(r, f, _pose(g), points=_points(g), position_point=_points(g, 1)[0]),
    "DirectionTask": lambda r, f, g: ts.DirectionTask(r, f, _unit(g), axis=_unit(g), length=0.15),
}


@pytest.fixture(params=list(TASK_POINT_BUILDERS))
def points_task(request, case):
    """(case, task): every task-points term on every test frame."""
    return case, TASK_POINT_BUILDERS[request.param](case.robot, case.frame, case.rng)


def point_velocities_at(case, task, q, v):
    case.probe.update(q, v)
    return task.point_kinematics(case.probe)[1].copy()


def test_task_point_positions_are_rigidly_attached_points(points_task):
    """point_kinematics x is o_F + R_F r_i for absolute points and R_F r_i for relative ones."""
    case, task = points_task
    for q, v, _ in case.states:
        case.kin.update(q, v)
        x = task.point_kinematics(case.kin)[0]
        assert_matches(task_positions(case.placements, task.points, task.relative, q), x, "task positions")


def test_task_point_jacobian_is_derivative_of_task_positions(points_task):
    """Column j of the task Jacobian A (3N × nv) is ∂x/∂q_j, by central differences of the positions."""
    case, task = points_task
    for q, v, _ in case.states:
        case.kin.update(q, v)
        A = task.compute(case.kin).A
        assert_matches(positions_jacobian_fd(case, task.points, task.relative, q), A, "task-point Jacobian")


def test_task_point_velocity_is_derivative_of_task_positions(points_task):
    """A v and point_kinematics xd both equal d/dt x along q ⊕ t v."""
    case, task = points_task
    for q, v, _ in case.states:
        case.kin.update(q, v)
        _, xd, _, _ = task.point_kinematics(case.kin)
        A = task.compute(case.kin).A
        fd = central(lambda t: task_positions(case.placements, task.points, task.relative, pin.integrate(case.model, q, t * v)))
        assert_matches(fd.ravel(), A @ v, "A v")
        assert_matches(fd, xd, "xd")


def test_task_point_acceleration_is_jacobian_times_qdd_plus_drift(points_task):
    """d/dt xd = A q̈ + drift along q(t) = q ⊕ (t v + ½t² q̈), v(t) = v + t q̈ (p̈_i = J_i q̈ + a_i)."""
    case, task = points_task
    for q, v, qdd in case.states:
        case.kin.update(q, v)
        _, _, A, drift = task.point_kinematics(case.kin)
        assert drift.shape == (task.n_points, 3)
        fd = central(lambda t: point_velocities_at(case, task, *along(case.model, q, v, qdd, t)))
        assert_matches(fd.ravel(), A @ qdd + drift.ravel(), "task-point acceleration")


def test_task_point_drift_is_second_derivative_of_positions_at_zero_acceleration(points_task):
    """The drift a_i is ẍ_i along q ⊕ t v (q̈ = 0), by a second difference of the positions alone."""
    case, task = points_task
    for q, v, _ in case.states:
        case.kin.update(q, v)
        drift = task.point_kinematics(case.kin)[3]
        assert_matches(positions_drift_fd(case, task.points, task.relative, q, v), drift, "task-point drift")


#: Terms with known gains for the b check: name -> builder(robot, frame, rng) -> (task, Kp (N,3,3), Kd (N,3,3)).
def _with_gains(relative, n):
    def build(robot, frame, rng):
        kp = np.stack([random_spd(rng, 4.0) for _ in range(n)])
        kd = np.stack([random_spd(rng, 2.0) for _ in range(n)])
        return ts.TaskPoints(robot, frame, _points(rng, n), relative=relative, kp=kp, kd=kd), kp, kd

    return build


def _split_with_default_damping(robot, frame, rng):
    task = ts.PoseSplitTask(robot, frame, _pose(rng), points=_points(rng), position_point=_points(rng, 1)[0], kp=2.0, position_kp=9.0)
    kp = np.stack([2.0 * np.eye(3)] * 3 + [9.0 * np.eye(3)])
    kd = np.stack([2.0 * np.sqrt(2.0) * np.eye(3)] * 3 + [6.0 * np.eye(3)])  # critically damped: 2 √K_p
    return task, kp, kd


GAIN_BUILDERS = {
    "absolute": _with_gains(False, 3),
    "relative": _with_gains(True, 3),
    "mixed": _with_gains([True, False, True, False], 4),
    "PoseSplitTask-default-kd": _split_with_default_damping,
}


@pytest.mark.parametrize("builder", list(GAIN_BUILDERS))
def test_task_point_b_is_pd_law_minus_drift(case, builder):
    """b = −K_p e − K_d ė + d̈_ref − a with e = x − d, ė = ẋ − ḋ, for a moving reference (eq. 3.2, 3.4–3.6).

    x, ẋ and the drift a = ẍ|_{q̈=0} are all recomputed from placements and finite differences.
    """
    task, kp, kd = GAIN_BUILDERS[builder](case.robot, case.frame, case.rng)
    n = task.n_points
    rel = task.relative
    for q, v, _ in case.states:
        d, d_dot, d_ddot = (case.rng.uniform(-0.5, 0.5, (n, 3)) for _ in range(3))
        task.set_reference(d, d_dot, d_ddot)
        case.kin.update(q, v)
        term = task.compute(case.kin)

        def x_at(t):
            return task_positions(case.placements, task.points, rel, pin.integrate(case.model, q, t * v))

        e = x_at(0.0) - d
        e_dot = central(x_at) - d_dot
        a = second_central(x_at)
        b = np.concatenate([-kp[i] @ e[i] - kd[i] @ e_dot[i] + d_ddot[i] - a[i] for i in range(n)])
        assert_matches(e.ravel(), term.error, "error x − d")
        assert_matches(e_dot.ravel(), term.error_rate, "error rate ẋ − ḋ")
        assert_matches(b, term.b, "b")


# ------------------------------------------------------------ relative rows (eqs. 3.4–3.6)
def _frame_jacobian_in_world(case, q):
    """(J_o, J_ω): F's LOCAL_WORLD_ALIGNED Jacobian rows, origin velocity ȯ_F and ω in A."""
    J = pin.computeFrameJacobian(case.model, case.model.createData(), q, case.fid, pin.LOCAL_WORLD_ALIGNED)
    return J[:3], J[3:]


def test_relative_rows_are_absolute_rows_minus_origin_jacobian(case):
    """A_rel,i = A_abs,i − J_o for each point: the reference moves with F's origin (eq. 3.6)."""
    pts = _points(case.rng)
    absolute, relative = ts.TaskPoints(case.robot, case.frame, pts), ts.TaskPoints(case.robot, case.frame, pts, relative=True)
    for q, v, _ in case.states:
        case.kin.update(q, v)
        A_abs, A_rel = absolute.compute(case.kin).A, relative.compute(case.kin).A
        J_o = _frame_jacobian_in_world(case, q)[0]
        assert_matches(A_abs - np.vstack([J_o] * 3), A_rel, "A_rel")


def test_relative_drift_is_absolute_drift_minus_origin_acceleration(case):
    """a_rel,i = a_abs,i − a_o with a_o = ö_F at q̈ = 0 (second difference of the origin)."""
    pts = _points(case.rng)
    absolute, relative = ts.TaskPoints(case.robot, case.frame, pts), ts.TaskPoints(case.robot, case.frame, pts, relative=True)
    for q, v, _ in case.states:
        case.kin.update(q, v)
        a_o = second_central(lambda t: case.placements(pin.integrate(case.model, q, t * v)).translation)
        a_abs, a_rel = absolute.point_kinematics(case.kin)[3], relative.point_kinematics(case.kin)[3]
        assert_matches(a_abs - a_o, a_rel, "a_rel")


def test_relative_rows_annihilate_pure_frame_translations(case):
    """A joint motion that only translates F (ω = 0) leaves relative rows at zero, though absolute rows see it."""
    pts = _points(case.rng)
    absolute, relative = ts.TaskPoints(case.robot, case.frame, pts), ts.TaskPoints(case.robot, case.frame, pts, relative=True)
    for q, v, _ in case.states:
        case.kin.update(q, v)
        J_o, J_omega = _frame_jacobian_in_world(case, q)
        # Unit joint velocity with zero angular velocity of F and the largest origin velocity.
        _, s, vt = np.linalg.svd(J_omega)
        null = vt[np.sum(s > 1e-9) :].T
        dq = null @ np.linalg.svd(J_o @ null)[2][0]
        assert np.linalg.norm(J_omega @ dq) < 1e-12 and np.linalg.norm(J_o @ dq) > 1e-3
        A_abs, A_rel = absolute.compute(case.kin).A, relative.compute(case.kin).A
        assert np.linalg.norm(A_abs @ dq) > 1e-3  # the absolute rows do see the translation
        assert np.linalg.norm(A_rel @ dq) <= 1e-9, f"A_rel @ translation = {A_rel @ dq}"


def test_split_pose_rows_are_relative_orientation_rows_then_absolute_position_row(case):
    """PoseSplitTask: rows and drift of 3 relative points (R_F r_i), then of the absolute point (o_F + R_F r_0)."""
    pts, p0 = _points(case.rng), _points(case.rng, 1)
    split = ts.PoseSplitTask(case.robot, case.frame, _pose(case.rng), points=pts, position_point=p0[0])
    for q, v, _ in case.states:
        case.kin.update(q, v)
        _, _, A, drift = split.point_kinematics(case.kin)
        orientation = positions_jacobian_fd(case, pts, [True] * 3, q), positions_drift_fd(case, pts, [True] * 3, q, v)
        position = positions_jacobian_fd(case, p0, [False], q), positions_drift_fd(case, p0, [False], q, v)
        assert_matches(orientation[0], A[:9], "orientation rows")
        assert_matches(orientation[1], drift[:3], "orientation drift")
        assert_matches(position[0], A[9:], "position row")
        assert_matches(position[1], drift[3:], "position drift")


# ============================================================ SE3Task (docs/design.md#design-se3)
@pytest.fixture
def se3_task(case):
    return case, ts.SE3Task(case.robot, case.frame, _pose(case.rng), kp=4.0, kd=3.0)


def test_se3_jacobian_maps_v_to_spatial_twist(se3_task):
    """term.A is the pin.WORLD Jacobian: A v = log6(H(q+) H(q−)⁻¹) / 2h, column by column and along v."""
    case, task = se3_task
    for q, v, _ in case.states:
        case.kin.update(q, v)
        A = task.compute(case.kin).A
        assert_matches(case.placements.jacobian_fd(q, case.placements.spatial_twist_fd), A, "SE(3) Jacobian")
        assert_matches(case.placements.spatial_twist_fd(q, v), A @ v, "A v")


def test_se3_acceleration_is_jacobian_times_qdd_plus_spatial_drift(se3_task):
    """d/dt v_B = A q̈ + ᴬJ̇ v (spatial_frame drift) along q(t) = q ⊕ (t v + ½t² q̈), v(t) = v + t q̈."""
    case, task = se3_task
    for q, v, qdd in case.states:
        case.kin.update(q, v)
        A = task.compute(case.kin).A
        drift = case.kin.spatial_frame(case.fid).drift
        fd = central(lambda t: spatial_velocity_at(case, *along(case.model, q, v, qdd, t)))
        assert_matches(fd, A @ qdd + drift, "SE(3) acceleration")


def test_se3_b_is_desired_acceleration_minus_spatial_drift(se3_task):
    """b = ẍ* − ᴬJ̇ v, ẍ* = k_p ᴬX_B log(B⁻¹D)^∨ + k_d (v_D − v_B) + v̇_D − v_B × v_D (eq. 3.1)."""
    case, task = se3_task
    kp, kd = 4.0, 3.0
    for q, v, _ in case.states:
        D = _pose(case.rng)
        v_D, a_D = case.rng.uniform(-1, 1, 6), case.rng.uniform(-1, 1, 6)
        task.set_target(D, twist=v_D, acceleration=a_D)
        case.kin.update(q, v)
        term = task.compute(case.kin)
        B = case.placements(q)
        v_B = case.placements.spatial_twist_fd(q, v)
        desired = (
            kp * B.toActionMatrix() @ pin.log6(B.actInv(D)).vector
            + kd * (v_D - v_B)
            + a_D
            - pin.Motion(v_B).cross(pin.Motion(v_D)).vector
        )
        assert_matches(desired - case.kin.spatial_frame(case.fid).drift, term.b, "SE(3) b")


# ============================================================ PostureTask (docs/design.md#design-posture)
POSTURE_JOINTS = {
    "ur5": ["shoulder_lift_joint", "wrist_1_joint", "wrist_3_joint"],
    "panda": ["panda_joint1", "panda_joint4", "panda_joint5", "panda_joint7"],
}


@pytest.fixture(params=["all-joints", "selected-joints"])
def posture(request, robot, rng):
    """(robot, task, selected velocity indices, kp, kd) with per-joint gains and a moving reference."""
    model = robot.model
    if request.param == "all-joints":
        names, idx = None, np.arange(robot.nv)
    else:
        names = POSTURE_JOINTS[robot.name]
        idx = np.array([model.joints[model.getJointId(n)].idx_v for n in names])
    kp, kd = rng.uniform(1.0, 10.0, len(idx)), rng.uniform(0.5, 5.0, len(idx))
    task = ts.PostureTask(robot, kp=kp, kd=kd, joints=names)
    q_ref, v_ref, a_ref = robot.random_configuration(rng, margin=0.1), rng.uniform(-1, 1, robot.nv), rng.uniform(-2, 2, robot.nv)
    task.set_target(q_ref, v_ref, a_ref)
    return SimpleNamespace(
        robot=robot, model=model, task=task, idx=idx, kp=kp, kd=kd, q_ref=q_ref, v_ref=v_ref, a_ref=a_ref, states=states(robot, rng)
    )


def test_posture_A_is_selection_of_joint_accelerations(posture):
    """A q̈ picks the selected joints' accelerations, in the order the joints were given."""
    kin = ts.Kinematics(posture.model)
    for q, v, qdd in posture.states:
        kin.update(q, v)
        A = posture.task.compute(kin).A
        assert A.shape == (len(posture.idx), posture.robot.nv)
        assert_matches(qdd[posture.idx], A @ qdd, "S q̈")


def test_posture_error_is_configuration_difference(posture):
    """error = S (q ⊖ q_ref) with ⊖ = pin.difference, error_rate = S (v − v_ref)."""
    kin = ts.Kinematics(posture.model)
    q_ref, v_ref = posture.q_ref, posture.v_ref
    for q, v, _ in posture.states:
        kin.update(q, v)
        term = posture.task.compute(kin)
        assert_matches(pin.difference(posture.model, q_ref, q)[posture.idx], term.error, "posture error")
        assert_matches((v - v_ref)[posture.idx], term.error_rate, "posture error rate")


def test_posture_jacobian_is_derivative_of_error(posture):
    """A v = d/dt S (q ⊖ q_ref) along q ⊕ t v (finite differences)."""
    kin = ts.Kinematics(posture.model)
    q_ref = posture.q_ref
    for q, v, _ in posture.states:
        kin.update(q, v)
        A = posture.task.compute(kin).A
        fd = central(lambda t: pin.difference(posture.model, q_ref, pin.integrate(posture.model, q, t * v))[posture.idx])
        assert_matches(fd, A @ v, "posture A v")


def test_posture_has_no_drift(posture):
    """d²/dt² S (q ⊖ q_ref) = A q̈ along q ⊕ (t v + ½t² q̈): joint space is flat."""
    kin = ts.Kinematics(posture.model)
    q_ref = posture.q_ref
    for q, v, qdd in posture.states:
        kin.update(q, v)
        A = posture.task.compute(kin).A
        fd = second_central(lambda t: pin.difference(posture.model, q_ref, along(posture.model, q, v, qdd, t)[0])[posture.idx])
        assert_matches(fd, A @ qdd, "posture acceleration")


def test_posture_b_is_pd_law(posture):
    """b = −K_p e − K_d ė + a_ref on the selected joints, with per-joint gains."""
    kin = ts.Kinematics(posture.model)
    task, idx = posture.task, posture.idx
    for q, v, _ in posture.states:
        kin.update(q, v)
        e = pin.difference(posture.model, posture.q_ref, q)[idx]
        e_dot = (v - posture.v_ref)[idx]
        expected = -posture.kp * e - posture.kd * e_dot + posture.a_ref[idx]
        assert_matches(expected, task.compute(kin).b, "posture b")
