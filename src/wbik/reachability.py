"""Capability (reachability) maps: for each voxel of a robot's workspace, the share of sampled
orientations that global IK reaches at its centre, within the joint limits.

Every "reached" is an IK answer checked by the native loop's own forward kinematics (each
axis within ``tolerance``), so a voxel is never called reachable without a configuration that
reaches it; a voxel may be called unreachable when IK missed an answer (the restarts lower
that; ``benchmarks/distributed.py`` measures it against a denser reference). The K
orientations are the same in every voxel: a super-Fibonacci spiral on SO(3) (Alexa, "Super-
Fibonacci spirals", CVPR 2022), evenly spread for any K. Voxels farther from the chain's first
joint than the sum of its link lengths are unreachable and not solved.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik.atomic_files import atomic_write
from wbik.batch_ik import solve_chunk
from wbik.distributed.engine import check_workers, map_tasks
from wbik.exceptions import InvalidInputError
from wbik.robot import Robot, load_robot
from wbik.stack import Stack
from wbik.tasks import FrameTask

#: Voxels per task: 150 voxels of 32 orientations is about 0.3 s of work.
VOXELS_PER_TASK = 150

_PHI = math.sqrt(2.0)
_PSI = 1.533751168755204288118041  # the root of psi^4 = psi + 4 (Alexa 2022)


def orientations(k: int) -> np.ndarray:
    """``k`` unit quaternions (x, y, z, w) evenly spread on SO(3): the super-Fibonacci
    spiral (Alexa 2022)."""
    s = np.arange(k) + 0.5
    r, R = np.sqrt(s / k), np.sqrt(1.0 - s / k)
    a, b = 2.0 * np.pi * s / _PHI, 2.0 * np.pi * s / _PSI
    return np.stack([r * np.sin(a), r * np.cos(a), R * np.sin(b), R * np.cos(b)], axis=1)


def _splitmix(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function (Steele et al. 2014): well-mixed seeds from counters."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def _chain(robot: Robot, frame: str) -> tuple[np.ndarray, float]:
    """The first joint of ``frame``'s chain (its origin [m], fixed in the world) and an upper
    bound [m] on the frame's distance from it: the sum of the link lengths beyond it (and of
    the prismatic joints' travel)."""
    model = robot.model
    fr = model.frames[robot.frame_id(frame)]
    joints = []
    j = int(fr.parentJoint)
    while j > 0:
        joints.append(j)
        j = int(model.parents[j])
    if not joints:
        raise InvalidInputError(f"reachability: frame {frame!r} does not move (no joint)")
    first = joints[-1]
    data = model.createData()
    pin.forwardKinematics(model, data, robot.q_ref)
    origin = data.oMi[first].translation.copy()
    reach = float(np.linalg.norm(fr.placement.translation))
    for j in joints[:-1]:
        reach += float(np.linalg.norm(model.jointPlacements[j].translation))
    for j in joints:
        kind = model.joints[j].shortname()
        if kind in ("JointModelPX", "JointModelPY", "JointModelPZ") or "Prismatic" in kind:
            i = model.joints[j].idx_q
            travel = max(abs(model.lowerPositionLimit[i]), abs(model.upperPositionLimit[i]))
            if not math.isfinite(travel) or travel > 1e3:
                raise InvalidInputError(
                    f"reachability: prismatic joint {model.names[j]!r} has no finite limits"
                )
            reach += float(travel)
    return origin, reach


@dataclass
class ReachabilityMap:
    """A capability map (see :func:`reachability_map`): ``share[i, j, k]`` of the
    orientations reached at the voxel centre ``origin + voxel * (i, j, k)``."""

    robot: str
    frame: str
    voxel: float  #: edge [m]
    origin: np.ndarray  #: (3,) centre [m] of voxel (0, 0, 0)
    share: np.ndarray  #: (nx, ny, nz) in [0, 1]
    orientations: np.ndarray  #: (K, 4) quaternions x, y, z, w, the same in every voxel
    reached: np.ndarray  #: (nx, ny, nz, K) bool
    settings: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0  #: wall time of the computation

    @property
    def shape(self) -> tuple[int, int, int]:
        """Voxels along x, y and z."""
        nx, ny, nz = self.share.shape
        return nx, ny, nz

    def centres(self) -> np.ndarray:
        """(nx, ny, nz, 3) voxel centres [m]."""
        idx = np.stack(np.meshgrid(*map(np.arange, self.shape), indexing="ij"), axis=-1)
        return self.origin + self.voxel * idx

    def reachability(self, point: Any) -> float | np.ndarray:
        """The share of orientations reached in the voxel that holds ``point`` (3,) [m], or
        in each of ``points`` (N, 3); 0 outside the map."""
        p = np.asarray(point, dtype=float)
        if p.shape[-1:] != (3,) or p.ndim > 2 or not np.isfinite(p).all():
            raise InvalidInputError(
                f"reachability: point(s) must be (3,) or (N, 3), finite; got {p.shape}"
            )
        idx = np.rint((np.atleast_2d(p) - self.origin) / self.voxel).astype(np.int64)
        inside = ((idx >= 0) & (idx < np.array(self.shape))).all(axis=1)
        out = np.zeros(len(idx))
        i = idx[inside]
        out[inside] = self.share[i[:, 0], i[:, 1], i[:, 2]]
        return float(out[0]) if p.ndim == 1 else out

    def save(self, path: str | Path) -> Path:
        """Write the map as ``.npz`` (the grid, the shares, the reached bits, the settings)."""
        path = Path(path)
        meta = np.array([json.dumps(self.settings)])

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez_compressed(
                    f, robot=self.robot, frame=self.frame, voxel=self.voxel, origin=self.origin,
                    share=self.share, orientations=self.orientations,
                    reached=np.packbits(self.reached, axis=-1), k=self.orientations.shape[0],
                    settings=meta, seconds=self.seconds,
                )  # fmt: skip

        return atomic_write(path, write)

    @classmethod
    def load(cls, path: str | Path) -> ReachabilityMap:
        """A map :meth:`save` wrote."""
        try:
            with np.load(path, allow_pickle=False) as d:
                k = int(d["k"])
                return cls(
                    str(d["robot"]), str(d["frame"]), float(d["voxel"]), d["origin"],
                    d["share"], d["orientations"],
                    np.unpackbits(d["reached"], axis=-1, count=k).astype(bool),
                    json.loads(str(d["settings"][0])), float(d["seconds"]),
                )  # fmt: skip
        except (KeyError, ValueError, OSError) as error:
            raise InvalidInputError(f"{path}: not a reachability map of wbik: {error}") from None

    def plot(self, path: str | Path) -> Path:
        """Three slices through the first joint's origin (top, front, side), as a PNG."""
        from wbik.viz.extra import require_module

        require_module("matplotlib")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        c = np.rint((self.settings.get("chain_origin", self.origin) - self.origin) / self.voxel)
        c = np.clip(c.astype(int), 0, np.array(self.shape) - 1)
        lo = self.origin - self.voxel / 2
        hi = lo + self.voxel * np.array(self.shape)
        fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), constrained_layout=True)
        views = [
            ("top, z = {:.2f} m", self.share[:, :, c[2]], (0, 1), lo[2] + self.voxel * (c[2] + 0.5)),
            ("front, y = {:.2f} m", self.share[:, c[1], :], (0, 2), lo[1] + self.voxel * (c[1] + 0.5)),
            ("side, x = {:.2f} m", self.share[c[0], :, :], (1, 2), lo[0] + self.voxel * (c[0] + 0.5)),
        ]  # fmt: skip
        for ax, (title, plane, (a, b), at) in zip(axes, views):
            im = ax.imshow(plane.T, origin="lower", extent=(lo[a], hi[a], lo[b], hi[b]),
                           vmin=0, vmax=1, cmap="viridis")  # fmt: skip
            ax.set_title(title.format(at))
            ax.set_xlabel("xyz"[a] + " [m]")
            ax.set_ylabel("xyz"[b] + " [m]")
        fig.colorbar(im, ax=axes, label="share of orientations reached")
        fig.suptitle(f"{self.robot}, {self.frame}: {self.voxel * 100:g} cm voxels, "
                     f"{self.orientations.shape[0]} orientations")  # fmt: skip
        out = atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
        plt.close(fig)
        return out

    def html(self, path: str | Path, robot: Robot | None = None) -> Path:
        """The voxels reached at all as a point cloud (coloured by share) around the robot
        at its reference posture, a self-contained page; ``robot`` defaults to the registry
        robot of the map's name (give it for a robot of your own)."""
        import matplotlib

        from wbik.viz.replay import animation_html

        robot = load_robot(self.robot) if robot is None else robot
        on = self.share > 0
        pts = self.centres()[on]
        colors = matplotlib.colormaps["viridis"](self.share[on])[:, :3]
        page = animation_html(
            robot, [0.0], robot.q_ref[None], clouds=[("reachable", pts, colors, self.voxel * 0.6)],
            title=f"wbik reachability: {self.robot}, {self.frame}",
            subtitle=f"{int(on.sum())} voxels reached of {on.size} in the grid; colour: share "
            f"of {self.orientations.shape[0]} orientations (robot at its reference posture)",
            info="\n".join(f"{key}: {value}" for key, value in self.settings.items()),
        )  # fmt: skip
        return atomic_write(Path(path), lambda tmp: tmp.write_text(page, encoding="utf-8"))


def reach_chunk(
    robot: Robot,
    frame: str,
    centres: np.ndarray,
    quats: np.ndarray,
    seeds: np.ndarray,
    settings: dict[str, Any],
    collision: bool,
) -> np.ndarray:
    """Which of ``quats`` (K, 4) the frame reaches at each of ``centres`` (n, 3): (n, K) bool
    (what each Ray task runs)."""
    n, k = len(centres), len(quats)
    goals = np.tile(np.eye(4), (n * k, 1, 1))
    R = np.array([pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix() for q in quats])
    goals[:, :3, :3] = np.tile(R, (n, 1, 1))
    goals[:, :3, 3] = np.repeat(centres, k, axis=0)
    q0s = np.tile(robot.q_ref, (n * k, 1))
    stack = Stack(levels=[[FrameTask(frame)]])
    Q, ok, *_ = solve_chunk(robot, stack, q0s, goals[:, None], seeds, settings)
    if collision:
        from wbik.configuration import Configuration
        from wbik.tasks import CollisionAvoidanceTask

        check = CollisionAvoidanceTask(self_collision=True)
        conf = Configuration(robot)
        for i in np.flatnonzero(ok):
            conf.update(Q[i])
            ok[i] = bool((check.distances(conf) >= 0.0).all())
    return ok.reshape(n, k)


def reachability_map(
    robot: Robot | str,
    frame: str | None = None,
    *,
    voxel: float = 0.05,
    orientations_per_voxel: int = 32,
    collision: bool = False,
    tolerance: float = 1e-5,
    restarts: int = 2,
    max_iterations: int = 100,
    seed: int = 0,
    workers: int | None = None,
    address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ReachabilityMap:
    """The capability map of ``frame`` (default: the robot's first end effector).

    Parameters
    ----------
    robot : Robot or str
        A fixed-base robot, or its registry name.
    voxel : float
        Voxel edge [m].
    orientations_per_voxel : int
        K, orientations tried at each voxel centre (:func:`orientations`).
    collision : bool
        Count an answer only if no watched self-collision pair penetrates (the robot's
        convex hulls, SRDF exclusions applied): conservative.
    tolerance, restarts, max_iterations : float, int, int
        Each IK problem's settings (:func:`wbik.solve_ik_batch`; from ``q_ref``, then
        ``restarts`` random starts).
    seed : int
        Seeds the restarts; each problem's seed is a function of ``seed``, its voxel and its
        orientation only, so the map is the same whatever the workers (bit for bit).
    workers, address :
        Run on Ray (:mod:`wbik.distributed`), as :func:`wbik.solve_ik_batch`.
    progress : callable, optional
        ``progress(done, total)`` in voxels.
    """
    check_workers(workers)
    if isinstance(robot, str):
        robot = load_robot(robot)
    if robot.base != "fixed":
        raise InvalidInputError(
            f"reachability: {robot.name} has a {robot.base} base; a capability map is of a "
            "fixed-base robot (load or describe the arm without its base)"
        )
    frame = frame or robot.frame("end_effectors")
    robot.frame_id(frame)  # names it when unknown
    if not (isinstance(voxel, (int, float)) and 0.005 <= voxel <= 1.0):
        raise InvalidInputError(f"reachability: voxel must be in [0.005, 1] m, got {voxel!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise InvalidInputError(f"reachability: seed must be an integer in [0, 2^63), got {seed!r}")
    k = int(orientations_per_voxel)
    if k < 1 or k != orientations_per_voxel:
        raise InvalidInputError(
            f"reachability: orientations must be a positive integer, got {orientations_per_voxel!r}"
        )
    t0 = time.perf_counter()
    centre, reach = _chain(robot, frame)
    lo = np.floor((centre - reach) / voxel).astype(int)
    hi = np.ceil((centre + reach) / voxel).astype(int)
    origin = lo * voxel
    shape = tuple(int(x) for x in hi - lo + 1)
    grid = ReachabilityMap(
        robot.name, frame, float(voxel), origin, np.zeros(shape), orientations(k),
        np.zeros((*shape, k), dtype=bool),
    )  # fmt: skip
    points = grid.centres().reshape(-1, 3)
    todo = np.flatnonzero(np.linalg.norm(points - centre, axis=1) <= reach)
    counters = todo[:, None].astype(np.uint64) * np.uint64(k) + np.arange(k, dtype=np.uint64)
    seeds = _splitmix(counters ^ _splitmix(np.uint64(seed) * np.ones(1, dtype=np.uint64)))
    settings = {
        "tolerance": float(tolerance), "max_iterations": int(max_iterations),
        "restarts": int(restarts),
    }  # fmt: skip
    chunks = [np.arange(i, min(i + VOXELS_PER_TASK, todo.size))
              for i in range(0, todo.size, VOXELS_PER_TASK)]  # fmt: skip
    reached = grid.reached.reshape(-1, k)
    done = [0]

    def store(c: int, ok: np.ndarray) -> None:
        reached[todo[chunks[c]]] = ok
        done[0] += chunks[c].size
        if progress is not None:
            progress(done[0], todo.size)

    inputs = [
        (robot, frame, points[todo[idx]], grid.orientations, seeds[idx].ravel(), settings,
         collision)
        for idx in chunks
    ]  # fmt: skip
    if workers is not None or address is not None:
        map_tasks(reach_chunk, inputs, workers=workers, address=address, on_result=store)
    else:
        for c, args in enumerate(inputs):
            store(c, reach_chunk(*args))
    grid.share = grid.reached.mean(axis=-1)
    grid.settings = {
        **settings, "seed": int(seed), "collision": bool(collision),
        "chain_origin": centre.tolist(), "reach_bound": reach, "voxels_solved": int(todo.size),
    }  # fmt: skip
    grid.seconds = time.perf_counter() - t0
    return grid
