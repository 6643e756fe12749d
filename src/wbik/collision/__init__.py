"""Collision geometry, pair selection and per-step distance rows for collision avoidance.

* :func:`convex_collision_model` (:mod:`~wbik.collision.geometry`): the robot's collision
  geometry with every mesh replaced by its convex hull, cached per robot.
* :class:`Obstacle` (:mod:`~wbik.collision.obstacles`): convex bodies in the world, movable
  between steps with :meth:`Obstacle.set_pose`.
* :class:`PairGroup`, :class:`PairInfo`, :func:`velocity_damper_bound`
  (:mod:`~wbik.collision.pairs`): damper parameters of a group of pairs, and their bound.
* :class:`CollisionScene` (:mod:`~wbik.collision.scene`), made of parts: the pairs
  (:mod:`~wbik.collision.selection`) and, on the one persistent ``pinocchio.GeometryData``
  they make, a broad phase (:mod:`~wbik.collision.broadphase`), the distance queries
  (:mod:`~wbik.collision.queries`) and the distance rows (:mod:`~wbik.collision.rows`),
  whose hot paths run in the native core (``src/native/collision_rows.cpp``).

The maths (velocity damper, tilt rows, distance queries, broad phase) is in
``docs/collision.md``. :class:`wbik.CollisionAvoidanceTask` wraps a scene.
"""

from __future__ import annotations

from wbik.collision.broadphase import joint_kind
from wbik.collision.geometry import bounding_sphere, convex_collision_model
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import CollisionPairWarning, PairGroup, PairInfo, velocity_damper_bound
from wbik.collision.scene import GJK_TOLERANCE, CollisionScene
from wbik.collision.tilt import TILT_VERTICES, contact_vertices, tilt_vertices

__all__ = [
    "GJK_TOLERANCE",
    "TILT_VERTICES",
    "CollisionPairWarning",
    "CollisionScene",
    "Obstacle",
    "PairGroup",
    "PairInfo",
    "bounding_sphere",
    "contact_vertices",
    "convex_collision_model",
    "joint_kind",
    "tilt_vertices",
    "velocity_damper_bound",
]
