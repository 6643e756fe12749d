"""The bodies' geometry: convex hulls of the robot's meshes and bounding spheres.

* :func:`convex_collision_model`: the robot's collision geometry with every mesh replaced by
  its convex hull (coal/qhull), cached per robot; primitives of the URDF (boxes, cylinders,
  ...) are kept. Measured here: a mesh pair costs ~300 us in coal, a hull pair ~1 us.
* :func:`bounding_sphere`: a sphere holding a geometry (the broad phase's motion bounds).
* :func:`points_vector`: points as coal's ``StdVec_Vec3s`` (hulls of points).
"""

from __future__ import annotations

import math
import weakref
from typing import TYPE_CHECKING

import coal
import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from wbik.robot import Robot


def points_vector(points: np.ndarray) -> coal.StdVec_Vec3s:
    """The (n, 3) ``points`` as coal's ``StdVec_Vec3s`` (the input of ``convexHull``)."""
    v = coal.StdVec_Vec3s()
    for p in np.asarray(points, dtype=float):
        v.append(np.ascontiguousarray(p))
    return v


def bounding_sphere(geometry: coal.CollisionGeometry) -> tuple[np.ndarray, float]:
    """Center (3,) in the geometry's frame and radius [m] of a sphere holding the geometry.

    ``inf`` radius for a half-space or plane.
    """
    if isinstance(geometry, (coal.Halfspace, coal.Plane)):
        return np.zeros(3), math.inf
    if isinstance(geometry, coal.ConvexBase):
        pts = np.asarray(geometry.points())
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c = 0.5 * (lo + hi)
        return c, float(np.sqrt(((pts - c) ** 2).sum(axis=1).max()))
    if isinstance(geometry, coal.BVHModelBase):
        pts = np.asarray(geometry.vertices())
        c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        return c, float(np.sqrt(((pts - c) ** 2).sum(axis=1).max()))
    geometry.computeLocalAABB()
    return np.array(geometry.aabb_center, dtype=float), float(geometry.aabb_radius)


_CONVEX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def convex_collision_model(robot: Robot) -> list[pin.GeometryObject]:
    """The robot's collision geometry objects with each mesh replaced by its convex hull.

    Built once per robot (qhull, "Qt"), then shared: the robot's own ``collision_model`` is not
    touched (meshes are cloned before ``buildConvexHull``). Primitives are kept as they are.
    """
    cached = _CONVEX_CACHE.get(robot)
    if cached is not None:
        return cached[0]
    objects, keep = [], []
    for g in robot.collision_model.geometryObjects:
        geo = g.geometry
        if isinstance(geo, coal.BVHModelBase):
            mesh = geo.clone()
            mesh.buildConvexHull(True, "Qt")
            keep.append(mesh)  # the hull is owned by the clone's shared pointer: keep both
            geo = mesh.convex
        objects.append(
            pin.GeometryObject(g.name, g.parentJoint, g.parentFrame, pin.SE3(g.placement), geo)
        )
    _CONVEX_CACHE[robot] = (objects, keep)
    return objects
