"""Primitive collision shapes and their fit to a robot's URDF collision geometry (docs/design.md#design-collision).

Distances are computed on primitive shapes, never on meshes at every step:

* ``sphere``   — ``radius`` (m);
* ``capsule``  — ``radius`` and ``length`` (m): the points within ``radius`` of
  a segment of ``length`` along the shape's local z axis, centred at its origin
  (python-fcl's convention: ``length`` excludes the two caps);
* ``box``      — ``size`` = full side lengths (x, y, z) (m), centred;
* ``cylinder`` — ``radius`` and ``length`` along local z (m), centred.

Every shape has a *core*: a segment (centre ``c``, half axis ``u``) and a core
radius ``ρ`` such that the shape is the set of points within ``ρ`` of the core
(spheres and capsules: exactly; boxes and cylinders: the shape lies *inside*
that set). The collision term uses the cores for its broad phase and its
exact closed-form narrow phase (:mod:`taskstack.collision._kernels`): spheres,
capsules and cylinders take part as their cores (a cylinder as its enclosing
capsule, a conservative distance), boxes as themselves.

Fitting (:func:`robot_collision_model`): the URDF's collision elements are
read with ``pin.buildGeomFromUrdf`` (meshes resolve through the robot's
``package_dirs``). A link with a single sphere, box, cylinder or capsule keeps
it as is; a link with a mesh (or several elements) gets the smallest capsule
found along one of the principal axes (PCA) of its vertices that encloses
every vertex (and every primitive element). Fits are cached per URDF in memory
and can be overridden per link.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .._validation import as_array, is_rotation
from ..exceptions import AssetNotFoundError, InvalidParameterError, UnknownFrameError

SHAPE_KINDS = ("sphere", "capsule", "box", "cylinder")
#: Shapes whose core representation is exact (distance in closed form).
SWEPT_SPHERE_KINDS = ("sphere", "capsule")


def _positive(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x) or x <= 0.0:
        raise InvalidParameterError(f"{name} must be finite and > 0 (m), got {value!r}")
    return x


def as_placement(name: str, value) -> pin.SE3:
    """A ``pin.SE3`` from an SE3, a 4×4 homogeneous matrix, a ``(position, rotation)`` pair or a position.

    Raises:
        InvalidParameterError: non-finite entries, bad shapes, or a rotation that is not orthonormal with det +1.
    """
    if value is None:
        return pin.SE3.Identity()
    if isinstance(value, pin.SE3):
        rot, pos = np.array(value.rotation), np.array(value.translation)
    elif isinstance(value, (tuple, list)) and len(value) == 2 and np.ndim(value[0]) == 1 and np.ndim(value[1]) == 2:
        pos, rot = value
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidParameterError(
                f"{name} must be a pin.SE3, a 4x4 matrix, a (position, rotation) pair or a position, got {value!r}"
            ) from exc
        if arr.shape == (4, 4):
            pos, rot = arr[:3, 3], arr[:3, :3]
        elif arr.shape == (3,):
            pos, rot = arr, np.eye(3)
        else:
            raise InvalidParameterError(
                f"{name} must be a pin.SE3, a 4x4 matrix, a (position, rotation) pair or a position (3,), "
                f"got shape {arr.shape}"
            )
    pos = as_array(f"{name} position", pos, (3,))
    rot = as_array(f"{name} rotation", rot, (3, 3))
    if not is_rotation(rot):
        raise InvalidParameterError(f"{name} rotation must be orthonormal with det +1, got {rot.tolist()}")
    return pin.SE3(rot, pos)


@dataclass(frozen=True, eq=True)
class Shape:
    """A primitive shape placed in a parent frame (a robot link, or an obstacle's own frame).

    Args:
        kind: ``"sphere"``, ``"capsule"``, ``"box"`` or ``"cylinder"``.
        radius: Sphere, capsule and cylinder radius (m).
        length: Capsule segment length (caps excluded) or cylinder length, along local z (m);
            0 is allowed for a capsule (it is then a sphere).
        size: Box side lengths (x, y, z) (m).
        placement: Pose of the shape in its parent frame (``pin.SE3``; default identity).
        source: Where the shape came from (``"urdf box"``, ``"capsule fit of mesh link1.stl"``, ``"override"``).

    Use the constructors :meth:`sphere`, :meth:`capsule`, :meth:`box`, :meth:`cylinder`.

    Raises:
        InvalidParameterError: an unknown kind, or a missing, non-finite or non-positive dimension.
    """

    kind: str
    radius: float = 0.0
    length: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    placement: pin.SE3 = field(default_factory=pin.SE3.Identity)
    source: str = field(default="", compare=False)

    def __post_init__(self):
        if self.kind not in SHAPE_KINDS:
            raise InvalidParameterError(f"unknown shape kind {self.kind!r}; valid kinds: {', '.join(SHAPE_KINDS)}")
        if self.kind in ("sphere", "capsule", "cylinder"):
            object.__setattr__(self, "radius", _positive(f"{self.kind} radius", self.radius))
        if self.kind == "capsule":
            try:
                length = float(self.length)
            except (TypeError, ValueError) as exc:
                raise InvalidParameterError(f"capsule length must be a real number, got {self.length!r}") from exc
            if not math.isfinite(length) or length < 0.0:
                raise InvalidParameterError(f"capsule length must be finite and >= 0 (m), got {self.length!r}")
            object.__setattr__(self, "length", length)
        if self.kind == "cylinder":
            object.__setattr__(self, "length", _positive("cylinder length", self.length))
        if self.kind == "box":
            try:
                size = tuple(np.asarray(self.size, dtype=float).reshape(3))
            except (TypeError, ValueError) as exc:
                raise InvalidParameterError(f"box size must be 3 side lengths (m), got {self.size!r}") from exc
            object.__setattr__(self, "size", tuple(_positive(f"box size[{i}]", s) for i, s in enumerate(size)))
        object.__setattr__(self, "placement", as_placement(f"{self.kind} placement", self.placement))

    # ------------------------------------------------------------ constructors
    @classmethod
    def sphere(cls, radius: float, placement=None, source: str = "") -> "Shape":
        """A sphere of ``radius`` (m) centred at ``placement``'s origin."""
        return cls("sphere", radius=radius, placement=placement, source=source)

    @classmethod
    def capsule(cls, radius: float, length: float, placement=None, source: str = "") -> "Shape":
        """A capsule: radius (m), segment length (m) along ``placement``'s z axis, centred."""
        return cls("capsule", radius=radius, length=length, placement=placement, source=source)

    @classmethod
    def box(cls, size, placement=None, source: str = "") -> "Shape":
        """A box of full side lengths ``size`` (m), centred at ``placement``."""
        return cls("box", size=tuple(np.asarray(size, dtype=float).reshape(-1)) if np.ndim(size) else size,
                   placement=placement, source=source)

    @classmethod
    def cylinder(cls, radius: float, length: float, placement=None, source: str = "") -> "Shape":
        """A cylinder of ``radius`` and ``length`` (m) along ``placement``'s z axis, centred."""
        return cls("cylinder", radius=radius, length=length, placement=placement, source=source)

    # ------------------------------------------------------------------ cores
    @property
    def exact_core(self) -> bool:
        """True for spheres and capsules: the shape *is* the set of points within ``core_radius`` of the core."""
        return self.kind in SWEPT_SPHERE_KINDS

    @property
    def half_length(self) -> float:
        """Half length of the core segment along local z (m): capsules and cylinders, else 0."""
        return 0.5 * self.length if self.kind in ("capsule", "cylinder") else 0.0

    @property
    def core_radius(self) -> float:
        """ρ (m): the shape lies within ρ of its core (exactly equal for spheres and capsules)."""
        if self.kind == "box":
            return 0.5 * float(np.linalg.norm(self.size))
        return self.radius

    @property
    def bounding_radius(self) -> float:
        """Radius (m) of a sphere about the shape's centre that contains it."""
        return self.half_length + self.core_radius

    def core_in(self, parent: pin.SE3 = None) -> tuple[np.ndarray, np.ndarray]:
        """Core centre and half axis ``(c, u)`` in the frame in which ``parent`` places the shape's parent (m)."""
        pose = self.placement if parent is None else parent * self.placement
        return np.array(pose.translation), np.array(pose.rotation[:, 2]) * self.half_length

    def moved(self, placement) -> "Shape":
        """The same shape at another placement in its parent frame."""
        return Shape(self.kind, self.radius, self.length, self.size, as_placement("placement", placement), self.source)

    # ------------------------------------------------------------------- fcl
    def fcl_geometry(self):
        """A new python-fcl geometry of this shape (placement not included)."""
        import fcl

        if self.kind == "sphere":
            return fcl.Sphere(self.radius)
        if self.kind == "capsule":
            return fcl.Capsule(self.radius, self.length)
        if self.kind == "box":
            return fcl.Box(*self.size)
        return fcl.Cylinder(self.radius, self.length)

    def volume(self) -> float:
        """Volume (m³)."""
        if self.kind == "sphere":
            return 4.0 / 3.0 * math.pi * self.radius ** 3
        if self.kind == "capsule":
            return math.pi * self.radius ** 2 * self.length + 4.0 / 3.0 * math.pi * self.radius ** 3
        if self.kind == "box":
            return float(np.prod(self.size))
        return math.pi * self.radius ** 2 * self.length

    def contains(self, points, tol: float = 1e-9) -> np.ndarray:
        """Whether each point (N, 3), given in the parent frame, lies inside the shape (within ``tol`` m)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        local = (pts - np.array(self.placement.translation)).dot(np.array(self.placement.rotation))
        if self.kind == "box":
            return np.all(np.abs(local) <= 0.5 * np.asarray(self.size) + tol, axis=1)
        if self.kind == "cylinder":
            return (np.hypot(local[:, 0], local[:, 1]) <= self.radius + tol) & (np.abs(local[:, 2]) <= self.half_length + tol)
        z = np.clip(local[:, 2], -self.half_length, self.half_length)
        return np.linalg.norm(local - np.outer(z, [0.0, 0.0, 1.0]), axis=1) <= self.radius + tol

    def describe(self) -> str:
        """One line: kind and dimensions in mm."""
        if self.kind == "sphere":
            dims = f"r={1e3 * self.radius:.1f} mm"
        elif self.kind in ("capsule", "cylinder"):
            dims = f"r={1e3 * self.radius:.1f} mm, length={1e3 * self.length:.1f} mm"
        else:
            dims = "size=(" + ", ".join(f"{1e3 * s:.1f}" for s in self.size) + ") mm"
        return f"{self.kind}({dims})"

    def as_dict(self) -> dict:
        """Plain-data description (for inspection, logs or JSON)."""
        out = {"kind": self.kind, "placement": np.array(self.placement.homogeneous).tolist(), "source": self.source}
        if self.kind == "box":
            out["size"] = list(self.size)
        else:
            out["radius"] = self.radius
        if self.kind in ("capsule", "cylinder"):
            out["length"] = self.length
        return out


# --------------------------------------------------------------------- fitting
def _min_enclosing_circle(xy: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of a small circle containing the discs (xy_i, r_i).

    Minimizes the convex ``max_i |xy_i − c| + r_i`` by a pattern search over eight
    directions with a shrinking step (one-time fitting; the radius returned is the
    exact maximum for the centre found, so the discs are always enclosed).
    """

    def radius(c):
        return float(np.max(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) + r))

    lo, hi = xy.min(axis=0), xy.max(axis=0)
    c = 0.5 * (lo + hi)
    best = radius(c)
    step = 0.25 * float(max(hi - lo)) + 1e-9
    dirs = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]]) / np.array(
        [1, 1, 1, 1, np.sqrt(2), np.sqrt(2), np.sqrt(2), np.sqrt(2)])[:, None]
    while step > 1e-8:
        moved = False
        for d in dirs:
            trial = c + step * d
            val = radius(trial)
            if val < best:
                c, best, moved = trial, val, True
                break
        if not moved:
            step *= 0.5
    return c, best


def _golden_min(f, a: float, b: float, tol: float = 1e-7) -> float:
    """Minimizer of a unimodal f on [a, b] by golden-section search."""
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def _capsule_along(points: np.ndarray, radii: np.ndarray, centre: np.ndarray, axis: np.ndarray, e1: np.ndarray,
                   e2: np.ndarray):
    """Smallest-volume capsule with the given axis direction that contains the balls (points_i, radii_i)."""
    rel = points - centre
    t = rel.dot(axis)
    xy = np.stack([rel.dot(e1), rel.dot(e2)], axis=1)
    c2, r_min = _min_enclosing_circle(xy, radii)
    rho = np.hypot(xy[:, 0] - c2[0], xy[:, 1] - c2[1])
    r_min = max(r_min, 1e-6)

    def ends(R):
        s = np.sqrt(np.maximum((R - radii) ** 2 - rho ** 2, 0.0))
        return float(np.min(t + s)), float(np.max(t - s))  # t0 (max lower end), t1 (min upper end)

    def vol(R):
        t0, t1 = ends(R)
        return math.pi * R * R * max(0.0, t1 - t0) + 4.0 / 3.0 * math.pi * R ** 3

    extent = float(t.max() - t.min()) + 2.0 * float(radii.max(initial=0.0))
    R = _golden_min(vol, r_min, r_min + 0.5 * extent + 1e-6)
    R = R if vol(R) <= vol(r_min) else r_min
    R *= 1.0 + 1e-9  # round-off: every point strictly inside
    t0, t1 = ends(R)
    if t1 < t0:
        t0 = t1 = 0.5 * (t0 + t1)
    mid = centre + axis * (0.5 * (t0 + t1)) + e1 * c2[0] + e2 * c2[1]
    return R, max(0.0, t1 - t0), mid, vol(R)


def fit_capsule(points, radii=None, source: str = "capsule fit") -> Shape:
    """Smallest capsule found along the principal axes of ``points`` that contains them (m, in their frame).

    A fit with a segment shorter than 0.1 mm is returned as a sphere.

    The axis is one of the three PCA axes of the points (the one giving the
    smallest volume, usually the principal one); for that axis the capsule's
    cross-section is the smallest circle containing the projected points, and
    its radius and segment trade off for minimum volume. Every point (every
    ball ``(points_i, radii_i)`` if ``radii`` is given) lies inside the result.

    Raises:
        InvalidParameterError: no points, or non-finite points.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise InvalidParameterError(f"points must have shape (N, 3) with N >= 1, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InvalidParameterError("points to fit must be finite")
    rad = np.zeros(len(pts)) if radii is None else np.asarray(radii, dtype=float).reshape(len(pts))
    centre = pts.mean(axis=0)
    if len(pts) < 2 or np.ptp(pts, axis=0).max() < 1e-9:
        return Shape.sphere(max(float(rad.max()), 1e-6), pin.SE3(np.eye(3), centre), source=source)
    _, vecs = np.linalg.eigh(np.cov((pts - centre).T) + 1e-15 * np.eye(3))
    best: tuple[np.ndarray, np.ndarray, np.ndarray, float, float, np.ndarray, float] | None = None
    for k in (2, 1, 0):  # principal axis first
        axis = vecs[:, k]
        e1, e2 = vecs[:, (k + 1) % 3], vecs[:, (k + 2) % 3]
        R, L, mid, volume = _capsule_along(pts, rad, centre, axis, e1, e2)
        if best is None or volume < best[-1] * (1.0 - 1e-6):
            best = (axis, e1, e2, R, L, mid, volume)
    if best is None:  # the first axis always sets it
        raise RuntimeError("no capsule axis was tried (a bug of fit_capsule)")
    axis, e1, e2, R, L, mid, _ = best
    if L < 1e-4:  # a capsule without a segment is a sphere (the shorter description)
        return Shape.sphere(R + 0.5 * L, pin.SE3(np.eye(3), mid), source=source)
    rot = np.column_stack([e1, np.cross(axis, e1), axis])  # local z along the axis, det +1
    return Shape.capsule(R, L, pin.SE3(rot, mid), source=source)


# -------------------------------------------------------------- robot model
@dataclass(frozen=True)
class RobotCollisionModel:
    """The primitive shapes of every collision link of a robot, in the link frames.

    Attributes:
        robot_name: Name of the robot it was made for.
        links: Link name → tuple of :class:`Shape` in that link's frame (m).
    """

    robot_name: str
    links: Mapping[str, tuple[Shape, ...]]

    @property
    def link_names(self) -> list[str]:
        """Links that carry at least one shape, in model order."""
        return list(self.links)

    def shapes(self, link: str) -> tuple[Shape, ...]:
        """Shapes of ``link``; raises UnknownFrameError listing the collision links."""
        if link not in self.links:
            raise UnknownFrameError(link, self.links, hint=f"collision links of robot {self.robot_name!r}")
        return self.links[link]

    def summary(self) -> str:
        """One line per link: its shapes and where they came from."""
        lines = []
        for link, shapes in self.links.items():
            for s in shapes:
                lines.append(f"{link:24s} {s.describe():40s} {s.source}")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """Plain-data description: link → list of shape dicts."""
        return {link: [s.as_dict() for s in shapes] for link, shapes in self.links.items()}


_FIT_CACHE: dict[tuple, dict[str, tuple[Shape, ...]]] = {}


def _geometry_points(geom, placement: pin.SE3) -> tuple[np.ndarray, np.ndarray, str]:
    """Points (and ball radii) in the link frame that the fitted capsule must enclose, plus a description."""
    name = type(geom).__name__
    rot, pos = np.array(placement.rotation), np.array(placement.translation)
    if name == "Sphere":
        return pos[None], np.array([float(geom.radius)]), "sphere"
    if name == "Capsule":
        h = float(geom.halfLength)
        ends = np.array([[0.0, 0.0, -h], [0.0, 0.0, h]]).dot(rot.T) + pos
        return ends, np.full(2, float(geom.radius)), "capsule"
    if name == "Box":
        hs = np.asarray(geom.halfSide, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * hs
        return corners.dot(rot.T) + pos, np.zeros(8), "box"
    if name == "Cylinder":
        r, h = float(geom.radius), float(geom.halfLength)
        ang = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
        # A polygon circumscribing the circle keeps the rim inside the fit.
        rr = r / math.cos(math.pi / 64)
        rim = np.stack([rr * np.cos(ang), rr * np.sin(ang)], axis=1)
        pts = np.vstack([np.column_stack([rim, np.full(64, z)]) for z in (-h, h)])
        return pts.dot(rot.T) + pos, np.zeros(len(pts)), "cylinder"
    if hasattr(geom, "vertices"):
        verts = np.asarray(geom.vertices(), dtype=float).reshape(-1, 3)
        return verts.dot(rot.T) + pos, np.zeros(len(verts)), "mesh"
    raise InvalidParameterError(f"cannot fit a shape to collision geometry of type {name}")


def _direct_shape(geom, placement: pin.SE3, source: str) -> Shape | None:
    name = type(geom).__name__
    if name == "Sphere":
        return Shape.sphere(float(geom.radius), placement, source=source)
    if name == "Box":
        return Shape.box(2.0 * np.asarray(geom.halfSide, dtype=float), placement, source=source)
    if name == "Cylinder":
        return Shape.cylinder(float(geom.radius), 2.0 * float(geom.halfLength), placement, source=source)
    if name == "Capsule":
        return Shape.capsule(float(geom.radius), 2.0 * float(geom.halfLength), placement, source=source)
    return None


def fit_urdf_shapes(urdf_path, package_dirs: Sequence = (), model: pin.Model | None = None) -> dict[str, tuple[Shape, ...]]:
    """Fit primitive shapes to every link of a URDF that has collision elements (cached per URDF file).

    Returns:
        Link name → tuple of shapes in the link frame, in model order.

    Raises:
        AssetNotFoundError: the URDF or one of its meshes cannot be loaded.
    """
    urdf_path = Path(urdf_path)
    dirs = [str(p) for p in package_dirs]
    try:
        stamp = os.stat(urdf_path).st_mtime_ns
    except OSError as exc:
        raise AssetNotFoundError(f"URDF not found at {urdf_path}") from exc
    key = (str(urdf_path.resolve()), stamp, tuple(dirs))
    cached = _FIT_CACHE.get(key)
    if cached is not None:
        return cached
    full = pin.buildModelFromUrdf(str(urdf_path)) if model is None else model
    try:
        geom_model = pin.buildGeomFromUrdf(full, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs)
    except (RuntimeError, ValueError) as exc:
        raise AssetNotFoundError(f"cannot load the collision geometry of {urdf_path}: {exc}") from exc
    per_link: dict[str, list] = {}
    for obj in geom_model.geometryObjects:
        frame = full.frames[obj.parentFrame]
        # Geometry placements are relative to the parent joint; express them in the link's frame.
        in_link = frame.placement.inverse() * obj.placement
        per_link.setdefault(frame.name, []).append((obj, in_link))
    order = {f.name: i for i, f in enumerate(full.frames)}
    fitted: dict[str, tuple[Shape, ...]] = {}
    for link in sorted(per_link, key=lambda n: order.get(n, 0)):
        items = per_link[link]
        if len(items) == 1:
            obj, place = items[0]
            direct = _direct_shape(obj.geometry, place, f"URDF {type(obj.geometry).__name__.lower()}")
            if direct is not None:
                fitted[link] = (direct,)
                continue
        pts, rads, what = [], [], []
        for obj, place in items:
            p, r, kind = _geometry_points(obj.geometry, place)  # mesh vertices come scaled by meshScale
            pts.append(p)
            rads.append(r)
            what.append(Path(obj.meshPath).name if kind == "mesh" else kind)
        label = "capsule fit of " + ", ".join(sorted(set(what)))
        fitted[link] = (fit_capsule(np.vstack(pts), np.concatenate(rads), source=label),)
    _FIT_CACHE[key] = fitted
    return fitted


def robot_collision_model(robot, overrides: Mapping[str, Shape | Sequence[Shape] | None] | None = None) -> RobotCollisionModel:
    """Per-link primitive shapes of ``robot`` in the link frames, fitted once to its URDF collision geometry.

    Args:
        robot: A :class:`~taskstack.robots.RobotModel`.
        overrides: Link name → a :class:`Shape`, a sequence of shapes, or None (the link gets
            no shape). A link without URDF collision geometry may be given shapes here.

    Raises:
        UnknownFrameError: an override names a link that is not a frame of the robot.
        InvalidParameterError: an override value is not a Shape, a sequence of Shapes or None.
    """
    fitted = dict(fit_urdf_shapes(robot.urdf_path, robot.package_dirs, robot.full_model))
    # Only links that exist as frames of the controlled model.
    frames = set(robot.frame_names)
    links = {k: v for k, v in fitted.items() if k in frames}
    for link, value in (overrides or {}).items():
        if link not in frames:
            raise UnknownFrameError(link, sorted(set(links) | frames), hint=f"robot {robot.name!r}: overrides name links")
        if value is None:
            links.pop(link, None)
            continue
        shapes = (value,) if isinstance(value, Shape) else tuple(value)
        if not shapes or not all(isinstance(s, Shape) for s in shapes):
            raise InvalidParameterError(
                f"override of link {link!r} must be a Shape, a sequence of Shapes or None, got {value!r}")
        links[link] = shapes
    order = {name: i for i, name in enumerate(robot.frame_names)}
    ordered = {k: links[k] for k in sorted(links, key=lambda n: order.get(n, 0))}
    return RobotCollisionModel(robot.name, ordered)
