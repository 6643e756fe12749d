"""The collision scene: one robot's convex geometry, obstacles, watched pairs and their rows.

:class:`CollisionScene` holds the pairs (self-collision filtered by same/adjacent joints, the
SRDF and nearness at the reference posture, which is reported; robot-versus-obstacle per
link), one persistent ``pinocchio.GeometryData``, the broad phase and the per-step state; each
step it queries the candidate pairs and writes their distance rows (compiled:
:mod:`wbik.collision.kernels`). The maths (velocity damper, tilt rows, queries, broad phase) is
in ``docs/collision.md``.

One class whose methods share its per-step state (bounds, caches, scratch, coal's warm
starts), which pickling carries as one, written in three parts, each building its own tables:
the pairs (:class:`~wbik.collision.selection.PairSelection`), the distance queries
(:class:`~wbik.collision.queries.DistanceQueries`) and the rows
(:class:`~wbik.collision.rows.DistanceRows`). This module holds what ties them: the
construction, the build, pickling and the broad phase's state.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from wbik.collision.broadphase import joint_reach_table
from wbik.collision.coal_views import place_somewhere
from wbik.collision.geometry import bounding_sphere, convex_collision_model
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import PairGroup, PairInfo
from wbik.collision.rows import NO_PAIRS, DistanceRows
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

#: GJK/EPA tolerance of the scene's distance queries [m] (coal's default, 1e-6, leaves ~1e-6
#: noise on the distance: too coarse for d_s - 1e-4 guarantees and finite-difference checks).
GJK_TOLERANCE = 1e-9


class CollisionScene(DistanceRows):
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

    # ------------------------------------------------------------------ build
    def build(self) -> None:
        """Create the geometry model/data and the per-pair tables (done on first use)."""
        from wbik.collision import kernels  # numba: imported when the first scene is built

        self._kernel = kernels
        self.cut = 0
        self._build_pairs()  # the geometry model and data; each pair's tables
        # No identity rotation: what the checks of the in-place views need.
        place_somewhere(self.model, self.geom_model, self.geom_data)
        self._build_rows()  # motion bounds, tilt tables, scratch, the placements' view
        self._build_queries()  # distance requests, the results' views
        self._reset_broad_phase()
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
            state["_gjk_warm"] = self._gjk_warm_starts()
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
            self._set_gjk_warm_starts(warm)

    # ------------------------------------------------------------------ broad phase
    def _reset_broad_phase(self) -> None:
        n = len(self._pairs)
        self._low = np.full(n, -np.inf)  # lower bound on each pair's distance; -inf: query
        self._dist = np.full(n, np.nan)
        self._q_last = None
        #: Pair indices that got rows in the last :meth:`rows`, each once.
        self.last_hits = NO_PAIRS
        self._reach_dt = None
        self.queries = 0  # narrow-phase queries in the last step
        self.failures = 0  # queries that failed even when retried (pair left without a row)
