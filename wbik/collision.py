r"""Collision geometry, pair selection and per-step distance rows for collision avoidance.

What is here
------------
* :func:`convex_collision_model`: the robot's collision geometry with every mesh replaced by its
  convex hull (coal/qhull), cached per robot; primitives of the URDF (boxes, cylinders, ...)
  are kept. Measured here: a mesh pair costs ~300 us in coal, a hull pair ~1 us.
* :class:`Obstacle`: convex bodies in the world (sphere, box, capsule, cylinder, half-space,
  convex hull of points), movable between steps with :meth:`Obstacle.set_pose`.
* :class:`PairGroup`: security distance ``d_s`` [m], influence distance ``d_i`` [m] and damper
  gain ``xi`` [m/s] shared by a group of pairs.
* :class:`CollisionScene`: the pairs (self-collision filtered by same/adjacent joints, the SRDF
  and nearness at the reference posture, which is reported; robot-versus-obstacle per link),
  one persistent ``pinocchio.GeometryData``, a broad phase and the distance rows.

Rows (velocity damper, Faverjon and Tournassoud)
------------------------------------------------
For a pair at distance d with witness points :math:`p_1` (first body), :math:`p_2` (second) and
normal :math:`n` (coal's, from body 1 to body 2, also meaningful in penetration):

.. math:: \dot d = n^T (v_{p_2} - v_{p_1}),\qquad n^T v_p = [n;\ p \times n]^T J^W v,

with :math:`J^W` Pinocchio's WORLD joint Jacobian (``data.J``, spatial velocity at the world
origin; columns shared by both bodies cancel and are dropped). The decision variable is the
displacement ``dq = v dt`` [rad, m]: each pair nearer than its influence distance asks

.. math:: n^T (J_2 - J_1)\, dq \ \ge\ -\beta\,(d - d_s),\qquad
          \beta = \min\!\big(1,\ \xi\, dt / (d_i - d_s)\big),

the damper :math:`\dot d \ge -\xi (d - d_s)/(d_i - d_s)` multiplied by dt (xi in m/s, so the
bound is a displacement in m and a large dt does not tunnel), capped so that one step never
closes more than :math:`d - d_s` (:func:`velocity_damper_bound`). Inside ``d_s`` the bound is
positive: a soft level pushes the pair out at that rate; at level 0 the solver clips it to 0
(only getting closer is forbidden), so a start inside ``d_s`` never makes the QP infeasible.
Within ``_SNAP`` (10 um) inside ``d_s`` the bound is 0: GJK round-off and the second-order
error of a linearised step are held, not reported as violations. A known obstacle velocity
:math:`u` (at the witness point) adds :math:`-n^T u\, dt` to the bound.

A pair beyond ``d_i`` that could still come within ``d_s`` during this step (its distance minus
the most its bodies can move in dt at the robot's velocity limits) gets the continuation
:math:`\ge -((d - d_i) + \beta (d_i - d_s))`: free travel down to ``d_i``, then the damper. So
one large step is guarded too. Other pairs add no rows; rows are padded to a fixed count with
the always-satisfied ``0 >= -1``.

A witness row is exact to first order only while one feature pair stays nearest; two faces
nearly parallel break that (a tilt brings another vertex level at first order). For the nearest
polytope pairs whose margin such a tilt could eat, four *tilt rows* replace the witness row
(:meth:`CollisionScene._tilt_rows`). After a step, :meth:`CollisionScene.correction_rows`
gives a Gauss-Newton correction of the pairs that ended inside ``d_s``.

Distance queries
----------------
Queries run on the persistent GeometryData with GJK and EPA tolerances of :data:`GJK_TOLERANCE`
(coal's default 1e-6 leaves ~1e-6 m noise on distances and, on cylinders, ~1e-3 on witness
normals; 1e-9 costs nothing measurable on hulls). The support-function hint of coal's GJK (the
hill-climbing start on a hull) carries over between steps: each query leaves it in its pair's
``DistanceRequest`` (Pinocchio enables coal's cached guesses), where the next query of the pair
starts from it. A step's candidate pairs are made the active pairs and queried in one
``pinocchio.computeDistances`` call; the compiled rows then read each distance, normal and
witness point in place, through read-only views of ``GeometryData.distanceResults`` whose
offsets are found and checked against coal's accessors when the scene is built (the tilt rows
read ``GeometryData.oMg`` the same way). Where such a check fails (another coal layout), or with
``warm_start="cached"`` (coal's cached GJK direction fed back with
``request.updateGuess(result)``, one call per pair; measured here it costs more than it saves),
each pair is queried through ``pinocchio.computeDistance`` and its accessors. A query that fails
(coal's EPA returns ``-DBL_MAX`` now and then on penetrating cylinder/hull pairs) is repeated,
then done afresh with ``coal.distance``.

Broad phase
-----------
Each geometry has a bounding sphere; from them and the kinematic tree, ``R[k, j]`` bounds how
fast pair k's distance can change per unit of tangent coordinate j (the distance from joint j to
the farthest point of the bodies it moves, for any configuration; 1 per unit of a prismatic or
base-translation coordinate; 0 for joints that move both bodies). After an exact query a pair
keeps a lower bound on its distance, decreased every step by ``R @ |q ⊖ q_prev|`` plus the
obstacle's displacement: while it stays above this step's threshold ``max(d_i, d_s + reach)``
the pair is provably far and costs no query, not even a placement update.
``broad_phase="spheres"`` tests the bounding spheres from the placements every step instead;
``"none"`` queries every pair.
"""

from __future__ import annotations

import ctypes
import fnmatch
import math
import re
import warnings
import weakref
from collections.abc import Iterable
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from wbik._checks import check_number, check_rotation, check_vector
from wbik.exceptions import InvalidInputError


class CollisionPairWarning(UserWarning):
    """Self-collision pairs left out because they are already near at the reference posture."""


#: Stand-in for an infinite per-step joint displacement (keeps 0 * bound finite).
_BIG = 1e9
#: Distances beyond this [m] are failed queries (coal's EPA returns -DBL_MAX when it gives up).
_HUGE = 1e6


# ----------------------------------------------------------------------------- geometry
def _stdvec(points: np.ndarray) -> coal.StdVec_Vec3s:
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


def contact_vertices(geometry: coal.CollisionGeometry) -> tuple[np.ndarray, float] | None:
    """Points (k, 3) and inflation radius [m] whose nearest ones can carry a contact, or None.

    Polytopes give their vertices; a capsule its segment's ends (inflated by its radius); a
    cylinder or cone samples of its rims. ``None`` for smooth shapes (sphere, ellipsoid), where
    a tilt moves the nearest point only at second order, and for half-spaces (unbounded).
    """
    if isinstance(geometry, (coal.Sphere, coal.Ellipsoid, coal.Halfspace, coal.Plane)):
        return None
    if isinstance(geometry, coal.ConvexBase):
        return np.asarray(geometry.points(), dtype=float), 0.0
    if isinstance(geometry, coal.BVHModelBase):
        return np.asarray(geometry.vertices(), dtype=float), 0.0
    if isinstance(geometry, coal.Box):
        h = np.asarray(geometry.halfSide, dtype=float)
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return signs * h, 0.0
    if isinstance(geometry, coal.Capsule):
        hz = float(geometry.halfLength)
        return np.array([[0.0, 0.0, -hz], [0.0, 0.0, hz]]), float(geometry.radius)
    if isinstance(geometry, (coal.Cylinder, coal.Cone)):
        r, hz = float(geometry.radius), float(geometry.halfLength)
        a = np.linspace(0.0, 2.0 * np.pi, _RIM, endpoint=False)
        rim = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(_RIM)])
        top = rim + [0.0, 0.0, hz] if isinstance(geometry, coal.Cylinder) else [[0.0, 0.0, hz]]
        # The rim polygon inflated by r (1 - cos(pi / _RIM)) contains the circle.
        return np.vstack([rim - [0.0, 0.0, hz], top]), r * (1.0 - math.cos(math.pi / _RIM))
    return None


#: Samples on each rim of a cylinder or cone for :func:`contact_vertices`.
_RIM = 32
#: Most vertices a tracked body keeps for the tilt rows (see :func:`tilt_vertices`).
TILT_VERTICES = 64
_TILT_CACHE: dict[int, tuple[coal.CollisionGeometry, tuple[np.ndarray, float] | None]] = {}


def tilt_vertices(geometry: coal.CollisionGeometry) -> tuple[np.ndarray, float] | None:
    """:func:`contact_vertices`, with large hulls reduced to :data:`TILT_VERTICES` points.

    A mesh hull has hundreds of vertices, which would cost the tilt rows tens of
    microseconds a pair. Farthest-point sampling keeps ``TILT_VERTICES`` of them, ``W``, and
    the inflation radius grows by ``eps``, the largest distance of a dropped vertex to
    ``conv(W)`` (exact, by coal), so that ``conv(W)`` inflated by ``eps`` still contains the
    body: a few millimetres on TALOS's arm links. Computed once per geometry.
    """
    hit = _TILT_CACHE.get(id(geometry))
    if hit is not None and hit[0] is geometry:
        return hit[1]
    out = contact_vertices(geometry)
    if out is not None and len(out[0]) > TILT_VERTICES:
        V, infl = out
        pick = [int(np.argmax(((V - V.mean(axis=0)) ** 2).sum(axis=1)))]
        d2 = ((V - V[pick[0]]) ** 2).sum(axis=1)
        for _ in range(TILT_VERTICES - 1):
            pick.append(int(np.argmax(d2)))
            d2 = np.minimum(d2, ((V - V[pick[-1]]) ** 2).sum(axis=1))
        W = V[pick]
        hull = coal.ConvexBase.convexHull(_stdvec(W), False, "Qt")
        point, origin = coal.Sphere(1e-9), coal.Transform3s()
        req, eps = coal.DistanceRequest(), 0.0
        req.gjk_tolerance = 1e-9
        for k in np.flatnonzero(d2 > 0.0):
            res = coal.DistanceResult()
            coal.distance(hull, origin, point, coal.Transform3s(np.eye(3), V[k]), req, res)
            eps = max(eps, res.min_distance + 2e-9)
        out = (W, infl + eps)
    _TILT_CACHE[id(geometry)] = (geometry, out)
    return out


_CONVEX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def convex_collision_model(robot) -> list[pin.GeometryObject]:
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


def _as_pose(pose, what: str) -> pin.SE3:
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

    def __init__(self, geometry, pose=None, *, name: str = "obstacle", velocity=None):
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
    def sphere(cls, radius: float, position=(0.0, 0.0, 0.0), **kwargs) -> Obstacle:
        """Sphere of ``radius`` [m] centred at ``position`` (or an SE3 pose)."""
        _positive(radius, "sphere radius")
        kwargs.setdefault("name", "sphere")
        return cls(coal.Sphere(float(radius)), position, **kwargs)

    @classmethod
    def box(cls, size, pose=None, **kwargs) -> Obstacle:
        """Box of edge lengths ``size`` = (x, y, z) [m], centred on its pose."""
        size = np.asarray(size, dtype=float)
        if size.shape != (3,) or np.any(size <= 0) or not np.isfinite(size).all():
            raise InvalidInputError("box size must be three positive edge lengths (m)")
        kwargs.setdefault("name", "box")
        return cls(coal.Box(*size), pose, **kwargs)

    @classmethod
    def capsule(cls, radius: float, length: float, pose=None, **kwargs) -> Obstacle:
        """Capsule along its local z: cylinder part ``length`` [m] plus two hemispheres."""
        _positive(radius, "capsule radius")
        _positive(length, "capsule length")
        kwargs.setdefault("name", "capsule")
        return cls(coal.Capsule(float(radius), float(length)), pose, **kwargs)

    @classmethod
    def cylinder(cls, radius: float, length: float, pose=None, **kwargs) -> Obstacle:
        """Cylinder along its local z, ``length`` [m] long, centred on its pose."""
        _positive(radius, "cylinder radius")
        _positive(length, "cylinder length")
        kwargs.setdefault("name", "cylinder")
        return cls(coal.Cylinder(float(radius), float(length)), pose, **kwargs)

    @classmethod
    def halfspace(cls, normal, offset: float, **kwargs) -> Obstacle:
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
    def floor(cls, height: float = 0.0, **kwargs) -> Obstacle:
        """Everything below ``z = height`` [m]."""
        kwargs.setdefault("name", "floor")
        return cls.halfspace((0.0, 0.0, 1.0), height, **kwargs)

    @classmethod
    def wall(cls, point, normal, **kwargs) -> Obstacle:
        """A wall through ``point`` whose ``normal`` points to the free side (both finite)."""
        n = check_vector(normal, 3, "wall normal")
        if np.linalg.norm(n) == 0:
            raise InvalidInputError("wall normal must be a non-zero (3,) vector")
        n = n / np.linalg.norm(n)
        kwargs.setdefault("name", "wall")
        return cls.halfspace(-n, float(-n @ check_vector(point, 3, "wall point")), **kwargs)

    @classmethod
    def convex(cls, points, pose=None, **kwargs) -> Obstacle:
        """Convex hull of ``points`` (n, 3) [m], expressed in the pose's frame."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 4 or not np.isfinite(pts).all():
            raise InvalidInputError("convex obstacle needs at least 4 finite (x, y, z) points")
        kwargs.setdefault("name", "convex")
        return cls(coal.ConvexBase.convexHull(_stdvec(pts), True, "Qt"), pose, **kwargs)

    # state --------------------------------------------------------------------
    @property
    def pose(self) -> pin.SE3:
        """Pose in the world (a copy)."""
        return pin.SE3(self._pose)

    @property
    def velocity(self) -> np.ndarray:
        """Twist [m/s; rad/s] at the frame origin, world axes (a copy)."""
        return self._velocity.copy()

    def _set_velocity(self, velocity) -> None:
        v = np.asarray(velocity, dtype=float)
        if v.shape == (3,):
            v = np.concatenate([v, np.zeros(3)])
        if v.shape != (6,) or not np.isfinite(v).all():
            raise InvalidInputError(f"{self.name}: velocity must be finite, shape (3,) or (6,)")
        if not np.array_equal(v, self._velocity):
            self._velocity = v
            self.velocity_version += 1

    def set_pose(self, pose, velocity=None) -> None:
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


# ----------------------------------------------------------------------------- groups, pairs
@dataclass
class PairGroup:
    """Damper parameters shared by a group of pairs.

    Attributes
    ----------
    name : str
    security_distance : float
        ``d_s`` [m]: distance the rows keep.
    influence_distance : float
        ``d_i`` [m] > ``d_s``: the damper acts below it.
    xi : float
        Damper gain [m/s]: the approach speed allowed at ``d_i``, falling linearly to 0 at ``d_s``.
    """

    name: str
    security_distance: float = 0.02
    influence_distance: float = 0.10
    xi: float = 0.5

    def __post_init__(self):
        ds, di, xi = self.security_distance, self.influence_distance, self.xi
        if not (np.isfinite(ds) and np.isfinite(di) and 0 <= ds < di):
            raise InvalidInputError(
                f"group {self.name!r}: need 0 <= security_distance < influence_distance "
                f"(got {ds}, {di})"
            )
        if not np.isfinite(xi) or xi <= 0:
            raise InvalidInputError(f"group {self.name!r}: xi must be finite and > 0 (m/s)")


@dataclass(frozen=True)
class PairInfo:
    """One watched pair: geometry names, their links, and the group it belongs to."""

    first: str
    second: str
    first_link: str
    second_link: str
    group: str


def velocity_damper_bound(d, d_s, d_i, xi, dt: float) -> np.ndarray:
    r"""Lower bound [m] on a pair's distance change over one step of ``dt`` seconds.

    .. math:: \Delta d \ \ge\ -\beta\,(d - d_s) - (1 - \beta)\max(d - d_i,\ 0),\qquad
              \beta = \min\!\big(1,\ \xi\, dt / (d_i - d_s)\big),

    i.e. ``-beta (d - d_s)`` below ``d_i`` (the damper ``d_dot >= -xi (d - d_s)/(d_i - d_s)``
    times dt) and ``-((d - d_i) + beta (d_i - d_s))`` beyond it (free travel to ``d_i``, then the
    damper), continuous at ``d_i``. Distances in m, ``xi`` in m/s, ``dt`` in s; at most
    ``d - d_s`` is ever closed in one step, whatever dt. Inside ``d_s`` the bound is positive
    (move out at the rate beta), except within ``_SNAP`` of it, where it is 0 (hold).
    """
    d, d_s, d_i, xi = (np.asarray(x, dtype=float) for x in (d, d_s, d_i, xi))
    beta = np.minimum(1.0, xi * dt / (d_i - d_s))
    gap = d - d_s
    lo = -beta * gap - (1.0 - beta) * np.maximum(d - d_i, 0.0)
    return np.where((gap < 0.0) & (gap > -_SNAP), 0.0, lo)


_NO_PAIRS = np.zeros(0, dtype=np.int64)
#: How far the witness [m] and the normal [chord] may move on a tracked body before its tilt
#: reach is computed again (see :func:`wbik._kernel._tilt_reach`).
_TILT_EPS_P = 0.005
_TILT_EPS_N = 0.05
#: Sign pairs (s1, s2) of the three tilt rows appended to the one replaced by (-1, -1).
_TILT_SIGNS = np.array([[-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
#: Pairs at most this far inside ``d_s`` [m] count as at ``d_s``: their row holds the distance
#: (bound 0) instead of pushing out. It absorbs GJK round-off and the second-order error a
#: linearised step leaves (|dq|^2 terms, micrometres at control rates), which would otherwise
#: be reported as hard rows violated at the start of the next step.
_SNAP = 1e-5
#: GJK/EPA tolerance of the scene's distance queries [m] (coal's default, 1e-6, leaves ~1e-6
#: noise on the distance: too coarse for d_s - 1e-4 guarantees and finite-difference checks).
GJK_TOLERANCE = 1e-9


# ----------------------------------------------------------------------------- scene
class CollisionScene:
    """Convex geometry of one robot plus obstacles, the watched pairs, and their distance rows.

    Build it, add pair groups (:meth:`add_self_collision`, :meth:`add_obstacle`), then call
    :meth:`rows` once per step. :class:`wbik.CollisionAvoidanceTask` wraps one.

    Parameters
    ----------
    robot : wbik.Robot
    convex : bool
        Replace meshes by convex hulls (default). ``False`` keeps the meshes (slow: ~300 us a pair).
    broad_phase : {"motion", "spheres", "none"}
        See the module notes.
    warm_start : {"support", "cached"}
        ``"support"``: coal's persistent solvers only; ``"cached"``: also the cached GJK guess.
    tolerance : float
        GJK/EPA tolerance of the distance queries [m] (default :data:`GJK_TOLERANCE`).

    Attributes
    ----------
    pairs : list of PairInfo
        The watched pairs, in row order of :meth:`distances`.
    in_contact_at_reference : list of (str, str, float)
        Self-collision pairs dropped because they are nearer than their security distance at
        the robot's reference posture (geometry names and that distance [m]); the rows would
        otherwise hold the robot away from its own reference.
    excluded : dict of str to int
        How many candidate self pairs each filter removed ("same joint", "adjacent", "srdf").
    """

    def __init__(
        self,
        robot,
        *,
        convex: bool = True,
        broad_phase: str = "motion",
        warm_start: str = "support",
        tolerance: float = GJK_TOLERANCE,
    ):
        if broad_phase not in ("motion", "spheres", "none"):
            raise InvalidInputError("broad_phase must be 'motion', 'spheres' or 'none'")
        if warm_start not in ("support", "cached"):
            raise InvalidInputError("warm_start must be 'support' or 'cached'")
        if not np.isfinite(tolerance) or tolerance <= 0:
            raise InvalidInputError("tolerance must be finite and > 0 (m)")
        self.tolerance = float(tolerance)
        self.robot = robot
        self.model = robot.model
        self.broad_phase = broad_phase
        self.warm_start = warm_start
        base = (
            convex_collision_model(robot) if convex else list(robot.collision_model.geometryObjects)
        )
        self._robot_objects = base
        self._convex = bool(convex)
        self.n_robot = len(base)
        names = [g.name for g in base]
        frames = self.model.frames
        self.geometry_names = names
        self.link_names = [
            frames[g.parentFrame].name if g.parentFrame < len(frames) else g.name for g in base
        ]
        self.obstacles: list[Obstacle] = []
        self.groups: dict[str, PairGroup] = {}
        self._pairs: list[tuple[int, int, str]] = []  # (geom 1, geom 2 or -1-obstacle, group)
        self._pair_set: set[tuple[int, int]] = set()
        self.pairs: list[PairInfo] = []
        self.in_contact_at_reference: list[tuple[str, str, float]] = []
        self.excluded = {"same joint": 0, "adjacent": 0, "srdf": 0}
        self._built = False
        # Per-geometry data for the motion bounds.
        self._spheres = [bounding_sphere(g.geometry) for g in base]
        self._joint_reach = self._joint_reach_table()

    # ------------------------------------------------------------------ pair groups
    def _group(self, group: PairGroup) -> PairGroup:
        if not isinstance(group, PairGroup):
            raise InvalidInputError("expected a wbik.collision.PairGroup")
        old = self.groups.get(group.name)
        if old is not None and old != group:
            raise InvalidInputError(f"pair group {group.name!r} already exists with other values")
        self.groups[group.name] = group
        return group

    def _select(self, links) -> set[int]:
        """Robot geometries whose link or geometry name matches one of ``links`` (globs)."""
        if links is None or links == "all":
            return set(range(self.n_robot))
        if isinstance(links, str):
            links = [links]
        hits: set[int] = set()
        for pattern in links:
            found = {
                i
                for i in range(self.n_robot)
                if fnmatch.fnmatchcase(self.link_names[i], pattern)
                or fnmatch.fnmatchcase(self.geometry_names[i], pattern)
            }
            if not found:
                raise InvalidInputError(
                    f"no link or collision geometry of {self.robot.name!r} matches {pattern!r}"
                )
            hits |= found
        return hits

    def add_self_collision(
        self,
        group: PairGroup,
        links: Iterable[str] | str | None = None,
        other_links: Iterable[str] | str | None = None,
        *,
        srdf: str | bool | None = None,
        check_reference: bool = True,
    ) -> int:
        """Watch robot-robot pairs; returns how many were added.

        Candidates are the pairs among ``links`` (link or geometry names, glob patterns; all by
        default), or between ``links`` and ``other_links``. Removed: pairs on the same joint or
        on adjacent joints (parent/child), pairs the SRDF disables (``srdf``: a path, ``None``
        for the robot's own, ``False`` for none), and pairs nearer than the group's security
        distance at the reference posture (listed in :attr:`in_contact_at_reference`).
        """
        self._group(group)
        first = self._select(links)
        second = first if other_links is None else self._select(other_links)
        objs = self._robot_objects
        parents = self.model.parents
        cand: list[tuple[int, int]] = []
        seen: set[tuple[int, int]] = set()
        for i in sorted(first):
            for j in sorted(second):
                a, b = (i, j) if i < j else (j, i)
                if a == b or (a, b) in self._pair_set or (a, b) in seen:
                    continue
                seen.add((a, b))
                ja, jb = objs[a].parentJoint, objs[b].parentJoint
                if ja == jb:
                    self.excluded["same joint"] += 1
                elif parents[ja] == jb or parents[jb] == ja:
                    self.excluded["adjacent"] += 1
                else:
                    cand.append((a, b))
        srdf_path = self.robot.srdf if srdf is None else (None if srdf is False else srdf)
        if srdf_path and cand:
            gm = pin.GeometryModel()
            for g in objs:
                gm.addGeometryObject(g)
            for a, b in cand:
                gm.addCollisionPair(pin.CollisionPair(a, b))
            pin.removeCollisionPairs(self.model, gm, str(srdf_path))
            kept = {(cp.first, cp.second) for cp in gm.collisionPairs}
            kept |= {(b, a) for a, b in kept}
            self.excluded["srdf"] += sum(1 for p in cand if p not in kept)
            cand = [p for p in cand if p in kept]
        if check_reference and cand:
            d = _pair_distances(self.model, objs, cand, self.robot.q_ref)
            close = d < group.security_distance
            found = [
                (self.geometry_names[a], self.geometry_names[b], float(dist))
                for (a, b), dist in zip(cand, d)
                if dist < group.security_distance
            ]
            if found:
                self.in_contact_at_reference += found
                listed = ", ".join(f"{a}/{b} ({x * 1e3:.1f} mm)" for a, b, x in found)
                warnings.warn(
                    f"{self.robot.name}: {len(found)} self-collision pair(s) nearer than the "
                    f"security distance {group.security_distance} m at the reference posture "
                    f"are not watched: {listed}",
                    CollisionPairWarning,
                    stacklevel=2,
                )
            cand = [p for p, c in zip(cand, close) if not c]
        for a, b in cand:
            self._add_pair(a, b, group.name)
        return len(cand)

    def add_obstacle(
        self, obstacle: Obstacle, group: PairGroup, links: Iterable[str] | str | None = "all"
    ) -> int:
        """Watch ``obstacle`` against ``links`` (link or geometry names, patterns; "all").

        Geometries fixed to the world (a fixed base's base link) are left out: nothing can move
        them. Returns the number of pairs added.
        """
        if not isinstance(obstacle, Obstacle):
            raise InvalidInputError("add_obstacle: expected a wbik.Obstacle")
        self._group(group)
        if not any(o is obstacle for o in self.obstacles):
            self.obstacles.append(obstacle)
        oid = next(i for i, o in enumerate(self.obstacles) if o is obstacle)
        n = 0
        for i in sorted(self._select(links)):
            if self._robot_objects[i].parentJoint == 0 or (i, -1 - oid) in self._pair_set:
                continue
            self._add_pair(i, -1 - oid, group.name)
            n += 1
        return n

    def _add_pair(self, a: int, b: int, group: str) -> None:
        self._pairs.append((a, b, group))
        self._pair_set.add((a, b))
        nb = self.obstacles[-1 - b].name if b < 0 else self.geometry_names[b]
        lb = self.obstacles[-1 - b].name if b < 0 else self.link_names[b]
        self.pairs.append(PairInfo(self.geometry_names[a], nb, self.link_names[a], lb, group))
        self._built = False

    # ------------------------------------------------------------------ build
    def _joint_reach_table(self) -> dict[tuple[int, int], float]:
        """rho[(j, g)]: bound on the distance from joint j's origin to any point of geometry g."""
        model = self.model
        # Length of the path from each joint's origin to each descendant's origin (any q).
        link = np.array([float(np.linalg.norm(M.translation)) for M in model.jointPlacements])
        extra = np.zeros(model.njoints)
        for jid in range(1, model.njoints):
            extra[jid] = _joint_travel(model, jid)
        table: dict[tuple[int, int], float] = {}
        for g, obj in enumerate(self._robot_objects):
            c, r = self._spheres[g]
            tail = float(np.linalg.norm(obj.placement.act(c))) + r
            chain = list(model.supports[obj.parentJoint])  # root .. parent joint
            acc = tail
            for jid in reversed(chain):
                table[(jid, g)] = acc
                acc += link[jid] + extra[jid]
        return table

    def build(self) -> None:
        """Create the geometry model/data and the per-pair tables (done on first use)."""
        model = self.model
        gm = pin.GeometryModel()
        for g in self._robot_objects:
            gm.addGeometryObject(g)
        self._obstacle_gid = []
        for o in self.obstacles:
            gid = gm.addGeometryObject(pin.GeometryObject(o.name, 0, 0, o.pose, o.geometry))
            self._obstacle_gid.append(gid)
        gids = []
        for a, b, _ in self._pairs:
            gb = self._obstacle_gid[-1 - b] if b < 0 else b
            gm.addCollisionPair(pin.CollisionPair(a, gb))
            gids.append((a, gb))
        self.geom_model = gm
        self.geom_data = gm.createData()
        self._gids = gids
        n = len(self._pairs)
        self._reqs = [self.geom_data.distanceRequests[k] for k in range(n)]
        for req in self._reqs:
            req.gjk_tolerance = self.tolerance
            req.epa_tolerance = self.tolerance
            if self.warm_start == "cached":
                req.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
        self._all_pairs = np.arange(n)
        self._no_rows = (np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, model.nv)), np.zeros(0))
        from wbik import _kernel  # compiled (numba): imported when the first scene is built

        self._kernel = _kernel
        self.cut = 0
        groups = [self.groups[g] for _, _, g in self._pairs]
        self.d_s = np.array([g.security_distance for g in groups])
        self.d_i = np.array([g.influence_distance for g in groups])
        self.xi = np.array([g.xi for g in groups])
        # Tangent columns moving each geometry, and the motion-bound matrix R.
        cols_of = [self._columns(obj.parentJoint) for obj in self._robot_objects]
        nv = model.nv
        self._M1 = np.zeros((n, nv))
        self._M2 = np.zeros((n, nv))
        self._R = np.zeros((n, nv))
        self._obstacle_of = np.full(n, -1)
        for k, (a, b, _) in enumerate(self._pairs):
            ca = cols_of[a]
            cb = set() if b < 0 else cols_of[b]
            for c in ca - cb:
                self._M1[k, c] = 1.0
                self._R[k, c] = self._lever(c, a)
            for c in cb - ca:
                self._M2[k, c] = 1.0
                self._R[k, c] = self._lever(c, b)
            if b < 0:
                self._obstacle_of[k] = -1 - b
        self._pairs_of_obstacle = [
            np.flatnonzero(self._obstacle_of == i) for i in range(len(self.obstacles))
        ]
        # Tilt rows: per pair, the side whose vertices are tracked (the smaller body, +1 first,
        # -1 second, 0 none), its geometry, inflation radius [m] and its vertices' segment in
        # one concatenated table; ``_tilt_span``: a bound on their offset from a witness [m].
        verts = [tilt_vertices(g.geometry) for g in gm.geometryObjects]
        radius = [bounding_sphere(g.geometry)[1] for g in gm.geometryObjects]
        self._tilt_which = np.zeros(n, dtype=int)
        self._tilt_geom = np.zeros(n, dtype=int)
        self._tilt_infl = np.zeros(n)
        self._tilt_start = np.zeros(n, dtype=int)
        self._tilt_count = np.zeros(n, dtype=int)
        self._tilt_span = np.zeros(n)
        segments: dict[int, tuple[int, int, float]] = {}
        tables: list[np.ndarray] = []
        start = 0
        for k, (g1, g2) in enumerate(gids):
            side = 0
            if verts[g1] is None or verts[g2] is None:
                # A smooth or unbounded side: tilts move the nearest points at second order
                # only, except a polytope against a half-space (its vertices then matter).
                if verts[g1] is not None and isinstance(
                    gm.geometryObjects[g2].geometry, coal.Halfspace
                ):
                    side = 1
            else:
                side = 1 if radius[g1] <= radius[g2] else -1
            if not side:
                continue
            g = g1 if side == 1 else g2
            if g not in segments:
                V = np.ascontiguousarray(verts[g][0], dtype=float)
                infl = float(verts[g][1])
                span = 2.0 * float(np.sqrt(((V - V.mean(axis=0)) ** 2).sum(axis=1).max())) + infl
                segments[g] = (start, len(V), span)
                tables.append(V)
                start += len(V)
            self._tilt_which[k] = side
            self._tilt_geom[k] = g
            self._tilt_infl[k] = float(verts[g][1])
            self._tilt_start[k], self._tilt_count[k], self._tilt_span[k] = segments[g]
        self._tilt_V = np.concatenate(tables) if tables else np.zeros((0, 3))
        self._tilt_V2 = np.einsum("ij,ij->i", self._tilt_V, self._tilt_V)
        self._tiltable = self._tilt_span > 0.0
        rot = np.zeros(nv)
        for jid in range(1, model.njoints):
            jm = model.joints[jid]
            kind = joint_kind(jm)
            if kind in ("revolute", "spherical", "other"):
                rot[jm.idx_v : jm.idx_v + jm.nv] = 1.0
            elif kind == "free_flyer":
                rot[jm.idx_v + 3 : jm.idx_v + 6] = 1.0
            elif kind == "planar":
                rot[jm.idx_v + 2] = 1.0
        self._rot_cols = (self._M1 + self._M2) * rot  # rotational coordinates moving a pair
        self._relmask = self._M1 - self._M2  # omega_1 - omega_2 = Jw * relmask
        # Per-step scratch of rows_into (pairs that got rows: witness, normal; candidates).
        self._cand_buf = np.zeros(n, dtype=np.int64)
        self._Po = np.zeros((n, 3))
        self._No = np.zeros((n, 3))
        self._need = np.zeros(n, dtype=np.int64)
        self._idx_out = np.zeros(0, dtype=np.int64)
        self._d_out = np.zeros(0)
        self._inf_thr = np.full(n, np.inf)
        self._hold = self.d_s - _SNAP  # correction_rows: pairs deeper than this get a row
        _place_somewhere(model, gm, self.geom_data)  # no identity rotation: checks the views
        self._placements = _placement_view(self.geom_data)
        # Queries in one call (pinocchio.computeDistances over the active pairs), results read
        # in place; None: one Python call per query (see _distance_views).
        self._results = _distance_views(gm, self.geom_data, min(n, 8))
        self._active = np.zeros(n, dtype=np.bool_)
        self._on = np.zeros(n, dtype=np.int64)
        self._off = np.zeros(n, dtype=np.int64)
        self._found = np.zeros(n)
        self._PN = np.zeros((2 * n, 3))
        self.geom_data.deactivateAllCollisionPairs()
        self._obstacle_version = [-1] * len(self.obstacles)
        self._obstacle_velocity_version = [o.velocity_version for o in self.obstacles]
        self._obstacle_pose = [o.pose for o in self.obstacles]
        self._reset_broad_phase()
        # Bounding spheres in the placement frames, for broad_phase="spheres".
        centers = [self._spheres[g][0] for g in range(self.n_robot)]
        radii = [self._spheres[g][1] for g in range(self.n_robot)]
        for o in self.obstacles:
            centers.append(o._center)
            radii.append(o.radius)
        self._sphere_c = np.array(centers) if centers else np.zeros((0, 3))
        self._centers = np.zeros_like(self._sphere_c)
        self._sphere_r = np.array(radii)
        self._pair_g1 = np.array([g for g, _ in gids], dtype=int)
        self._pair_g2 = np.array([g for _, g in gids], dtype=int)
        self._sphere_geoms = sorted(set(self._pair_g1.tolist()) | set(self._pair_g2.tolist()))
        self._halfspace_pairs = np.array(
            [
                isinstance(gm.geometryObjects[int(g)].geometry, coal.Halfspace)
                for g in self._pair_g2
            ],
            dtype=bool,
        )
        self._built = True

    # ------------------------------------------------------------------ pickling and copies
    #: What cannot travel: Pinocchio and coal objects, in-place views of their memory, the
    #: compiled module. ``__setstate__`` makes them again.
    _NATIVE = frozenset(
        ("model", "_robot_objects", "geom_model", "geom_data", "_reqs", "_placements",
         "_results", "_kernel")
    )  # fmt: skip

    def __getstate__(self) -> dict:
        """Pickling and ``copy.deepcopy`` carry the pairs, the obstacles and every piece of
        per-step state (broad-phase bounds, last distances, the dt-dependent and tilt-reach
        caches, and coal's GJK warm start: the initial guess and support-function hint each
        query leaves in its pair's ``DistanceRequest``), not the geometry model and data,
        which the copy builds again from the same geometry and pairs: it then computes the
        very rows the original would."""
        state = {k: v for k, v in self.__dict__.items() if k not in self._NATIVE}
        if self._built:
            state["_gjk_warm"] = [
                (np.array(r.cached_gjk_guess), np.array(r.cached_support_func_guess))
                for r in self._reqs
            ]
        return state

    def __setstate__(self, state: dict) -> None:
        warm = state.pop("_gjk_warm", None)
        self.__dict__.update(state)
        robot = self.robot
        self.model = robot.model
        self._robot_objects = (
            convex_collision_model(robot)
            if self._convex
            else list(robot.collision_model.geometryObjects)
        )
        if self._built:
            self.build()  # the geometry model/data, requests and views; per-step state reset
            # build() deactivated every pair in its new data (as _active says): the rest back.
            self.__dict__.update({k: v for k, v in state.items() if k != "_active"})
            for req, (guess, hint) in zip(self._reqs, warm):
                req.cached_gjk_guess = guess
                req.cached_support_func_guess = hint

    def _reset_broad_phase(self) -> None:
        n = len(self._pairs)
        self._low = np.full(n, -np.inf)  # lower bound on each pair's distance; -inf: query
        self._dist = np.full(n, np.nan)
        self._q_last: np.ndarray | None = None
        #: Pair indices that got rows in the last :meth:`rows`, each once.
        self.last_hits = _NO_PAIRS
        self._reach_dt: float | None = None
        self.queries = 0  # narrow-phase queries in the last step
        self.failures = 0  # queries that failed even when retried (pair left without a row)

    def _columns(self, jid: int) -> set[int]:
        cols: set[int] = set()
        for j in self.model.supports[jid]:
            if j == 0:
                continue
            jm = self.model.joints[j]
            cols.update(range(jm.idx_v, jm.idx_v + jm.nv))
        return cols

    def _lever(self, col: int, g: int) -> float:
        """Bound on |d(distance)/d q_col| for a point of geometry g (m per rad, or 1 per m)."""
        model = self.model
        jid = next(
            j
            for j in range(1, model.njoints)
            if model.joints[j].idx_v <= col < model.joints[j].idx_v + model.joints[j].nv
        )
        jm = model.joints[jid]
        kind = joint_kind(jm)
        rho = self._joint_reach[(jid, g)]
        off = col - jm.idx_v
        if kind in ("prismatic", "translation"):
            return 1.0
        if kind == "free_flyer":
            return 1.0 if off < 3 else rho
        if kind == "planar":
            return 1.0 if off < 2 else rho
        if kind in ("revolute", "spherical"):
            return rho
        return 1.0 + rho  # another joint type: any point moves at most this per unit

    # ------------------------------------------------------------------ per step
    def _sync_obstacles(self) -> None:
        """Move the obstacles' placements and shrink their pairs' slack by the displacement.

        A changed obstacle velocity also invalidates the per-dt reach cache.
        """
        for i, o in enumerate(self.obstacles):
            if o.version == self._obstacle_version[i]:
                continue
            self._obstacle_version[i] = o.version
            if o.velocity_version != self._obstacle_velocity_version[i]:
                self._obstacle_velocity_version[i] = o.velocity_version
                self._reach_dt = None  # the reach per step depends on the velocity
            new = o._pose
            self.geom_model.geometryObjects[self._obstacle_gid[i]].placement = new
            old = self._obstacle_pose[i]
            self._obstacle_pose[i] = pin.SE3(new)
            ks = self._pairs_of_obstacle[i]
            if not ks.size:
                continue
            theta = float(np.linalg.norm(pin.log3(old.rotation.T @ new.rotation)))
            shift = float(np.linalg.norm(new.translation - old.translation))
            if theta > 0.0:
                shift = shift + theta * o.reach  # inf for a turned half-space: query again
            self._low[ks] -= shift

    def _threshold(self, dt: float) -> np.ndarray:
        """Distance [m] under which a pair needs a row for a step of dt.

        ``max(d_i, d_s + reach)``, reach being the most the pair's distance can shrink in one
        step at the robot's velocity limits (and the obstacle's known velocity): a pair beyond
        it can neither enter the damper band nor get through ``d_s`` before the next step.
        Everything that depends on dt only (the damper rates ``beta``, the most relative
        rotation ``theta`` of each pair in one step, the tilt gate) is cached with it.
        """
        if self._reach_dt != dt:
            vmax = np.minimum(self.robot.velocity_limit * dt, _BIG)
            reach = self._R @ vmax
            theta = self._rot_cols @ vmax
            self._moving = []
            for i, o in enumerate(self.obstacles):
                v = o._velocity
                if v.any():
                    ks = self._pairs_of_obstacle[i]
                    spin = float(np.linalg.norm(v[3:]))
                    reach[ks] += dt * (float(np.linalg.norm(v[:3])) + spin * min(o.reach, _BIG))
                    theta[ks] += dt * spin
                    self._moving.append(o)
            self._reach_cache = np.maximum(self.d_i, self.d_s + reach)
            self._thr_list = self._reach_cache.tolist()
            self._beta = np.minimum(1.0, self.xi * dt / (self.d_i - self.d_s))
            self._damper = np.column_stack((self.d_s, self.d_i, self._beta))
            # Most relative rotation of each pair's bodies in one step [rad].
            self._theta = np.minimum(theta, np.pi)
            # Worst first-order error of a single witness row under that rotation [m], and the
            # distance under which a pair's margin after the step, (1 - beta)(d - d_s), may
            # be smaller than it: only those pairs are examined for tilt rows.
            gate = self._tilt_span * self._theta
            with np.errstate(divide="ignore", invalid="ignore"):  # beta = 1: no margin left
                under = self.d_s + gate / (1.0 - self._beta)
            self._tilt_under = np.where(self._tiltable, np.minimum(self.d_i, under), -np.inf)
            # Per-pair tilt reach cache (see _tilt_rows): it depends on theta.
            npairs = len(self.d_s)
            self._tilt_B = np.zeros((npairs, 3, 2))
            self._tilt_reach_of = np.zeros(npairs)
            self._tilt_ok = np.zeros(npairs, dtype=np.bool_)
            self._reach_dt = dt
        return self._reach_cache

    def _candidates(self, configuration, thr: np.ndarray) -> np.ndarray:
        """Pairs whose distance must be queried: those the broad phase cannot prove far."""
        if self.broad_phase == "none":
            return self._all_pairs
        if self.broad_phase == "spheres":
            return self._sphere_candidates(thr)
        q = configuration.q
        if self._q_last is None:
            self._q_last = q.copy()
            return (self._low <= thr).nonzero()[0]
        step = pin.difference(self.model, self._q_last, q)
        self._q_last[:] = q
        c = self._kernel.advance_bounds(self._low, self._R, step, thr, self._cand_buf)
        return self._cand_buf[:c]

    def _sphere_candidates(self, thr: np.ndarray) -> np.ndarray:
        oMg = self.geom_data.oMg
        centers = self._centers
        for g in self._sphere_geoms:
            M = oMg[g]
            centers[g] = M.rotation @ self._sphere_c[g] + M.translation
        c1, c2 = centers[self._pair_g1], centers[self._pair_g2]
        gap = np.sqrt(((c1 - c2) ** 2).sum(axis=1))
        gap -= self._sphere_r[self._pair_g1]
        gap -= np.where(self._halfspace_pairs, 0.0, self._sphere_r[self._pair_g2])
        if self._halfspace_pairs.any():
            gm = self.geom_model
            for k in np.flatnonzero(self._halfspace_pairs):
                hs = gm.geometryObjects[int(self._pair_g2[k])].geometry
                M = oMg[int(self._pair_g2[k])]
                n = M.rotation @ hs.n
                off = hs.d + n @ M.translation
                gap[k] = n @ c1[k] - off - self._sphere_r[self._pair_g1[k]]
        return np.flatnonzero(gap <= thr)

    def rows(self, configuration, dt: float, max_rows: int | None = None, max_tilt: int = 0):
        """Distance rows at ``configuration`` for a step of ``dt`` seconds.

        Returns ``(index, d, J, lo)``: for each row, its pair index and distance [m], the rows
        (r, nv) of ``d(distance)/d(dq)`` [m per unit of dq] and their lower bounds [m]
        (``J dq >= lo``). Only pairs nearer than their threshold (see :meth:`_threshold`) get a
        row; at most ``max_rows`` of them, the nearest by ``d - d_s`` (:attr:`cut` says how
        many were left out). Of those, the ``max_tilt`` nearest whose single row could be off
        by more than their margin under a tilt get four tilt rows instead of one (see
        :meth:`_tilt_rows`), so at most ``max_rows + 3 max_tilt`` rows come back. Kinematics
        (joint placements and WORLD joint Jacobians) must be up to date in
        ``configuration.data``, as ``Configuration.update`` leaves them.
        """
        if not self._built:
            self.build()
        cap = len(self._pairs) if max_rows is None else min(max_rows, len(self._pairs))
        J = np.empty((cap + 3 * max_tilt, self.model.nv))
        lo = np.empty(cap + 3 * max_tilt)
        t = self.rows_into(configuration, dt, J, lo, max_rows, max_tilt)
        if not t:
            return self._no_rows
        return self._idx_out[:t].copy(), self._d_out[:t].copy(), J[:t], lo[:t]

    def rows_into(
        self, configuration, dt: float, J: np.ndarray, lo: np.ndarray,
        max_rows: int | None = None, max_tilt: int = 0,
    ) -> int:  # fmt: skip
        """:meth:`rows` written into ``J[:t]`` and ``lo[:t]`` (C-ordered, at least ``max_rows +
        3 max_tilt`` rows); returns ``t``. The rows' pairs and distances are then
        ``last_index[:t]`` and ``last_distance[:t]`` (valid until the next call).

        The hot path of :class:`wbik.CollisionAvoidanceTask`: one call for the queries (see the
        module notes), the rest (bounds, the cut to ``max_rows``, rows, tilt rows) compiled.
        """
        if not self._built:
            self.build()
        n = len(self._pairs)
        rows_needed = (n if max_rows is None else min(max_rows, n)) + 3 * max_tilt
        if (
            J.ndim != 2
            or J.shape[0] < rows_needed
            or J.shape[1] != self.model.nv
            or lo.shape != J.shape[:1]
        ):
            # The compiled rows write without bounds checks: refuse a short block up front.
            raise InvalidInputError(
                f"rows_into: J must be ({rows_needed} or more, {self.model.nv}) and lo its rows, got "
                f"J {J.shape} and lo {lo.shape}"
            )
        model, data = self.model, configuration.data
        gm, gd = self.geom_model, self.geom_data
        if self.obstacles:
            self._sync_obstacles()
        thr = self._threshold(dt)
        if self.broad_phase == "spheres":
            pin.updateGeometryPlacements(model, data, gm, gd)
            cand = self._candidates(configuration, thr)
        else:
            cand = self._candidates(configuration, thr)
            if cand.size:  # the motion bound needs no placements: only queries do
                pin.updateGeometryPlacements(model, data, gm, gd)
        if self._idx_out.size < J.shape[0]:
            self._idx_out = np.zeros(J.shape[0], dtype=np.int64)
            self._d_out = np.zeros(J.shape[0])
        self.queries = cand.size
        self.cut = 0
        if not cand.size:
            self.last_hits = _NO_PAIRS
            return 0
        h = -1
        if self._results is not None and self.warm_start == "support":
            h = self._query_all(cand, thr)
        if h >= 0:
            D, PN = self._found[: cand.size], self._PN[: 2 * h]
        else:  # one query at a time (cached GJK guesses, or a query to repeat)
            cand, D, PN = self._query_each(cand)
        m, self.cut, c = self._kernel.collision_block(
            cand, D, PN, thr, self._low, self._dist, self.d_s, data.J, self._relmask,
            self._damper, _SNAP, n if max_rows is None else max_rows, self._tilt_under, J, lo,
            self._idx_out, self._d_out, self._Po, self._No, self._need,
        )  # fmt: skip
        self.last_hits = self._idx_out[:m]  # the pairs with rows, each once (scratch)
        if not m:
            return 0
        if self._moving:
            idx = self.last_hits
            p2 = self._Po[:m] + self._d_out[:m, None] * self._No[:m]
            lo[:m] -= dt * self._obstacle_approach(idx, p2, self._No[:m])
        if max_tilt > 0 and c:
            return m + self._tilt_rows(data, m, c, J, lo, max_tilt)
        return m

    @property
    def last_index(self) -> np.ndarray:
        """Pair index of each row of the last :meth:`rows_into` (scratch: copy to keep)."""
        return self._idx_out

    @property
    def last_distance(self) -> np.ndarray:
        """Distance [m] of each row of the last :meth:`rows_into` (scratch: copy to keep)."""
        return self._d_out

    def _query_all(self, cand: np.ndarray, thr: np.ndarray) -> int:
        """Query the pairs ``cand`` in one call; their distances go to ``_found`` and the
        witness point and normal of those nearer than ``thr`` to ``_PN``. Returns how many
        those are, or -1 when a query must be repeated (see :meth:`_query_each`)."""
        gd, kernel = self.geom_data, self._kernel
        a, b = kernel.activation_changes(cand, self._active, self._on, self._off)
        for k in self._on[:a].tolist():
            gd.activateCollisionPair(k)
        for k in self._off[:b].tolist():
            gd.deactivateCollisionPair(k)
        pin.computeDistances(self.geom_model, gd)
        Dv, Nv, Pv = self._results
        return kernel.read_results(cand, Dv, Nv, Pv, thr, _HUGE, self._found, self._PN)

    def _query_each(self, cand: np.ndarray):
        """``(cand, D, PN)`` from one query per pair: distances, and the first witness point and
        normal (two rows of ``PN``) of each pair nearer than its threshold. A failed query is
        repeated (:meth:`_retry`); a pair that keeps failing is left out (and counted in
        :attr:`failures`): its bound stays low, so it is asked again next step."""
        gm, gd = self.geom_model, self.geom_data
        compute, huge, thr_list = pin.computeDistance, _HUGE, self._thr_list
        reqs = self._reqs if self.warm_start == "cached" else None
        found: list[float] = []
        pn: list[np.ndarray] = []
        failed: list[int] = []
        cand_list = cand.tolist()
        for k in cand_list:
            res = compute(gm, gd, k)
            if reqs is not None:
                reqs[k].updateGuess(res)
            d = res.min_distance
            if not -huge < d < huge:  # EPA gave up (seen deep in penetration): ask again
                res = self._retry(k)
                if res is None:
                    failed.append(k)
                    continue
                d = res.min_distance
            found.append(d)
            if d < thr_list[k]:
                pn.append(res.getNearestPoint1())
                pn.append(res.normal)
        if failed:
            self.failures += len(failed)
            cand = np.array([k for k in cand_list if k not in failed], dtype=np.int64)
        return cand, np.array(found), np.array(pn) if pn else self._Po[:0]

    def _retry(self, k: int):
        """A valid distance result for pair k after a failed query, or None.

        coal's EPA occasionally returns ``-DBL_MAX`` (and witness points near 1e307) for a
        penetrating pair with the support hints carried over from the last step; the same
        query again, or a fresh ``coal.distance``, usually succeeds.
        """
        gm, gd = self.geom_model, self.geom_data
        res = pin.computeDistance(gm, gd, k)
        if -_HUGE < res.min_distance < _HUGE:
            return res
        g1, g2 = self._gids[k]
        M1, M2 = gd.oMg[g1], gd.oMg[g2]
        req = coal.DistanceRequest()
        req.gjk_tolerance = req.epa_tolerance = self.tolerance
        out = coal.DistanceResult()
        coal.distance(
            gm.geometryObjects[g1].geometry,
            coal.Transform3s(M1.rotation, M1.translation),
            gm.geometryObjects[g2].geometry,
            coal.Transform3s(M2.rotation, M2.translation),
            req,
            out,
        )
        return out if -_HUGE < out.min_distance < _HUGE else None

    def _tilt_rows(self, data, m: int, c: int, J, lo, max_tilt: int) -> int:
        r"""Add the rows that also bound tilts, for near polytope pairs whose margin is thin.

        One witness row is exact to first order only while the same feature stays nearest. A
        face nearly parallel to the other body (a box on a table) breaks that: tilting it by
        :math:`\delta\theta` lowers another vertex by up to :math:`\rho |\delta\theta_\perp|`,
        a first-order error that a solver exploits (chattering, creeping through ``d_s``).
        With the separating plane attached to one body, every vertex v of the other (within
        ``rho`` of the witness sideways, among those that one step's rotation could bring
        level) changes its clearance by

        .. math:: \Delta g_v = \Delta d_{witness} - (\delta\theta_1 - \delta\theta_2)
                  \cdot ((v - p) \times n) \ \ge\ \Delta d_{witness}
                  - \rho\,(|t_1 \cdot \delta\theta| + |t_2 \cdot \delta\theta|),

        kept by the four sign combinations of :math:`\pm t_1 \pm t_2` (t1, t2 spanning the
        plane); the witness row is their mean, so it is replaced by one of them and three are
        appended. ``rho`` is 0 for a vertex (point) contact, where the row is left single.

        The tracked body is the smaller one, as its :func:`tilt_vertices` (at most 64 points
        and an inflation radius). A vertex counts when the depth it would have to climb to
        the witness plane is at most ``theta |v - p|`` (theta: the most relative rotation of
        the pair in one step at the velocity limits), and ``rho`` is the largest ``|v - p|``
        among those (an upper bound on the sideways offset). That reach is cached per pair
        and reused while the witness and the normal stay within :data:`_TILT_EPS_P` and
        :data:`_TILT_EPS_N` on the tracked body (:func:`wbik._kernel._tilt_reach` counts every vertex that
        could be near within those tolerances, and the witness's displacement is added).

        Gate: after a step that keeps the witness row, the distance is at least
        ``d - beta (d - d_s) - rho theta``, so pairs with ``(1 - beta)(d - d_s) >= rho
        theta`` need no tilt rows; pairs are first screened with ``rho_max``, the diameter of
        the tracked body, then with their own ``rho``; the others, inside ``d_i``, get tilt
        rows, nearest first, up to ``max_tilt`` of them.

        Here ``need[:c]`` holds those candidates (rows of the ``m`` witness rows), nearest
        first; the tilt rows go after row ``m``. Returns how many were added.
        """
        table = self._placements
        if table is None:  # oMg's storage could not be read in place: copy it
            table = _placement_rows(self.geom_data.oMg)
            table.flags.writeable = False  # the type the compiled rows know (the view's)
        return self._kernel.tilt_rows(
            self._need[:c], m, table, self._tilt_geom, self._idx_out, self._d_out, lo, J,
            self._Po, self._No, self._tilt_which, self._theta, self._beta, self.d_s,
            self._relmask, data.J, self._tilt_V, self._tilt_V2, self._tilt_start,
            self._tilt_count, self._tilt_infl, self._tilt_B, self._tilt_reach_of,
            self._tilt_ok, max_tilt, _TILT_EPS_P, _TILT_EPS_N, _TILT_SIGNS,
        )  # fmt: skip

    def correction_rows(self, configuration, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``J`` and targets ``d_s - d`` [m] of the pairs ``idx`` now deeper than the hold
        band inside ``d_s`` (see :meth:`CollisionAvoidanceTask.correction_rows`)."""
        gm, gd = self.geom_model, self.geom_data
        if self._q_last is not None:
            # The broad phase's motion bound, d(q + dq) >= d(q) - R |dq|: a pair that cannot
            # have come within the hold band of d_s needs no query.
            step = pin.difference(self.model, self._q_last, configuration.q)
            c = self._kernel.may_be_under(
                idx, self._dist, self._R, step, self._hold, self._cand_buf
            )
            if not c:
                return self._no_rows[2], self._no_rows[1]
            idx = self._cand_buf[:c]
        if self.obstacles:
            self._sync_obstacles()
        pin.updateGeometryPlacements(self.model, configuration.data, gm, gd)
        ks, pts, normals, dists = [], [], [], []
        for k in idx.tolist():
            res = pin.computeDistance(gm, gd, k)
            if not -_HUGE < res.min_distance < _HUGE:
                res = self._retry(k)
                if res is None:
                    continue
            if self.d_s[k] - res.min_distance > _SNAP:
                ks.append(k)
                pts.append(res.getNearestPoint1())
                normals.append(res.normal)
                dists.append(res.min_distance)
        if not ks:
            return np.zeros((0, self.model.nv)), np.zeros(0)
        if hasattr(configuration, "_ensure_jacobians"):  # a solver's placements-only scratch
            configuration._ensure_jacobians()
        m = len(ks)
        J, lo, d = np.empty((m, self.model.nv)), np.empty(m), np.array(dists)
        self._kernel.distance_rows(  # the pairs' distance rows (their bounds unused)
            np.array(ks), np.array(pts), np.array(normals), d, configuration.data.J,
            self._relmask, self._damper, _SNAP, J, lo,
        )  # fmt: skip
        return J, self.d_s[ks] - d

    def exact_rows(self, configuration, dt: float = 1.0):
        """Rows of every pair (no broad phase, no reach gating, no cut; tests and reports).

        Same return as :meth:`rows`; the broad phase starts over afterwards.
        """
        if not self._built:
            self.build()
        if self.obstacles:
            self._sync_obstacles()
        gm, gd = self.geom_model, self.geom_data
        pin.updateGeometryPlacements(self.model, configuration.data, gm, gd)
        self._threshold(dt)
        n = len(self._pairs)
        if not n:
            return self._no_rows
        PN = np.empty((2 * n, 3))
        D = np.empty(n)
        for k in range(n):
            res = self._valid(k)
            D[k] = res.min_distance
            PN[2 * k] = res.getNearestPoint1()
            PN[2 * k + 1] = res.normal
        J, lo = np.empty((n, self.model.nv)), np.empty(n)
        # Own outputs: the last step's rows (rows_into's scratch) stay readable.
        self._kernel.collision_block(
            self._all_pairs, D, PN, self._inf_thr, self._low, self._dist, self.d_s,
            configuration.data.J, self._relmask, self._damper, _SNAP, n, self._tilt_under,
            J, lo, np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 3)), np.empty((n, 3)),
            np.empty(n, dtype=np.int64),
        )  # fmt: skip
        if self._moving:
            P, N = PN[0::2], PN[1::2]
            lo -= dt * self._obstacle_approach(self._all_pairs, P + D[:, None] * N, N)
        self._low[:] = -np.inf  # the broad phase starts over
        self._q_last = None
        return self._all_pairs.copy(), D, J, lo

    def _obstacle_approach(self, idx: np.ndarray, p2: np.ndarray, n: np.ndarray) -> np.ndarray:
        """n . (velocity of the obstacle's witness point) [m/s] for each row (0 for self pairs)."""
        out = np.zeros(len(idx))
        for r, k in enumerate(idx.tolist()):
            oid = self._obstacle_of[k]
            if oid < 0:
                continue
            o = self.obstacles[oid]
            v = o._velocity
            if not v.any():
                continue
            u = v[:3] + np.cross(v[3:], p2[r] - o._pose.translation)
            out[r] = n[r] @ u
        return out

    # ------------------------------------------------------------------ exact queries
    def _query(self, configuration, k: int):
        if not self._built:
            self.build()
        if self.obstacles:
            self._sync_obstacles()
        gm, gd = self.geom_model, self.geom_data
        pin.updateGeometryPlacements(self.model, configuration.data, gm, gd)
        return self._valid(int(k))

    def _valid(self, k: int):
        """Distance result of pair k, retried when coal fails (RuntimeError if it keeps failing)."""
        res = pin.computeDistance(self.geom_model, self.geom_data, k)
        if -_HUGE < res.min_distance < _HUGE:
            return res
        res = self._retry(k)
        if res is None:
            raise RuntimeError(f"coal could not compute the distance of pair {self.pairs[k]}")
        return res

    def distances(self, configuration) -> np.ndarray:
        """Exact distance [m] of every watched pair (no broad phase), in :attr:`pairs` order."""
        if not self._built:
            self.build()
        if self.obstacles:
            self._sync_obstacles()
        gm, gd = self.geom_model, self.geom_data
        pin.updateGeometryPlacements(self.model, configuration.data, gm, gd)
        return np.array([self._valid(k).min_distance for k in range(len(self._pairs))])

    def witness(self, configuration, k: int):
        """``(d, p1, p2, n)`` of pair ``k``: distance [m], witness points on the first and
        second body and the unit normal from the first to the second (world frame)."""
        res = self._query(configuration, k)
        return (
            res.min_distance,
            np.array(res.getNearestPoint1()),
            np.array(res.getNearestPoint2()),
            np.array(res.normal),
        )


def _placement_rows(oMg) -> np.ndarray:
    """(n, 12) copy of the placements ``oMg``: each rotation column-major, then translation."""
    return np.array(
        [np.concatenate((M.rotation.ravel(order="F"), M.translation)) for M in oMg]
    ).reshape(len(oMg), 12)


def _place_somewhere(model, gm, gd) -> None:
    """Geometry placements at a fixed configuration with no identity rotation (view checks)."""
    data = model.createData()
    q = pin.integrate(model, pin.neutral(model), np.random.default_rng(7).uniform(-1, 1, model.nv))
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, gm, gd)


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def _in_place(items, i: int, field: str) -> bool:
    """Whether ``items[i].field`` is a view of Pinocchio's or coal's own memory (the same
    address on each read, owning no data) rather than a copy."""
    a, b = getattr(items[i], field), getattr(items[i], field)
    return not a.flags.owndata and not b.flags.owndata and _address(a) == _address(b)


def _strided(address: int, shape: tuple[int, ...], strides: tuple[int, ...]) -> np.ndarray:
    """A read-only array over memory that Pinocchio owns (valid while its GeometryData lives).

    Used only for layouts checked against Pinocchio's and coal's own accessors first.
    """
    span = (shape[0] - 1) * strides[0] + 8 * (shape[1] if len(shape) > 1 else 1)
    raw = np.frombuffer((ctypes.c_char * span).from_address(address), dtype=np.float64)
    view = np.lib.stride_tricks.as_strided(raw, shape=shape, strides=strides)
    view.flags.writeable = False
    return view


def _placement_view(gd) -> np.ndarray | None:
    """A read-only (n, 12) view of ``gd.oMg``'s own storage, laid out as
    :func:`_placement_rows` (so the compiled tilt rows read the tracked bodies' poses without
    one Python call each), or None when Pinocchio's storage does not have that layout.

    ``SE3.rotation`` is a view into the vector's element (Eigen, column-major 3x3, then the
    translation): the layout is checked once against the copies, at placements with no
    identity rotation (:func:`_place_somewhere`); ``gd`` never resizes the vector.
    """
    oMg = gd.oMg
    n = len(oMg)
    if n == 0:
        return None
    if not all(_in_place(oMg, i, f) for i in range(min(n, 2)) for f in ("rotation", "translation")):
        return None
    first = oMg[0].rotation
    start = _address(first)
    stride = _address(oMg[1].rotation) - start if n > 1 else 96
    if (
        not first.flags.f_contiguous or _address(oMg[0].translation) - start != 72
        or not 96 <= stride <= 4096 or stride % 8
    ):  # fmt: skip
        return None
    table = _strided(start, (n, 12), (stride, 8))
    return table if np.array_equal(table, _placement_rows(oMg)) else None


def _distance_views(gm, gd, checks: int):
    """``(D, N, P)``: read-only views (n,), (n, 3), (n, 3) of the distance, normal and first
    witness point in ``gd.distanceResults`` (coal's DistanceResult, one per pair), or None.

    ``DistanceResult.normal`` is a view into the vector's element; the distance and the
    witness point are found next to it, and every offset is checked against coal's accessors
    on ``checks`` queried pairs. Queries then run in one ``pinocchio.computeDistances`` over
    the active pairs, and the compiled rows read the results in place.
    """
    n = len(gm.collisionPairs)
    if n < 3 or checks < 1:  # the checks read interior elements only (in bounds either side)
        return None
    results = gd.distanceResults
    if not all(_in_place(results, i, "normal") for i in (0, 1)):
        return None
    base = _address(results[0].normal)
    stride = _address(results[1].normal) - base
    if not 56 <= stride <= 4096 or stride % 8:
        return None
    picks = sorted(set(np.linspace(1, n - 2, min(n - 2, checks)).astype(int).tolist()))
    queried = [(k, pin.computeDistance(gm, gd, k)) for k in picks]
    if any(not -_HUGE < r.min_distance < _HUGE for _, r in queried):
        return None

    def offset(read) -> int | None:
        """Offset (in doubles, from the normal) of the field that ``read`` returns."""
        width = np.atleast_1d(read(queried[0][1])).size
        for j in range(-(stride // 8) + 1, stride // 8 - width + 1):
            if all(
                np.array_equal(
                    np.frombuffer((ctypes.c_double * width).from_address(
                        base + k * stride + 8 * j), dtype=np.float64),
                    np.atleast_1d(read(r)),
                )
                for k, r in queried
            ):  # fmt: skip
                return j
        return None

    j_d = offset(lambda r: r.min_distance)
    j_p = offset(lambda r: r.getNearestPoint1())
    if j_d is None or j_p is None or offset(lambda r: r.normal) != 0:
        return None
    D = _strided(base + 8 * j_d, (n,), (stride,))
    N = _strided(base, (n, 3), (stride, 8))
    P = _strided(base + 8 * j_p, (n, 3), (stride, 8))
    return D, N, P


_KINDS = [
    (re.compile(r"^JointModel(R[XYZ]|RUB[XYZ]|RevoluteUnaligned|RevoluteUnboundedUnaligned)$"),
     "revolute"),
    (re.compile(r"^JointModel(P[XYZ]|PrismaticUnaligned)$"), "prismatic"),
    (re.compile(r"^JointModelTranslation$"), "translation"),
    (re.compile(r"^JointModelFreeFlyer$"), "free_flyer"),
    (re.compile(r"^JointModelPlanar$"), "planar"),
    (re.compile(r"^JointModelSpherical(ZYX)?$"), "spherical"),
]  # fmt: skip


def joint_kind(joint) -> str:
    """ "revolute", "prismatic", "translation", "free_flyer", "planar", "spherical" or "other"."""
    name = joint.shortname()
    for pattern, kind in _KINDS:
        if pattern.match(name):
            return kind
    return "other"


def _joint_travel(model: pin.Model, jid: int) -> float:
    """Bound on how far joint jid's own motion moves its output origin [m] (prismatic travel)."""
    jm = model.joints[jid]
    kind = joint_kind(jm)
    if kind in ("prismatic", "translation"):
        lo = model.lowerPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
        hi = model.upperPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
        span = float(np.sqrt((np.maximum(np.abs(lo), np.abs(hi)) ** 2).sum()))
        return span if np.isfinite(span) and span < 1e6 else math.inf
    if kind in ("revolute", "spherical"):
        return 0.0
    return math.inf  # free-flyer, planar, anything else: unbounded


def _pair_distances(model, objects, pairs, q) -> np.ndarray:
    """Distances of robot pairs at configuration q, through a throw-away geometry model."""
    gm = pin.GeometryModel()
    for g in objects:
        gm.addGeometryObject(g)
    for a, b in pairs:
        gm.addCollisionPair(pin.CollisionPair(a, b))
    data = model.createData()
    gd = gm.createData()
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    return np.array([pin.computeDistance(gm, gd, k).min_distance for k in range(len(pairs))])
