"""The centre-of-mass task (taskstack.tasks.com): kinematics against finite differences, control, priorities.

Specification: with the CoM of the moving bodies

    c(q) = Σ_{i ≥ 1} m_i ᴬH_i(q) l_i / Σ_{i ≥ 1} m_i        (l_i: body i's CoM in its joint frame)

computed here from joint placements alone (an own ``pin.Data``, no Pinocchio CoM
algorithm), the term's Jacobian is ∂c/∂q (central differences, h = 1e-6), its
drift is c̈ along q(t) = q ⊕ t v (q̈ = 0; fourth-order second difference, h = 1e-3),
and ``b = c̈_ref − K_p e − K_d ė − J̇_c v`` on the selected world axes. In
closed loop the error follows ``ë + K_d ė + K_p e = 0``; in a strict stack
the task neither disturbs a higher level nor is disturbed by a lower one.

Robots: the Panda and the UR5 (revolute joints) and the Kinova arm (continuous
joints: nq = 9 ≠ nv = 6, so configurations move with ``pin.integrate``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import taskstack as ts
from taskstack.tasks import CoMTask

ROBOTS = ["panda", "ur5", "kinova"]
N_STATES = 12
H = 1e-6  # first-order central differences (rad)
H2 = 1e-3  # fourth-order second difference (s)
RTOL = 1e-6


@pytest.fixture(scope="module")
def kinova() -> ts.RobotModel:
    return ts.load_robot("kinova")


@pytest.fixture(params=ROBOTS)
def any_robot(request) -> ts.RobotModel:
    return request.getfixturevalue(request.param)


def rel_err(fd, analytic) -> float:
    fd, analytic = np.asarray(fd), np.asarray(analytic)
    return float(np.linalg.norm(fd - analytic) / max(np.linalg.norm(analytic), 1e-3))


class PlacementCoM:
    """Independent CoM ``c(q)`` from the joint placements of an own ``pin.Data`` (bodies of joints 1..n)."""

    def __init__(self, model: pin.Model):
        self.model, self.data = model, model.createData()
        self.masses = np.array([model.inertias[i].mass for i in range(1, model.njoints)])
        self.levers = [model.inertias[i].lever.copy() for i in range(1, model.njoints)]

    def __call__(self, q) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        points = np.array([self.data.oMi[i + 1].act(lever) for i, lever in enumerate(self.levers)])
        return self.masses @ points / self.masses.sum()

    def jacobian_fd(self, q) -> np.ndarray:
        cols = [(self(pin.integrate(self.model, q, H * e)) - self(pin.integrate(self.model, q, -H * e))) / (2 * H)
                for e in np.eye(self.model.nv)]
        return np.column_stack(cols)

    def path_derivatives(self, q, v, qdd):
        """(ċ, c̈) at t = 0 along q(t) = q ⊕ (t v + ½ t² q̈): central first and fourth-order second differences."""
        c = {k: self(pin.integrate(self.model, q, k * H2 * v + 0.5 * (k * H2) ** 2 * qdd)) for k in (-2, -1, 0, 1, 2)}
        c_dot = (-c[2] + 8 * c[1] - 8 * c[-1] + c[-2]) / (12 * H2)
        c_ddot = (-c[2] + 16 * c[1] - 30 * c[0] + 16 * c[-1] - c[-2]) / (12 * H2 * H2)
        return c_dot, c_ddot


def random_states(robot, rng, n=N_STATES):
    return [(robot.random_configuration(rng, margin=0.1), rng.uniform(-1.0, 1.0, robot.nv),
             rng.uniform(-2.0, 2.0, robot.nv)) for _ in range(n)]


def random_spd(rng, m, scale):
    g = rng.uniform(-1.0, 1.0, (m, m))
    return scale * (g @ g.T + 0.5 * np.eye(m))


# =========================================================================== kinematics against finite differences
def test_com_position_is_the_mass_weighted_mean_of_the_moving_bodies(any_robot, rng):
    """c = Σ m_i ᴬH_i l_i / Σ m_i over the joints' bodies (the fixed base link left out), at random q."""
    ref = PlacementCoM(any_robot.model)
    assert ref.masses.sum() == pytest.approx(pin.computeTotalMass(any_robot.model), rel=1e-12)
    kin = ts.Kinematics(any_robot.model)
    for q, v, _ in random_states(any_robot, rng):
        kin.update(q, v)
        np.testing.assert_allclose(kin.center_of_mass().position, ref(q), rtol=0, atol=1e-12)


def test_com_jacobian_is_the_derivative_of_the_com(any_robot, rng):
    """term.A (axes xyz) = ∂c/∂q by central differences of the placement CoM, h = 1e-6."""
    ref = PlacementCoM(any_robot.model)
    kin = ts.Kinematics(any_robot.model)
    task = CoMTask(any_robot, np.zeros(3))
    for q, v, _ in random_states(any_robot, rng):
        kin.update(q, v)
        A = task.compute(kin).A
        assert A.shape == (3, any_robot.nv)
        assert rel_err(ref.jacobian_fd(q), A) <= RTOL


def test_com_error_rate_is_the_com_velocity(any_robot, rng):
    """error_rate = ċ − ċ_ref with ċ the derivative of the placement CoM along q ⊕ t v."""
    ref = PlacementCoM(any_robot.model)
    kin = ts.Kinematics(any_robot.model)
    task = CoMTask(any_robot)
    for q, v, _ in random_states(any_robot, rng):
        c_ref, c_dot_ref = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)
        task.set_target(c_ref, c_dot_ref)
        kin.update(q, v)
        term = task.compute(kin)
        c_dot, _ = ref.path_derivatives(q, v, np.zeros_like(v))
        np.testing.assert_allclose(term.error, ref(q) - c_ref, rtol=0, atol=1e-12)
        assert rel_err(c_dot - c_dot_ref, term.error_rate) <= RTOL


def test_com_drift_is_the_second_derivative_at_zero_acceleration(any_robot, rng):
    """With K_p = K_d = 0 and no reference acceleration, b = −J̇_c v = −c̈ along q(t) = q ⊕ t v (q̈ = 0)."""
    ref = PlacementCoM(any_robot.model)
    kin = ts.Kinematics(any_robot.model)
    task = CoMTask(any_robot, np.zeros(3), kp=0.0, kd=0.0)
    for q, v, _ in random_states(any_robot, rng):
        kin.update(q, v)
        _, c_ddot = ref.path_derivatives(q, v, np.zeros_like(v))
        assert np.linalg.norm(c_ddot) > 1e-3  # a real drift, not a trivially zero one
        assert rel_err(-c_ddot, task.compute(kin).b) <= 1e-5
        assert rel_err(c_ddot, kin.center_of_mass().drift) <= 1e-5


def test_com_acceleration_is_jacobian_times_qdd_plus_drift(any_robot, rng):
    """c̈ = J_c q̈ + J̇_c v along q(t) = q ⊕ (t v + ½ t² q̈), for random q̈."""
    ref = PlacementCoM(any_robot.model)
    kin = ts.Kinematics(any_robot.model)
    for q, v, qdd in random_states(any_robot, rng):
        kin.update(q, v)
        com = kin.center_of_mass()
        _, c_ddot = ref.path_derivatives(q, v, qdd)
        assert rel_err(c_ddot, com.jacobian @ qdd + com.drift) <= 1e-5
        np.testing.assert_allclose(com.velocity, com.jacobian @ v, rtol=0, atol=1e-12)


@pytest.mark.parametrize("axes", ["xy", "z", "zx", "xyz"])
def test_com_b_is_the_pd_law_on_the_selected_axes(panda, rng, axes):
    """b = S(c̈_ref − K_p e − K_d ė − J̇_c v) with matrix gains on the rows of ``axes``, from finite differences."""
    S = np.eye(3)[["xyz".index(a) for a in axes]]
    m = len(axes)
    ref = PlacementCoM(panda.model)
    kin = ts.Kinematics(panda.model)
    for q, v, _ in random_states(panda, rng, n=6):
        kp, kd = random_spd(rng, m, 4.0), random_spd(rng, m, 2.0)
        task = CoMTask(panda, axes=axes, kp=kp, kd=kd)
        c_ref, c_dot_ref, c_ddot_ref = (rng.uniform(-0.5, 0.5, 3) for _ in range(3))
        task.set_target(c_ref, c_dot_ref, c_ddot_ref)
        kin.update(q, v)
        term = task.compute(kin)
        c_dot, c_ddot = ref.path_derivatives(q, v, np.zeros_like(v))
        e, e_dot = S @ (ref(q) - c_ref), S @ (c_dot - c_dot_ref)
        expected_b = S @ c_ddot_ref - kp @ e - kd @ e_dot - S @ c_ddot
        assert term.A.shape == (m, panda.nv)
        assert rel_err(S @ ref.jacobian_fd(q), term.A) <= RTOL
        assert rel_err(e, term.error) <= 1e-12
        assert rel_err(expected_b, term.b) <= 1e-5


def test_two_com_tasks_share_one_com_computation_per_step(panda, monkeypatch):
    """A controller step with two CoM tasks runs Pinocchio's CoM algorithms once (the step's kinematics caches them)."""
    calls = {"centerOfMass": 0, "jacobianCenterOfMass": 0}
    for fname in calls:
        original = getattr(pin, fname)

        def counting(*args, _original=original, _name=fname, **kwargs):
            calls[_name] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(pin, fname, counting)
    horizontal, height = CoMTask(panda, axes="xy"), CoMTask(panda, axes="z")
    ctrl = ts.SoftController(panda, [horizontal, height, ts.PostureTask(panda, weight=1e-3)])
    q = panda.neutral() + 0.2
    for k in range(3):
        ctrl.step(q, np.full(panda.nv, 0.1))
        assert calls == {"centerOfMass": k + 1, "jacobianCenterOfMass": k + 1}


# =========================================================================== closed loop
def _com_and_posture(robot, task, q0, mode):
    """The CoM task over a posture task that damps the arm's self-motion (a CoM alone leaves nv − 3 DoF
    undamped): strict levels, or one soft level with the posture weighted 1e-6."""
    posture = ts.PostureTask(robot, q0, kp=1.0, name="posture")
    if mode == "soft":
        return ts.SoftController(robot, [task, posture], weights=[1.0, 1e-6])
    return ts.TaskStack(robot, [task, posture])


def discrete_pd_law(e0, omega, n_steps, dt):
    """e_k of ë = −ω² e − 2ω ė from (e₀, ė₀ = 0) under the simulator's semi-implicit Euler step (exact for a
    linear task quantity): ė_{k+1} = ė_k + δt ë_k, e_{k+1} = e_k + δt ė_{k+1}."""
    e, e_dot, out = e0.copy(), np.zeros_like(e0), []
    for _ in range(n_steps):
        out.append(e.copy())
        e_dot = e_dot + dt * (-omega**2 * e - 2.0 * omega * e_dot)
        e = e + dt * e_dot
    return np.array(out)


@pytest.mark.parametrize("mode", ["soft", "strict"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_com_error_follows_the_critically_damped_pd_law(any_robot, seed, mode):
    """The CoM task from rest to the CoM of a nearby random configuration (reachable), closed loop (ts.simulate).

    An achieved task with K_p = ω², K_d = 2ω (the default) makes the error the critically damped
    ``ë + 2ω ė + ω² e = 0``: the logged error follows that law (integrated with the simulator's step) to
    0.5 % of ‖e₀‖ — what is left is the CoM's curvature within a step, ε and the posture's 1e-6 — its norm
    never grows, and the final CoM, recomputed from the final configuration, is within 1e-3 ‖e₀‖ of the target.
    """
    rng = np.random.default_rng(seed)
    q0 = any_robot.random_configuration(rng, margin=0.2)
    target = PlacementCoM(any_robot.model)(pin.integrate(any_robot.model, q0, rng.uniform(-0.15, 0.15, any_robot.nv)))
    omega = 3.0
    task = CoMTask(any_robot, target, kp=omega**2)
    traj = ts.simulate(_com_and_posture(any_robot, task, q0, mode), q0, duration=4.0)
    assert traj.solver_failures == 0
    err = traj.tasks[task.name].error
    e0 = err[0]
    assert np.linalg.norm(e0) > 1e-3
    law = discrete_pd_law(e0, omega, len(traj.t), traj.dt)
    assert np.max(np.linalg.norm(err - law, axis=1)) <= 5e-3 * np.linalg.norm(e0)
    assert np.all(np.diff(np.linalg.norm(err, axis=1)) <= 1e-9)
    final = PlacementCoM(any_robot.model)(traj.q_final) - target
    assert np.linalg.norm(final) <= 1e-3 * np.linalg.norm(e0)


def test_com_tracks_a_moving_reference_through_the_feed_forward(panda):
    """A horizontal CoM path c_ref(t) = c₀ + r (1 − cos ω t) x̂, ċ_ref, c̈_ref fed forward: the tracking
    error stays a small fraction of the error without the feed-forward terms."""
    q0 = panda.neutral() + 0.3
    c0 = PlacementCoM(panda.model)(q0)
    r, w = 0.03, 2.0 * np.pi * 0.5
    x = np.array([1.0, 0.0, 0.0])

    def run(feed_forward: bool) -> float:
        task = CoMTask(panda, c0, axes="xy", kp=25.0)
        posture = ts.PostureTask(panda, q0, kp=1.0, name="posture")

        def before_step(t, q, v):
            vel, acc = r * w * np.sin(w * t) * x, r * w * w * np.cos(w * t) * x
            task.set_target(c0 + r * (1 - np.cos(w * t)) * x, vel if feed_forward else None,
                            acc if feed_forward else None)

        traj = ts.simulate(ts.TaskStack(panda, [task, posture]), q0, duration=3.0, before_step=before_step)
        assert traj.solver_failures == 0
        return float(np.max(np.linalg.norm(traj.tasks[task.name].error, axis=1)))

    with_ff, without_ff = run(True), run(False)
    assert without_ff > 5e-3  # the path is fast enough for the feed-forward to matter
    assert with_ff <= 0.05 * without_ff


# =========================================================================== priorities in a strict stack
def pinv(M):
    return np.linalg.pinv(M, rcond=1e-10)


def nullspace_reference(A1, b1, A2, b2):
    """x₂ = x₁ + (A₂ N₁)⁺ (b₂ − A₂ x₁), x₁ = A₁⁺ b₁, N₁ = I − A₁⁺ A₁ (thesis Fig. 1.4)."""
    x1 = pinv(A1) @ b1
    N1 = np.eye(A1.shape[1]) - pinv(A1) @ A1
    return x1 + pinv(A2 @ N1) @ (b2 - A2 @ x1)


def _end_position_task(robot, q, offset, name):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    p = data.oMf[robot.frame_id(robot.end_frame)].translation
    return ts.PositionTask(robot, robot.end_frame, p + offset, kp=10.0, name=name)


def _strict_outputs(robot, q, v, build):
    """Steps of strict stacks ``build(shift)`` for three shifts of one task's target; checks each against the
    nullspace-projection reference and returns the outputs."""
    outputs = []
    for shift in ([0.0, 0.0, 0.0], [0.04, -0.03, 0.02], [-0.05, 0.02, -0.03]):
        high, low = build(np.array(shift))
        out = ts.TaskStack(robot, [high, low], epsilon=1e-9).step(q, v)
        assert out.ok
        t_high, t_low = out.terms[high.name], out.terms[low.name]
        x_ref = nullspace_reference(t_high.A, t_high.b, t_low.A, t_low.b)
        assert np.linalg.norm(out.qdd - x_ref) <= 1e-6 * max(np.linalg.norm(x_ref), 1.0)
        outputs.append((out, high.name))
    return outputs


def _residuals(outputs):
    return [out.terms[name].residual(out.qdd) for out, name in outputs]


def test_com_task_at_level_2_never_changes_the_higher_task(robot, rng):
    """Strict stack: end-effector position (level 1) > horizontal CoM (level 2).

    Moving the CoM target leaves the position task's residual unchanged (≤ 1e-8) while q̈ changes
    (the CoM uses the DoF left); q̈ is the nullspace-projection solution (1e-6 relative, ε = 1e-9).
    """
    for _ in range(4):
        q, v = robot.random_configuration(rng, margin=0.2), rng.uniform(-0.5, 0.5, robot.nv)
        c = PlacementCoM(robot.model)(q)
        hand_offset = rng.uniform(-0.05, 0.05, 3)

        def build(shift):
            hand = _end_position_task(robot, q, hand_offset, "hand")
            return hand, CoMTask(robot, c + shift, axes="xy", kp=9.0, name="com")

        outputs = _strict_outputs(robot, q, v, build)
        residuals = _residuals(outputs)
        for r in residuals[1:]:
            assert np.linalg.norm(r - residuals[0]) <= 1e-8
        assert not np.allclose(outputs[1][0].qdd, outputs[0][0].qdd, atol=1e-6)


def test_com_task_at_level_1_is_achieved_whatever_the_lower_task(robot, rng):
    """Strict stack: CoM (level 1, all axes) > end-effector position (level 2).

    The CoM rows are met exactly (residual ≤ 1e-6 ‖b‖) and unchanged (≤ 1e-8) when the lower target moves;
    q̈ is the nullspace-projection solution of the two levels.
    """
    for _ in range(4):
        q, v = robot.random_configuration(rng, margin=0.2), rng.uniform(-0.5, 0.5, robot.nv)
        c_target = PlacementCoM(robot.model)(q) + rng.uniform(-0.03, 0.03, 3)

        def build(shift):
            com = CoMTask(robot, c_target, kp=9.0, name="com")
            return com, _end_position_task(robot, q, shift, "hand")

        outputs = _strict_outputs(robot, q, v, build)
        residuals = _residuals(outputs)
        b_com = outputs[0][0].terms["com"].b
        for r in residuals:
            assert np.linalg.norm(r) <= 1e-6 * max(np.linalg.norm(b_com), 1.0)
            assert np.linalg.norm(r - residuals[0]) <= 1e-8


# =========================================================================== bad input
@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"kp": -1.0}, r"kp.*-1"),
        ({"kd": [1.0, np.nan, 1.0]}, r"kd.*nan"),
        ({"kp": [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, r"kp.*positive semi-definite"),
        ({"weight": [1.0, 1.0]}, r"weight.*shape \(2,\)"),
        ({"weight": np.eye(2)}, r"weight.*shape \(2, 2\)"),
        ({"axes": "xw"}, r"axes.*'xw'"),
        ({"axes": "xx"}, r"axes.*'xx'"),
        ({"axes": ""}, r"axes"),
        ({"axes": 3}, r"axes.*3"),
        ({"target": [0.1, np.nan, 0.2]}, r"CoM target position.*nan"),
        ({"target": [0.1, 0.2]}, r"CoM target position.*shape"),
    ],
    ids=["negative-kp", "nan-kd", "indefinite-kp", "short-weight", "small-weight-matrix", "unknown-axis",
         "repeated-axis", "no-axis", "axes-not-a-string", "nan-target", "short-target"],
)
def test_com_task_rejects_bad_parameters(panda, kwargs, pattern):
    """Bad gains, weights, axes or targets raise InvalidParameterError naming the parameter and the value."""
    with pytest.raises(ts.InvalidParameterError, match=pattern):
        CoMTask(panda, **kwargs)


@pytest.mark.parametrize(
    "args, pattern",
    [(([0.0, 0.0, np.inf],), r"CoM target position.*inf"), (([0.0] * 3, [0.0, 1.0]), r"CoM target velocity.*shape"),
     (([0.0] * 3, None, [np.nan] * 3), r"CoM target acceleration.*nan")],
    ids=["inf-position", "short-velocity", "nan-acceleration"],
)
def test_com_set_target_rejects_bad_references(panda, args, pattern):
    """set_target validates position, velocity and acceleration and keeps the previous reference on failure."""
    task = CoMTask(panda, [0.1, 0.2, 0.3])
    with pytest.raises(ts.InvalidParameterError, match=pattern):
        task.set_target(*args)
    np.testing.assert_array_equal(task.target, [0.1, 0.2, 0.3])
