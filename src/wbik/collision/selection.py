"""The scene's pairs: groups, pair selection, and the geometry model they make.

:class:`PairSelection`, the first part of :class:`~wbik.collision.scene.CollisionScene`:
pair groups (:meth:`~PairSelection.add_self_collision`, :meth:`~PairSelection.add_obstacle`,
the filters themselves in :mod:`wbik.collision.pairs`), and at build time the
``pinocchio.GeometryModel`` of the robot's geometries, the obstacles and the watched pairs,
with each pair's damper parameters.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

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


class PairSelection:
    """Pair groups and the watched pairs of a :class:`~wbik.collision.scene.CollisionScene`."""

    # What CollisionScene.__init__ sets (see there).
    robot: Robot
    model: Any  # pinocchio.Model
    geometry_names: list[str]
    link_names: list[str]
    obstacles: list[Obstacle]
    groups: dict[str, PairGroup]
    pairs: list[PairInfo]
    in_contact_at_reference: list[tuple[str, str, float]]
    excluded: dict[str, int]
    _robot_objects: list[Any]  # pinocchio.GeometryObject
    _pairs: list[tuple[int, int, str]]  # (geom 1, geom 2 or -1-obstacle, group)
    _pair_set: set[tuple[int, int]]
    _built: bool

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
            cand = srdf_filter(self.model, objs, cand, str(srdf_path), self.excluded)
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
    def _build_pairs(self) -> None:
        """The geometry model (robot geometries, then obstacles) with the watched pairs, its
        data, and each pair's geometry indices, damper parameters and obstacle."""
        gm = pin.GeometryModel()
        for g in self._robot_objects:
            gm.addGeometryObject(g)
        self._obstacle_gid: list[int] = []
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
        self._gids: list[tuple[int, int]] = gids
        groups = [self.groups[g] for _, _, g in self._pairs]
        self.d_s = np.array([g.security_distance for g in groups])
        self.d_i = np.array([g.influence_distance for g in groups])
        self.xi = np.array([g.xi for g in groups])
        self._obstacle_of = np.array([-1 - b if b < 0 else -1 for _, b, _ in self._pairs], int)
        self._pairs_of_obstacle = [
            np.flatnonzero(self._obstacle_of == i) for i in range(len(self.obstacles))
        ]
