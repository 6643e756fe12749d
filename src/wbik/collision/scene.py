"""The collision scene: one robot's convex geometry, obstacles, watched pairs and their rows.

:class:`CollisionScene` holds the pairs (self-collision filtered by same/adjacent joints, the
SRDF and nearness at the reference posture, which is reported; robot-versus-obstacle per
link), one persistent ``pinocchio.GeometryData``, the broad phase and the per-step state; each
step it queries the candidate pairs and writes their distance rows (natively:
``src/native/collision_rows.cpp`` through :mod:`wbik.native`). The maths (velocity damper, tilt rows, queries, broad phase) is
in ``docs/collision.md``.

A scene is made of parts, each with its own tables and per-step state:

* :attr:`~CollisionScene.selection` (:class:`~wbik.collision.selection.PairSelection`): the
  robot's geometries, the obstacles, the pair groups and the watched pairs;

and, once built, on the :class:`~wbik.collision.selection.SceneGeometry` the selection makes
(:attr:`~CollisionScene.geometry`, shared by the three):

* :attr:`~CollisionScene.broad` (:class:`~wbik.collision.broadphase.BroadPhase`): the pairs a
  step must query, and the distance bounds carried from step to step;
* :attr:`~CollisionScene.narrow` (:class:`~wbik.collision.queries.DistanceQueries`): the
  distance queries and the obstacles' moves;
* :attr:`~CollisionScene.row_builder` (:class:`~wbik.collision.rows.RowBuilder`): the
  thresholds and the rows.

This module ties them: the construction, the build, each step's sequence, the exact queries
and rows, and pickling.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.collision.broadphase import (
    BroadPhase,
    SphereBroadPhase,
    joint_reach_table,
    motion_bounds,
)
from wbik.collision.coal_views import place_somewhere
from wbik.collision.geometry import bounding_sphere
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import SNAP, PairGroup, PairInfo
from wbik.collision.queries import DistanceQueries
from wbik.collision.rows import RowBuilder
from wbik.collision.selection import PairSelection, SceneGeometry
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot

#: GJK/EPA tolerance of the scene's distance queries [m] (coal's default, 1e-6, leaves ~1e-6
#: noise on the distance: too coarse for d_s - 1e-4 guarantees and finite-difference checks).
GJK_TOLERANCE = 1e-9

#: No pairs (the pair indices of a step without rows).
NO_PAIRS = np.zeros(0, dtype=np.int64)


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
    selection : PairSelection
        The geometries, obstacles and pairs (see the module's notes for the other parts).
    geometry : SceneGeometry or None
        The built geometry model and data and the pairs' tables (None before the build).
    broad : BroadPhase
    narrow : DistanceQueries
    row_builder : RowBuilder
        The built parts (after :meth:`build`).
    queries : int
        Narrow-phase queries of the last step.
    cut : int
        Pairs left without a row in the last step by ``max_rows``.
    last_hits : array of int
        Pair indices that got rows in the last :meth:`rows`, each once.
    """

    broad: BroadPhase
    narrow: DistanceQueries
    row_builder: RowBuilder

    def __init__(
        self,
        robot: Robot,
        *,
        convex: bool = True,
        broad_phase: str = "motion",
        warm_start: str = "support",
        tolerance: float = GJK_TOLERANCE,
    ) -> None:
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
        self.selection = PairSelection(robot, convex=convex)
        self.n_robot = len(self.selection.objects)
        self.geometry: SceneGeometry | None = None
        self._built_for = -1  # the selection's version the parts were built for

    # ------------------------------------------------------------------ the pairs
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
        return self.selection.add_self_collision(
            group, links, other_links, srdf=srdf, check_reference=check_reference, stacklevel=3
        )

    def add_obstacle(
        self, obstacle: Obstacle, group: PairGroup, links: Iterable[str] | str | None = "all"
    ) -> int:
        """Watch ``obstacle`` against ``links`` (link or geometry names, patterns; "all").

        Geometries fixed to the world (a fixed base's base link) are left out: nothing can move
        them. Returns the number of pairs added.
        """
        return self.selection.add_obstacle(obstacle, group, links)

    @property
    def pairs(self) -> list[PairInfo]:
        return self.selection.pairs

    @property
    def in_contact_at_reference(self) -> list[tuple[str, str, float]]:
        return self.selection.in_contact_at_reference

    @property
    def excluded(self) -> dict[str, int]:
        return self.selection.excluded

    @property
    def obstacles(self) -> list[Obstacle]:
        """The obstacles of the pairs."""
        return self.selection.obstacles

    @property
    def groups(self) -> dict[str, PairGroup]:
        """The pair groups, by name."""
        return self.selection.groups

    @property
    def geometry_names(self) -> list[str]:
        """Name of each robot geometry."""
        return self.selection.geometry_names

    @property
    def link_names(self) -> list[str]:
        """Link (parent frame) name of each robot geometry."""
        return self.selection.link_names

    # ------------------------------------------------------------------ build
    def build(self) -> None:
        """Create the geometry model/data and the parts' tables (done on first use)."""
        sel = self.selection
        self.cut = 0
        self.geometry = geometry = sel.build_geometry()
        # No identity rotation: what the checks of the in-place views need.
        place_somewhere(self.model, geometry.model, geometry.data)
        spheres = [bounding_sphere(g.geometry) for g in sel.objects]
        joint_reach = joint_reach_table(self.model, sel.objects, spheres)
        M1, M2, R = motion_bounds(self.model, sel.objects, joint_reach, sel.entries)
        self.row_builder = RowBuilder(self.robot, geometry, sel.obstacles, M1, M2, R)
        spheres += [(o.center, o.radius) for o in sel.obstacles]  # in the placement frames
        self.broad = BroadPhase(
            self.broad_phase, R, SphereBroadPhase(geometry.model, geometry.gids, spheres)
        )
        self.narrow = DistanceQueries(geometry, sel.obstacles, self.tolerance, self.warm_start)
        self._no_rows = (
            np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, self.model.nv)), np.zeros(0)
        )  # fmt: skip
        self._reset_broad_phase()
        self._built_for = sel.version

    def _ensure_built(self) -> SceneGeometry:
        if self.geometry is None or self._built_for != self.selection.version:
            self.build()
        assert self.geometry is not None  # made by build
        return self.geometry

    @property
    def geom_model(self) -> Any:
        """The built ``pinocchio.GeometryModel`` (see :class:`SceneGeometry`)."""
        return self._geometry().model

    @property
    def geom_data(self) -> Any:
        """The built ``pinocchio.GeometryData``."""
        return self._geometry().data

    @property
    def d_s(self) -> np.ndarray:
        """Security distance [m] of each pair (built)."""
        return self._geometry().d_s

    @property
    def d_i(self) -> np.ndarray:
        """Influence distance [m] of each pair (built)."""
        return self._geometry().d_i

    @property
    def xi(self) -> np.ndarray:
        """Damper gain [m/s] of each pair (built)."""
        return self._geometry().xi

    @property
    def failures(self) -> int:
        """Queries that failed even when retried (pair left without a row), since the broad
        phase last started over."""
        return self.narrow.failures

    def _geometry(self) -> SceneGeometry:
        if self.geometry is None:
            raise AttributeError("the scene is not built yet (see CollisionScene.build)")
        return self.geometry

    def _reset_broad_phase(self) -> None:
        """Start the per-step state over: the bounds, the dt caches, the counts."""
        self.broad.reset()
        self.row_builder.reset()
        #: Pair indices that got rows in the last :meth:`rows`, each once.
        self.last_hits = NO_PAIRS
        self.queries = 0  # narrow-phase queries in the last step
        self.narrow.failures = 0

    def start_over(self) -> None:
        """Forget every step so far (broad-phase bounds, caches, coal's warm starts): the next
        rows are a fresh scene's, to the last bit. For a new motion (a clip, an episode)."""
        if self.geometry is not None:
            self._reset_broad_phase()
            self.narrow.start_over()

    # ------------------------------------------------------------------ pickling and copies
    def __getstate__(self) -> dict:
        """Pickling and ``copy.deepcopy`` carry the pairs, the obstacles and every piece of
        per-step state (broad-phase bounds, last distances, the dt-dependent and tilt-reach
        caches, and coal's GJK warm start: the initial guess and support-function hint each
        query leaves in its pair's ``DistanceRequest``), not the geometry model and data,
        which the copy builds again from the same geometry and pairs: it then computes the
        very rows the original would."""
        built = self.geometry is not None and self._built_for == self.selection.version
        skip = {"model", "geometry"} | (set() if built else {"broad", "narrow", "row_builder"})
        state = {k: v for k, v in self.__dict__.items() if k not in skip}
        if built:
            state["_gjk_warm"] = self.narrow.warm_starts()
        return state

    def __setstate__(self, state: dict) -> None:
        warm = state.pop("_gjk_warm", None)
        self.__dict__.update(state)
        self.model = self.robot.model
        self.geometry = None
        if warm is not None:
            # The geometry model/data again, the parts on it with their own state as it was.
            self.geometry = geometry = self.selection.build_geometry()
            place_somewhere(self.model, geometry.model, geometry.data)
            self.row_builder.attach(geometry)
            self.narrow.attach(geometry)
            self.narrow.set_warm_starts(warm)

    # ------------------------------------------------------------------ per step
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
        (``J dq >= lo``). Only pairs nearer than their threshold (see
        :meth:`RowBuilder.threshold <wbik.collision.rows.RowBuilder.threshold>`) get a row; at
        most ``max_rows`` of them, the nearest by ``d - d_s`` (:attr:`cut` says how many were
        left out). Of those, the ``max_tilt`` nearest whose single row could be off by more
        than their margin under a tilt get four tilt rows instead of one (see
        :meth:`RowBuilder.tilt_rows <wbik.collision.rows.RowBuilder.tilt_rows>`), so at most
        ``max_rows + 3 max_tilt`` rows come back. Kinematics (joint placements and WORLD joint
        Jacobians) must be up to date in ``configuration.data``, as ``Configuration.update``
        leaves them.
        """
        self._ensure_built()
        n = len(self.pairs)
        cap = n if max_rows is None else min(max_rows, n)
        J = np.empty((cap + 3 * max_tilt, self.model.nv))
        lo = np.empty(cap + 3 * max_tilt)
        t = self.rows_into(configuration, dt, J, lo, max_rows, max_tilt)
        if not t:
            return self._no_rows
        rb = self.row_builder
        return rb.index[:t].copy(), rb.distance[:t].copy(), J[:t], lo[:t]

    def rows_into(
        self, configuration: Configuration, dt: float, J: np.ndarray, lo: np.ndarray,
        max_rows: int | None = None, max_tilt: int = 0,
    ) -> int:  # fmt: skip
        """:meth:`rows` written into ``J[:t]`` and ``lo[:t]`` (C-ordered, at least ``max_rows +
        3 max_tilt`` rows); returns ``t``. The rows' pairs and distances are then
        ``last_index[:t]`` and ``last_distance[:t]`` (valid until the next call).

        The hot path of :class:`wbik.CollisionAvoidanceTask`: one call for the queries (see
        ``docs/collision.md``, "Distance queries"), the rest (bounds, the cut to ``max_rows``,
        rows, tilt rows) native.
        """
        geometry = self._ensure_built()
        n = len(self.pairs)
        rows_needed = (n if max_rows is None else min(max_rows, n)) + 3 * max_tilt
        if (
            J.ndim != 2
            or J.shape[0] < rows_needed
            or J.shape[1] != self.model.nv
            or lo.shape != J.shape[:1]
        ):
            # Refused up front, before any query (the native rows check their outputs too).
            raise InvalidInputError(
                f"rows_into: J must be ({rows_needed} or more, {self.model.nv}) and lo its rows, got "
                f"J {J.shape} and lo {lo.shape}"
            )
        if (
            J.dtype != np.float64
            or lo.dtype != np.float64
            or not (J.flags.writeable and lo.flags.writeable)
        ):
            raise InvalidInputError(
                f"rows_into: J and lo must be writeable float64 arrays, got {J.dtype} and {lo.dtype}"
            )
        model, data = self.model, configuration.data
        gm, gd = geometry.model, geometry.data
        broad, rb = self.broad, self.row_builder
        if self.obstacles:
            self._sync_obstacles()
        thr = rb.threshold(dt)
        if self.broad_phase == "spheres":
            pin.updateGeometryPlacements(model, data, gm, gd)
            cand = broad.candidates(model, configuration.q, geometry, thr)
        else:
            cand = broad.candidates(model, configuration.q, geometry, thr)
            if cand.size:  # the motion bound needs no placements: only queries do
                pin.updateGeometryPlacements(model, data, gm, gd)
        rb.reserve(J.shape[0])
        self.queries = cand.size
        self.cut = 0
        if not cand.size:
            self.last_hits = NO_PAIRS
            return 0
        cand, D, PN = self.narrow.query(cand, thr, rb.thr_list)
        m, self.cut, c = rb.write(
            cand, D, PN, thr, broad, data.J, n if max_rows is None else max_rows, J, lo
        )
        self.last_hits = rb.index[:m]  # the pairs with rows, each once (scratch)
        if not m:
            return 0
        if rb.moving:
            lo[:m] -= dt * rb.approach(m)
        if max_tilt > 0 and c:
            return m + rb.tilt_rows(data.J, m, c, J, lo, max_tilt)
        return m

    @property
    def last_index(self) -> np.ndarray:
        """Pair index of each row of the last :meth:`rows_into` (scratch: copy to keep)."""
        return self.row_builder.index

    @property
    def last_distance(self) -> np.ndarray:
        """Distance [m] of each row of the last :meth:`rows_into` (scratch: copy to keep)."""
        return self.row_builder.distance

    def _sync_obstacles(self) -> None:
        """The obstacles' moves: placements, bounds; a changed velocity invalidates the
        per-dt reach."""
        if self.narrow.sync_obstacles(self.broad.low):
            self.row_builder.reset()

    def correction_rows(
        self, configuration: Configuration, idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``J`` and targets ``d_s - d`` [m] of the pairs ``idx`` now deeper than the hold
        band inside ``d_s`` (see :meth:`CollisionAvoidanceTask.correction_rows`)."""
        geometry = self._geometry()
        gm, gd = geometry.model, geometry.data
        rb = self.row_builder
        if self.broad.q_last is not None:
            # The broad phase's motion bound, d(q + dq) >= d(q) - R |dq|: a pair that cannot
            # have come within the hold band of d_s needs no query.
            idx = self.broad.screen(self.model, configuration.q, idx, rb.hold)
            if not idx.size:
                return self._no_rows[2], self._no_rows[1]
        if self.obstacles:
            self._sync_obstacles()
        pin.updateGeometryPlacements(self.model, configuration.data, gm, gd)
        ks, pts, normals, dists = [], [], [], []
        d_s = geometry.d_s
        for k in idx.tolist():
            res = self.narrow.attempt(k)
            if res is None:
                continue
            if d_s[k] - res.min_distance > SNAP:
                ks.append(k)
                pts.append(res.getNearestPoint1())
                normals.append(res.normal)
                dists.append(res.min_distance)
        if not ks:
            return np.zeros((0, self.model.nv)), np.zeros(0)
        configuration.ensure_jacobians()  # after update_placements (a solver's scratch)
        d = np.array(dists)
        J = rb.witness_rows(ks, pts, normals, d, configuration.data.J)
        return J, d_s[ks] - d

    # ------------------------------------------------------------------ exact queries
    def _place(self, configuration: Configuration) -> SceneGeometry:
        """Built, obstacles synced and every geometry placed at ``configuration`` (what each
        exact query needs first)."""
        geometry = self._ensure_built()
        if self.obstacles:
            self._sync_obstacles()
        pin.updateGeometryPlacements(self.model, configuration.data, geometry.model, geometry.data)
        return geometry

    def distances(self, configuration: Configuration) -> np.ndarray:
        """Exact distance [m] of every watched pair (no broad phase), in :attr:`pairs` order.

        A measurement: coal's warm starts are put back, so the next step's rows are what they
        would have been without it, to the last bit."""
        self._place(configuration)
        result, pairs = self.narrow.result, self.pairs
        warm = self.narrow.warm_starts()
        try:
            return np.array([result(k, pairs[k]).min_distance for k in range(len(pairs))])
        finally:
            self.narrow.set_warm_starts(warm)

    def witness(
        self, configuration: Configuration, k: int
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """``(d, p1, p2, n)`` of pair ``k``: distance [m], witness points on the first and
        second body and the unit normal from the first to the second (world frame). A
        measurement, as :meth:`distances`: the pair's warm start is put back."""
        self._place(configuration)
        warm = self.narrow.warm_starts([int(k)])
        try:
            res = self.narrow.result(int(k), self.pairs[int(k)])
            return (
                res.min_distance,
                np.array(res.getNearestPoint1()),
                np.array(res.getNearestPoint2()),
                np.array(res.normal),
            )
        finally:
            self.narrow.set_warm_starts(warm, [int(k)])

    def exact_rows(
        self, configuration: Configuration, dt: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows of every pair (no broad phase, no reach gating, no cut; tests and reports).

        Same return as :meth:`rows`; the broad phase starts over afterwards.
        """
        self._place(configuration)
        rb = self.row_builder
        rb.threshold(dt)
        n = len(self.pairs)
        if not n:
            return self._no_rows
        PN = np.empty((2 * n, 3))
        D = np.empty(n)
        for k in range(n):
            res = self.narrow.result(k, self.pairs[k])
            D[k] = res.min_distance
            PN[2 * k] = res.getNearestPoint1()
            PN[2 * k + 1] = res.normal
        # Own outputs: the last step's rows (rows_into's scratch) stay readable.
        J, lo = rb.write_all(D, PN, self.broad, configuration.data.J)
        all_pairs = np.arange(n)
        if rb.moving:
            P, N = PN[0::2], PN[1::2]
            lo -= dt * rb.obstacle_approach(all_pairs, P + D[:, None] * N, N)
        self.broad.low[:] = -np.inf  # the broad phase starts over
        self.broad.q_last = None
        return all_pairs, D, J, lo
