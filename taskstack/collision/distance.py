r"""Collision-distance inequality: keep every robot–obstacle and self-collision pair apart (docs/design.md#design-collision).

**The row.** For a pair — body a on the robot, body b an obstacle or another
robot link — with distance ``d`` (m), witness points ``w_a`` on a and ``w_b`` on
b (world, m) and unit normal ``n = (w_a − w_b)/d`` (from b to a)::

    ḋ = nᵀ (ṗ_{w_a} − ṗ_{w_b})                                              (m/s)
      = nᵀ (J_{w_a} − J_{w_b}) v − nᵀ ẇ_obst
    d̈ = nᵀ (J_{w_a} − J_{w_b}) q̈ + nᵀ (a_a − a_b) − nᵀ a_obst + c          (m/s²)

``J_w`` is the point Jacobian of a point rigidly attached to the link at the
witness point (eq. 3.2, m/rad: ``J_w = R_F (J^F_lin − [r]× J^F_ang)`` with ``r``
the witness point in the link frame F); for an obstacle ``J_{w_b} = 0``. With
the obstacle's origin ``o``, velocity ``ȯ``, ``ω`` and accelerations ``ö``, ``ω̇``::

    ẇ_obst = ȯ + ω × (w_b − o),   a_obst = ö + ω̇ × (w_b − o) + ω × (ω × (w_b − o)).

*Drift points.* ``a_a``, ``a_b`` (m/s²) are the task-point drifts ``J̇ v`` of
points fixed to the links, taken at the shapes' *core* points ``p_a = w_a + ρ_a n``,
``p_b = w_b − ρ_b n`` (sphere centre, closest point on a capsule's axis; the
witness point itself for boxes). The Jacobian row is the same at ``w`` and
``p`` (they differ along n by a rotation, which has no n component), but the
surface point's own centripetal acceleration along n, ``ρ |ω × n|²``, is not
a change of d: a capsule spinning about its axis keeps its distance.

*Second order* (``second_order=True``, default). ``c`` collects what the rigid
drift misses because the normal turns and the closest points slide. It is exact
(the envelope theorem over the free parameters of the two closest features,
:func:`taskstack.collision._kernels.second_order`)::

    c = |Δ̇⊥|²/δ − gᵀ H⁻¹ g,   g = n·Δ_xt + Δ̇⊥·Δ_x/δ,   H = Δ_xᵀΔ_x/δ          (m/s²)

with ``δ = d + ρ_a + ρ_b`` the core distance (m), ``Δ̇`` the relative velocity of
the core points as material points (m/s), and ``x`` the free parameters: along a
capsule's axis while its closest point is inside the segment (none at an end or
for a sphere), along a box face (2), a box edge (1), a box vertex (0), each
moving its point along a material direction ``t`` of its body (``Δ_x = ±t``,
``Δ_xt = ±ω × t``, in the world frame at the current instant). The first term is
the normal's rotation (≥ 0), the second the sliding of the closest points (≥ 0).
It covers every pair the closed form handles: sphere/capsule pairs, sphere/
capsule–box pairs (each combination of segment interior | end with box face |
edge | vertex), box–box pairs (an edge of one box against the other), robot–
obstacle and self pairs, static, moving and rotating obstacles, and penetration
of a core or a box into a box (the separating-axis saddle point, δ < 0). Free
features that are exactly parallel (a segment lying on a face: d has a kink
there) make H singular; the solve is regularized, which gives a large negative
``c`` (the safe side). It is not small: several m/s² at 0.5 m/s past a 16 cm
hand capsule, enough to let a first-order row (``c = 0``, the classical
approximation, ``second_order=False``) lose a centimetre of the safety distance.
Without a second-order term (``c = 0``, first order): pairs whose sphere/capsule
cores meet (contact fallback, see *Contact*).

*Kinks.* Where the closest points jump — a capsule turning through parallel to
a box face or to another capsule, the closest edge of a box switching — d is the
minimum of two branches and ḋ drops at once: a row on the closest points alone
meets the new branch too late (a box scene lost 6 mm that way). The distance
of a pair is the smallest of a few sub-distances between sub-shapes (the core
segment's ends, the box edges; :func:`taskstack.collision._kernels._witnesses`),
each never below d; every one within ``d + witness_gap`` (and ``d_influence``)
gets a row of its own, exact like the closest points' row. A barrier on each
branch keeps their minimum safe; a branch entering at ``e ≥ witness_gap`` is
stopped like a pair entering the influence zone (relative approach speeds up
to ``√k_p · witness_gap``, 0.3 m/s by default; ``witness_gap = d_influence``
gives every branch its row).

*Cylinders* take part as their enclosing capsule (the core segment along the
axis, radius r): d is then the distance to that capsule, never above the
distance to the cylinder, and its row is exact, so keeping it above ``d_s``
keeps the cylinder there too — conservative by at most r beyond the flat ends
(0 along the side). (An exact cylinder model would need its rim's curvature and
features that fcl's GJK witness points are too inexact to separate.)

The barrier asks ``d`` to behave at least as well as a critically damped
second-order system converging to the safety distance ``d_s``::

    d̈ + k_d ḋ + k_p (d − d_s) ≥ 0                       (m/s²; k_p in 1/s², k_d in 1/s)
    ⇔  nᵀ(J_{w_a} − J_{w_b}) q̈ ≥ −nᵀ(a_a − a_b − a_obst) − c − k_d ḋ − k_p (d − d_s)

a row ``C q̈ ≥ lower`` with C in m/rad and ``lower`` in m/s², so q̈ is in rad/s².
With ``k_d = 2√k_p`` the comparison system ``ë + k_d ė + k_p e = 0`` (``e = d − d_s``)
does not overshoot: from ``e(0) = e₀ > 0`` and ``ė(0) = ė₀`` it stays positive
iff ``ė₀ > −√k_p e₀``. A pair only gets a row while ``d < d_influence``; entering
the influence zone at ``e₀ = d_influence − d_s`` (0.1 m by default, ``k_p = 100``),
approach speeds up to ``√k_p e₀ = 1 m/s`` are stopped before ``d_s`` — provided
the joints can deliver the deceleration (the joint bounds may not allow it). A pair
closing faster than the damper can stop (``−ḋ > √k_p e``, the fast root of an
overdamped ``k_d``; any closing speed when underdamped) gets the stronger bound
``d̈ ≥ ḋ²/(2e)`` instead, the constant deceleration that stops it exactly at ``d_s``
(:func:`taskstack.collision._kernels.braking_deceleration`): while it holds, ``ḋ²/e``
never grows, so ``d_s`` is reached at most at zero speed; where no q̈ within the hard
bounds gives it, the level's slack reports the shortfall.

These are continuous-time bounds. A controller that holds q̈ for a period δt (given as
``dt``) also gets the one-step bound of
:func:`taskstack.collision._kernels.one_step_bound`: the distance after one
period stays ≥ d_s to second order in δt, for constant q̈ integrated
exactly (a simulator, a robot) and for semi-implicit Euler. Without it a large period breaks the guarantee: with
``k_d δt > 1`` the damper's allowance pulls a receding pair back through ``d_s`` within one
step.

**Implementation per step** (cost matters: this runs inside every control step).
Steps 2–4 are one compiled call (:func:`taskstack.collision._kernels.evaluate`,
numba) over precomputed pair tables:

1. the step's :class:`~taskstack.kinematics.Kinematics` gives every joint
   placement and the spatial Jacobian ``ᴬJ``, and ``ᴬJ̇`` once per update
   (:meth:`~taskstack.kinematics.Kinematics.jacobian_time_variation`, shared);
2. broad phase over all pairs: a lower bound of ``d`` from bounding spheres
   of the shapes' cores; only pairs whose bound is below ``d_influence`` go on;
3. narrow phase in closed form, exact, with the closest features: core–core
   pairs (closest points of the core segments of spheres, capsules and
   cylinders), core–box pairs (segment against box), box–box pairs (the 24
   edge–box queries of the two boxes), and penetration into a box by the
   separating axis theorem; then the other witnesses of the pairs in range;
4. rows for the pairs with ``d < d_influence``: for a side on a link of
   parent joint j with drift point p, ``s = [n; p × n]``, the joint's spatial
   twist ``(v_s, ω) = ᴬJ_j v`` and drift ``A = ᴬJ̇_j v``::

       nᵀ J_p = sᵀ ᴬJ_j,   nᵀ a_p = sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)

   which equals the task-point formula above (``ᴬJ_j``: joint j's columns of
   ``ᴬJ``, zero elsewhere).

**Contact.** When the cores of two swept spheres meet the normal cannot be read
from the geometry; the row then uses the pair's normal of the previous step,
else the direction between the closest points of the cores (capsule axes,
sphere centres), else between the centres, and has no second-order term: such
a row pushes the shapes apart (a recovery row: the safety distance is lost
already). The row is never zero for lack of a direction.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from .._validation import as_scalar
from ..constraints import LinearInequality
from ..exceptions import InvalidParameterError, UnknownFrameError
from ..inequalities import InequalityTerm
from ..kinematics import Kinematics
from . import _kernels
from ._kernels import N_OUT, O_D, O_N, O_NFREE, O_WA, O_WB, S_FALLBACK
from .obstacles import Obstacle
from .pairs import PairSelection, select_self_collision_pairs
from .shapes import RobotCollisionModel, Shape, robot_collision_model
from .tables import pair_tables


class PairReport(NamedTuple):
    """Diagnostics of one pair at the last evaluated step (for plots and logs).

    Attributes:
        body_a: Robot link name.
        body_b: Obstacle name or robot link name.
        kind: ``"obstacle"`` or ``"self"``.
        distance: ``d`` (m), negative in penetration; ``nan`` if the broad phase skipped the pair.
        lower_bound: Broad-phase lower bound of ``d`` (m).
        witness_a, witness_b: ``w_a``, ``w_b`` (world, m); nan if skipped.
        normal: unit ``n`` from b to a; nan if skipped.
        active: True if the pair produced a row (``d < d_influence``).
        fallback: True if the normal came from the contact fallback.
        free: Free parameters of the closest features on a and on b (segment interior 1, end 0;
            box face 2, edge 1, vertex 0), as used by the second-order term; ``(-1, -1)``: no
            second-order term (cores meeting, skipped pairs).
    """

    body_a: str
    body_b: str
    kind: str
    distance: float
    lower_bound: float
    witness_a: np.ndarray
    witness_b: np.ndarray
    normal: np.ndarray
    active: bool
    fallback: bool
    free: tuple[int, int] = (-1, -1)


class _Body(NamedTuple):
    name: str  # link or obstacle name
    shape: Shape
    joint: int  # parent joint in the controlled model (-1 for obstacles)
    placement: pin.SE3  # shape pose in the joint frame (robot) or in the obstacle frame


class _Pairs(NamedTuple):
    """Every pair of the term: robot–obstacle pairs (link × obstacle × shape) first, then self pairs."""

    a: np.ndarray  # body a (a robot body) of each pair
    b: np.ndarray  # body b (an obstacle or a robot body)
    kinds: list[str]  # "obstacle" or "self"
    obstacle: np.ndarray  # obstacle index of body b, −1 for self pairs


class _Slots(NamedTuple):
    """Joint slots of the kernels: 0 is the world (universe and obstacles), k the k-th moving joint."""

    of_body: np.ndarray  # slot of every body (slot k + 1: the k-th moving joint in index order)
    masks: np.ndarray  # (slots, nv): 1 where a column of ᴬJ moves the slot's joint


class _Evaluation(NamedTuple):
    idx: np.ndarray  # pair of every row (d < d_influence)
    d: np.ndarray
    ddot: np.ndarray
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    narrow_idx: np.ndarray  # pairs that went through the narrow phase
    n_closest: int  # the first n_closest rows are the pairs' closest points, the rest other witnesses


def _collision_model(robot, collision_model) -> RobotCollisionModel:
    cm = robot_collision_model(robot) if collision_model is None else collision_model
    if not isinstance(cm, RobotCollisionModel):
        raise InvalidParameterError(f"collision_model must be a RobotCollisionModel, got {collision_model!r}")
    return cm


def _check_link(robot, cm: RobotCollisionModel, link) -> str:
    if not isinstance(link, str) or link not in cm.links:
        raise UnknownFrameError(link, cm.links, hint=f"collision links of robot {robot.name!r}")
    return link


def _parent_joint(robot, link: str) -> int:
    return int(robot.model.frames[robot.frame_id(link)].parentJoint)


def _robot_bodies(robot, cm: RobotCollisionModel) -> tuple[list[_Body], dict[str, list[int]]]:
    """Every shape of every collision link, placed in its parent joint's frame, and each link's bodies."""
    bodies: list[_Body] = []
    of_link: dict[str, list[int]] = {}
    for link, shapes in cm.links.items():
        frame = robot.model.frames[robot.frame_id(link)]
        for shape in shapes:
            of_link.setdefault(link, []).append(len(bodies))
            bodies.append(_Body(link, shape, int(frame.parentJoint), frame.placement * shape.placement))
    return bodies, of_link


def _obstacle_links(robot, cm: RobotCollisionModel, links) -> list[str]:
    """The links checked against the obstacles: by default every collision link that a joint moves."""
    if links is None:
        return [l for l in cm.links if _parent_joint(robot, l) != 0]
    chosen = [_check_link(robot, cm, l) for l in links]
    fixed = [l for l in chosen if _parent_joint(robot, l) == 0]
    if fixed:
        raise InvalidParameterError(
            f"links {fixed} are fixed to the world: no joint moves them, so their rows against obstacles "
            "would be zero (leave them out of `links`)")
    return chosen


def _obstacle_bodies(obstacles: list[Obstacle]) -> list[_Body]:
    seen = set()
    for o in obstacles:
        if not isinstance(o, Obstacle):
            raise InvalidParameterError(f"obstacles must be Obstacle instances, got {o!r}")
        if id(o) in seen:
            raise InvalidParameterError(f"obstacle {o.name!r} is listed twice")
        seen.add(id(o))
    return [_Body(o.name, o.shape, -1, o.shape.placement) for o in obstacles]


def _self_pairs(robot, cm: RobotCollisionModel, self_collision) -> list[tuple[str, str]]:
    """The self-collision link pairs: none, the selection of :func:`select_self_collision_pairs`, or the given ones."""
    if self_collision is True:
        return list(select_self_collision_pairs(robot, cm).pairs)
    if self_collision is False or self_collision is None:
        return []
    items = self_collision.pairs if isinstance(self_collision, PairSelection) else self_collision
    pairs = []
    for item in items:
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise InvalidParameterError(f"self-collision pairs must be (link_a, link_b), got {item!r}")
        a, b = _check_link(robot, cm, item[0]), _check_link(robot, cm, item[1])
        if a == b:
            raise InvalidParameterError(f"a self-collision pair needs two different links, got {item!r}")
        if _parent_joint(robot, a) == _parent_joint(robot, b):
            raise InvalidParameterError(
                f"links {a!r} and {b!r} are moved by the same joint: their distance cannot change")
        pairs.append((a, b))
    return pairs


def _pair_list(obstacle_links, n_obstacles: int, self_pairs, of_link: dict[str, list[int]], n_robot: int) -> _Pairs:
    pa, pb, kinds, obstacle = [], [], [], []
    for link in obstacle_links:
        for k in range(n_obstacles):
            for i in of_link[link]:
                pa.append(i)
                pb.append(n_robot + k)
                kinds.append("obstacle")
                obstacle.append(k)
    for a, b in self_pairs:
        for i in of_link[a]:
            for j in of_link[b]:
                pa.append(i)
                pb.append(j)
                kinds.append("self")
                obstacle.append(-1)
    return _Pairs(np.array(pa, dtype=np.intp), np.array(pb, dtype=np.intp), kinds, np.array(obstacle, dtype=np.intp))


def _joint_slots(model, bodies: list[_Body]) -> _Slots:
    joints = sorted({b.joint for b in bodies if b.joint >= 0} - {0})
    slot_of = {0: 0, -1: 0}
    for k, j in enumerate(joints):
        slot_of[j] = k + 1
    # Support masks: column i of ᴬJ moves joint j iff the joint of column i supports j.
    masks = np.zeros((len(joints) + 1, model.nv))
    for k, j in enumerate(joints):
        for s in model.supports[j]:
            if s != 0:
                jm = model.joints[s]
                masks[k + 1, jm.idx_v: jm.idx_v + jm.nv] = 1.0
    return _Slots(np.array([slot_of[b.joint] for b in bodies], dtype=np.intp), masks)


def _local_cores(bodies: list[_Body]) -> tuple[np.ndarray, np.ndarray]:
    """Robot bodies' cores in their joint frames, homogeneous ((n, 4, 2): columns (centre, 1) and (half axis, 0)),
    and their joint → shape rotations (n, 3, 3)."""
    core_local = np.zeros((len(bodies), 4, 2))
    for i, b in enumerate(bodies):
        core_local[i, :3, 0] = b.placement.translation
        core_local[i, 3, 0] = 1.0
        core_local[i, :3, 1] = b.placement.rotation[:, 2] * b.shape.half_length
    Rt_local = np.array([np.array(b.placement.rotation).T for b in bodies]).reshape(-1, 3, 3)
    return core_local, Rt_local


_E0 = np.zeros(0)


class CollisionDistance(InequalityTerm):
    """Acceleration-level collision-avoidance rows ``d̈ + k_d ḋ + k_p (d − d_s) ≥ 0`` for every pair with ``d < d_influence``.

    Use it as a hard constraint (``TaskStack(..., hard=[term])``), as an
    inequality task at any level of the strict hierarchy (with slack), or in
    soft mode (its slack is then weighted with the level's weight).

    Args:
        robot: The :class:`~taskstack.robots.RobotModel`.
        obstacles: :class:`~taskstack.collision.obstacles.Obstacle` s; they are read every
            step, so move them with ``set_pose``/``set_velocity`` between steps.
        links: Robot links checked against the obstacles; default every collision link
            that a joint moves (a link fixed to the world cannot avoid anything).
        self_collision: False (none), True (the pairs of
            :func:`~taskstack.collision.pairs.select_self_collision_pairs`), a
            :class:`~taskstack.collision.pairs.PairSelection`, or a sequence of
            ``(link_a, link_b)`` pairs.
        collision_model: Link shapes; default :func:`~taskstack.collision.shapes.robot_collision_model`.
        safety_distance: ``d_s`` (m) ≥ 0, the distance the barrier converges to.
        influence_distance: ``d_influence`` (m) > ``d_s``: pairs farther apart get no row.
        kp: ``k_p`` (1/s²) > 0.
        kd: ``k_d`` (1/s) ≥ 0; default ``2√k_p`` (critically damped).
        witness_gap: ``g`` (m) ≥ 0: the other local witnesses of a pair (segment ends, box
            edges; see *Kinks* in the module docstring) within ``d + g`` of the pair's distance
            get rows of their own; 0 gives one row per pair.
        second_order: Include the normal's rotation and the witness points' sliding in d̈
            (exact for every pair; see the module docstring). False gives the
            classical first-order row: less safe at speed, and hardly cheaper now that the
            rows are compiled (under a microsecond for 20 rows).
        dt: Control period δt (s) > 0 of a discrete-time controller, or None (continuous time). Given, every
            row also keeps the pair from crossing d_s within one period of constant q̈
            (:func:`taskstack.collision._kernels.one_step_bound`): the continuous-time bounds do
            not see δt, and with ``k_d δt > 1`` the damper alone lets a pair through d_s in one step.
        name: Term name.

    Attributes:
        active_pairs: Pair indices (into :attr:`pair_names`) of the rows of the last
            evaluated step, in row order: first one row per pair with ``d < d_influence`` (its
            closest points), then the rows of other witnesses (a pair appears again there).
        n_closest: How many leading rows of the last evaluated step are closest-point rows.

    Raises:
        InvalidParameterError: negative ``d_s``, ``d_influence ≤ d_s``, non-positive ``k_p`` or ``dt``,
            bad obstacles or pairs.
        UnknownFrameError: a link name that is not a collision link of the robot (the
            message lists them).
    """

    def __init__(self, robot, obstacles: Sequence[Obstacle] = (), *, links: Sequence[str] | None = None,
                 self_collision: bool | PairSelection | Sequence[tuple[str, str]] = False,
                 collision_model: RobotCollisionModel | None = None, safety_distance: float = 0.05,
                 influence_distance: float = 0.15, kp: float = 100.0, kd: float | None = None,
                 witness_gap: float = 0.03, second_order: bool = True, dt: float | None = None,
                 name: str | None = None):
        super().__init__(robot.nv, name)
        self.robot = robot
        self._model = robot.model
        self._set_parameters(safety_distance, influence_distance, kp, kd, witness_gap, second_order, dt)
        cm = self.collision_model = _collision_model(robot, collision_model)
        robot_bodies, of_link = _robot_bodies(robot, cm)
        obstacle_links = _obstacle_links(robot, cm, links)
        self.obstacles: list[Obstacle] = list(obstacles)
        bodies = robot_bodies + _obstacle_bodies(self.obstacles)
        self.self_pairs = tuple(_self_pairs(robot, cm, self_collision))
        pairs = _pair_list(obstacle_links, len(self.obstacles), self.self_pairs, of_link, len(robot_bodies))
        self.n_pairs = len(pairs.kinds)
        self._kinds = pairs.kinds
        self._pair_names = [(bodies[a].name, bodies[b].name) for a, b in zip(pairs.a, pairs.b)]
        slots = _joint_slots(self._model, bodies)
        tables = pair_tables([b.shape for b in bodies], pairs.a, pairs.b, slots.of_body, pairs.obstacle)
        self._I, self._K, self._bound_sum = tables
        self._broad_sq = (self._bound_sum + self.influence_distance) ** 2
        self._n_robot = len(robot_bodies)
        self._robot_joint = np.array([b.joint for b in robot_bodies], dtype=np.intp)  # 0: the universe
        self._masks = slots.masks
        self._core_local, self._Rt_local = _local_cores(robot_bodies)
        self._allocate(len(bodies))

    def _set_parameters(self, safety_distance, influence_distance, kp, kd, witness_gap, second_order, dt) -> None:
        self.second_order = bool(second_order)
        self.dt = None if dt is None else as_scalar("dt", dt, minimum=0.0, strict=True)
        self.safety_distance = as_scalar("safety_distance", safety_distance)
        if self.safety_distance < 0:
            raise InvalidParameterError(f"safety_distance must be >= 0 (m), got {safety_distance!r}")
        self.influence_distance = as_scalar("influence_distance", influence_distance)
        if self.influence_distance <= self.safety_distance:
            raise InvalidParameterError(
                f"influence_distance must be > safety_distance ({self.safety_distance!r} m), got {influence_distance!r}")
        self.kp = as_scalar("kp", kp, minimum=0.0, strict=True)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self.witness_gap = as_scalar("witness_gap", witness_gap, minimum=0.0)

    def _allocate(self, n_bodies: int) -> None:
        """Per-step state and the kernels' buffers."""
        P = self.n_pairs
        self._CU = np.zeros((n_bodies, 2, 3))  # world core of every body: centre, half axis
        self._Rt = np.tile(np.eye(3), (n_bodies, 1, 1))  # world → shape rotation of every body
        # Obstacle motion (o, ȯ, ω, ö, ω̇ per row), refreshed when an obstacle's version changes.
        self._obs_versions = [-1] * len(self.obstacles)
        self._obs = np.zeros((len(self.obstacles), 15))
        # Contact fallback memory: per pair its normal of the last evaluated step, and 1 if it had one.
        self._prev = np.zeros((P, 4))
        # Kernel outputs per pair (squared core-centre distances; narrow phase of the candidates).
        self._dsq = np.zeros(P)
        self._narrow_out = np.zeros((P, N_OUT))
        self._status = np.zeros(P, dtype=np.int8)
        self._cache_key: tuple[bytes, bytes, int] | None = None  # (q bytes, v bytes, sum of obstacle versions)
        self._cache_kin: Kinematics | None = None
        self._cache: _Evaluation | None = None
        self.active_pairs = np.zeros(0, dtype=np.intp)
        self.n_closest = 0
        self._empty_C = np.zeros((0, self._model.nv))

    # ------------------------------------------------------------- inspection
    @property
    def pair_names(self) -> list[tuple[str, str]]:
        """``(body_a, body_b)`` of every pair: obstacle pairs (link × obstacle) first, then self pairs."""
        return list(self._pair_names)

    @property
    def pair_kinds(self) -> list[str]:
        """``"obstacle"`` or ``"self"`` for every pair."""
        return list(self._kinds)

    # ------------------------------------------------------------------ steps
    def _sync_obstacles(self) -> None:
        """Copy the poses and motions of the obstacles that changed since the last step into the kernel's arrays
        (one list comparison when none did)."""
        if [o.version for o in self.obstacles] == self._obs_versions:
            return
        n_robot = self._n_robot
        for k, o in enumerate(self.obstacles):
            if o.version != self._obs_versions[k]:
                self._obs_versions[k] = o.version
                pose = o.shape_pose
                self._CU[n_robot + k, 0] = pose.translation
                self._CU[n_robot + k, 1] = pose.rotation[:, 2] * o.shape.half_length
                self._Rt[n_robot + k] = np.array(pose.rotation).T
                row = self._obs[k]
                row[:3] = o.position
                row[3:6] = o.linear_velocity
                row[6:9] = o.angular_velocity
                row[9:12] = o.linear_acceleration
                row[12:] = o.angular_acceleration

    def _update_robot(self, kin: Kinematics) -> np.ndarray:
        """ᴬJ̇ (shared: computed once per update for every term that needs it) and the joint placements from the
        step's kinematics (the kernel derives the robot bodies' world cores from them)."""
        kin.jacobian_time_variation()
        return kin.joint_placements()

    def _narrow(self, idx: np.ndarray):
        """``(idx, out, fallback)``: the narrow phase of pairs ``idx`` (rows with columns ``O_*`` of
        :mod:`taskstack.collision._kernels`) and whether each normal came from the contact fallback."""
        out, status = _kernels.narrow_phase(idx, self._I, self._K, self._CU, self._Rt, self._prev)
        return idx, out, status == S_FALLBACK

    def _evaluate(self, kin: Kinematics) -> _Evaluation:
        # Keyed on the state itself: an update at the same (q, v) (an env measuring the robot for its
        # observation, then again for the next control step) reuses the evaluation. The cache holds
        # the Kinematics object (not its id, which Python may reuse); obstacle versions only grow.
        key = (kin.q.tobytes(), kin.v.tobytes(), sum([o.version for o in self.obstacles]))
        if kin is self._cache_kin and key == self._cache_key and self._cache is not None:
            return self._cache
        self._cache_kin = kin
        ev = self._evaluate_state(kin)
        self._cache_key, self._cache = key, ev
        self.active_pairs = ev.idx
        self.n_closest = ev.n_closest
        return ev

    def _evaluate_state(self, kin: Kinematics) -> _Evaluation:
        """Steps 1–4 of the module docstring at ``kin``'s state: one compiled call."""
        self._sync_obstacles()
        H = self._update_robot(kin)
        data = kin.data
        cand, ids, n_closest, C, R = _kernels.evaluate(
            H, self._core_local, self._Rt_local, self._robot_joint, self._CU, self._Rt, self._I, self._K,
            self._broad_sq, self._prev, data.J, data.dJ, kin.v, self._masks, self._obs,
            self.influence_distance, self.safety_distance, self.kp, self.kd, self.dt or 0.0, self.second_order,
            self.witness_gap,
            self._dsq, self._narrow_out, self._status)
        d, lower, ddot, upper = R
        return _Evaluation(ids, d, ddot, C, lower, upper, cand, n_closest)

    # ------------------------------------------------------------- interface
    def compute(self, kin: Kinematics) -> LinearInequality:
        """One row ``nᵀ(J_{w_a} − J_{w_b}) q̈ ≥ −nᵀ(a_{w_a} − a_{w_b} − a_obst) − k_d ḋ − k_p (d − d_s)`` per pair with ``d < d_influence``.

        Rows follow :attr:`active_pairs`; ``upper`` is +inf. No pair in range gives zero rows.
        """
        ev = self._evaluate(kin)
        if ev.idx.size == 0:
            return LinearInequality(self._empty_C, _E0, _E0)
        return LinearInequality(ev.C, ev.lower, ev.upper)

    def rates(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(active_pairs, d, ḋ)`` of the rows at the current state (m, m/s)."""
        ev = self._evaluate(kin)
        return ev.idx, ev.d, ev.ddot

    def distance(self, kin: Kinematics) -> float:
        """Smallest distance (m) over all pairs at the current state (negative in penetration; inf without pairs;
        a cylinder counts as its enclosing capsule).

        Exact: when no pair is inside the influence zone, the pairs whose
        broad-phase bound is below the smallest centre distance are evaluated.
        """
        ev = self._evaluate(kin)
        if self.n_pairs == 0:
            return float("inf")
        if ev.d.size:
            return float(ev.d.min())
        centre = np.sqrt(self._dsq)  # the core centres lie inside the shapes: an upper bound of each d
        lb = centre - self._bound_sum
        _, out, _ = self._narrow(np.flatnonzero(lb <= centre.min()))
        return float(out[:, O_D].min())

    def distances(self, kin: Kinematics) -> np.ndarray:
        """Exact distance (m) of every pair at the current state, in pair order (runs every pair's narrow phase; a
        cylinder counts as its enclosing capsule)."""
        self._evaluate(kin)
        out = np.zeros(self.n_pairs)
        if self.n_pairs:
            ids, res, _ = self._narrow(np.arange(self.n_pairs))
            out[ids] = res[:, O_D]
        return out

    def pair_reports(self, kin: Kinematics, all_pairs: bool = False) -> list[PairReport]:
        """Per-pair diagnostics (names, d, witness points, normal, active) at the current state.

        Args:
            all_pairs: Run the narrow phase on every pair (else pairs skipped by the broad
                phase report nan distance, witness points and normal).
        """
        ev = self._evaluate(kin)
        P = self.n_pairs
        d = np.full(P, np.nan)
        wa = np.full((P, 3), np.nan)
        wb = np.full((P, 3), np.nan)
        n = np.full((P, 3), np.nan)
        fb = np.zeros(P, dtype=bool)
        free = np.full((P, 2), -1, dtype=int)
        idx = np.arange(P) if all_pairs else ev.narrow_idx
        if idx.size:
            ids, res, fb_ = self._narrow(idx)
            d[ids], n[ids], fb[ids] = res[:, O_D], res[:, O_N:O_N + 3], fb_
            wa[ids], wb[ids] = res[:, O_WA:O_WA + 3], res[:, O_WB:O_WB + 3]
            free[ids] = res[:, O_NFREE:O_NFREE + 2]
        active = np.zeros(P, dtype=bool)
        active[ev.idx] = True
        lb = np.sqrt(self._dsq) - self._bound_sum
        return [PairReport(a, b, k, float(d[i]), float(lb[i]), wa[i], wb[i], n[i], bool(active[i]), bool(fb[i]),
                           (int(free[i, 0]), int(free[i, 1])))
                for i, ((a, b), k) in enumerate(zip(self._pair_names, self._kinds))]

    def __repr__(self) -> str:
        n_self = sum(k == "self" for k in self._kinds)
        return (f"CollisionDistance(name={self.name!r}, obstacles={len(self.obstacles)}, pairs={self.n_pairs} "
                f"({n_self} self), d_s={self.safety_distance}, d_influence={self.influence_distance})")
