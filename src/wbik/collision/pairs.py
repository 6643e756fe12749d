"""Pairs: their groups (damper parameters), their records, the damper bound, the filters.

* :class:`PairGroup`: security distance ``d_s`` [m], influence distance ``d_i`` [m] and damper
  gain ``xi`` [m/s] shared by a group of pairs; :func:`velocity_damper_bound`, their bound
  (derivation in ``docs/collision.md``, "Rows"), and :data:`SNAP`, its hold band.
* :class:`PairInfo`: one watched pair's names and group.
* The self-pair filters of :meth:`CollisionScene.add_self_collision
  <wbik.collision.scene.CollisionScene.add_self_collision>`: link/geometry name patterns
  (:func:`select_geometries`), same and adjacent joints (:func:`self_pair_candidates`), the
  SRDF (:func:`srdf_filter`), nearness at a posture (:func:`pair_distances`).
"""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik.exceptions import InvalidInputError


class CollisionPairWarning(UserWarning):
    """Self-collision pairs left out because they are already near at the reference posture."""


#: Pairs at most this far inside ``d_s`` [m] count as at ``d_s``: their row holds the distance
#: (bound 0) instead of pushing out. It absorbs GJK round-off and the second-order error a
#: linearised step leaves (|dq|^2 terms, micrometres at control rates), which would otherwise
#: be reported as hard rows violated at the start of the next step.
SNAP = 1e-5


@dataclass
class PairGroup:
    """Damper parameters shared by a group of pairs.

    Attributes
    ----------
    name : str
    security_distance : float
        ``d_s`` [m]: distance the rows keep.
    influence_distance : float
        ``d_i`` [m] > ``d_s``: the damper acts below it.
    xi : float
        Damper gain [m/s]: the approach speed allowed at ``d_i``, falling linearly to 0 at ``d_s``.
    """

    name: str
    security_distance: float = 0.02
    influence_distance: float = 0.10
    xi: float = 0.5

    def __post_init__(self) -> None:
        ds, di, xi = self.security_distance, self.influence_distance, self.xi
        if not (np.isfinite(ds) and np.isfinite(di) and 0 <= ds < di):
            raise InvalidInputError(
                f"group {self.name!r}: need 0 <= security_distance < influence_distance "
                f"(got {ds}, {di})"
            )
        if not np.isfinite(xi) or xi <= 0:
            raise InvalidInputError(f"group {self.name!r}: xi must be finite and > 0 (m/s)")


@dataclass(frozen=True)
class PairInfo:
    """One watched pair: geometry names, their links, and the group it belongs to."""

    first: str
    second: str
    first_link: str
    second_link: str
    group: str


def velocity_damper_bound(
    d: ArrayLike, d_s: ArrayLike, d_i: ArrayLike, xi: ArrayLike, dt: float
) -> np.ndarray:
    r"""Lower bound [m] on a pair's distance change over one step of ``dt`` seconds.

    .. math:: \Delta d \ \ge\ -\beta\,(d - d_s) - (1 - \beta)\max(d - d_i,\ 0),\qquad
              \beta = \min\!\big(1,\ \xi\, dt / (d_i - d_s)\big),

    i.e. ``-beta (d - d_s)`` below ``d_i`` (the damper ``d_dot >= -xi (d - d_s)/(d_i - d_s)``
    times dt) and ``-((d - d_i) + beta (d_i - d_s))`` beyond it (free travel to ``d_i``, then the
    damper), continuous at ``d_i``. Distances in m, ``xi`` in m/s, ``dt`` in s; at most
    ``d - d_s`` is ever closed in one step, whatever dt. Inside ``d_s`` the bound is positive
    (move out at the rate beta), except within ``SNAP`` of it, where it is 0 (hold).
    """
    d, d_s, d_i, xi = (np.asarray(x, dtype=float) for x in (d, d_s, d_i, xi))
    beta = np.minimum(1.0, xi * dt / (d_i - d_s))
    gap = d - d_s
    lo = -beta * gap - (1.0 - beta) * np.maximum(d - d_i, 0.0)
    return np.where((gap < 0.0) & (gap > -SNAP), 0.0, lo)


def select_geometries(
    patterns: Iterable[str] | str | None,
    link_names: Sequence[str],
    geometry_names: Sequence[str],
    robot_name: str,
) -> set[int]:
    """Robot geometries whose link or geometry name matches one of ``patterns`` (globs; a
    string, ``None`` or "all" for every geometry); InvalidInputError when a pattern matches none.
    """
    n = len(geometry_names)
    if patterns is None or patterns == "all":
        return set(range(n))
    if isinstance(patterns, str):
        patterns = [patterns]
    hits: set[int] = set()
    for pattern in patterns:
        found = {
            i
            for i in range(n)
            if fnmatch.fnmatchcase(link_names[i], pattern)
            or fnmatch.fnmatchcase(geometry_names[i], pattern)
        }
        if not found:
            raise InvalidInputError(
                f"no link or collision geometry of {robot_name!r} matches {pattern!r}"
            )
        hits |= found
    return hits


def self_pair_candidates(
    objects: Sequence[pin.GeometryObject], parents: Sequence[int], first: set[int],
    second: set[int], watched: set[tuple[int, int]], excluded: dict[str, int],
) -> list[tuple[int, int]]:  # fmt: skip
    """Pairs ``(a, b)``, ``a < b``, of one geometry of ``first`` and one of ``second``, not in
    ``watched``, in index order; pairs on the same joint or on adjacent joints (parent/child,
    ``parents`` the model's) are left out and counted in ``excluded`` ("same joint",
    "adjacent")."""
    cand: list[tuple[int, int]] = []
    seen: set[tuple[int, int]] = set()
    for i in sorted(first):
        for j in sorted(second):
            a, b = (i, j) if i < j else (j, i)
            if a == b or (a, b) in watched or (a, b) in seen:
                continue
            seen.add((a, b))
            ja, jb = objects[a].parentJoint, objects[b].parentJoint
            if ja == jb:
                excluded["same joint"] += 1
            elif parents[ja] == jb or parents[jb] == ja:
                excluded["adjacent"] += 1
            else:
                cand.append((a, b))
    return cand


def srdf_filter(
    model: pin.Model,
    objects: Sequence[pin.GeometryObject],
    cand: Sequence[tuple[int, int]],
    srdf_path: str | os.PathLike[str],
    excluded: dict[str, int],
) -> list[tuple[int, int]]:
    """The pairs of ``cand`` that the SRDF at ``srdf_path`` does not disable (in order); the
    others are counted in ``excluded["srdf"]``."""
    gm = pin.GeometryModel()
    for g in objects:
        gm.addGeometryObject(g)
    for a, b in cand:
        gm.addCollisionPair(pin.CollisionPair(a, b))
    pin.removeCollisionPairs(model, gm, str(srdf_path))
    kept = {(cp.first, cp.second) for cp in gm.collisionPairs}
    kept |= {(b, a) for a, b in kept}
    excluded["srdf"] += sum(1 for p in cand if p not in kept)
    return [p for p in cand if p in kept]


def pair_distances(
    model: pin.Model,
    objects: Sequence[pin.GeometryObject],
    pairs: Sequence[tuple[int, int]],
    q: np.ndarray,
) -> np.ndarray:
    """Distances of robot pairs at configuration q, through a throw-away geometry model."""
    gm = pin.GeometryModel()
    for g in objects:
        gm.addGeometryObject(g)
    for a, b in pairs:
        gm.addCollisionPair(pin.CollisionPair(a, b))
    data = model.createData()
    gd = gm.createData()
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    return np.array([pin.computeDistance(gm, gd, k).min_distance for k in range(len(pairs))])
