"""The broad phases: which pairs are provably too far to need a query this step.

* Motion bounds (``broad_phase="motion"``): :func:`motion_bounds` gives ``R[k, j]``, a bound on
  how fast pair k's distance changes per unit of tangent coordinate j, from the bounding
  spheres and the kinematic tree (:func:`joint_reach_table`, :func:`lever`, :func:`joint_kind`);
  :class:`BroadPhase` lowers each pair's distance bound by ``R |step|`` (natively:
  :class:`wbik.native.MotionBounds`) and :func:`obstacle_shift` by an obstacle's displacement.
* :class:`SphereBroadPhase` (``broad_phase="spheres"``): bounding spheres placed every step.
* :class:`BroadPhase`: a scene's broad phase, whichever kind, with the per-pair bounds and last
  distances it carries from step to step.

See ``docs/collision.md`` ("Broad phase").
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin

from wbik import native

if TYPE_CHECKING:
    from wbik.collision.selection import SceneGeometry

#: Stand-in for an infinite per-step joint displacement (keeps 0 * bound finite).
BIG = 1e9


_KINDS = [
    (re.compile(r"^JointModel(R[XYZ]|RUB[XYZ]|RevoluteUnaligned|RevoluteUnboundedUnaligned)$"),
     "revolute"),
    (re.compile(r"^JointModel(P[XYZ]|PrismaticUnaligned)$"), "prismatic"),
    (re.compile(r"^JointModelTranslation$"), "translation"),
    (re.compile(r"^JointModelFreeFlyer$"), "free_flyer"),
    (re.compile(r"^JointModelPlanar$"), "planar"),
    (re.compile(r"^JointModelSpherical(ZYX)?$"), "spherical"),
]  # fmt: skip


def joint_kind(joint: Any) -> str:
    """ "revolute", "prismatic", "translation", "free_flyer", "planar", "spherical" or "other"."""
    name = joint.shortname()
    for pattern, kind in _KINDS:
        if pattern.match(name):
            return kind
    return "other"


def _joint_travel(model: pin.Model, jid: int) -> float:
    """Bound on how far joint jid's own motion moves its output origin [m] (prismatic travel)."""
    jm = model.joints[jid]
    kind = joint_kind(jm)
    if kind in ("prismatic", "translation"):
        lo = model.lowerPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
        hi = model.upperPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
        span = float(np.sqrt((np.maximum(np.abs(lo), np.abs(hi)) ** 2).sum()))
        return span if np.isfinite(span) and span < 1e6 else math.inf
    if kind in ("revolute", "spherical"):
        return 0.0
    return math.inf  # free-flyer, planar, anything else: unbounded


def joint_reach_table(
    model: pin.Model,
    objects: Sequence[pin.GeometryObject],
    spheres: Sequence[tuple[np.ndarray, float]],
) -> dict[tuple[int, int], float]:
    """rho[(j, g)]: bound on the distance from joint j's origin to any point of geometry g
    (``objects[g]``, its bounding sphere ``spheres[g]`` = (center, radius) in its frame)."""
    # Length of the path from each joint's origin to each descendant's origin (any q).
    link = np.array([float(np.linalg.norm(M.translation)) for M in model.jointPlacements])
    extra = np.zeros(model.njoints)
    for jid in range(1, model.njoints):
        extra[jid] = _joint_travel(model, jid)
    table: dict[tuple[int, int], float] = {}
    for g, obj in enumerate(objects):
        c, r = spheres[g]
        tail = float(np.linalg.norm(obj.placement.act(c))) + r
        chain = list(model.supports[obj.parentJoint])  # root .. parent joint
        acc = tail
        for jid in reversed(chain):
            table[(jid, g)] = acc
            acc += link[jid] + extra[jid]
    return table


def moving_columns(model: pin.Model, jid: int) -> set[int]:
    """Tangent columns of the joints that move joint ``jid`` (itself included)."""
    cols: set[int] = set()
    for j in model.supports[jid]:
        if j == 0:
            continue
        jm = model.joints[j]
        cols.update(range(jm.idx_v, jm.idx_v + jm.nv))
    return cols


def column_joints(model: pin.Model) -> list[int]:
    """The joint of each tangent column of ``model`` (one pass: the motion bounds ask it for
    every column of every pair)."""
    owner = [0] * model.nv
    for j in range(1, model.njoints):
        jm = model.joints[j]
        owner[jm.idx_v : jm.idx_v + jm.nv] = [j] * jm.nv
    return owner


def lever(
    model: pin.Model,
    joint_reach: dict[tuple[int, int], float],
    col: int,
    g: int,
    owner: Sequence[int] | None = None,
) -> float:
    """Bound on |d(distance)/d q_col| for a point of geometry g (m per rad, or 1 per m);
    ``joint_reach`` as :func:`joint_reach_table` returns it, ``owner`` as
    :func:`column_joints` does (made here when not given)."""
    jid = (column_joints(model) if owner is None else owner)[col]
    jm = model.joints[jid]
    kind = joint_kind(jm)
    rho = joint_reach[(jid, g)]
    off = col - jm.idx_v
    if kind in ("prismatic", "translation"):
        return 1.0
    if kind == "free_flyer":
        return 1.0 if off < 3 else rho
    if kind == "planar":
        return 1.0 if off < 2 else rho
    if kind in ("revolute", "spherical"):
        return rho
    return 1.0 + rho  # another joint type: any point moves at most this per unit


def motion_bounds(
    model: pin.Model,
    objects: Sequence[pin.GeometryObject],
    joint_reach: dict[tuple[int, int], float],
    pairs: Sequence[tuple[int, int, str]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M1, M2, R)``, each (pairs, nv): the columns moving only the first body of each pair
    ``(a, b, ...)`` of ``pairs`` (1), those moving only the second (``b < 0``: an obstacle,
    none), and the motion bound ``R`` on them (:func:`lever`)."""
    cols_of = [moving_columns(model, obj.parentJoint) for obj in objects]
    owner = column_joints(model)
    n, nv = len(pairs), model.nv
    M1 = np.zeros((n, nv))
    M2 = np.zeros((n, nv))
    R = np.zeros((n, nv))
    for k, (a, b, _) in enumerate(pairs):
        ca = cols_of[a]
        cb = set() if b < 0 else cols_of[b]
        for c in ca - cb:
            M1[k, c] = 1.0
            R[k, c] = lever(model, joint_reach, c, a, owner)
        for c in cb - ca:
            M2[k, c] = 1.0
            R[k, c] = lever(model, joint_reach, c, b, owner)
    return M1, M2, R


def rotation_columns(model: pin.Model) -> np.ndarray:
    """(nv,) 1 on the rotational tangent coordinates (revolute, spherical, the base's
    rotation, any other joint), 0 on translations."""
    rot = np.zeros(model.nv)
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        kind = joint_kind(jm)
        if kind in ("revolute", "spherical", "other"):
            rot[jm.idx_v : jm.idx_v + jm.nv] = 1.0
        elif kind == "free_flyer":
            rot[jm.idx_v + 3 : jm.idx_v + 6] = 1.0
        elif kind == "planar":
            rot[jm.idx_v + 2] = 1.0
    return rot


def obstacle_shift(old: pin.SE3, new: pin.SE3, reach: float) -> float:
    """Bound [m] on how far any point of an obstacle (``reach``: its bounding radius about the
    frame origin) moved from pose ``old`` to ``new``; inf for a turned half-space."""
    theta = float(np.linalg.norm(pin.log3(old.rotation.T @ new.rotation)))
    shift = float(np.linalg.norm(new.translation - old.translation))
    if theta > 0.0:
        shift = shift + theta * reach  # inf for a turned half-space: query again
    return shift


class SphereBroadPhase:
    """Bounding spheres tested from the placements every step (``broad_phase="spheres"``).

    Parameters
    ----------
    gm : pinocchio.GeometryModel
        The scene's geometry model (robot geometries, then obstacles).
    gids : list of (int, int)
        Each pair's geometry indices in ``gm``.
    spheres : list of (array (3,), float)
        Bounding sphere (center in the geometry's frame, radius) of each geometry of ``gm``.
    """

    def __init__(
        self,
        gm: pin.GeometryModel,
        gids: Sequence[tuple[int, int]],
        spheres: Sequence[tuple[np.ndarray, float]],
    ) -> None:
        self._sphere_c = np.array([c for c, _ in spheres]) if spheres else np.zeros((0, 3))
        self._centers = np.zeros_like(self._sphere_c)
        self._sphere_r = np.array([r for _, r in spheres])
        self._pair_g1 = np.array([g for g, _ in gids], dtype=int)
        self._pair_g2 = np.array([g for _, g in gids], dtype=int)
        self._sphere_geoms = sorted(set(self._pair_g1.tolist()) | set(self._pair_g2.tolist()))
        self._halfspace_pairs = np.array(
            [
                isinstance(gm.geometryObjects[int(g)].geometry, coal.Halfspace)
                for g in self._pair_g2
            ],
            dtype=bool,
        )

    def candidates(self, gm: pin.GeometryModel, oMg: Any, thr: np.ndarray) -> np.ndarray:
        """Pairs whose bounding spheres (a half-space itself) are at most ``thr`` apart at the
        placements ``oMg``."""
        centers = self._centers
        for g in self._sphere_geoms:
            M = oMg[g]
            centers[g] = M.rotation @ self._sphere_c[g] + M.translation
        c1, c2 = centers[self._pair_g1], centers[self._pair_g2]
        gap = np.sqrt(((c1 - c2) ** 2).sum(axis=1))
        gap -= self._sphere_r[self._pair_g1]
        gap -= np.where(self._halfspace_pairs, 0.0, self._sphere_r[self._pair_g2])
        if self._halfspace_pairs.any():
            for k in np.flatnonzero(self._halfspace_pairs):
                hs = gm.geometryObjects[int(self._pair_g2[k])].geometry
                M = oMg[int(self._pair_g2[k])]
                n = M.rotation @ hs.n
                off = hs.d + n @ M.translation
                gap[k] = n @ c1[k] - off - self._sphere_r[self._pair_g1[k]]
        return np.flatnonzero(gap <= thr)


class BroadPhase:
    """A scene's broad phase: which pairs need a query this step, and the per-pair distance
    bounds it carries from step to step.

    Parameters
    ----------
    kind : {"motion", "spheres", "none"}
        The scene's ``broad_phase``.
    R : array (pairs, nv)
        The motion bound of :func:`motion_bounds`.
    spheres : SphereBroadPhase
        The bounding spheres (``kind="spheres"``).

    Attributes
    ----------
    kind, R, spheres
        As given.
    low : array (pairs,)
        A lower bound on each pair's distance [m] (its last queried distance, lowered by the
        motion since); ``-inf``: the pair must be queried. Written in place only: the native
        bounds (:class:`wbik.native.MotionBounds`) hold it.
    dist : array (pairs,)
        Each pair's last queried distance [m] (nan before its first query); in place only.
    q_last : array (nq,) or None
        The configuration of the last motion step; None: the bounds start over.
    """

    def __init__(self, kind: str, R: np.ndarray, spheres: SphereBroadPhase) -> None:
        self.kind = kind
        self.R = R
        self.spheres = spheres
        n = R.shape[0]
        self._all = np.arange(n)
        self._buf = np.zeros(n, dtype=np.int64)
        self._low = np.full(n, -np.inf)
        self._dist = np.full(n, np.nan)
        self.q_last: np.ndarray | None = None
        self._bounds = native.MotionBounds(R, self._low, self._dist, self._buf)

    @property
    def low(self) -> np.ndarray:
        return self._low

    @property
    def dist(self) -> np.ndarray:
        return self._dist

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_bounds"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bounds = native.MotionBounds(self.R, self._low, self._dist, self._buf)

    def reset(self) -> None:
        """Start over: every pair is queried at the next step."""
        self._low.fill(-np.inf)
        self._dist.fill(np.nan)
        self.q_last = None

    def candidates(
        self, model: pin.Model, q: np.ndarray, geometry: SceneGeometry, thr: np.ndarray
    ) -> np.ndarray:
        """Pairs whose distance must be queried at ``q`` (thresholds ``thr``): those the broad
        phase cannot prove far. ``kind="spheres"`` needs the placements up to date; the
        motion bounds need none. The result may be scratch, valid until the next call."""
        if self.kind == "none":
            return self._all
        if self.kind == "spheres":
            return self.spheres.candidates(geometry.model, geometry.data.oMg, thr)
        if self.q_last is None:
            self.q_last = q.copy()
            return (self._low <= thr).nonzero()[0]
        step = pin.difference(model, self.q_last, q)
        self.q_last[:] = q
        return self._buf[: self._bounds.advance(step, thr)]

    def screen(
        self, model: pin.Model, q: np.ndarray, idx: np.ndarray, limit: np.ndarray
    ) -> np.ndarray:
        """The pairs of ``idx`` whose distance may have come down to ``limit`` at ``q`` since
        the last step (:attr:`q_last`, not None), by the motion bound ``d(q + dq) >= d(q) -
        R |dq|``. Scratch, valid until the next call."""
        assert self.q_last is not None  # a step was taken
        step = pin.difference(model, self.q_last, q)
        return self._buf[: self._bounds.may_be_under(idx, step, limit)]
