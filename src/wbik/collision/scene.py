"""The collision scene: one robot's convex geometry, obstacles, watched pairs and their rows.

:class:`CollisionScene` holds the pairs (self-collision filtered by same/adjacent joints, the
SRDF and nearness at the reference posture, which is reported; robot-versus-obstacle per
link), one persistent ``pinocchio.GeometryData``, the broad phase and the per-step state; each
step it queries the candidate pairs and writes their distance rows (compiled:
:mod:`wbik.collision.kernels`). The maths (velocity damper, tilt rows, queries, broad phase) is
in ``docs/collision.md``.

Longer than the package's other modules: one class whose methods share its per-step state
(bounds, caches, scratch, coal's warm starts), which pickling carries as one; the pieces
without that state live in the sibling modules.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import coal
import numpy as np
import pinocchio as pin

from wbik.collision.broadphase import (
    BIG,
    SphereBroadPhase,
    joint_reach_table,
    motion_bounds,
    obstacle_shift,
    rotation_columns,
)
from wbik.collision.coal_views import (
    HUGE,
    distance_views,
    place_somewhere,
    placement_rows,
    placement_view,
)
from wbik.collision.geometry import bounding_sphere, convex_collision_model
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import (
    SNAP,
    CollisionPairWarning,
    PairGroup,
    PairInfo,
    pair_distances,
    select_geometries,
    self_pair_candidates,
    srdf_filter,
)
from wbik.collision.tilt import TILT_EPS_N, TILT_EPS_P, TILT_SIGNS, tilt_tables
from wbik.exceptions import InvalidInputError

#: GJK/EPA tolerance of the scene's distance queries [m] (coal's default, 1e-6, leaves ~1e-6
#: noise on the distance: too coarse for d_s - 1e-4 guarantees and finite-difference checks).
GJK_TOLERANCE = 1e-9
_NO_PAIRS = np.zeros(0, dtype=np.int64)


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
        See ``docs/collision.md`` ("Broad phase").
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
        self._joint_reach = joint_reach_table(self.model, base, self._spheres)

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
        return select_geometries(links, self.link_names, self.geometry_names, self.robot.name)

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
        cand = self_pair_candidates(
            objs, self.model.parents, first, second, self._pair_set, self.excluded
        )
        srdf_path = self.robot.srdf if srdf is None else (None if srdf is False else srdf)
        if srdf_path and cand:
            cand = srdf_filter(self.model, objs, cand, srdf_path, self.excluded)
        if check_reference and cand:
            d = pair_distances(self.model, objs, cand, self.robot.q_ref)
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
        from wbik.collision import kernels  # numba: imported when the first scene is built

        self._kernel = kernels
        self.cut = 0
        groups = [self.groups[g] for _, _, g in self._pairs]
        self.d_s = np.array([g.security_distance for g in groups])
        self.d_i = np.array([g.influence_distance for g in groups])
        self.xi = np.array([g.xi for g in groups])
        # Tangent columns moving only one body of each pair, and the motion-bound matrix R.
        self._M1, self._M2, self._R = motion_bounds(
            model, self._robot_objects, self._joint_reach, self._pairs
        )
        self._obstacle_of = np.array([-1 - b if b < 0 else -1 for _, b, _ in self._pairs], int)
        self._pairs_of_obstacle = [
            np.flatnonzero(self._obstacle_of == i) for i in range(len(self.obstacles))
        ]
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
        place_somewhere(model, gm, self.geom_data)  # no identity rotation: checks the views
        self._placements = placement_view(self.geom_data)
        # Queries in one call (pinocchio.computeDistances over the active pairs), results read
        # in place; None: one Python call per query (see coal_views.distance_views).
        self._results = distance_views(gm, self.geom_data, min(n, 8))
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
        spheres = self._spheres + [(o.center, o.radius) for o in self.obstacles]
        self._sphere_phase = SphereBroadPhase(gm, gids, spheres)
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
            self._moving = []
            for i, o in enumerate(self.obstacles):
                v = o.velocity
                if v.any():
                    ks = self._pairs_of_obstacle[i]
                    spin = float(np.linalg.norm(v[3:]))
                    reach[ks] += dt * (float(np.linalg.norm(v[:3])) + spin * min(o.reach, BIG))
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
            return self._sphere_phase.candidates(self.geom_model, self.geom_data.oMg, thr)
        q = configuration.q
        if self._q_last is None:
            self._q_last = q.copy()
            return (self._low <= thr).nonzero()[0]
        step = pin.difference(self.model, self._q_last, q)
        self._q_last[:] = q
        c = self._kernel.advance_bounds(self._low, self._R, step, thr, self._cand_buf)
        return self._cand_buf[:c]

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
        return kernel.read_results(cand, Dv, Nv, Pv, thr, HUGE, self._found, self._PN)

    def _query_each(self, cand: np.ndarray):
        """``(cand, D, PN)`` from one query per pair: distances, and the first witness point and
        normal (two rows of ``PN``) of each pair nearer than its threshold. A failed query is
        repeated (:meth:`_retry`); a pair that keeps failing is left out (and counted in
        :attr:`failures`): its bound stays low, so it is asked again next step."""
        gm, gd = self.geom_model, self.geom_data
        compute, huge, thr_list = pin.computeDistance, HUGE, self._thr_list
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

    def _tilt_rows(self, data, m: int, c: int, J, lo, max_tilt: int) -> int:
        """Add the rows that also bound tilts, for near polytope pairs whose margin is thin
        (derivation and gate: ``docs/collision.md``, "Tilt rows"): one witness row is exact to
        first order only while the same feature stays nearest.

        Here ``need[:c]`` holds the candidates (rows of the ``m`` witness rows), nearest
        first; the tilt rows go after row ``m``. Returns how many were added.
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

    def exact_rows(self, configuration, dt: float = 1.0):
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

    # ------------------------------------------------------------------ exact queries
    def _place(self, configuration) -> None:
        """Built, obstacles synced and every geometry placed at ``configuration`` (what each
        exact query needs first)."""
        if not self._built:
            self.build()
        if self.obstacles:
            self._sync_obstacles()
        pin.updateGeometryPlacements(
            self.model, configuration.data, self.geom_model, self.geom_data
        )

    def _query(self, configuration, k: int):
        self._place(configuration)
        return self._valid(int(k))

    def _valid(self, k: int):
        """Distance result of pair k, retried when coal fails (RuntimeError if it keeps failing)."""
        res = pin.computeDistance(self.geom_model, self.geom_data, k)
        if -HUGE < res.min_distance < HUGE:
            return res
        res = self._retry(k)
        if res is None:
            raise RuntimeError(f"coal could not compute the distance of pair {self.pairs[k]}")
        return res

    def distances(self, configuration) -> np.ndarray:
        """Exact distance [m] of every watched pair (no broad phase), in :attr:`pairs` order."""
        self._place(configuration)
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
