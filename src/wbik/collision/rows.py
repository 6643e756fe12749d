"""The scene's rows: the distance under which a pair needs one, and the rows themselves.

:class:`RowBuilder`, the part of a :class:`~wbik.collision.scene.CollisionScene` that writes
its rows from the queried distances:

* the distance under which a pair needs a row for a step of dt, with everything else that
  depends on dt only (:meth:`~RowBuilder.threshold`);
* the witness rows of the pairs nearer than their threshold, cut to the nearest
  (:meth:`~RowBuilder.write`), the known obstacle velocities (:meth:`~RowBuilder.approach`)
  and the tilt rows that replace some (:meth:`~RowBuilder.tilt_rows`);
* the rows of given witnesses (:meth:`~RowBuilder.witness_rows`: the correction rows).

The rows are computed natively (:class:`wbik.native.RowKernel`, ``src/native/collision_rows.cpp``);
the maths is in ``docs/collision.md`` ("Rows", "Tilt rows").
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik import native
from wbik.collision.broadphase import BIG, rotation_columns
from wbik.collision.coal_views import placement_rows, placement_view
from wbik.collision.pairs import SNAP
from wbik.collision.tilt import TILT_EPS_N, TILT_EPS_P, TILT_SIGNS, tilt_tables

if TYPE_CHECKING:
    from wbik.collision.broadphase import BroadPhase
    from wbik.collision.obstacles import Obstacle
    from wbik.collision.selection import SceneGeometry
    from wbik.robot import Robot


class RowBuilder:
    """The rows' tables, per-step caches and scratch of a scene's pairs.

    Parameters
    ----------
    robot : wbik.Robot
    geometry : SceneGeometry
        The built scene's geometry (placed: the placement view's check).
    obstacles : list of Obstacle
        The scene's obstacles (the list is shared, not copied).
    M1, M2, R : array (pairs, nv)
        The columns moving only the first body of each pair, only the second, and the motion
        bound (:func:`~wbik.collision.broadphase.motion_bounds`).

    Attributes
    ----------
    geometry : SceneGeometry
    R : array (pairs, nv)
    relmask : array (pairs, nv)
        ``M1 - M2``: the sign of each column in a pair's row (``omega_1 - omega_2 = Jw relmask``).
    tilt : TiltTables
        The tracked side of each pair for the tilt rows (:func:`~wbik.collision.tilt.tilt_tables`).
    hold : array (pairs,)
        ``d_s - SNAP``: pairs deeper than this after a step get a correction row.
    placements : array (geometries, 12) or None
        A read-only view of ``geometry.data.oMg`` (:func:`~wbik.collision.coal_views.placement_view`)
        that the tilt rows read; None: a copy each time.
    index, distance : array
        Scratch of the last :meth:`write` and :meth:`tilt_rows`: each row's pair and distance
        (replaced by a longer pair when :meth:`reserve` grows them).
    thr_list, beta, damper, theta, tilt_under, moving
        The caches of the last :meth:`threshold`'s dt (see there).

    The native rows (:class:`wbik.native.RowKernel`) hold the constant tables (a copy), the
    dt caches and the scratch (these registered: written in place only, and registered again
    whenever they are made anew). Pickling carries the tables, the caches and the scratch,
    not the geometry, the view or the native rows: :meth:`attach` makes those again on the
    copy's geometry.
    """

    #: What cannot travel (see :meth:`attach`).
    _NATIVE = frozenset(("geometry", "placements", "_native"))

    def __init__(
        self,
        robot: Robot,
        geometry: SceneGeometry,
        obstacles: list[Obstacle],
        M1: np.ndarray,
        M2: np.ndarray,
        R: np.ndarray,
    ) -> None:
        self.robot = robot
        self.obstacles = obstacles
        self.R = R
        n = len(geometry.gids)
        # Tilt rows: per pair, the tracked side, its geometry, inflation and vertices.
        self.tilt = tilt_tables(geometry.model, geometry.gids)
        self._tiltable = self.tilt.span > 0.0
        rot = rotation_columns(robot.model)
        self._rot_cols = (M1 + M2) * rot  # rotational coordinates moving a pair
        self.relmask = M1 - M2  # omega_1 - omega_2 = Jw * relmask
        # Per-step scratch of write (pairs that got rows: witness, normal; tilt candidates).
        self._Po = np.zeros((n, 3))
        self._No = np.zeros((n, 3))
        self._need = np.zeros(n, dtype=np.int64)
        self.index = np.zeros(0, dtype=np.int64)
        self.distance = np.zeros(0)
        self._inf_thr = np.full(n, np.inf)
        self.hold = geometry.d_s - SNAP  # correction rows: pairs deeper than this get a row
        self._stepped = False  # whether the dt caches exist (a threshold was computed)
        self.reset()
        self.attach(geometry)

    def attach(self, geometry: SceneGeometry) -> None:
        """Write on ``geometry`` (a new build, or a copy's): the view of its placements and
        the native rows on the tables, with the dt caches and the scratch registered."""
        self.geometry = geometry
        self.placements = placement_view(geometry.data)
        t = self.tilt
        self._native = native.RowKernel(
            self.relmask, geometry.d_s, SNAP, t.which, t.geom, t.start, t.counts, t.infl, t.V,
            t.V2, TILT_EPS_P, TILT_EPS_N, TILT_SIGNS,
        )  # fmt: skip
        self._native.set_scratch(self.index, self.distance, self._Po, self._No, self._need)
        if self._stepped:
            self._register_step()

    def _register_step(self) -> None:
        self._native.set_step(
            self.damper, self.theta, self.tilt_under, self._tilt_B, self._tilt_reach_of,
            self._tilt_ok,
        )  # fmt: skip

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._NATIVE}

    def reset(self) -> None:
        """Forget the dt caches (and the tilt reach cache): the next :meth:`threshold` makes
        them again."""
        self._reach_dt: float | None = None

    def reserve(self, rows: int) -> None:
        """Scratch for ``rows`` rows (:attr:`index`, :attr:`distance`)."""
        if self.index.size < rows:
            self.index = np.zeros(rows, dtype=np.int64)
            self.distance = np.zeros(rows)
            self._native.set_scratch(self.index, self.distance, self._Po, self._No, self._need)

    # ------------------------------------------------------------------ per step
    def threshold(self, dt: float) -> np.ndarray:
        """Distance [m] under which a pair needs a row for a step of dt.

        ``max(d_i, d_s + reach)``, reach being the most the pair's distance can shrink in one
        step at the robot's velocity limits (and the obstacle's known velocity): a pair beyond
        it can neither enter the damper band nor get through ``d_s`` before the next step.
        Everything that depends on dt only is cached with it: the same thresholds as a list
        (:attr:`thr_list`), the damper rates :attr:`beta` and :attr:`damper` (d_s, d_i, beta
        per pair), the most relative rotation :attr:`theta` of each pair in one step, the
        tilt gate :attr:`tilt_under`, and the obstacles that move (:attr:`moving`).
        """
        if self._reach_dt != dt:
            g = self.geometry
            vmax = np.minimum(self.robot.velocity_limit * dt, BIG)
            reach = self.R @ vmax
            theta = self._rot_cols @ vmax
            self.moving: list[Obstacle] = []
            for i, o in enumerate(self.obstacles):
                v = o.velocity
                if v.any():
                    ks = g.pairs_of_obstacle[i]
                    spin = float(np.linalg.norm(v[3:]))
                    reach[ks] += dt * (float(np.linalg.norm(v[:3])) + spin * min(o.reach, BIG))
                    theta[ks] += dt * spin
                    self.moving.append(o)
            self._reach_cache = np.maximum(g.d_i, g.d_s + reach)
            self.thr_list: list[float] = self._reach_cache.tolist()
            self.beta = np.minimum(1.0, g.xi * dt / (g.d_i - g.d_s))
            self.damper = np.column_stack((g.d_s, g.d_i, self.beta))
            # Most relative rotation of each pair's bodies in one step [rad].
            self.theta = np.minimum(theta, np.pi)
            # Worst first-order error of a single witness row under that rotation [m], and the
            # distance under which a pair's margin after the step, (1 - beta)(d - d_s), may
            # be smaller than it: only those pairs are examined for tilt rows.
            gate = self.tilt.span * self.theta
            with np.errstate(divide="ignore", invalid="ignore"):  # beta = 1: no margin left
                under = g.d_s + gate / (1.0 - self.beta)
            self.tilt_under = np.where(self._tiltable, np.minimum(g.d_i, under), -np.inf)
            # Per-pair tilt reach cache (see tilt_rows): it depends on theta.
            npairs = len(g.d_s)
            self._tilt_B = np.zeros((npairs, 3, 2))
            self._tilt_reach_of = np.zeros(npairs)
            self._tilt_ok = np.zeros(npairs, dtype=np.bool_)
            self._reach_dt = dt
            self._stepped = True
            self._register_step()
        return self._reach_cache

    def write(
        self, cand: np.ndarray, D: np.ndarray, PN: np.ndarray, thr: np.ndarray,
        broad: BroadPhase, Jw: np.ndarray, max_rows: int, J: np.ndarray, lo: np.ndarray,
    ) -> tuple[int, int, int]:  # fmt: skip
        """The witness rows of the queried pairs ``cand`` (:meth:`DistanceQueries.query
        <wbik.collision.queries.DistanceQueries.query>`'s ``D`` and ``PN``) nearer than their
        threshold ``thr``, at most ``max_rows``, the nearest by ``d - d_s``, into ``J`` and
        ``lo`` (``Jw``: the WORLD joint Jacobians; :meth:`reserve` first); their pairs and
        distances into :attr:`index` and :attr:`distance`, the distances into ``broad``'s
        bounds. Returns ``(rows, pairs cut, tilt candidates)``."""
        return self._native.block(cand, D, PN, thr, broad.low, broad.dist, Jw, max_rows, J, lo)

    def write_all(
        self, D: np.ndarray, PN: np.ndarray, broad: BroadPhase, Jw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(J, lo)``: the rows of every pair (``D``, ``PN``: each pair's distance, first
        witness point and normal, in pair order), no threshold, no cut, into new arrays (the
        last step's scratch stays readable); the distances go into ``broad``'s bounds."""
        n = len(D)
        nv = self.relmask.shape[1]
        J, lo = np.empty((n, nv)), np.empty(n)
        self._native.block_into(
            np.arange(n), D, PN, self._inf_thr, broad.low, broad.dist, Jw, n, J, lo,
            np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 3)), np.empty((n, 3)),
            np.empty(n, dtype=np.int64),
        )  # fmt: skip
        return J, lo

    def approach(self, m: int) -> np.ndarray:
        """n . (velocity of the obstacle's witness point) [m/s] of the first ``m`` rows of the
        last :meth:`write` (0 for self pairs)."""
        p2 = self._Po[:m] + self.distance[:m, None] * self._No[:m]
        return self.obstacle_approach(self.index[:m], p2, self._No[:m])

    def obstacle_approach(self, idx: np.ndarray, p2: np.ndarray, n: np.ndarray) -> np.ndarray:
        """n . (velocity of the obstacle's witness point ``p2``) [m/s] for each row of pair
        ``idx`` (0 for self pairs)."""
        out = np.zeros(len(idx))
        obstacle_of = self.geometry.obstacle_of
        for r, k in enumerate(idx.tolist()):
            oid = obstacle_of[k]
            if oid < 0:
                continue
            o = self.obstacles[oid]
            v = o.velocity
            if not v.any():
                continue
            u = v[:3] + np.cross(v[3:], p2[r] - o.pose.translation)
            out[r] = n[r] @ u
        return out

    def tilt_rows(
        self, Jw: np.ndarray, m: int, c: int, J: np.ndarray, lo: np.ndarray, max_tilt: int
    ) -> int:
        """Add the rows that also bound tilts, for near polytope pairs whose margin is thin
        (derivation and gate: ``docs/collision.md``, "Tilt rows"): one witness row is exact to
        first order only while the same feature stays nearest.

        The ``c`` tilt candidates of the last :meth:`write` (rows of its ``m`` witness rows,
        nearest first) get their tilt rows after row ``m`` (``Jw``: the WORLD joint
        Jacobians). Returns how many were added.
        """
        table = self.placements
        if table is None:  # oMg's storage could not be read in place: copy it
            table = placement_rows(self.geometry.data.oMg)
        return self._native.tilt(m, c, table, Jw, J, lo, max_tilt)

    def witness_rows(
        self, ks: list[int], points: list[Any], normals: list[Any], d: np.ndarray, Jw: np.ndarray
    ) -> np.ndarray:
        """The distance rows (m, nv) of the pairs ``ks`` from their first witness points,
        normals and distances ``d`` (their bounds unused)."""
        m = len(ks)
        J, lo = np.empty((m, self.relmask.shape[1])), np.empty(m)
        self._native.rows(np.array(ks), np.array(points), np.array(normals), d, Jw, J, lo)
        return J
