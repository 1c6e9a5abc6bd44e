r"""Collision-distance inequality: keep every robot–obstacle and self-collision pair apart (DESIGN.md 2.6).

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
drift misses because the normal turns and the witness points slide: for
sphere/capsule pairs (core distance δ = d + ρ_a + ρ_b)::

    c = |Δ̇⊥|²/δ − gᵀ H⁻¹ g                        (see :meth:`CollisionDistance._curvature`)

— the normal's rotation (≥ 0) minus the sliding along the capsule axes (≥ 0),
exact by the envelope theorem. It is not small: several m/s² at 0.5 m/s past a
16 cm hand capsule, enough to let a first-order row (``c = 0``, the classical
approximation, ``second_order=False``) lose a centimetre of the safety distance.
Pairs with a box or a cylinder use ``c = 0`` (first order).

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
the joints can deliver the deceleration (the joint bounds may not allow it).

**Implementation per step** (cost matters: this runs inside every control step):

1. the step's :class:`~taskstack.kinematics.Kinematics` gives every joint
   placement and the spatial Jacobian ``ᴬJ``, and ``ᴬJ̇`` once per update
   (:meth:`~taskstack.kinematics.Kinematics.jacobian_time_variation`, shared);
2. broad phase, vectorized over all pairs with a precomputed pair index: a
   lower bound of ``d`` from bounding spheres of the shapes' cores; only pairs
   whose bound is below ``d_influence`` go on;
3. narrow phase: sphere/capsule pairs and sphere/capsule–box pairs in closed
   form (exact, vectorized; :mod:`taskstack.collision.geometry`), the rest
   (box–box, cylinders, and a capsule core inside a box) through python-fcl
   with preallocated objects whose transforms are refreshed only for bodies
   of those pairs (``narrow_phase="fcl"`` sends every pair to fcl);
4. rows for the pairs with ``d < d_influence``, vectorized: for a side on a
   link of parent joint j with drift point p, ``s = [n; p × n]``, the joint's
   spatial twist ``(v_s, ω) = ᴬJ_j v`` and drift ``A = ᴬJ̇_j v``::

       nᵀ J_p = sᵀ ᴬJ_j,   nᵀ a_p = sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)

   which equals the task-point formula above (``ᴬJ_j``: joint j's columns of
   ``ᴬJ``, zero elsewhere).

**Contact.** When the witness points coincide (contact, fcl penetration) or
the cores of two swept spheres meet, the normal cannot be read from the
geometry; the row then uses the pair's normal of the previous step, else the
direction between the closest points of the shapes' cores (capsule axes,
sphere centres, box centres), else between the centres. For sphere/capsule
pairs the core direction stays exact in penetration. The row is never zero
for lack of a direction.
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
from .geometry import FCL_RANK, fallback_normal, fcl_query, segment_box_closest_points
from .obstacles import Obstacle
from .pairs import PairSelection, select_self_collision_pairs
from .shapes import RobotCollisionModel, Shape, robot_collision_model

NARROW_PHASES = ("auto", "fcl")

# Row-major cross-product matrix of each row of s (N, 3): (s.dot(_SKEW_T)).reshape(N, 3, 3) = [s]×.
_SKEW_T = np.zeros((3, 9))
_SKEW_T[2, 1], _SKEW_T[1, 2], _SKEW_T[2, 3] = -1.0, 1.0, 1.0
_SKEW_T[0, 5], _SKEW_T[1, 6], _SKEW_T[0, 7] = -1.0, -1.0, 1.0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (N, 3) arrays (faster than ``np.cross`` on small arrays)."""
    return np.matmul(a.dot(_SKEW_T).reshape(-1, 3, 3), b[:, :, None])[:, :, 0]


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


class _Body(NamedTuple):
    name: str  # link or obstacle name
    shape: Shape
    joint: int  # parent joint in the controlled model (-1 for obstacles)
    placement: pin.SE3  # shape pose in the joint frame (robot) or in the obstacle frame


class _Evaluation(NamedTuple):
    idx: np.ndarray  # pair indices of the rows (d < d_influence)
    d: np.ndarray
    ddot: np.ndarray
    n: np.ndarray
    wa: np.ndarray
    wb: np.ndarray
    C: np.ndarray
    lower: np.ndarray
    fallback: np.ndarray
    narrow_idx: np.ndarray  # pairs that went through the narrow phase


_E0 = np.zeros(0)
_E3 = np.zeros((0, 3))
_B0 = np.zeros(0, dtype=bool)

_ONES3 = np.ones(3)
_ONES6 = np.ones(6)


# Columns of the per-pair constant table (one ``take`` per step gathers them all).
_K_E, _K_AE, _K_INV_E, _K_INV_A, _K_RHO_SUM, _K_RHO_A, _K_RHO_B, _K_SEG_RHO, _K_BOX_R = range(9)
_K_BOX_H = slice(9, 12)
_K_DRIFT_A, _K_DRIFT_B = 12, 13  # each side's swept-sphere radius (0 for boxes, cylinders): w ± r n is its core point
# Columns of the per-pair index table.
_I_A, _I_B, _I_SEG, _I_BOX, _I_SLOT_A, _I_SLOT_B = range(6)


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
        narrow_phase: ``"auto"`` (closed form for sphere/capsule pairs and sphere/capsule–box
            pairs, python-fcl for the rest) or ``"fcl"`` (python-fcl for every pair).
        second_order: Include the normal's rotation and the witness points' sliding in d̈
            (exact for sphere/capsule pairs; see the module docstring). False gives the
            classical first-order row, about 40 % cheaper, less safe at speed.
        contact_tolerance: Distance (m) at or below which the normal is not read from fcl's
            witness points (see the module docstring).
        name: Term name.

    Attributes:
        active_pairs: Pair indices (into :attr:`pair_names`) of the rows of the last
            evaluated step, in row order.

    Raises:
        InvalidParameterError: negative ``d_s``, ``d_influence ≤ d_s``, non-positive ``k_p``,
            bad obstacles or pairs.
        UnknownFrameError: a link name that is not a collision link of the robot (the
            message lists them).
    """

    def __init__(self, robot, obstacles: Sequence[Obstacle] = (), *, links: Sequence[str] | None = None,
                 self_collision: bool | PairSelection | Sequence[tuple[str, str]] = False,
                 collision_model: RobotCollisionModel | None = None, safety_distance: float = 0.05,
                 influence_distance: float = 0.15, kp: float = 100.0, kd: float | None = None,
                 narrow_phase: str = "auto", second_order: bool = True, contact_tolerance: float = 1e-6,
                 name: str | None = None):
        super().__init__(robot.nv, name)
        self.robot = robot
        self.second_order = bool(second_order)
        self.safety_distance = as_scalar("safety_distance", safety_distance)
        if self.safety_distance < 0:
            raise InvalidParameterError(f"safety_distance must be >= 0 (m), got {safety_distance!r}")
        self.influence_distance = as_scalar("influence_distance", influence_distance)
        if self.influence_distance <= self.safety_distance:
            raise InvalidParameterError(
                f"influence_distance must be > safety_distance ({self.safety_distance!r} m), got {influence_distance!r}")
        self.kp = as_scalar("kp", kp, minimum=0.0, strict=True)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else as_scalar("kd", kd, minimum=0.0)
        self.contact_tolerance = as_scalar("contact_tolerance", contact_tolerance, minimum=0.0)
        if narrow_phase not in NARROW_PHASES:
            raise InvalidParameterError(f"unknown narrow_phase {narrow_phase!r}; valid: {', '.join(NARROW_PHASES)}")
        self.narrow_phase = narrow_phase
        cm = robot_collision_model(robot) if collision_model is None else collision_model
        if not isinstance(cm, RobotCollisionModel):
            raise InvalidParameterError(f"collision_model must be a RobotCollisionModel, got {collision_model!r}")
        self.collision_model = cm
        model = robot.model
        self._model = model
        self._data = None  # the data of the Kinematics last evaluated (see _update_robot)

        def check_link(link):
            if not isinstance(link, str) or link not in cm.links:
                raise UnknownFrameError(link, cm.links, hint=f"collision links of robot {robot.name!r}")
            return link

        # ---------------------------------------------------------- robot bodies
        bodies: list[_Body] = []
        link_bodies: dict[str, list[int]] = {}
        for link, shapes in cm.links.items():
            frame = model.frames[robot.frame_id(link)]
            for shape in shapes:
                link_bodies.setdefault(link, []).append(len(bodies))
                bodies.append(_Body(link, shape, int(frame.parentJoint), frame.placement * shape.placement))
        n_robot = len(bodies)
        self._n_robot = n_robot
        if links is None:
            obstacle_links = [l for l in cm.links if model.frames[robot.frame_id(l)].parentJoint != 0]
        else:
            obstacle_links = [check_link(l) for l in links]
            fixed = [l for l in obstacle_links if model.frames[robot.frame_id(l)].parentJoint == 0]
            if fixed:
                raise InvalidParameterError(
                    f"links {fixed} are fixed to the world: no joint moves them, so their rows against obstacles "
                    "would be zero (leave them out of `links`)")
        # -------------------------------------------------------------- obstacles
        self.obstacles: list[Obstacle] = list(obstacles)
        seen = set()
        for o in self.obstacles:
            if not isinstance(o, Obstacle):
                raise InvalidParameterError(f"obstacles must be Obstacle instances, got {o!r}")
            if id(o) in seen:
                raise InvalidParameterError(f"obstacle {o.name!r} is listed twice")
            seen.add(id(o))
            bodies.append(_Body(o.name, o.shape, -1, o.shape.placement))
        self._bodies = bodies
        nb = len(bodies)
        # ------------------------------------------------------------------ pairs
        if self_collision is True:
            self_pairs = list(select_self_collision_pairs(robot, cm).pairs)
        elif self_collision is False or self_collision is None:
            self_pairs = []
        else:
            items = self_collision.pairs if isinstance(self_collision, PairSelection) else self_collision
            self_pairs = []
            for item in items:
                if not (isinstance(item, (tuple, list)) and len(item) == 2):
                    raise InvalidParameterError(f"self-collision pairs must be (link_a, link_b), got {item!r}")
                a, b = check_link(item[0]), check_link(item[1])
                if a == b:
                    raise InvalidParameterError(f"a self-collision pair needs two different links, got {item!r}")
                if bodies[link_bodies[a][0]].joint == bodies[link_bodies[b][0]].joint:
                    raise InvalidParameterError(
                        f"links {a!r} and {b!r} are moved by the same joint: their distance cannot change")
                self_pairs.append((a, b))
        pa, pb, kinds = [], [], []
        for link in obstacle_links:
            for k in range(len(self.obstacles)):
                for i in link_bodies[link]:
                    pa.append(i)
                    pb.append(n_robot + k)
                    kinds.append("obstacle")
        for a, b in self_pairs:
            for i in link_bodies[a]:
                for j in link_bodies[b]:
                    pa.append(i)
                    pb.append(j)
                    kinds.append("self")
        self.self_pairs = tuple(self_pairs)
        P = len(pa)
        self.n_pairs = P
        self._kinds = kinds
        self._pair_names = [(bodies[a].name, bodies[b].name) for a, b in zip(pa, pb)]
        pa = np.array(pa, dtype=np.intp)
        pb = np.array(pb, dtype=np.intp)
        self._pa, self._pb = pa, pb
        self._is_obstacle_pair = np.array([k == "obstacle" for k in kinds], dtype=bool)
        self._obs_of_pair = np.where(self._is_obstacle_pair, pb - n_robot, 0)

        # ------------------------------------------------------- constant arrays
        rho = np.array([b.shape.core_radius for b in bodies])
        half = np.array([b.shape.half_length for b in bodies])
        bound = rho + half  # bounding-sphere radius about the core centre
        self._bound_sum = bound[pa] + bound[pb]
        self._broad_sq = (self._bound_sum + self.influence_distance) ** 2
        exact = np.array([b.shape.exact_core for b in bodies], dtype=bool)
        is_box = np.array([b.shape.kind == "box" for b in bodies], dtype=bool)
        ea, eb = exact[pa], exact[pb]
        if narrow_phase == "auto":
            # Closed form: sphere/capsule pairs, and sphere/capsule–box pairs (the box taking the place of a core).
            self._closed = (ea & eb) | (ea & is_box[pb]) | (is_box[pa] & eb)
        else:
            self._closed = np.zeros(P, dtype=bool)
        self._boxy = self._closed & ~(ea & eb)  # closed-form pairs with a real box
        self._any_box = bool(self._boxy.any())
        self._all_closed = bool(self._closed.all())
        self._none_closed = not bool(self._closed.any())
        self._flip = ~ea  # box closed form: the segment side is body b
        seg = np.where(ea, pa, pb)
        box = np.where(ea, pb, pa)
        hbox = np.zeros((nb, 3))  # every body as a box: half extents, and the radius around them
        rbox = np.zeros(nb)
        for i, b in enumerate(bodies):
            if b.shape.kind == "box":
                hbox[i] = 0.5 * np.asarray(b.shape.size)
            elif b.shape.exact_core:
                hbox[i, 2] = b.shape.half_length
                rbox[i] = b.shape.radius
        a2, e2 = half[pa] ** 2, half[pb] ** 2  # |u_a|², |u_b|²: half axes have a fixed length
        K = np.zeros((P, 14))
        K[:, _K_E] = e2
        K[:, _K_AE] = a2 * e2
        K[:, _K_INV_E] = 1.0 / np.maximum(e2, 1e-300)
        K[:, _K_INV_A] = 1.0 / np.maximum(a2, 1e-300)
        K[:, _K_RHO_SUM] = rho[pa] + rho[pb]
        K[:, _K_RHO_A] = rho[pa]
        K[:, _K_RHO_B] = rho[pb]
        K[:, _K_SEG_RHO] = rho[seg]
        K[:, _K_BOX_R] = rbox[box]
        K[:, _K_BOX_H] = hbox[box]
        K[:, _K_DRIFT_A] = rbox[pa]
        K[:, _K_DRIFT_B] = rbox[pb]
        self._K = K
        self._exact_pair = ea & eb  # sphere/capsule pairs: the second-order correction is exact for them
        self._any_exact = bool(self._exact_pair.any())
        self._swap = np.array([FCL_RANK[bodies[i].shape.kind] > FCL_RANK[bodies[j].shape.kind]
                               for i, j in zip(pa, pb)], dtype=bool)
        # Robot bodies' cores in their joint frames, homogeneous: columns (centre, 1) and (half axis, 0).
        self._core_local = np.zeros((n_robot, 4, 2))
        for i, b in enumerate(bodies[:n_robot]):
            self._core_local[i, :3, 0] = b.placement.translation
            self._core_local[i, 3, 0] = 1.0
            self._core_local[i, :3, 1] = b.placement.rotation[:, 2] * b.shape.half_length
        self._moving_joints = sorted({b.joint for b in bodies[:n_robot]} - {0})
        # Joint slot of each body: 0 = the world (universe and obstacles), k = moving joint k.
        slot_of = {0: 0, -1: 0}
        for k, j in enumerate(self._moving_joints):
            slot_of[j] = k + 1
        body_slot = np.array([slot_of[b.joint] for b in bodies], dtype=np.intp)
        self._body_slot = body_slot
        self._robot_slot = body_slot[:n_robot]
        self._I = np.stack([pa, pb, seg, box, body_slot[pa], body_slot[pb]], axis=1) if P else np.zeros((0, 6), np.intp)
        self._H = np.zeros((len(self._moving_joints) + 1, 4, 4))
        self._H[0] = np.eye(4)
        self._oMi_refs: list = []
        # Support masks: column i of ᴬJ moves joint j iff the joint of column i supports j.
        nv = model.nv
        self._masks = np.zeros((len(self._moving_joints) + 1, nv))
        for k, j in enumerate(self._moving_joints):
            for s in model.supports[j]:
                if s != 0:
                    jm = model.joints[s]
                    self._masks[k + 1, jm.idx_v: jm.idx_v + jm.nv] = 1.0
        self._JJ = np.empty((12, nv))
        self._CU = np.zeros((nb, 2, 3))  # world core of every body: centre, half axis
        self._Rt = np.tile(np.eye(3), (nb, 1, 1))  # world → shape rotation of every body (box closed form)
        self._Rt_local = np.array([np.array(b.placement.rotation).T for b in bodies[:n_robot]]).reshape(-1, 3, 3)
        self._Rt_stamp = -1
        # Obstacle motion, refreshed when an obstacle's version changes.
        n_obs = len(self.obstacles)
        self._obs_versions = [-1] * n_obs
        self._obs_pos = np.zeros((n_obs, 3))
        self._obs_vel = np.zeros((n_obs, 6))  # (ȯ, ω)
        self._obs_acc = np.zeros((n_obs, 6))  # (ö, ω̇)
        self._obs_moving = False
        self._obs_rotating = False
        # Contact fallback memory: pair indices and normals of the last evaluated step.
        self._prev_ids = np.zeros(0, dtype=np.intp)
        self._prev_n = _E3
        # python-fcl objects, created on first use; transforms refreshed once per step (per version) per body.
        self._fcl_objects: list = [None] * nb
        self._fcl_stamp = [-1] * nb
        self._fcl_result = None
        self._stamp = 0
        self._cache_key = None
        self._cache_kin = None
        self._cache: _Evaluation | None = None
        self._dsq = np.zeros(P)
        self.active_pairs = np.zeros(0, dtype=np.intp)
        self._empty_C = np.zeros((0, nv))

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
        n_robot = self._n_robot
        changed = False
        for k, o in enumerate(self.obstacles):
            if o.version != self._obs_versions[k]:
                self._obs_versions[k] = o.version
                pose = o.shape_pose
                self._CU[n_robot + k, 0] = pose.translation
                self._CU[n_robot + k, 1] = pose.rotation[:, 2] * o.shape.half_length
                self._Rt[n_robot + k] = np.array(pose.rotation).T
                self._obs_pos[k] = o.position
                self._obs_vel[k, :3] = o.linear_velocity
                self._obs_vel[k, 3:] = o.angular_velocity
                self._obs_acc[k, :3] = o.linear_acceleration
                self._obs_acc[k, 3:] = o.angular_acceleration
                changed = True
        if changed:
            self._obs_moving = bool(self._obs_vel.any() or self._obs_acc.any())
            self._obs_rotating = bool(self._obs_vel[:, 3:].any() or self._obs_acc[:, 3:].any())

    def _update_robot(self, kin: Kinematics) -> None:
        """Joint placements, ᴬJ and ᴬJ̇ from the step's kinematics; world cores of the robot bodies."""
        kin.jacobian_time_variation()  # shared: computed once per update for every term that needs it
        if kin.data is not self._data:
            # Live references to the joint placements (tolist() keeps references; reading ``.np``
            # from them is several times cheaper than indexing data.oMi every step).
            self._data = kin.data
            refs = kin.data.oMi.tolist()
            self._oMi_refs = [(k + 1, refs[j]) for k, j in enumerate(self._moving_joints)]
        H = self._H
        for k, M in self._oMi_refs:
            H[k] = M.np
        if self._n_robot:
            world = np.matmul(H.take(self._robot_slot, 0)[:, :3, :], self._core_local)  # (n_robot, 3, 2)
            self._CU[: self._n_robot] = world.transpose(0, 2, 1)

    def _fcl_object(self, body: int):
        obj = self._fcl_objects[body]
        if obj is None:
            import fcl

            obj = self._fcl_objects[body] = fcl.CollisionObject(self._bodies[body].shape.fcl_geometry(), fcl.Transform())
        b = self._bodies[body]
        stamp = self.obstacles[body - self._n_robot].version if b.joint < 0 else self._stamp
        if self._fcl_stamp[body] != stamp:
            self._fcl_stamp[body] = stamp
            if b.joint < 0:
                pose = self.obstacles[body - self._n_robot].shape_pose
                obj.setRotation(pose.rotation)
                obj.setTranslation(pose.translation)
            else:
                Hj = self._H[self._body_slot[body]]
                rot = Hj[:3, :3]
                obj.setRotation(rot.dot(b.placement.rotation))
                obj.setTranslation(rot.dot(b.placement.translation) + Hj[:3, 3])
        return obj

    def _normals(self, delta, norm, idx, flip=None):
        """Unit normals ``delta/norm``; rows with ``norm ≈ 0`` take the contact fallback (returned mask)."""
        if np.count_nonzero(norm > 1e-9) == norm.size:
            return delta / norm[:, None], None
        ok = norm > 1e-9
        fallback = ~ok
        n = np.zeros_like(delta)
        n[ok] = delta[ok] / norm[ok, None]
        for k in np.flatnonzero(fallback):
            n[k] = self._fallback_normal(int(idx[k]))
            if flip is not None and flip[k]:
                n[k] = -n[k]
        return n, fallback

    def _narrow_exact(self, idx: np.ndarray):
        """Closed form on the cores for sphere/capsule pairs ``idx`` (segment_closest_points, fused)."""
        I, K, CU = self._I.take(idx, 0), self._K.take(idx, 0), self._CU
        A, B = CU.take(I[:, _I_A], 0), CU.take(I[:, _I_B], 0)
        ca, ua, cb, ub = A[:, 0], A[:, 1], B[:, 0], B[:, 1]
        r = ca - cb
        b = (ua * ub).dot(_ONES3)
        c = (ua * r).dot(_ONES3)
        f = (ub * r).dot(_ONES3)
        # σ = clamp((b f − c e)/(a e − b²)), τ = clamp((b σ + f)/e), σ = clamp((b τ − c)/a)
        denom = K[:, _K_AE] - b * b
        np.maximum(denom, 1e-300, out=denom)
        sig = b * f
        sig -= c * K[:, _K_E]
        sig /= denom
        np.maximum(sig, -1.0, out=sig)
        np.minimum(sig, 1.0, out=sig)
        tau = b * sig
        tau += f
        tau *= K[:, _K_INV_E]
        np.maximum(tau, -1.0, out=tau)
        np.minimum(tau, 1.0, out=tau)
        sig = b * tau
        sig -= c
        sig *= K[:, _K_INV_A]
        np.maximum(sig, -1.0, out=sig)
        np.minimum(sig, 1.0, out=sig)
        core_a = ua * sig[:, None]
        core_a += ca
        core_b = ub * tau[:, None]
        core_b += cb
        delta = core_a - core_b
        norm = np.sqrt((delta * delta).dot(_ONES3))
        d = norm - K[:, _K_RHO_SUM]
        n, fallback = self._normals(delta, norm, idx)
        wa = K[:, _K_RHO_A, None] * n
        np.subtract(core_a, wa, out=wa)
        wb = K[:, _K_RHO_B, None] * n
        wb += core_b
        return d, n, wa, wb, fallback, None

    def _refresh_rotations(self) -> None:
        """World → shape rotations of the robot bodies (only the box closed form needs them)."""
        if self._Rt_stamp != self._stamp and self._n_robot:
            self._Rt_stamp = self._stamp
            Hrot_t = self._H.take(self._robot_slot, 0)[:, :3, :3].transpose(0, 2, 1)
            np.matmul(self._Rt_local, Hrot_t, out=self._Rt[: self._n_robot])

    def _narrow_box(self, idx: np.ndarray):
        """Closed form for pairs ``idx`` when some involve a box: the segment side against the box side
        (a sphere or capsule on the box side is a flat box around its core, with its radius added)."""
        self._refresh_rotations()
        I, K, CU = self._I.take(idx, 0), self._K.take(idx, 0), self._CU
        S = CU.take(I[:, _I_SEG], 0)
        box = I[:, _I_BOX]
        p, q = segment_box_closest_points(S[:, 0], S[:, 1], CU[:, 0].take(box, 0), self._Rt.take(box, 0),
                                          K[:, _K_BOX_H])
        delta = p - q  # from the box side to the segment side
        norm = np.sqrt((delta * delta).dot(_ONES3))
        d = norm - K[:, _K_SEG_RHO]
        d -= K[:, _K_BOX_R]
        flip = self._flip.take(idx)
        to_fcl = None
        if np.count_nonzero(norm > 1e-9) != norm.size:
            inside = (norm <= 1e-9) & self._boxy.take(idx)
            if np.count_nonzero(inside):
                to_fcl = inside  # a core inside a box: fcl gives the penetration depth
                norm = np.where(inside, 1.0, norm)
        n, fallback = self._normals(delta, norm, idx, flip)
        w_seg = K[:, _K_SEG_RHO, None] * n
        np.subtract(p, w_seg, out=w_seg)
        w_box = K[:, _K_BOX_R, None] * n
        w_box += q
        if np.count_nonzero(flip):
            f = flip[:, None]
            return d, np.where(f, -n, n), np.where(f, w_box, w_seg), np.where(f, w_seg, w_box), fallback, to_fcl
        return d, n, w_seg, w_box, fallback, to_fcl

    def _narrow_fcl(self, idx: np.ndarray):
        """python-fcl for pairs ``idx`` (sphere < capsule < box < cylinder order for fcl's dedicated solvers)."""
        import fcl

        if self._fcl_result is None:
            self._fcl_result = fcl.DistanceResult()
        res = self._fcl_result
        pa, pb, swap = self._pa, self._pb, self._swap
        n_rows = idx.size
        d = np.empty(n_rows)
        wa = np.empty((n_rows, 3))
        wb = np.empty((n_rows, 3))
        for r, p in enumerate(idx.tolist()):
            oa, ob = self._fcl_object(int(pa[p])), self._fcl_object(int(pb[p]))
            if swap[p]:
                d[r], wb[r], wa[r] = fcl_query(ob, oa, res)
            else:
                d[r], wa[r], wb[r] = fcl_query(oa, ob, res)
        diff = wa - wb
        sep = np.sqrt((diff * diff).dot(_ONES3))
        tol = self.contact_tolerance
        # Contact or penetration: fcl's witness points give no reliable direction there.
        sep_ok = np.where((d > tol) & (sep > tol), sep, 0.0)
        n, fallback = self._normals(diff, sep_ok, idx)
        return d, n, wa, wb, fallback, None

    def _fallback_normal(self, p: int) -> np.ndarray:
        """Contact direction (from b to a) of pair p: its normal of the last step, else between the closest
        points of the cores, else between the centres."""
        hit = np.flatnonzero(self._prev_ids == p)
        if hit.size:
            return self._prev_n[hit[0]].copy()
        i, j = self._pa[p], self._pb[p]
        CU = self._CU
        return fallback_normal(CU[i, 0], CU[i, 1], CU[j, 0], CU[j, 1])

    def _narrow(self, idx: np.ndarray):
        """(idx, d, n, w_a, w_b, fallback) for pairs ``idx``, reordered: closed-form pairs first, then fcl."""
        if self._all_closed:
            cf, fc = idx, None
        elif self._none_closed:
            cf, fc = None, idx
        else:
            m = self._closed.take(idx)
            cf, fc = idx[m], idx[~m]
        parts = []
        if cf is not None and cf.size:
            if self._any_box and np.count_nonzero(self._boxy.take(cf)):
                *res, to_fcl = self._narrow_box(cf)
                if to_fcl is not None:
                    keep = ~to_fcl
                    res = [x if x is None else x[keep] for x in res]
                    fc = cf[to_fcl] if fc is None else np.concatenate((fc, cf[to_fcl]))
                    cf = cf[keep]
            else:
                *res, _ = self._narrow_exact(cf)
            parts.append((cf, res))
        if fc is not None and fc.size:
            parts.append((fc, self._narrow_fcl(fc)[:5]))
        if not parts:
            return idx[:0], _E0, _E3, _E3, _E3, _B0
        if len(parts) == 1:
            ids, (d, n, wa, wb, fb) = parts[0]
            if fb is None:
                fb = np.zeros(ids.size, dtype=bool)
            return ids, d, n, wa, wb, fb
        ids = np.concatenate([x[0] for x in parts])
        d, n, wa, wb = (np.concatenate([x[1][k] for x in parts]) for k in range(4))
        fb = np.concatenate([np.zeros(x[0].size, dtype=bool) if x[1][4] is None else x[1][4] for x in parts])
        return ids, d, n, wa, wb, fb

    def _evaluate(self, kin: Kinematics) -> _Evaluation:
        # Keyed on the state itself: an update at the same (q, v) (an env measuring the robot for its
        # observation, then again for the next control step) reuses the evaluation. The cache holds
        # the Kinematics object (not its id, which Python may reuse); obstacle versions only grow.
        key = (kin.q.tobytes(), kin.v.tobytes(), sum([o.version for o in self.obstacles]))
        if kin is self._cache_kin and key == self._cache_key:
            return self._cache
        self._cache_kin = kin
        self._sync_obstacles()
        v = kin.v
        self._update_robot(kin)
        self._stamp += 1
        C = self._CU[:, 0]
        dc = C.take(self._pa, 0)
        dc -= C.take(self._pb, 0)
        dsq = (dc * dc).dot(_ONES3)
        self._dsq = dsq
        cand = (dsq < self._broad_sq).nonzero()[0]
        if cand.size == 0:
            return self._store(key, _Evaluation(cand, _E0, _E0, _E3, _E3, _E3, self._empty_C, _E0, _B0, cand))
        ids, d, n, wa, wb, fb = self._narrow(cand)
        self._prev_ids, self._prev_n = ids, n  # contact fallback memory for the next step
        narrow_idx = ids
        keep = d < self.influence_distance
        if np.count_nonzero(keep) != keep.size:
            ids, d, n, wa, wb, fb = ids[keep], d[keep], n[keep], wa[keep], wb[keep], fb[keep]
        M = ids.size
        if M == 0:
            return self._store(key, _Evaluation(ids, d, d, n, wa, wb, self._empty_C, d, fb, narrow_idx))
        rows, lower, ddot = self._rows(ids, d, n, wa, wb, v)
        return self._store(key, _Evaluation(ids, d, ddot, n, wa, wb, rows, lower, fb, narrow_idx))

    def _rows(self, ids, d, n, wa, wb, v):
        """Rows nᵀ(J_{w_a} − J_{w_b}), their lower bounds and ḋ for the pairs ``ids`` (see the module docstring).

        Per pair side (joint slot k, spatial twist (v_s, ω) = ᴬJ_k v, drift A = ᴬJ̇_k v, drift point p):
        ``s = [n; p × n]`` gives the row ``sᵀ ᴬJ_k`` and ``nᵀ a_p = sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)``.
        """
        M = ids.size
        M2 = 2 * M
        data = self._data
        J = data.J
        JJ = self._JJ
        np.multiply(J, v, out=JJ[:6])
        np.multiply(data.dJ, v, out=JJ[6:])
        I = self._I.take(ids, 0)
        K = self._K.take(ids, 0)
        masks = self._masks.take(I[:, _I_SLOT_A:].T.ravel(), 0)  # (2M, nv), a sides then b sides
        TA = masks.dot(JJ.T)  # (2M, 12): spatial twist (v_s, ω) and drift A = ᴬJ̇ v of each side's joint
        second = self.second_order and self._any_exact
        # R[i] (2M, 3), i = n, p, ω (, u, u̇, Δ̇, p − c): one batched Gram product gives every dot product.
        R = np.empty((7 if second else 3, M2, 3))
        R[0, :M] = n
        R[0, M:] = n
        # Drift points: the core points p_a = w_a + ρ_a n, p_b = w_b − ρ_b n of swept-sphere shapes (the
        # witness points themselves for boxes and cylinders). A surface point's own centripetal
        # acceleration along n (ρ|ω × n|²) is no change of d: a capsule spinning about its axis keeps
        # its distance, its surface points do not.
        P = R[1]
        np.multiply(n, K[:, _K_DRIFT_A, None], out=P[:M])
        P[:M] += wa
        np.multiply(n, K[:, _K_DRIFT_B, None], out=P[M:])
        np.subtract(wb, P[M:], out=P[M:])
        R[2] = TA[:, 3:6]
        omega = R[2]
        # [n]× (p, ω) = (n × p, n × ω).
        X = np.matmul(R[0].dot(_SKEW_T).reshape(-1, 3, 3), R[1:3].transpose(1, 2, 0))
        S = np.empty((M2, 6))
        S[:, :3] = R[0]
        np.negative(X[:, :, 0], out=S[:, 3:])  # s = [n; p × n]
        SJ = S.dot(J)
        SJ *= masks
        rows = SJ[:M] - SJ[M:]  # nᵀ (J_{w_a} − J_{w_b}), (M, nv)
        ddot = rows.dot(v)
        moving = self._obs_moving and bool(np.count_nonzero(obst := self._is_obstacle_pair.take(ids)))
        if second:
            CU = self._CU.take(I[:, :2].T.ravel(), 0)  # each side's core (centre, half axis)
            R[3] = CU[:, 1]
            # [ω]× (p, u) = (ω × p, ω × u)
            Z = np.matmul(omega.dot(_SKEW_T).reshape(-1, 3, 3), R[1:4:2].transpose(1, 2, 0))
            pdot = Z[:, :, 0] + TA[:, :3]  # ṗ = v_s + ω × p
            R[4] = Z[:, :, 1]  # u̇ = ω × u
            if moving:
                k = self._obs_of_pair.take(ids[obst])
                vel6 = self._obs_vel.take(k, 0)
                rows_b = np.flatnonzero(obst) + M
                pdot[rows_b] = vel6[:, :3] + _cross(vel6[:, 3:], P[rows_b] - self._obs_pos.take(k, 0))
                R[4, rows_b] = _cross(vel6[:, 3:], R[3, rows_b])
            np.subtract(pdot[:M], pdot[M:], out=R[5, :M])  # Δ̇
            R[5, M:] = R[5, :M]
            np.subtract(P, CU[:, 0], out=R[6])
        G = np.matmul(R.transpose(1, 0, 2), R.transpose(1, 2, 0))  # G[:, i, j] = r_i · r_j
        # nᵀ a_p = sᵀ A + v_sᵀ (n × ω) + (ω·n)(ω·p) − |ω|² (n·p)
        side = (S * TA[:, 6:]).dot(_ONES6)
        side += (TA[:, :3] * X[:, :, 1]).dot(_ONES3)
        side += G[:, 2, 0] * G[:, 2, 1]
        side -= G[:, 2, 2] * G[:, 0, 1]
        drift = side[:M] - side[M:]
        if moving:
            k = self._obs_of_pair.take(ids[obst])
            vel6, acc6 = self._obs_vel.take(k, 0), self._obs_acc.take(k, 0)
            vel, acc = vel6[:, :3], acc6[:, :3]
            if self._obs_rotating:
                rel = P[M:][obst] - self._obs_pos.take(k, 0)  # the obstacle's drift point
                w_o = vel6[:, 3:]
                vel = vel + _cross(w_o, rel)
                acc = acc + _cross(acc6[:, 3:], rel) + _cross(w_o, _cross(w_o, rel))
            nb = n[obst]
            ddot[obst] -= (nb * vel).dot(_ONES3)
            drift[obst] -= (nb * acc).dot(_ONES3)
        if second:
            drift += self._curvature(ids, d, K, R, G, M)
        lower = d - self.safety_distance
        lower *= -self.kp
        lower -= drift
        lower -= self.kd * ddot
        return rows, lower, ddot

    def _curvature(self, ids, d, K, R, G, M):
        """Second-order part of d̈ that ``nᵀ(a_{p_a} − a_{p_b})`` misses, exact for sphere/capsule pairs (0 for others).

        With the core distance δ = d + ρ_a + ρ_b between the cores' closest points p_a(σ), p_b(τ),
        their relative velocity Δ̇ (as material points), ``ṅ = Δ̇⊥/δ`` and the segments' half axes
        u_a, u_b (``u̇ = ω × u``), the envelope theorem on δ(t) = min_{σ,τ} |p_a(σ) − p_b(τ)| gives::

            δ̈ = nᵀ(p̈_a − p̈_b) + |Δ̇⊥|²/δ − gᵀ H⁻¹ g          (over the unclamped parameters)
            g = [ṅ·u_a + n·u̇_a;  −(ṅ·u_b + n·u̇_b)],   H = [[|u_a⊥|², −u_a⊥·u_b⊥], [·, |u_b⊥|²]]/δ

        The middle term is the normal's rotation (≥ 0), the last the witness points' sliding (≤ 0).
        ``R[i]`` holds n, p, ω, u, u̇, Δ̇, p − c per side (a sides, then b sides), ``G`` their dot products.
        """
        nu, ndd, uu = G[:, 0, 3], G[:, 0, 5], G[:, 3, 3]
        inv_delta = d + K[:, _K_RHO_SUM]
        np.maximum(inv_delta, 1e-9, out=inv_delta)
        np.divide(1.0, inv_delta, out=inv_delta)
        inv2 = np.concatenate((inv_delta, inv_delta))
        ndd_a = ndd[:M]
        tangential = G[:M, 5, 5] - ndd_a * ndd_a
        tangential *= inv_delta  # |Δ̇⊥|²/δ
        g = G[:, 3, 5] - ndd * nu
        g *= inv2
        g += G[:, 0, 4]  # ṅ·u + n·u̇ per side
        h = uu - nu * nu
        h *= inv2  # |u⊥|²/δ per side
        # A parameter is free (its closest point inside the segment) unless clamped at an end.
        free = np.abs(G[:, 3, 6]) < uu * (1.0 - 1e-9)
        free &= h > 1e-12
        g *= free
        h[~free] = 1.0
        g1, g2 = g[:M], g[M:]  # (the sign of g2 cancels in the quadratic form below with h12's sign)
        h11, h22 = h[:M], h[M:]
        uab = (R[3, :M] * R[3, M:]).dot(_ONES3)
        h12 = uab - nu[:M] * nu[M:]  # −H₁₂ δ: with g2 → −g2 the form keeps h12's sign this way
        h12 *= inv_delta
        h12 *= free[:M] & free[M:]
        # gᵀH⁻¹g for the 2×2 (regularized: near-parallel free segments have no unique closest points).
        det = h11 * h22 - h12 * h12 + 1e-9 * h11 * h22
        corr = h22 * g1 * g1 - 2.0 * h12 * g1 * g2 + h11 * g2 * g2
        corr /= det
        tangential -= corr
        if not self._exact_pair.all():
            tangential *= self._exact_pair.take(ids)
        return tangential

    def _store(self, key, ev: "_Evaluation") -> "_Evaluation":
        self._cache_key, self._cache = key, ev
        self.active_pairs = ev.idx
        return ev

    # ------------------------------------------------------------- interface
    def compute(self, kin: Kinematics) -> LinearInequality:
        """One row ``nᵀ(J_{w_a} − J_{w_b}) q̈ ≥ −nᵀ(a_{w_a} − a_{w_b} − a_obst) − k_d ḋ − k_p (d − d_s)`` per pair with ``d < d_influence``.

        Rows follow :attr:`active_pairs`; ``upper`` is +inf. No pair in range gives zero rows.
        """
        ev = self._evaluate(kin)
        M = ev.idx.size
        if M == 0:
            return LinearInequality(self._empty_C, _E0, _E0)
        return LinearInequality(ev.C, ev.lower, np.full(M, np.inf))

    def rates(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(active_pairs, d, ḋ)`` of the rows at the current state (m, m/s)."""
        ev = self._evaluate(kin)
        return ev.idx, ev.d, ev.ddot

    def distance(self, kin: Kinematics) -> float:
        """Smallest distance (m) over all pairs at the current state (negative in penetration; inf without pairs).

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
        _, d, *_ = self._narrow(np.flatnonzero(lb <= centre.min()))
        return float(d.min())

    def distances(self, kin: Kinematics) -> np.ndarray:
        """Exact distance (m) of every pair at the current state, in pair order (runs every pair's narrow phase)."""
        self._evaluate(kin)
        out = np.zeros(self.n_pairs)
        if self.n_pairs:
            ids, d, *_ = self._narrow(np.arange(self.n_pairs))
            out[ids] = d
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
        idx = np.arange(P) if all_pairs else ev.narrow_idx
        if idx.size:
            ids, d_, n_, wa_, wb_, fb_ = self._narrow(idx)
            d[ids], n[ids], wa[ids], wb[ids], fb[ids] = d_, n_, wa_, wb_, fb_
        active = np.zeros(P, dtype=bool)
        active[ev.idx] = True
        lb = np.sqrt(self._dsq) - self._bound_sum
        return [PairReport(a, b, k, float(d[i]), float(lb[i]), wa[i], wb[i], n[i], bool(active[i]), bool(fb[i]))
                for i, ((a, b), k) in enumerate(zip(self._pair_names, self._kinds))]

    def __repr__(self) -> str:
        n_self = sum(k == "self" for k in self._kinds)
        return (f"CollisionDistance(name={self.name!r}, obstacles={len(self.obstacles)}, pairs={self.n_pairs} "
                f"({n_self} self), d_s={self.safety_distance}, d_influence={self.influence_distance})")
