"""Obstacles: a primitive shape with a pose and a rigid-body motion, updated every control step.

An obstacle's frame O has origin ``o`` and rotation ``R`` in the world frame A.
Its motion is given as the velocity of O's origin ``ȯ`` (m/s) and the angular
velocity ``ω`` (rad/s), both in A, with optional accelerations ``ö`` (m/s²)
and ``ω̇`` (rad/s²). A point ``w`` fixed on the obstacle then moves with::

    ẇ = ȯ + ω × (w − o),     ẅ = ö + ω̇ × (w − o) + ω × (ω × (w − o))

which is what the collision-distance term uses for ``ṗ_{w_b}`` and ``a_obst``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin

from .._validation import as_vector
from ..exceptions import InvalidParameterError
from .shapes import Shape, as_placement
from taskstack._fastmath import cross

_counter = itertools.count()


class Obstacle:
    """A sphere, box, capsule or cylinder in the world, with pose and velocity.

    Args:
        shape: The obstacle's :class:`~taskstack.collision.shapes.Shape`
            (its ``placement`` offsets the shape from the obstacle frame O).
        pose: Pose of O in A: a ``pin.SE3``, a 4×4 matrix, ``(position, rotation)``
            or a position (m). Default: the identity.
        linear_velocity: ``ȯ`` (m/s), velocity of O's origin in A.
        angular_velocity: ``ω`` (rad/s) in A.
        linear_acceleration: ``ö`` (m/s²) in A.
        angular_acceleration: ``ω̇`` (rad/s²) in A.
        name: Name used in diagnostics.

    Use :meth:`sphere`, :meth:`box`, :meth:`capsule`, :meth:`cylinder` to build one.
    Call :meth:`set_pose` and :meth:`set_velocity` every step for a moving obstacle.

    Raises:
        InvalidParameterError: non-finite pose or motion, a rotation that is not a rotation,
            non-positive dimensions (naming the value).
    """

    def __init__(self, shape: Shape, pose=None, *, linear_velocity=None, angular_velocity=None,
                 linear_acceleration=None, angular_acceleration=None, name: str | None = None):
        if not isinstance(shape, Shape):
            raise InvalidParameterError(f"obstacle shape must be a Shape, got {shape!r}")
        self.shape = shape
        self.name = name if name is not None else f"{shape.kind}_{next(_counter)}"
        #: Incremented whenever the pose or the motion changes (the collision term re-reads it then).
        self.version = 0
        self._pose = pin.SE3.Identity()
        self.position = np.zeros(3)
        self.rotation = np.eye(3)
        self.linear_velocity = np.zeros(3)
        self.angular_velocity = np.zeros(3)
        self.linear_acceleration = np.zeros(3)
        self.angular_acceleration = np.zeros(3)
        self.set_pose(pose)
        self.set_velocity(linear_velocity, angular_velocity, linear_acceleration, angular_acceleration)

    # ------------------------------------------------------------ constructors
    @classmethod
    def sphere(cls, radius: float, position=(0.0, 0.0, 0.0), **kwargs) -> "Obstacle":
        """A sphere of ``radius`` (m) centred at ``position`` (m); keyword arguments as for :class:`Obstacle`."""
        return cls(Shape.sphere(radius), position, **kwargs)

    @classmethod
    def box(cls, size, pose=None, **kwargs) -> "Obstacle":
        """A box of full side lengths ``size`` (m) centred at ``pose``."""
        return cls(Shape.box(size), pose, **kwargs)

    @classmethod
    def capsule(cls, radius: float, length: float, pose=None, **kwargs) -> "Obstacle":
        """A capsule (radius, segment length, m) along the z axis of ``pose``."""
        return cls(Shape.capsule(radius, length), pose, **kwargs)

    @classmethod
    def cylinder(cls, radius: float, length: float, pose=None, **kwargs) -> "Obstacle":
        """A cylinder (radius, length, m) along the z axis of ``pose``."""
        return cls(Shape.cylinder(radius, length), pose, **kwargs)

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> pin.SE3:
        """Pose of the obstacle frame O in A (a copy)."""
        return pin.SE3(self._pose)

    @property
    def shape_pose(self) -> pin.SE3:
        """Pose of the shape in A (obstacle pose times the shape's placement)."""
        return self._pose * self.shape.placement

    @property
    def is_moving(self) -> bool:
        """True if any velocity or acceleration is non-zero."""
        return bool(self.linear_velocity.any() or self.angular_velocity.any()
                    or self.linear_acceleration.any() or self.angular_acceleration.any())

    def set_pose(self, pose=None, *, position=None, rotation=None) -> None:
        """Set the pose of O in A: ``pose`` (SE3, 4×4, (position, rotation) or a position), or ``position``
        and/or ``rotation`` (the other part is kept).

        Raises:
            InvalidParameterError: non-finite values or a bad rotation (the obstacle is left unchanged).
        """
        if pose is not None and (position is not None or rotation is not None):
            raise InvalidParameterError("give either pose or position/rotation, not both")
        if pose is None and (position is not None or rotation is not None):
            pos = self.position if position is None else position
            rot = self.rotation if rotation is None else rotation
            pose = (np.asarray(pos, dtype=float), np.asarray(rot, dtype=float))
        new = as_placement(f"pose of obstacle {self.name!r}", pose)
        self._pose = new
        self.position = np.array(new.translation)
        self.rotation = np.array(new.rotation)
        self.version += 1

    def set_velocity(self, linear=None, angular=None, linear_acceleration=None, angular_acceleration=None) -> None:
        """Set ``ȯ`` (m/s), ``ω`` (rad/s) and optionally ``ö`` (m/s²), ``ω̇`` (rad/s²), all in A; None means zero.

        Raises:
            InvalidParameterError: a value that is not a finite 3-vector (the obstacle is left unchanged).
        """
        values = []
        for label, value in (("linear velocity", linear), ("angular velocity", angular),
                             ("linear acceleration", linear_acceleration),
                             ("angular acceleration", angular_acceleration)):
            values.append(np.zeros(3) if value is None else as_vector(f"{label} of obstacle {self.name!r}", value, 3))
        self.linear_velocity, self.angular_velocity, self.linear_acceleration, self.angular_acceleration = values
        self.version += 1

    def point_velocity(self, points) -> np.ndarray:
        """``ȯ + ω × (w − o)`` of points ``w`` (N, 3) fixed on the obstacle (m/s)."""
        rel = np.atleast_2d(points) - self.position
        return self.linear_velocity + cross(self.angular_velocity, rel)

    def point_acceleration(self, points) -> np.ndarray:
        """``ö + ω̇ × (w − o) + ω × (ω × (w − o))`` of points fixed on the obstacle (m/s²)."""
        rel = np.atleast_2d(points) - self.position
        w = self.angular_velocity
        return (self.linear_acceleration + cross(self.angular_acceleration, rel)
                + cross(w, cross(w, rel)))

    def step(self, dt: float) -> None:
        """Advance the pose by ``dt`` (s) with the current velocity (constant-velocity motion, for simulations)."""
        w = self.angular_velocity
        rot = pin.exp3(w * dt).dot(self.rotation) if w.any() else self.rotation
        self.set_pose((self.position + self.linear_velocity * dt, rot))

    def __repr__(self) -> str:
        return f"Obstacle({self.name!r}, {self.shape.describe()}, position={np.round(self.position, 4).tolist()})"
