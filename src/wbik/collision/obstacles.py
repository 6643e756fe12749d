"""Obstacles: convex bodies in the world, movable between steps.

:class:`Obstacle` (sphere, box, capsule, cylinder, half-space, floor, wall, convex hull of
points) with its pose and known twist; a :class:`~wbik.collision.scene.CollisionScene` reads
them each step (:attr:`Obstacle.version` says when one moved).
"""

from __future__ import annotations

import math
from typing import Any, TypeAlias

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik._checks import check_number, check_rotation, check_vector
from wbik.collision.geometry import bounding_sphere, points_vector
from wbik.exceptions import InvalidInputError

#: A pose: ``pinocchio.SE3``, 4x4 homogeneous matrix or (3,) position; None: the identity.
PoseLike: TypeAlias = "pin.SE3 | ArrayLike | None"


def _as_pose(pose: PoseLike, what: str) -> pin.SE3:
    if pose is None:
        return pin.SE3.Identity()
    if isinstance(pose, pin.SE3):
        T = pin.SE3(pose)
    else:
        M = np.asarray(pose, dtype=float)
        if M.shape == (3,):
            T = pin.SE3(np.eye(3), M)
        elif M.shape == (4, 4):
            T = pin.SE3(M[:3, :3], M[:3, 3])
        else:
            raise InvalidInputError(f"{what}: pose must be an SE3, a 4x4 matrix or a (3,) point")
    if not (np.isfinite(T.rotation).all() and np.isfinite(T.translation).all()):
        raise InvalidInputError(f"{what}: pose has non-finite entries")
    check_rotation(T.rotation, f"{what}: the pose's rotation")
    return T


class Obstacle:
    """A convex body in the world, movable between steps.

    Parameters
    ----------
    geometry : coal.CollisionGeometry
        A coal shape (``coal.Sphere``, ``coal.Box``, ... or a ``coal.ConvexBase``).
    pose : pinocchio.SE3, 4x4 matrix or (3,) point, optional
        Pose of the geometry's frame in the world (identity by default).
    name : str
    velocity : array (3,) or (6,), optional
        Known twist [m/s; rad/s] (linear velocity of the frame origin, angular velocity, world
        axes), used to anticipate the obstacle's motion during a step. Zero by default.

    Use the constructors :meth:`sphere`, :meth:`box`, :meth:`capsule`, :meth:`cylinder`,
    :meth:`halfspace`, :meth:`floor`, :meth:`wall` and :meth:`convex`.
    """

    def __init__(
        self,
        geometry: coal.CollisionGeometry,
        pose: PoseLike = None,
        *,
        name: str = "obstacle",
        velocity: ArrayLike | None = None,
    ) -> None:
        if not isinstance(geometry, coal.CollisionGeometry):
            raise InvalidInputError("Obstacle: geometry must be a coal.CollisionGeometry")
        self.geometry = geometry
        self.name = name
        self._center, self.radius = bounding_sphere(geometry)
        #: Bounding radius about the frame origin [m] (how far a rotation can move a point).
        self.reach = (
            math.inf
            if math.isinf(self.radius)
            else float(np.linalg.norm(self._center)) + self.radius
        )
        self._pose = _as_pose(pose, name)
        self._velocity = np.zeros(6)
        self.version = 0  # incremented by every set_pose
        self.velocity_version = 0  # incremented when the velocity changes
        if velocity is not None:
            self._set_velocity(velocity)

    # constructors ------------------------------------------------------------
    @classmethod
    def sphere(cls, radius: float, position: PoseLike = (0.0, 0.0, 0.0), **kwargs: Any) -> Obstacle:
        """Sphere of ``radius`` [m] centred at ``position`` (or an SE3 pose)."""
        _positive(radius, "sphere radius")
        kwargs.setdefault("name", "sphere")
        return cls(coal.Sphere(float(radius)), position, **kwargs)

    @classmethod
    def box(cls, size: ArrayLike, pose: PoseLike = None, **kwargs: Any) -> Obstacle:
        """Box of edge lengths ``size`` = (x, y, z) [m], centred on its pose."""
        size = np.asarray(size, dtype=float)
        if size.shape != (3,) or np.any(size <= 0) or not np.isfinite(size).all():
            raise InvalidInputError("box size must be three positive edge lengths (m)")
        kwargs.setdefault("name", "box")
        return cls(coal.Box(*size), pose, **kwargs)

    @classmethod
    def capsule(
        cls, radius: float, length: float, pose: PoseLike = None, **kwargs: Any
    ) -> Obstacle:
        """Capsule along its local z: cylinder part ``length`` [m] plus two hemispheres."""
        _positive(radius, "capsule radius")
        _positive(length, "capsule length")
        kwargs.setdefault("name", "capsule")
        return cls(coal.Capsule(float(radius), float(length)), pose, **kwargs)

    @classmethod
    def cylinder(
        cls, radius: float, length: float, pose: PoseLike = None, **kwargs: Any
    ) -> Obstacle:
        """Cylinder along its local z, ``length`` [m] long, centred on its pose."""
        _positive(radius, "cylinder radius")
        _positive(length, "cylinder length")
        kwargs.setdefault("name", "cylinder")
        return cls(coal.Cylinder(float(radius), float(length)), pose, **kwargs)

    @classmethod
    def halfspace(cls, normal: ArrayLike, offset: float, **kwargs: Any) -> Obstacle:
        """The solid half-space ``{x : n . x <= offset}`` (n normalised; offset in m).

        ``normal`` must be a finite non-zero (3,) vector and ``offset`` a finite number
        (:class:`~wbik.InvalidInputError` otherwise: a NaN offset would make every distance
        NaN).
        """
        n = check_vector(normal, 3, "halfspace normal")
        if np.linalg.norm(n) == 0:
            raise InvalidInputError("halfspace normal must be a finite non-zero (3,) vector")
        offset = check_number(offset, "halfspace offset (m)")
        norm = float(np.linalg.norm(n))
        kwargs.setdefault("name", "halfspace")
        return cls(coal.Halfspace(n / norm, float(offset) / norm), None, **kwargs)

    @classmethod
    def floor(cls, height: float = 0.0, **kwargs: Any) -> Obstacle:
        """Everything below ``z = height`` [m]."""
        kwargs.setdefault("name", "floor")
        return cls.halfspace((0.0, 0.0, 1.0), height, **kwargs)

    @classmethod
    def wall(cls, point: ArrayLike, normal: ArrayLike, **kwargs: Any) -> Obstacle:
        """A wall through ``point`` whose ``normal`` points to the free side (both finite)."""
        n = check_vector(normal, 3, "wall normal")
        if np.linalg.norm(n) == 0:
            raise InvalidInputError("wall normal must be a non-zero (3,) vector")
        n = n / np.linalg.norm(n)
        kwargs.setdefault("name", "wall")
        return cls.halfspace(-n, float(-n @ check_vector(point, 3, "wall point")), **kwargs)

    @classmethod
    def convex(cls, points: ArrayLike, pose: PoseLike = None, **kwargs: Any) -> Obstacle:
        """Convex hull of ``points`` (n, 3) [m], expressed in the pose's frame."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 4 or not np.isfinite(pts).all():
            raise InvalidInputError("convex obstacle needs at least 4 finite (x, y, z) points")
        kwargs.setdefault("name", "convex")
        return cls(coal.ConvexBase.convexHull(points_vector(pts), True, "Qt"), pose, **kwargs)

    # state --------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """Centre (3,) of the bounding sphere of :attr:`radius`, in the obstacle's frame [m]."""
        return self._center.copy()

    @property
    def pose(self) -> pin.SE3:
        """Pose in the world (a copy)."""
        return pin.SE3(self._pose)

    @property
    def velocity(self) -> np.ndarray:
        """Twist [m/s; rad/s] at the frame origin, world axes (a copy)."""
        return self._velocity.copy()

    def _set_velocity(self, velocity: ArrayLike) -> None:
        v = np.asarray(velocity, dtype=float)
        if v.shape == (3,):
            v = np.concatenate([v, np.zeros(3)])
        if v.shape != (6,) or not np.isfinite(v).all():
            raise InvalidInputError(f"{self.name}: velocity must be finite, shape (3,) or (6,)")
        if not np.array_equal(v, self._velocity):
            self._velocity = v
            self.velocity_version += 1

    def set_pose(self, pose: PoseLike, velocity: ArrayLike | None = None) -> None:
        """Move the obstacle (SE3, 4x4 or (3,) position); ``velocity`` as in the constructor.

        Without ``velocity`` the last one given is kept (zero if none).
        """
        self._pose = _as_pose(pose, self.name)
        if velocity is not None:
            self._set_velocity(velocity)
        self.version += 1

    def __repr__(self) -> str:
        return (
            f"Obstacle({self.name!r}, {type(self.geometry).__name__}, p={self._pose.translation})"
        )


def _positive(x: float, what: str) -> None:
    check_number(x, what, positive=True)
