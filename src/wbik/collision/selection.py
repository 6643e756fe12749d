"""The scene's pairs: groups, pair selection, and the geometry model they make.

:class:`PairSelection`, the first part of a :class:`~wbik.collision.scene.CollisionScene`:
the robot's geometries, the pair groups (:meth:`~PairSelection.add_self_collision`,
:meth:`~PairSelection.add_obstacle`, the filters themselves in :mod:`wbik.collision.pairs`),
and at build time (:meth:`~PairSelection.build_geometry`) the :class:`SceneGeometry` they make:
the ``pinocchio.GeometryModel`` of the robot's geometries, the obstacles and the watched pairs,
its data, and each pair's tables, which the scene's other parts share.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.collision.geometry import convex_collision_model
from wbik.collision.obstacles import Obstacle
from wbik.collision.pairs import (
    CollisionPairWarning,
    PairGroup,
    PairInfo,
    pair_distances,
    select_geometries,
    self_pair_candidates,
    srdf_filter,
)
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """What a built scene's parts share: the geometry model and data of its pairs, and each
    pair's tables (made by :meth:`PairSelection.build_geometry`; pair k is the model's
    collision pair k, in the order of :attr:`PairSelection.pairs`).

    Attributes
    ----------
    model : pinocchio.GeometryModel
        The robot's geometries (same indices as :attr:`PairSelection.objects`), then one per
        obstacle; the watched pairs are its collision pairs.
    data : pinocchio.GeometryData
        Its persistent data: placements, distance requests and results (coal's warm starts).
    gids : list of (int, int)
        Each pair's geometry indices in :attr:`model`.
    obstacle_gid : list of int
        Each obstacle's geometry index in :attr:`model`.
    obstacle_of : array (pairs,) of int
        Each pair's obstacle (index in :attr:`PairSelection.obstacles`), -1 for a self pair.
    pairs_of_obstacle : list of array of int
        The pairs of each obstacle.
    d_s, d_i, xi : array (pairs,)
        Each pair's security and influence distances [m] and damper gain [m/s].
    """

    model: Any  # pinocchio.GeometryModel
    data: Any  # pinocchio.GeometryData
    gids: list[tuple[int, int]]
    obstacle_gid: list[int]
    obstacle_of: np.ndarray
    pairs_of_obstacle: list[np.ndarray]
    d_s: np.ndarray
    d_i: np.ndarray
    xi: np.ndarray


class PairSelection:
    """The robot's geometries, the pair groups and the watched pairs of a scene.

    Parameters
    ----------
    robot : wbik.Robot
    convex : bool
        Replace meshes by convex hulls (:func:`~wbik.collision.geometry.convex_collision_model`).

    Attributes
    ----------
    robot : wbik.Robot
    convex : bool
    objects : list of pinocchio.GeometryObject
        The robot's geometries (geometry index i is ``objects[i]``).
    geometry_names, link_names : list of str
        Each geometry's name and its link's (its parent frame's) name.
    obstacles : list of Obstacle
        The obstacles of the pairs, in the order they were first added.
    groups : dict of str to PairGroup
    pairs : list of PairInfo
        The watched pairs, in row order.
    entries : list of (int, int, str)
        The same pairs as geometry indices: ``(first, second, group)``, ``second = -1 - i``
        for obstacle i.
    in_contact_at_reference, excluded
        See :class:`~wbik.collision.scene.CollisionScene`.
    version : int
        Incremented whenever a pair or an obstacle is added (a built scene is then out of date).
    """

    def __init__(self, robot: Robot, *, convex: bool = True) -> None:
        self.robot = robot
        self.convex = bool(convex)
        self.objects = self._robot_objects()
        frames = robot.model.frames
        self.geometry_names = [g.name for g in self.objects]
        self.link_names = [
            frames[g.parentFrame].name if g.parentFrame < len(frames) else g.name
            for g in self.objects
        ]
        self.obstacles: list[Obstacle] = []
        self.groups: dict[str, PairGroup] = {}
        self.entries: list[tuple[int, int, str]] = []
        self._pair_set: set[tuple[int, int]] = set()
        self.pairs: list[PairInfo] = []
        self.in_contact_at_reference: list[tuple[str, str, float]] = []
        self.excluded = {"same joint": 0, "adjacent": 0, "srdf": 0}
        self.version = 0

    def _robot_objects(self) -> list[Any]:
        robot = self.robot
        if self.convex:
            return convex_collision_model(robot)
        return list(robot.collision_model.geometryObjects)

    # Pickling and copies: Pinocchio's geometry objects do not travel; the copy makes them
    # again from its robot.
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "objects"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.objects = self._robot_objects()

    # ------------------------------------------------------------------ pair groups
    def _group(self, group: PairGroup) -> PairGroup:
        if not isinstance(group, PairGroup):
            raise InvalidInputError("expected a wbik.collision.PairGroup")
        old = self.groups.get(group.name)
        if old is not None and old != group:
            raise InvalidInputError(f"pair group {group.name!r} already exists with other values")
        self.groups[group.name] = group
        return group

    def _select(self, links: Iterable[str] | str | None) -> set[int]:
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
        stacklevel: int = 2,
    ) -> int:
        """Watch robot-robot pairs; returns how many were added.

        Candidates are the pairs among ``links`` (link or geometry names, glob patterns; all by
        default), or between ``links`` and ``other_links``. Removed: pairs on the same joint or
        on adjacent joints (parent/child), pairs the SRDF disables (``srdf``: a path, ``None``
        for the robot's own, ``False`` for none), and pairs nearer than the group's security
        distance at the reference posture (listed in :attr:`in_contact_at_reference`, with a
        :class:`CollisionPairWarning`; ``stacklevel`` is the warning's, 3 from the scene).
        """
        self._group(group)
        first = self._select(links)
        second = first if other_links is None else self._select(other_links)
        objs, model = self.objects, self.robot.model
        cand = self_pair_candidates(
            objs, model.parents, first, second, self._pair_set, self.excluded
        )
        srdf_path = self.robot.srdf if srdf is None else (None if srdf is False else srdf)
        if srdf_path and cand:
            cand = srdf_filter(model, objs, cand, str(srdf_path), self.excluded)
        if check_reference and cand:
            d = pair_distances(model, objs, cand, self.robot.q_ref)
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
                    stacklevel=stacklevel,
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
            self.version += 1
        oid = next(i for i, o in enumerate(self.obstacles) if o is obstacle)
        n = 0
        for i in sorted(self._select(links)):
            if self.objects[i].parentJoint == 0 or (i, -1 - oid) in self._pair_set:
                continue
            self._add_pair(i, -1 - oid, group.name)
            n += 1
        return n

    def _add_pair(self, a: int, b: int, group: str) -> None:
        self.entries.append((a, b, group))
        self._pair_set.add((a, b))
        nb = self.obstacles[-1 - b].name if b < 0 else self.geometry_names[b]
        lb = self.obstacles[-1 - b].name if b < 0 else self.link_names[b]
        self.pairs.append(PairInfo(self.geometry_names[a], nb, self.link_names[a], lb, group))
        self.version += 1

    # ------------------------------------------------------------------ build
    def build_geometry(self) -> SceneGeometry:
        """The geometry model (robot geometries, then obstacles) with the watched pairs, its
        data, and each pair's geometry indices, damper parameters and obstacle."""
        gm = pin.GeometryModel()
        for g in self.objects:
            gm.addGeometryObject(g)
        obstacle_gid = [
            gm.addGeometryObject(pin.GeometryObject(o.name, 0, 0, o.pose, o.geometry))
            for o in self.obstacles
        ]
        gids = []
        for a, b, _ in self.entries:
            gb = obstacle_gid[-1 - b] if b < 0 else b
            gm.addCollisionPair(pin.CollisionPair(a, gb))
            gids.append((a, gb))
        groups = [self.groups[g] for _, _, g in self.entries]
        obstacle_of = np.array([-1 - b if b < 0 else -1 for _, b, _ in self.entries], int)
        return SceneGeometry(
            model=gm,
            data=gm.createData(),
            gids=gids,
            obstacle_gid=obstacle_gid,
            obstacle_of=obstacle_of,
            pairs_of_obstacle=[
                np.flatnonzero(obstacle_of == i) for i in range(len(self.obstacles))
            ],
            d_s=np.array([g.security_distance for g in groups]),
            d_i=np.array([g.influence_distance for g in groups]),
            xi=np.array([g.xi for g in groups]),
        )
