r"""Collision avoidance: self-collision and robot-versus-obstacle distances kept above a margin.

One row per watched pair nearer than its influence distance (velocity damper, see
``docs/collision.md`` for the derivation and the broad phase): with witness points
:math:`p_1, p_2`, normal :math:`n` and distance d [m],

.. math:: n^T (J_{p_2} - J_{p_1})\, dq \ \ge\ -\beta\,(d - d_s) - n^T u\, dt,\qquad
          \beta = \min(1,\ \xi\, dt / (d_i - d_s)),

u being a known obstacle velocity (units: rows in m per unit of dq, bounds in m). Pairs
beyond ``d_i`` get a row only if one step at the velocity limits could bring them within
``d_s``; near face contacts get four tilt rows instead of one. Rows are padded to a fixed count
(``max_rows + 3 max_tilt``) with ``0 >= -1`` so the QP keeps its shape.

Hard at level 0 (``Stack(hard=[task])``): the solver clips the bounds so ``dq = 0`` is always
feasible, so a start inside ``d_s`` only forbids getting closer; a soft level (an inequality
task with slack) also pushes pairs back out of ``d_s``, which a moving obstacle needs:
``Stack(levels=[[avoid], [posture]])``. In one level with other tasks the slack is weighed
against them (``cost``), which does not keep a margin.

Examples
--------
>>> avoid = wbik.CollisionAvoidanceTask(obstacles=[wbik.Obstacle.box((0.3, 0.1, 0.3), (0.3, 0.2, 0.2))])
>>> avoid.add_self_collision(["arm_left_*"], ["torso_*"], security_distance=0.03)
>>> stack = wbik.Stack(hard=[avoid], levels=[[hand], [posture]])
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import PairGroup, PairInfo
from wbik.collision.scene import CollisionScene
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import ABSENT, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot
    from wbik.scenario.reader import KeyPath
    from wbik.scenario.task_tables import TaskContext

#: Bound of the padding rows: ``0 >= -1`` [m] always holds.
_PAD = -1.0
#: Default caps on the pairs given rows per step and on those given tilt rows.
_DEFAULT_MAX_ROWS = 32
#: The largest ``max_rows`` and ``max_tilt`` accepted: each row is a dense row of the QP (nv
#: entries), and the rows are preallocated (``max_rows = 1e9`` asked for 7.45 GiB).
MAX_ROWS = 10_000
_DEFAULT_MAX_TILT = 4


def _slack_cost(context: TaskContext, value: Any, key: KeyPath) -> float:
    """``cost`` of a collision task in a scenario file: one number (1/m)."""
    cost = context.scalar_or_vector(value, key)
    if isinstance(cost, np.ndarray):
        raise context.error(key, "expected a number (slack cost, 1/m)")
    return cost


def _links(context: TaskContext, value: Any, key: KeyPath) -> str | list[str]:
    """``links`` of a collision task in a scenario file: ``"all"`` or link names."""
    return value if value == "all" else context.names(value, key, "link names")


class CollisionAvoidanceTask(Task):
    r"""Keep collision pairs at least their security distance apart (an inequality task).

    Parameters
    ----------
    self_collision : bool
        Watch the robot's own pairs (filtered: same/adjacent joints, SRDF, contact at the
        reference posture; see :meth:`add_self_collision`).
    obstacles : list of Obstacle
        World obstacles, watched against ``links``.
    links : "all" or list of str
        Links (or collision geometry names, glob patterns) that the ``obstacles`` are watched
        against.
    self_collision_links : list of str, optional
        Restrict self-collision pairs to these links (both sides), e.g. arms and torso.
    security_distance : float
        ``d_s`` [m] of the default groups (default 0.02).
    influence_distance : float
        ``d_i`` [m] of the default groups (default 0.10).
    xi : float
        Damper gain [m/s] of the default groups (default 0.5): the approach speed allowed at
        ``d_i``.
    srdf : str, False or None
        SRDF whose disabled pairs are dropped; ``None``: the robot's own; ``False``: none.
    max_rows : int, optional
        Most pairs given a row per step, at most :data:`MAX_ROWS` (10,000); default
        ``min(pairs, 32)``. With more pairs in reach,
        the nearest (smallest ``d - d_s``) keep theirs (:attr:`cut` counts the others). The
        rows always number ``max_rows + 3 max_tilt`` (unused ones read ``0 >= -1``), so the QP
        keeps its shape; giving ``max_rows`` fixes it whatever the pairs, so obstacles can be
        added after the solver's first step (otherwise the count follows the pairs, and the
        stack must be rebuilt).
    max_tilt : int, optional
        Most pairs (the nearest inside their influence distance, whose margin a tilt could
        eat) that get four tilt rows instead of one, for face contacts between polytopes (see
        ``docs/collision.md``, "Tilt rows"); default ``min(max_rows, 4)``; at
        most :data:`MAX_ROWS`.
    broad_phase : {"motion", "spheres", "none"}
        See :class:`~wbik.collision.scene.CollisionScene`.
    warm_start : {"support", "cached"}
        See :class:`~wbik.collision.scene.CollisionScene`.
    convex : bool
        Use convex hulls of the collision meshes (default; ``False`` queries meshes, ~300 us a
        pair).
    cost : float
        Slack cost [1/m] of the rows when the task sits in a soft level.
    name : str, optional
    """

    toml_kind = "collision"
    toml_keys = {
        "cost": Key.custom(_slack_cost),
        "obstacles": Key.obstacles(),
        "links": Key.custom(_links),
        "self_collision": Key.boolean(),
        "security_distance": Key.number(minimum=0.0, unit="m"),
        "influence_distance": Key.number(minimum=0.0, unit="m"),
        "xi": Key.number(minimum=0.0, unit="m/s"),
        "max_rows": Key.integer(minimum=0, maximum=MAX_ROWS),
        "max_tilt": Key.integer(minimum=0, maximum=MAX_ROWS),
    }
    dim = 0  # known at bind

    def __init__(
        self,
        *,
        self_collision: bool = True,
        obstacles: Sequence[Obstacle] = (),
        links: Iterable[str] | str = "all",
        self_collision_links: Iterable[str] | None = None,
        security_distance: float = 0.02,
        influence_distance: float = 0.10,
        xi: float = 0.5,
        srdf: str | bool | None = None,
        max_rows: int | None = None,
        max_tilt: int | None = None,
        broad_phase: str = "motion",
        warm_start: str = "support",
        convex: bool = True,
        cost: float = 1.0,
        name: str | None = None,
    ) -> None:
        self._defaults = dict(
            security_distance=float(security_distance),
            influence_distance=float(influence_distance),
            xi=float(xi),
        )
        PairGroup("defaults", **self._defaults)  # validate now
        for what, value in (("max_rows", max_rows), ("max_tilt", max_tilt)):
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ROWS
            ):
                raise InvalidInputError(
                    f"CollisionAvoidanceTask: {what} must be an int in [0, {MAX_ROWS}], "
                    f"got {value!r}"
                )
        if broad_phase not in ("motion", "spheres", "none"):
            raise InvalidInputError("broad_phase must be 'motion', 'spheres' or 'none'")
        if warm_start not in ("support", "cached"):
            raise InvalidInputError("warm_start must be 'support' or 'cached'")
        self.max_rows = max_rows
        self.max_tilt = max_tilt
        self._options: dict[str, Any] = dict(
            convex=convex, broad_phase=broad_phase, warm_start=warm_start
        )
        self._requests: list[tuple] = []
        super().__init__(cost=cost, gain=1.0, name=name)
        self.scene: CollisionScene | None = None
        self._dirty = True
        self._last = (np.zeros(0, dtype=int), np.zeros(0))
        if self_collision:
            self.add_self_collision(self_collision_links, srdf=srdf)
        for obstacle in obstacles:
            self.add_obstacle(obstacle, links)

    def default_name(self) -> str:
        return "CollisionAvoidanceTask"

    # ------------------------------------------------------------------ pairs
    def _make_group(self, name: str, **overrides: float | None) -> PairGroup:
        values = dict(self._defaults)
        values.update({k: float(v) for k, v in overrides.items() if v is not None})
        return PairGroup(name, **values)

    def add_self_collision(
        self,
        links: Iterable[str] | str | None = None,
        other_links: Iterable[str] | str | None = None,
        *,
        group: str | None = None,
        security_distance: float | None = None,
        influence_distance: float | None = None,
        xi: float | None = None,
        srdf: str | bool | None = None,
    ) -> None:
        """Watch robot-robot pairs among ``links`` (or between ``links`` and ``other_links``).

        Each call makes a pair group (``group``, default ``"self"``, ``"self#2"``, ...) with its
        own distances and gain; pairs already watched keep their first group.
        """
        name = group or self._fresh("self")
        g = self._make_group(
            name,
            security_distance=security_distance,
            influence_distance=influence_distance,
            xi=xi,
        )
        self._requests.append(("self", g, links, other_links, srdf))
        self._changed()

    def add_obstacle(
        self,
        obstacle: Obstacle,
        links: Iterable[str] | str = "all",
        *,
        group: str | None = None,
        security_distance: float | None = None,
        influence_distance: float | None = None,
        xi: float | None = None,
    ) -> None:
        """Watch ``obstacle`` against ``links`` ("all" or link/geometry names, globs).

        The pair group is named after the obstacle unless ``group`` is given.
        """
        if not isinstance(obstacle, Obstacle):
            raise InvalidInputError("add_obstacle: expected a wbik.Obstacle")
        g = self._make_group(
            group or self._fresh(obstacle.name),
            security_distance=security_distance,
            influence_distance=influence_distance,
            xi=xi,
        )
        self._requests.append(("obstacle", g, obstacle, links))
        self._changed()

    def _fresh(self, base: str) -> str:
        names = {r[1].name for r in self._requests}
        name, i = base, 2
        while name in names:
            name, i = f"{base}#{i}", i + 1
        return name

    def _changed(self) -> None:
        self._dirty = True
        if self.robot is not None:
            self.bind(self.robot)

    @property
    def obstacles(self) -> list[Obstacle]:
        """The obstacles the task watches (:meth:`add_obstacle` adds one)."""
        return [r[2] for r in self._requests if r[0] == "obstacle"]

    # ------------------------------------------------------------------ scenario files
    def to_toml(self) -> dict[str, Any]:
        """As :meth:`Task.to_toml`. A scenario file says what the constructor takes: the
        robot's own pairs in one default group, and obstacles (each in its own default group)
        against the same links; a task built further (:meth:`add_self_collision` with links or
        distances, obstacles against different links, other options) is refused, named."""
        why = self._not_in_a_file()
        if why:
            raise InvalidInputError(f"{self.name}: a scenario file cannot say {why}")
        table = super().to_toml()
        # Always written: an absent key means every obstacle of the file.
        table["obstacles"] = self.toml_value("obstacles")
        return table

    def _not_in_a_file(self) -> str:
        """What about this task a scenario file cannot say ("" when nothing)."""
        if self._options != dict(convex=True, broad_phase="motion", warm_start="support"):
            return f"its options {self._options} (the file's are the defaults)"
        selfs = [r for r in self._requests if r[0] == "self"]
        if selfs and self._requests[0][0] != "self" or len(selfs) > 1:
            return "self-collision pairs added after obstacles, or more than one group of them"
        defaults = {k: getattr(PairGroup("x", **self._defaults), k) for k in self._defaults}
        for req in self._requests:
            group = req[1]
            if {k: getattr(group, k) for k in defaults} != defaults:
                return f"pair group {group.name!r}'s own distances (the file has one set)"
            if req[0] == "self" and req[2:] != (None, None, None):
                return "self-collision pairs among chosen links (or from an SRDF of its own)"
        links = {repr(r[3]) for r in self._requests if r[0] == "obstacle"}
        if len(links) > 1:
            return "obstacles watched against different links"
        return ""

    def toml_value(self, key: str) -> Any:
        """As :meth:`Task.toml_value`, from the pairs this task watches."""
        obstacle_requests = [r for r in self._requests if r[0] == "obstacle"]
        if key == "self_collision":
            return any(r[0] == "self" for r in self._requests)
        if key == "obstacles":
            return [r[2].name for r in obstacle_requests]
        if key == "links":
            return obstacle_requests[0][3] if obstacle_requests else ABSENT
        if key in self._defaults:
            return self._defaults[key]
        return super().toml_value(key)

    # ------------------------------------------------------------------ binding
    def bind(self, robot: Robot) -> None:
        if self.robot is robot and not self._dirty and self.scene is not None:
            return
        super().bind(robot)
        scene = CollisionScene(robot, **self._options)
        for req in self._requests:
            if req[0] == "self":
                _, g, links, other, srdf = req
                scene.add_self_collision(g, links, other, srdf=srdf)
            else:
                _, g, obstacle, links = req
                scene.add_obstacle(obstacle, g, links)
        scene.build()
        self.scene = scene
        self._dirty = False
        n = len(scene.pairs)
        # Given caps fix the shape whatever the pairs (obstacles may be added later).
        self._pairs_cap = min(n, _DEFAULT_MAX_ROWS) if self.max_rows is None else self.max_rows
        tilt = min(self._pairs_cap, _DEFAULT_MAX_TILT) if self.max_tilt is None else self.max_tilt
        self._tilt_cap = min(tilt, self._pairs_cap)
        self.dim = self._pairs_cap + 3 * self._tilt_cap
        self.finalize_dims()
        self._last = (np.zeros(0, dtype=int), np.zeros(0))
        self._hi = np.full(self.dim, np.inf)
        self._hi.setflags(write=False)  # shared by every step's rows: never written

    def _scene(self, configuration: Configuration) -> CollisionScene:
        if self.robot is not configuration.robot or self._dirty or self.scene is None:
            self.bind(configuration.robot)
        assert self.scene is not None  # made by bind
        return self.scene

    def reset(self) -> None:
        """Forget the steps so far (broad-phase bounds, coal's warm starts): the next step's
        rows are what a new task's would be, to the last bit. For a new motion."""
        if self.scene is not None:
            self.scene.start_over()

    @property
    def pairs(self) -> list[PairInfo]:
        """The watched pairs (needs a bound robot)."""
        return [] if self.scene is None else list(self.scene.pairs)

    @property
    def in_contact_at_reference(self) -> list[tuple[str, str, float]]:
        """Self pairs dropped for being nearer than ``d_s`` at the reference posture (names, m)."""
        return [] if self.scene is None else list(self.scene.in_contact_at_reference)

    @property
    def active_pairs(self) -> list[tuple[PairInfo, float]]:
        """Pairs that got rows in the last :meth:`compute_rows`, with their distance [m]."""
        idx, d = self._last
        assert self.scene is not None  # rows were computed
        seen: dict[int, float] = {}
        for k, x in zip(idx.tolist(), d.tolist()):
            seen.setdefault(k, x)
        return [(self.scene.pairs[k], x) for k, x in seen.items()]

    def witnesses(
        self, configuration: Configuration
    ) -> list[tuple[PairInfo, float, np.ndarray, np.ndarray]]:
        """The pairs that got rows in the last :meth:`compute_rows`, each with its distance
        [m] and witness points on its first and second body (world, m) at ``configuration``
        (one exact query a pair: for drawing them, as the live viewer does)."""
        if self.scene is None:
            return []
        out = []
        for k in dict.fromkeys(self._last[0].tolist()):
            d, p1, p2, _ = self.scene.witness(configuration, k)
            out.append((self.scene.pairs[k], float(d), p1, p2))
        return out

    # ------------------------------------------------------------------ maths
    @property
    def is_inequality(self) -> bool:
        return True

    def compute_rows(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``(J, lo, hi, cost)``: ``J dq >= lo`` [m], ``hi = inf``, padded to ``dim``.

        ``J`` and ``lo`` are new arrays each step (a few hundred bytes; step reports read them
        later), everything else (geometry data, pair tables, broad-phase state) is persistent.
        """
        scene = self._scene(configuration)
        J = np.zeros((self.dim, configuration.model.nv))
        lo = np.full(self.dim, _PAD)
        self._fill(scene, configuration, dt, J, lo)
        return J, lo, self._hi, self.masked_cost

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        """:meth:`compute_rows` written straight into a solver's block (no padded copies)."""
        scene = self._scene(configuration)
        if not J.flags.c_contiguous:  # the compiled rows write C-ordered blocks
            Jc = np.zeros(J.shape)
            self._fill(scene, configuration, dt, Jc, lo)
            J[...] = Jc
        else:
            self._fill(scene, configuration, dt, J, lo)
        hi[...] = np.inf

    def _fill(
        self,
        scene: CollisionScene,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
    ) -> None:
        t = scene.rows_into(configuration, dt, J, lo, self._pairs_cap, self._tilt_cap)
        J[t:] = 0.0
        lo[t:] = _PAD
        # Views of the scene's scratch, valid until its next rows (what active_pairs reads).
        self._last = (scene.last_index[:t], scene.last_distance[:t])

    @property
    def cut(self) -> int:
        """Pairs in reach left without a row in the last step because of ``max_rows``."""
        return 0 if self.scene is None else self.scene.cut

    def correction_rows(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton correction ``(J, r)``, ``J delta = r`` [m], after a step: the pairs
        that ended nearer than ``d_s`` (by more than the hold band) back to ``d_s``.

        Meant for a solver's post-step refinement at ``configuration = q + dq``. Only the pairs
        that had rows in the last :meth:`compute_rows` are queried: any other was beyond
        ``max(d_i, d_s + reach)`` and cannot have come within ``d_s`` in one step inside the
        velocity limits. No tilt rows, no broad-phase update: a fraction of a step's cost.
        """
        scene = self._scene(configuration)
        idx = scene.last_hits
        if not idx.size:
            return np.zeros((0, configuration.model.nv)), np.zeros(0)
        return scene.correction_rows(configuration, idx)

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        """``e = d - d_s`` [m] and the distance Jacobians of the nearest ``dim`` pairs (exact).

        Padding rows (fewer pairs than rows) read ``e = 1`` with a zero Jacobian.
        """
        scene = self._scene(configuration)
        idx, d, Jr, _ = scene.exact_rows(configuration)
        order = np.argsort(d - scene.d_s[idx], kind="stable")[: self.dim]
        e = np.ones(self.dim)
        J = np.zeros((self.dim, configuration.model.nv))
        m = len(order)
        e[:m] = d[order] - scene.d_s[idx[order]]
        J[:m] = Jr[order]
        return e, J

    def distances(self, configuration: Configuration) -> np.ndarray:
        """Exact distance [m] of every watched pair, in :attr:`pairs` order."""
        return self._scene(configuration).distances(configuration)

    def violation(self, configuration: Configuration) -> float:
        """Norm of the security-distance shortfalls ``max(d_s - d, 0)`` over all pairs [m]."""
        scene = self._scene(configuration)
        short = np.maximum(scene.d_s - scene.distances(configuration), 0.0)
        return float(np.linalg.norm(short))

    def __repr__(self) -> str:
        n = "?" if self.scene is None else len(self.scene.pairs)
        return f"CollisionAvoidanceTask(name={self.name!r}, pairs={n}, rows={self.dim})"
