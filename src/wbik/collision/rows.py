"""The scene's rows: which pairs need one this step, and the rows themselves.

:class:`DistanceRows`, the third part of :class:`~wbik.collision.scene.CollisionScene` (after
:class:`~wbik.collision.queries.DistanceQueries`):

* the distance under which a pair needs a row for a step of dt, with everything else that
  depends on dt only (:meth:`~DistanceRows._threshold`), and the broad phase's candidates
  (:meth:`~DistanceRows._candidates`, :mod:`wbik.collision.broadphase`);
* the witness rows of the pairs nearer than their threshold and the tilt rows that replace
  some (:meth:`~DistanceRows.rows`, :meth:`~DistanceRows.rows_into`,
  :meth:`~DistanceRows._tilt_rows`), the known obstacle velocities
  (:meth:`~DistanceRows._obstacle_approach`);
* the correction rows after a step (:meth:`~DistanceRows.correction_rows`) and the rows of
  every pair (:meth:`~DistanceRows.exact_rows`).

The rows are computed by the compiled kernels (:mod:`wbik.collision.kernels`); the maths is in
``docs/collision.md`` ("Rows", "Tilt rows").
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.collision.broadphase import BIG, SphereBroadPhase, motion_bounds, rotation_columns
from wbik.collision.coal_views import HUGE, placement_rows, placement_view
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import SNAP
from wbik.collision.queries import DistanceQueries
from wbik.collision.tilt import TILT_EPS_N, TILT_EPS_P, TILT_SIGNS, tilt_tables
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.configuration import Configuration

#: No pairs (the pair indices of a step without rows).
NO_PAIRS = np.zeros(0, dtype=np.int64)


class DistanceRows(DistanceQueries):
    """The distance rows of a :class:`~wbik.collision.scene.CollisionScene`."""

    # What CollisionScene sets (__init__, build, _reset_broad_phase; see there).
    broad_phase: str
    queries: int
    cut: int
    last_hits: np.ndarray
    _dist: np.ndarray
    _q_last: np.ndarray | None
    _spheres: list[tuple[np.ndarray, float]]
    _joint_reach: dict[tuple[int, int], float]

    # ------------------------------------------------------------------ build
    def _build_rows(self) -> None:
        """The pairs' motion bounds, tilt tables and the rows' scratch; geometries placed
        first (the placement view's check)."""
        model, gm, gids = self.model, self.geom_model, self._gids
        n = len(self._pairs)
        self._all_pairs = np.arange(n)
        self._no_rows = (np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, model.nv)), np.zeros(0))
        # Tangent columns moving only one body of each pair, and the motion-bound matrix R.
        self._M1, self._M2, self._R = motion_bounds(
            model, self._robot_objects, self._joint_reach, self._pairs
        )
        # Tilt rows: per pair, the tracked side, its geometry, inflation and vertices.
        (
            self._tilt_which, self._tilt_geom, self._tilt_infl, self._tilt_start,
            self._tilt_count, self._tilt_span, self._tilt_V, self._tilt_V2,
        ) = tilt_tables(gm, gids)  # fmt: skip
        self._tiltable = self._tilt_span > 0.0
        rot = rotation_columns(model)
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
        self._hold = self.d_s - SNAP  # correction_rows: pairs deeper than this get a row
        self._placements = placement_view(self.geom_data)
        # Bounding spheres in the placement frames, for broad_phase="spheres".
        spheres = self._spheres + [(o.center, o.radius) for o in self.obstacles]
        self._sphere_phase = SphereBroadPhase(gm, gids, spheres)

    # ------------------------------------------------------------------ per step
    def _threshold(self, dt: float) -> np.ndarray:
        """Distance [m] under which a pair needs a row for a step of dt.

        ``max(d_i, d_s + reach)``, reach being the most the pair's distance can shrink in one
        step at the robot's velocity limits (and the obstacle's known velocity): a pair beyond
        it can neither enter the damper band nor get through ``d_s`` before the next step.
        Everything that depends on dt only (the damper rates ``beta``, the most relative
        rotation ``theta`` of each pair in one step, the tilt gate) is cached with it.
        """
        if self._reach_dt != dt:
            vmax = np.minimum(self.robot.velocity_limit * dt, BIG)
            reach = self._R @ vmax
            theta = self._rot_cols @ vmax
            self._moving: list[Obstacle] = []
            for i, o in enumerate(self.obstacles):
                v = o.velocity
                if v.any():
                    ks = self._pairs_of_obstacle[i]
                    spin = float(np.linalg.norm(v[3:]))
                    reach[ks] += dt * (float(np.linalg.norm(v[:3])) + spin * min(o.reach, BIG))
                    theta[ks] += dt * spin
                    self._moving.append(o)
            self._reach_cache = np.maximum(self.d_i, self.d_s + reach)
            self._thr_list: list[float] = self._reach_cache.tolist()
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

    def _candidates(self, configuration: Configuration, thr: np.ndarray) -> np.ndarray:
        """Pairs whose distance must be queried: those the broad phase cannot prove far."""
        if self.broad_phase == "none":
            return self._all_pairs
        if self.broad_phase == "spheres":
            return self._sphere_phase.candidates(self.geom_model, self.geom_data.oMg, thr)
        q = configuration.q
        if self._q_last is None:
            self._q_last = q.copy()
            return (self._low <= thr).nonzero()[0]
        step = pin.difference(self.model, self._q_last, q)
        self._q_last[:] = q
        c = self._kernel.advance_bounds(self._low, self._R, step, thr, self._cand_buf)
        return self._cand_buf[:c]

    def rows(
        self,
        configuration: Configuration,
        dt: float,
        max_rows: int | None = None,
        max_tilt: int = 0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
        self, configuration: Configuration, dt: float, J: np.ndarray, lo: np.ndarray,
        max_rows: int | None = None, max_tilt: int = 0,
    ) -> int:  # fmt: skip
        """:meth:`rows` written into ``J[:t]`` and ``lo[:t]`` (C-ordered, at least ``max_rows +
        3 max_tilt`` rows); returns ``t``. The rows' pairs and distances are then
        ``last_index[:t]`` and ``last_distance[:t]`` (valid until the next call).

        The hot path of :class:`wbik.CollisionAvoidanceTask`: one call for the queries (see
        ``docs/collision.md``, "Distance queries"), the rest (bounds, the cut to ``max_rows``, rows, tilt rows) compiled.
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
            self.last_hits = NO_PAIRS
            return 0
        h = -1
        if self._results is not None and self.warm_start == "support":
            h = self._query_all(cand, thr, self._results)
        if h >= 0:
            D, PN = self._found[: cand.size], self._PN[: 2 * h]
        else:  # one query at a time (cached GJK guesses, or a query to repeat)
            cand, D, PN = self._query_each(cand, self._thr_list)
        m, self.cut, c = self._kernel.collision_block(
            cand, D, PN, thr, self._low, self._dist, self.d_s, data.J, self._relmask,
            self._damper, SNAP, n if max_rows is None else max_rows, self._tilt_under, J, lo,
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

    def _tilt_rows(
        self, data: Any, m: int, c: int, J: np.ndarray, lo: np.ndarray, max_tilt: int
    ) -> int:
        """Add the rows that also bound tilts, for near polytope pairs whose margin is thin
        (derivation and gate: ``docs/collision.md``, "Tilt rows"): one witness row is exact to
        first order only while the same feature stays nearest.

        Here ``need[:c]`` holds the candidates (rows of the ``m`` witness rows), nearest
        first; the tilt rows go after row ``m`` (``data``: the configuration's
        ``pinocchio.Data``). Returns how many were added.
        """
        table = self._placements
        if table is None:  # oMg's storage could not be read in place: copy it
            table = placement_rows(self.geom_data.oMg)
            table.flags.writeable = False  # the type the compiled rows know (the view's)
        return self._kernel.tilt_rows(
            self._need[:c], m, table, self._tilt_geom, self._idx_out, self._d_out, lo, J,
            self._Po, self._No, self._tilt_which, self._theta, self._beta, self.d_s,
            self._relmask, data.J, self._tilt_V, self._tilt_V2, self._tilt_start,
            self._tilt_count, self._tilt_infl, self._tilt_B, self._tilt_reach_of,
            self._tilt_ok, max_tilt, TILT_EPS_P, TILT_EPS_N, TILT_SIGNS,
        )  # fmt: skip

    def correction_rows(
        self, configuration: Configuration, idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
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
            if not -HUGE < res.min_distance < HUGE:
                res = self._retry(k)
                if res is None:
                    continue
            if self.d_s[k] - res.min_distance > SNAP:
                ks.append(k)
                pts.append(res.getNearestPoint1())
                normals.append(res.normal)
                dists.append(res.min_distance)
        if not ks:
            return np.zeros((0, self.model.nv)), np.zeros(0)
        configuration.ensure_jacobians()  # after update_placements (a solver's scratch)
        m = len(ks)
        J, lo, d = np.empty((m, self.model.nv)), np.empty(m), np.array(dists)
        self._kernel.distance_rows(  # the pairs' distance rows (their bounds unused)
            np.array(ks), np.array(pts), np.array(normals), d, configuration.data.J,
            self._relmask, self._damper, SNAP, J, lo,
        )  # fmt: skip
        return J, self.d_s[ks] - d

    def exact_rows(
        self, configuration: Configuration, dt: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows of every pair (no broad phase, no reach gating, no cut; tests and reports).

        Same return as :meth:`rows`; the broad phase starts over afterwards.
        """
        self._place(configuration)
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
            configuration.data.J, self._relmask, self._damper, SNAP, n, self._tilt_under,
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
            v = o.velocity
            if not v.any():
                continue
            u = v[:3] + np.cross(v[3:], p2[r] - o.pose.translation)
            out[r] = n[r] @ u
        return out
