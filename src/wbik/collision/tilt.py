"""The bodies the tilt rows track: their vertices, and the tolerances of the reach cache.

* :func:`contact_vertices` and :func:`tilt_vertices`: the points of a body whose nearest ones
  can carry a contact (large hulls reduced to :data:`TILT_VERTICES` points).
* :func:`tilt_tables`: per pair, the side whose vertices are tracked and their segment in
  one concatenated table (what the native tilt rows read).
* :data:`TILT_EPS_P`, :data:`TILT_EPS_N`, :data:`TILT_SIGNS`: the reach cache's tolerances
  and the sign pairs of the tilt rows.

The derivation of the tilt rows is in ``docs/collision.md`` ("Tilt rows").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import coal
import numpy as np

from wbik.collision.geometry import bounding_sphere, points_vector

if TYPE_CHECKING:
    import pinocchio as pin

#: How far the witness [m] and the normal [chord] may move on a tracked body before its tilt
#: reach is computed again (see :meth:`wbik.collision.rows.RowBuilder.tilt_rows`).
TILT_EPS_P = 0.005
TILT_EPS_N = 0.05
#: Sign pairs (s1, s2) of the three tilt rows appended to the one replaced by (-1, -1).
TILT_SIGNS = np.array([[-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])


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
        hull = coal.ConvexBase.convexHull(points_vector(W), False, "Qt")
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


class TiltTables(NamedTuple):
    """Per pair (arrays of the pair count): the tracked side (+1 first, -1 second, 0 none),
    its geometry index, inflation radius [m], the segment ``start:start + counts`` of its
    vertices in ``V`` and ``span`` (a bound on their offset from a witness [m]); ``V`` (v, 3)
    every tracked geometry's vertices once, ``V2`` their squared norms."""

    which: np.ndarray
    geom: np.ndarray
    infl: np.ndarray
    start: np.ndarray
    counts: np.ndarray
    span: np.ndarray
    V: np.ndarray
    V2: np.ndarray


def tilt_tables(gm: pin.GeometryModel, gids: Sequence[tuple[int, int]]) -> TiltTables:
    """The tilt rows' tables of the pairs ``gids`` (geometry index pairs) of the geometry
    model ``gm``: the tracked side of a pair is the smaller body (by bounding radius), or the
    polytope of a polytope-half-space pair; none when a side is smooth or unbounded."""
    n = len(gids)
    verts = [tilt_vertices(g.geometry) for g in gm.geometryObjects]
    radius = [bounding_sphere(g.geometry)[1] for g in gm.geometryObjects]
    which = np.zeros(n, dtype=int)
    geom = np.zeros(n, dtype=int)
    infl = np.zeros(n)
    start_of = np.zeros(n, dtype=int)
    count = np.zeros(n, dtype=int)
    span = np.zeros(n)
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
        tracked = verts[g]
        assert tracked is not None  # a tracked side has vertices
        if g not in segments:
            V = np.ascontiguousarray(tracked[0], dtype=float)
            inflation = float(tracked[1])
            reach = 2.0 * float(np.sqrt(((V - V.mean(axis=0)) ** 2).sum(axis=1).max())) + inflation
            segments[g] = (start, len(V), reach)
            tables.append(V)
            start += len(V)
        which[k] = side
        geom[k] = g
        infl[k] = float(tracked[1])
        start_of[k], count[k], span[k] = segments[g]
    V = np.concatenate(tables) if tables else np.zeros((0, 3))
    return TiltTables(which, geom, infl, start_of, count, span, V, np.einsum("ij,ij->i", V, V))
