"""The scene's distance queries: obstacles synced, geometries placed, then coal asked.

:class:`DistanceQueries`, the second part of :class:`~wbik.collision.scene.CollisionScene`
(after :class:`~wbik.collision.selection.PairSelection`):

* per step, every candidate pair in one ``pinocchio.computeDistances`` with the results read
  in place (:meth:`~DistanceQueries._query_all`, views from :mod:`wbik.collision.coal_views`),
  or one query per pair (:meth:`~DistanceQueries._query_each`: cached GJK guesses, or when
  the views are not available);
* a failed query asked again, then through a fresh ``coal.distance``
  (:meth:`~DistanceQueries._retry`);
* the exact queries of every pair (:meth:`~DistanceQueries.distances`,
  :meth:`~DistanceQueries.witness`).

See ``docs/collision.md``, "Distance queries".
"""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin

from wbik.collision.broadphase import obstacle_shift
from wbik.collision.coal_views import HUGE, distance_views
from wbik.collision.selection import PairSelection

if TYPE_CHECKING:
    from wbik.configuration import Configuration


class DistanceQueries(PairSelection):
    """The distance queries of a :class:`~wbik.collision.scene.CollisionScene`."""

    # What CollisionScene sets (__init__, build, _reset_broad_phase; see there).
    tolerance: float
    warm_start: str
    failures: int
    _kernel: ModuleType  # wbik.collision.kernels
    _low: np.ndarray
    _reach_dt: float | None

    # ------------------------------------------------------------------ build
    def _build_queries(self) -> None:
        """The pairs' distance requests (tolerance, warm start) and the in-place views of the
        results with their scratch. Geometries placed first (the views' checks query)."""
        n = len(self._pairs)
        self._reqs: list[Any] = [self.geom_data.distanceRequests[k] for k in range(n)]
        for req in self._reqs:
            req.gjk_tolerance = self.tolerance
            req.epa_tolerance = self.tolerance
            if self.warm_start == "cached":
                req.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
        # Queries in one call (pinocchio.computeDistances over the active pairs), results read
        # in place; None: one Python call per query (see coal_views.distance_views).
        self._results = distance_views(self.geom_model, self.geom_data, min(n, 8))
        self._active = np.zeros(n, dtype=np.bool_)
        self._on = np.zeros(n, dtype=np.int64)
        self._off = np.zeros(n, dtype=np.int64)
        self._found = np.zeros(n)
        self._PN = np.zeros((2 * n, 3))
        self.geom_data.deactivateAllCollisionPairs()
        self._obstacle_version = [-1] * len(self.obstacles)
        self._obstacle_velocity_version = [o.velocity_version for o in self.obstacles]
        self._obstacle_pose = [o.pose for o in self.obstacles]

    def _gjk_warm_starts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """coal's GJK warm start of each pair: the initial guess and support-function hint
        each query leaves in its ``DistanceRequest``."""
        return [
            (np.array(r.cached_gjk_guess), np.array(r.cached_support_func_guess))
            for r in self._reqs
        ]

    def _set_gjk_warm_starts(self, warm: list[tuple[np.ndarray, np.ndarray]]) -> None:
        for req, (guess, hint) in zip(self._reqs, warm):
            req.cached_gjk_guess = guess
            req.cached_support_func_guess = hint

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
            new = o.pose  # a copy
            self.geom_model.geometryObjects[self._obstacle_gid[i]].placement = new
            old = self._obstacle_pose[i]
            self._obstacle_pose[i] = new
            ks = self._pairs_of_obstacle[i]
            if ks.size:
                self._low[ks] -= obstacle_shift(old, new, o.reach)

    def _query_all(self, cand: np.ndarray, thr: np.ndarray, results: tuple[np.ndarray, ...]) -> int:
        """Query the pairs ``cand`` in one call; their distances go to ``_found`` and the
        witness point and normal of those nearer than ``thr`` to ``_PN``, read from
        ``results`` (:attr:`_results`, the views). Returns how many those are, or -1 when a
        query must be repeated (see :meth:`_query_each`)."""
        gd, kernel = self.geom_data, self._kernel
        a, b = kernel.activation_changes(cand, self._active, self._on, self._off)
        for k in self._on[:a].tolist():
            gd.activateCollisionPair(k)
        for k in self._off[:b].tolist():
            gd.deactivateCollisionPair(k)
        pin.computeDistances(self.geom_model, gd)
        Dv, Nv, Pv = results
        return kernel.read_results(cand, Dv, Nv, Pv, thr, HUGE, self._found, self._PN)

    def _query_each(
        self, cand: np.ndarray, thr_list: list[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(cand, D, PN)`` from one query per pair: distances, and the first witness point and
        normal (two rows of ``PN``) of each pair nearer than its threshold (``thr_list``, per
        pair). A failed query is repeated (:meth:`_retry`); a pair that keeps failing is left
        out (and counted in :attr:`failures`): its bound stays low, so it is asked again next
        step."""
        gm, gd = self.geom_model, self.geom_data
        compute, huge = pin.computeDistance, HUGE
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
        return cand, np.array(found), np.array(pn) if pn else np.zeros((0, 3))

    def _retry(self, k: int) -> Any:
        """A valid distance result (``coal.DistanceResult``) for pair k after a failed query,
        or None.

        coal's EPA occasionally returns ``-DBL_MAX`` (and witness points near 1e307) for a
        penetrating pair with the support hints carried over from the last step; the same
        query again, or a fresh ``coal.distance``, usually succeeds.
        """
        gm, gd = self.geom_model, self.geom_data
        res = pin.computeDistance(gm, gd, k)
        if -HUGE < res.min_distance < HUGE:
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
        return out if -HUGE < out.min_distance < HUGE else None

    # ------------------------------------------------------------------ exact queries
    if TYPE_CHECKING:

        def build(self) -> None: ...  # CollisionScene.build

    def _place(self, configuration: Configuration) -> None:
        """Built, obstacles synced and every geometry placed at ``configuration`` (what each
        exact query needs first)."""
        if not self._built:
            self.build()
        if self.obstacles:
            self._sync_obstacles()
        pin.updateGeometryPlacements(
            self.model, configuration.data, self.geom_model, self.geom_data
        )

    def _query(self, configuration: Configuration, k: int) -> Any:
        self._place(configuration)
        return self._valid(int(k))

    def _valid(self, k: int) -> Any:
        """Distance result of pair k, retried when coal fails (RuntimeError if it keeps failing)."""
        res = pin.computeDistance(self.geom_model, self.geom_data, k)
        if -HUGE < res.min_distance < HUGE:
            return res
        res = self._retry(k)
        if res is None:
            raise RuntimeError(f"coal could not compute the distance of pair {self.pairs[k]}")
        return res

    def distances(self, configuration: Configuration) -> np.ndarray:
        """Exact distance [m] of every watched pair (no broad phase), in :attr:`pairs` order."""
        self._place(configuration)
        return np.array([self._valid(k).min_distance for k in range(len(self._pairs))])

    def witness(
        self, configuration: Configuration, k: int
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """``(d, p1, p2, n)`` of pair ``k``: distance [m], witness points on the first and
        second body and the unit normal from the first to the second (world frame)."""
        res = self._query(configuration, k)
        return (
            res.min_distance,
            np.array(res.getNearestPoint1()),
            np.array(res.getNearestPoint2()),
            np.array(res.normal),
        )
