"""The scene's distance queries: obstacles synced, then coal asked.

:class:`DistanceQueries`, the narrow phase of a :class:`~wbik.collision.scene.CollisionScene`,
on the persistent ``GeometryData`` of its :class:`~wbik.collision.selection.SceneGeometry`:

* per step, every candidate pair in one ``pinocchio.computeDistances`` with the results read
  in place (views from :mod:`wbik.collision.coal_views`), or one query per pair (cached GJK
  guesses, or when the views are not available): :meth:`~DistanceQueries.query`;
* a failed query asked again, then through a fresh ``coal.distance``
  (:meth:`~DistanceQueries.retry`);
* single queries of a pair (:meth:`~DistanceQueries.attempt`, :meth:`~DistanceQueries.result`);
* the obstacles' moves (:meth:`~DistanceQueries.sync_obstacles`).

See ``docs/collision.md``, "Distance queries".
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin

from wbik import native
from wbik.collision.broadphase import obstacle_shift
from wbik.collision.coal_views import HUGE, distance_views

if TYPE_CHECKING:
    from wbik.collision.obstacles import Obstacle
    from wbik.collision.selection import SceneGeometry


class DistanceQueries:
    """The distance queries of a scene's pairs.

    Parameters
    ----------
    geometry : SceneGeometry
        The built scene's geometry (placed: the views' checks query).
    obstacles : list of Obstacle
        The scene's obstacles (the list is shared, not copied).
    tolerance : float
        GJK/EPA tolerance [m].
    warm_start : {"support", "cached"}
        See :class:`~wbik.collision.scene.CollisionScene`.

    Attributes
    ----------
    geometry : SceneGeometry
    requests : list of coal.DistanceRequest
        Each pair's request in ``geometry.data`` (its tolerances, and the warm start each
        query leaves in it).
    views : (D, N, P) or None
        Read-only views of the distance, normal and first witness point of every pair's
        result (:func:`~wbik.collision.coal_views.distance_views`); None: one query per pair,
        read through coal's accessors.
    active : array (pairs,) of bool
        The pairs active in ``geometry.data``: the last batch's candidates (written in place
        by the native reader, :class:`wbik.native.ResultReader`).
    failures : int
        Queries that failed even when retried (their pair was left without a row), since the
        scene's broad phase last started over.

    Pickling carries the per-step state (the obstacles' last seen versions and poses, the
    failure count), not the geometry, the requests or the views: :meth:`attach` makes those
    again on the copy's geometry.
    """

    #: What cannot travel (see :meth:`attach`).
    _NATIVE = frozenset(("geometry", "requests", "views", "_reader"))

    def __init__(
        self, geometry: SceneGeometry, obstacles: list[Obstacle], tolerance: float, warm_start: str
    ) -> None:
        self.obstacles = obstacles
        self.tolerance = tolerance
        self.warm_start = warm_start
        self.failures = 0
        n = len(geometry.gids)
        self._on = np.zeros(n, dtype=np.int64)
        self._off = np.zeros(n, dtype=np.int64)
        self._found = np.zeros(n)
        self._PN = np.zeros((2 * n, 3))
        self.attach(geometry)
        self._obstacle_version = [-1] * len(obstacles)
        self._obstacle_velocity_version = [o.velocity_version for o in obstacles]
        self._obstacle_pose = [o.pose for o in obstacles]

    def attach(self, geometry: SceneGeometry) -> None:
        """Query on ``geometry`` (a new build, or a copy's): the pairs' requests (tolerance,
        warm start) and the in-place views of their results, found and checked (geometries
        placed first: the checks query); every pair deactivated."""
        self.geometry = geometry
        n = len(geometry.gids)
        self.requests: list[Any] = [geometry.data.distanceRequests[k] for k in range(n)]
        for req in self.requests:
            req.gjk_tolerance = self.tolerance
            req.epa_tolerance = self.tolerance
            if self.warm_start == "cached":
                req.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
        self._cold = self.warm_starts()  # what start_over() gives back
        # Queries in one call (pinocchio.computeDistances over the active pairs), results read
        # in place; None: one Python call per query (see coal_views.distance_views).
        self.views = distance_views(geometry.model, geometry.data, min(n, 8))
        self.active = np.zeros(n, dtype=np.bool_)
        geometry.data.deactivateAllCollisionPairs()
        # The native side of the batched queries: the views, the active flags and the
        # outputs, registered once.
        self._reader = None
        if self.views is not None:
            self._reader = native.ResultReader(
                *self.views, self.active, self._on, self._off, self._found, self._PN
            )

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._NATIVE}

    def warm_starts(
        self, pairs: Sequence[int] | None = None
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """coal's GJK warm start of each pair (or of ``pairs``): the initial guess and
        support-function hint each query leaves in its ``DistanceRequest``."""
        requests = self.requests if pairs is None else [self.requests[k] for k in pairs]
        return [
            (np.array(r.cached_gjk_guess), np.array(r.cached_support_func_guess)) for r in requests
        ]

    def set_warm_starts(
        self, warm: list[tuple[np.ndarray, np.ndarray]], pairs: Sequence[int] | None = None
    ) -> None:
        """Give each pair's request (or those of ``pairs``) the warm start :meth:`warm_starts`
        returned."""
        requests = self.requests if pairs is None else [self.requests[k] for k in pairs]
        for req, (guess, hint) in zip(requests, warm):
            req.cached_gjk_guess = guess
            req.cached_support_func_guess = hint

    def start_over(self) -> None:
        """Give every pair the warm start it had before its first query (so that the next
        queries return what a fresh scene's would, to the last bit)."""
        self.set_warm_starts(self._cold)

    # ------------------------------------------------------------------ per step
    def sync_obstacles(self, low: np.ndarray) -> bool:
        """Move the obstacles' placements and lower their pairs' distance bounds ``low`` by
        the displacement. Returns whether an obstacle's velocity changed (what the per-dt
        reach depends on)."""
        changed = False
        gm = self.geometry.model
        for i, o in enumerate(self.obstacles):
            if o.version == self._obstacle_version[i]:
                continue
            self._obstacle_version[i] = o.version
            if o.velocity_version != self._obstacle_velocity_version[i]:
                self._obstacle_velocity_version[i] = o.velocity_version
                changed = True
            new = o.pose  # a copy
            gm.geometryObjects[self.geometry.obstacle_gid[i]].placement = new
            old = self._obstacle_pose[i]
            self._obstacle_pose[i] = new
            ks = self.geometry.pairs_of_obstacle[i]
            if ks.size:
                low[ks] -= obstacle_shift(old, new, o.reach)
        return changed

    def query(
        self, cand: np.ndarray, thr: np.ndarray, thr_list: list[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(cand, D, PN)``: the pairs ``cand`` queried (placements up to date), their
        distances ``D``, and the first witness point and normal (two rows of ``PN``) of each
        pair nearer than its threshold ``thr`` (``thr_list``: the same, as a list), in
        ``cand`` order.

        All in one call when the views are available (``warm_start="support"``), else one
        query per pair; a pair whose query keeps failing is left out of the returned
        ``cand`` (and counted in :attr:`failures`): its bound stays low, so it is asked again
        next step. ``D`` and ``PN`` may be scratch, valid until the next call.
        """
        if self.views is not None and self._reader is not None and self.warm_start == "support":
            h = self._query_all(cand, thr, self._reader)
            if h >= 0:
                return cand, self._found[: cand.size], self._PN[: 2 * h]
        return self._query_each(cand, thr_list)

    def _query_all(self, cand: np.ndarray, thr: np.ndarray, reader: native.ResultReader) -> int:
        """Query the pairs ``cand`` in one call; their distances go to ``_found`` and the
        witness point and normal of those nearer than ``thr`` to ``_PN``, read in place
        (``reader``, on the views). Returns how many those are, or -1 when a query must be
        repeated (see :meth:`_query_each`)."""
        gd = self.geometry.data
        a, b = reader.activate(cand)  # active becomes cand; the switches in _on and _off
        for k in self._on[:a].tolist():
            gd.activateCollisionPair(k)
        for k in self._off[:b].tolist():
            gd.deactivateCollisionPair(k)
        pin.computeDistances(self.geometry.model, gd)
        return reader.read(cand, thr, HUGE)

    def _query_each(
        self, cand: np.ndarray, thr_list: list[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`query`, one query per pair (a failed one repeated: :meth:`retry`)."""
        gm, gd = self.geometry.model, self.geometry.data
        compute, huge = pin.computeDistance, HUGE
        reqs = self.requests if self.warm_start == "cached" else None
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
                res = self.retry(k)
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
        return cand, np.array(found), np.array(pn) if pn else np.zeros((0, 3))

    def retry(self, k: int) -> Any:
        """A valid distance result (``coal.DistanceResult``) for pair k after a failed query,
        or None.

        coal's EPA occasionally returns ``-DBL_MAX`` (and witness points near 1e307) for a
        penetrating pair with the support hints carried over from the last step; the same
        query again, or a fresh ``coal.distance``, usually succeeds.
        """
        gm, gd = self.geometry.model, self.geometry.data
        res = pin.computeDistance(gm, gd, k)
        if -HUGE < res.min_distance < HUGE:
            return res
        g1, g2 = self.geometry.gids[k]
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
        return out if -HUGE < out.min_distance < HUGE else None

    # ------------------------------------------------------------------ single queries
    def attempt(self, k: int) -> Any:
        """Distance result of pair k (placements up to date), retried when coal fails; None
        if it keeps failing."""
        res = pin.computeDistance(self.geometry.model, self.geometry.data, k)
        if -HUGE < res.min_distance < HUGE:
            return res
        return self.retry(k)

    def result(self, k: int, what: object) -> Any:
        """:meth:`attempt`, a RuntimeError naming ``what`` (the pair) if coal keeps failing."""
        res = self.attempt(k)
        if res is None:
            raise RuntimeError(f"coal could not compute the distance of pair {what}")
        return res
