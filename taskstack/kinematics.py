"""The one kinematics update of a control step, shared by every task term.

:meth:`Kinematics.update` runs forward kinematics with the measured (q, v) and
zero joint acceleration, and the joint Jacobians, once per control step. Task
terms then ask for the frames they need with :meth:`Kinematics.frame` (body,
``pin.LOCAL`` quantities) or :meth:`Kinematics.spatial_frame`
(``pin.WORLD``); each frame is evaluated at most once per update and cached,
so two tasks on the same frame share the work.

Because FK runs with q̈ = 0, every acceleration read here is the drift
``J̇ v`` of its representation (docs/design.md#design-conventions, eq. 2.20).
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ._validation import as_vector

_LOCAL = pin.ReferenceFrame.LOCAL
_WORLD = pin.ReferenceFrame.WORLD


class FrameState(NamedTuple):
    """Kinematics of one frame F at the current (q, v), in F's body representation (``pin.LOCAL``).

    Attributes:
        position: ``o_F``, origin of F in world frame A (m), shape (3,).
        rotation: ``R_F`` = ᴬR_F, orientation of F in A, shape (3, 3).
        jacobian: Body Jacobian ``[J^F_lin; J^F_ang]`` (``pin.LOCAL``), shape (6, nv),
            mapping v to F's body twist ``ᴮv_{A,F}`` (eq. 2.7).
        velocity: Body twist ``[v_lin; ω]`` (m/s, rad/s), expressed in F, shape (6,).
        drift: Body acceleration ``[a_lin; α]`` at q̈ = 0 (m/s², rad/s²), the time
            derivative of the body twist (eq. 2.20), expressed in F, shape (6,).
        classical_drift: ``[a_lin + ω × v_lin; α]`` at q̈ = 0: the origin's
            classical acceleration ``R_Fᵀ ö_F`` and α, expressed in F, shape (6,).

    In A: ``ȯ_F = R_F v_lin``, ``ω = R_F ω_F``, and the origin's classical
    acceleration is ``R_F (a_lin + ω × v_lin)``.
    """

    position: np.ndarray
    rotation: np.ndarray
    jacobian: np.ndarray
    velocity: np.ndarray
    drift: np.ndarray
    classical_drift: np.ndarray


class SpatialFrameState(NamedTuple):
    """Kinematics of a frame B in the right-trivialized ("spatial", ``pin.WORLD``) representation.

    Attributes:
        placement: ᴬH_B as ``pin.SE3``.
        jacobian: ᴬJ_{A,B}, shape (6, nv), so that ``v_B = ᴬJ v`` (eq. 2.12).
        velocity: spatial twist ``v_B = [ȯ_B − ω × o_B; ω]`` (m/s, rad/s), shape (6,).
        drift: ``ᴬJ̇ v``, the spatial acceleration at q̈ = 0 (m/s², rad/s²), shape (6,).
    """

    placement: pin.SE3
    jacobian: np.ndarray
    velocity: np.ndarray
    drift: np.ndarray


class CenterOfMassState(NamedTuple):
    """Centre of mass c of the model's moving bodies at the current (q, v), in the world frame A.

    Pinocchio's convention (``pin.computeTotalMass``): every body a joint carries, with the
    bodies of locked joints welded to their parent; the fixed base link (``model.inertias[0]``)
    is not included. On a fixed-base arm this is the arm's CoM, not a whole robot's.

    Attributes:
        position: ``c`` (m), shape (3,).
        jacobian: ``J_c = ∂c/∂q`` (m/rad), shape (3, nv), so that ``ċ = J_c v``.
        velocity: ``ċ = J_c v`` (m/s), shape (3,).
        drift: ``J̇_c v``, the CoM acceleration at q̈ = 0 (m/s²), shape (3,): ``c̈ = J_c q̈ + J̇_c v``.
    """

    position: np.ndarray
    jacobian: np.ndarray
    velocity: np.ndarray
    drift: np.ndarray


class Kinematics:
    """Per-step kinematics buffer of one Pinocchio model.

    Args:
        model: The (reduced) model whose joints are controlled.

    Attributes:
        q: Configuration of the last update, shape (nq,).
        v: Joint velocity of the last update, shape (nv,) (rad/s).
        update_count: Number of updates so far (tests use it to check that
            a control step runs kinematics exactly once).
    """

    def __init__(self, model: pin.Model):
        self.model = model
        self.data = model.createData()
        self.q = pin.neutral(model)
        self.v = np.zeros(model.nv)
        self._zero_a = np.zeros(model.nv)
        self._frames: dict[int, FrameState] = {}
        self._spatial: dict[int, SpatialFrameState] = {}
        self._com: CenterOfMassState | None = None
        self.update_count = 0
        self._valid = False
        self._dJ_valid = False
        self._placements: tuple[pin.Data, np.ndarray, list] | None = None
        self._views_data: pin.Data | None = None
        self._frame_views: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def update(self, q, v) -> None:
        """Forward kinematics at (q, v) with q̈ = 0 and the joint Jacobians; invalidates the frame cache.

        Args:
            q: Configuration, shape (nq,) (rad or m).
            v: Joint velocity, shape (nv,) (rad/s or m/s).

        Raises:
            InvalidParameterError: wrong shape or non-finite entries.
        """
        q = as_vector("q", q, self.model.nq)
        v = as_vector("v", v, self.model.nv)
        self.q, self.v = q, v
        pin.forwardKinematics(self.model, self.data, q, v, self._zero_a)
        pin.computeJointJacobians(self.model, self.data)
        self._frames.clear()
        self._spatial.clear()
        self._com = None
        self._dJ_valid = False
        self.update_count += 1
        self._valid = True

    def _check(self) -> None:
        if not self._valid:
            raise RuntimeError("Kinematics.update(q, v) must be called before reading frames")

    def jacobian_time_variation(self) -> np.ndarray:
        """``ᴬJ̇`` of every joint (``data.dJ``, shape (6, nv)), computed at most once per update.

        Runs ``pin.computeJointJacobiansTimeVariation`` on this buffer's data; it
        recomputes the placements and ``data.J`` to the same values and leaves the
        drift accelerations untouched, so frames read before or after agree.
        """
        if not self._dJ_valid:
            self._check()
            pin.computeJointJacobiansTimeVariation(self.model, self.data, self.q, self.v)
            self._dJ_valid = True
        return self.data.dJ

    def joint_placements(self) -> np.ndarray:
        """World placements ``ᴬM_j = [R_j | o_j]`` of every joint j (``data.oMi``, joint 0 the universe) at the last
        update, as one read-only array of shape (njoints, 3, 4): rotation (3, 3) then origin (m), world frame.

        Pinocchio keeps ``data.oMi`` as one contiguous vector of fixed-size placements, and eigenpy hands out
        their rotations and translations as views of that memory: the array is a strided view of it (no copy,
        no per-joint call), built once per ``data`` and checked against ``SE3.np`` of every joint when it is
        built. Where that check fails (another layout), the placements are copied joint by joint instead.
        Read it after :meth:`update`; the content follows the next update.
        """
        self._check()
        cached = self._placements
        if cached is None or cached[0] is not self.data:
            cached = self._placements = (self.data, *_placements_of(self.data))
        view, refs = cached[1], cached[2]
        if refs:  # the copying fallback
            for j, M in enumerate(refs):
                view[j] = M.np[:3]
        return view

    def center_of_mass(self) -> CenterOfMassState:
        """Position, Jacobian, velocity and drift of the centre of mass (computed once per update).

        From this update's forward kinematics and joint Jacobians, without another pass over the
        configuration: ``pin.centerOfMass`` at the acceleration level (q̈ = 0, so ``data.acom``
        is the drift) and ``pin.jacobianCenterOfMass`` on ``data.J``.
        """
        state = self._com
        if state is None:
            self._check()
            model, data = self.model, self.data
            pin.centerOfMass(model, data, pin.KinematicLevel.ACCELERATION, False)
            jacobian = pin.jacobianCenterOfMass(model, data, False).copy()
            state = self._com = CenterOfMassState(data.com[0].copy(), jacobian, data.vcom[0].copy(),
                                                  data.acom[0].copy())
        return state

    def frame(self, frame_id: int) -> FrameState:
        """Body (``pin.LOCAL``) kinematics of frame ``frame_id`` (computed once per update)."""
        state = self._frames.get(frame_id)
        if state is None:
            self._check()
            model, data = self.model, self.data
            pin.updateFramePlacement(model, data, frame_id)
            rotation, translation = self._placement_views(frame_id)
            state = FrameState(
                position=translation.copy(),
                rotation=rotation.copy(),
                jacobian=pin.getFrameJacobian(model, data, frame_id, _LOCAL),
                velocity=pin.getFrameVelocity(model, data, frame_id, _LOCAL).vector,
                drift=pin.getFrameAcceleration(model, data, frame_id, _LOCAL).vector,
                classical_drift=pin.getFrameClassicalAcceleration(model, data, frame_id, _LOCAL).vector,
            )
            self._frames[frame_id] = state
        return state

    def _placement_views(self, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Views of ``data.oMf[frame_id]``'s rotation and translation (eigenpy hands them out as views of the
        placement's memory, which ``updateFramePlacement`` rewrites in place): made once per frame and ``data``,
        they spare the copy of an SE3 and the conversion of its parts at every update."""
        if self._views_data is not self.data:
            self._views_data, self._frame_views = self.data, {}
        views = self._frame_views.get(frame_id)
        if views is None:
            M = self.data.oMf[frame_id]  # a reference into data.oMf, not a copy
            views = self._frame_views[frame_id] = (M.rotation, M.translation)
        return views

    def spatial_frame(self, frame_id: int) -> SpatialFrameState:
        """Spatial (``pin.WORLD``) kinematics of frame ``frame_id`` (computed once per update)."""
        state = self._spatial.get(frame_id)
        if state is None:
            self._check()
            model, data = self.model, self.data
            placement = pin.updateFramePlacement(model, data, frame_id)
            state = SpatialFrameState(
                placement=pin.SE3(placement),
                jacobian=pin.getFrameJacobian(model, data, frame_id, _WORLD),
                velocity=pin.getFrameVelocity(model, data, frame_id, _WORLD).vector,
                drift=pin.getFrameAcceleration(model, data, frame_id, _WORLD).vector,
            )
            self._spatial[frame_id] = state
        return state


def _placements_of(data: pin.Data, zero_copy: bool = True) -> tuple[np.ndarray, list]:
    """``(view, refs)`` for :meth:`Kinematics.joint_placements`: a read-only (njoints, 3, 4) view of ``data.oMi``'s
    memory and no refs, or, if the placements are not laid out as the view assumes (column-major rotations
    followed by their translations, one fixed stride apart) or ``zero_copy`` is False, an owned buffer and the
    placements to copy from."""
    refs = data.oMi.tolist()  # references to the placements (not copies)
    nj = len(refs)
    rot = [M.rotation for M in refs]
    trans = [M.translation for M in refs]
    base = rot[0].__array_interface__["data"][0]
    stride = rot[1].__array_interface__["data"][0] - base if nj > 1 else 96
    expected = np.stack([M.np[:3] for M in refs])
    laid_out = stride > 0 and stride % 8 == 0 and all(
        r.strides == (8, 24) and r.flags.f_contiguous and not r.flags.owndata and t.strides == (8,)
        and r.__array_interface__["data"][0] == base + j * stride
        and t.__array_interface__["data"][0] == base + j * stride + 72
        for j, (r, t) in enumerate(zip(rot, trans)))
    if zero_copy and laid_out:
        buffer = (ctypes.c_double * ((nj - 1) * stride // 8 + 12)).from_address(base)
        buffer.owner = data  # type: ignore[attr-defined]  # the view (through its base) keeps the memory owner alive
        view = np.ndarray((nj, 3, 4), dtype=np.float64, buffer=memoryview(buffer), strides=(stride, 8, 24))
        view.flags.writeable = False
        if np.array_equal(view, expected):
            return view, []
    return expected, refs
