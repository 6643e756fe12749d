"""Batch global IK: many pose targets on one stack, in native calls, in one process or on Ray.

Each problem's restart seed is drawn once, before any work, so an answer depends only on its
own inputs: the same whatever the chunking, the number of workers or a worker that died and
had its chunk run again (bit for bit without a time budget).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
import pinocchio as pin

from wbik import pose_ik
from wbik.distributed.engine import check_workers, cluster, map_tasks
from wbik.exceptions import InvalidInputError
from wbik.ik import resolve_restarts
from wbik.stack import Stack
from wbik.tasks import FrameTask, OrientationTask, PositionTask

if TYPE_CHECKING:
    from wbik.robot import Robot
    from wbik.tasks.base import Task

#: A stack, or a function of the robot that builds one (called once per chunk on a worker:
#: for stacks that do not pickle).
StackOrFactory: TypeAlias = Stack | Callable[["Robot"], Stack]

#: Problems handed to the native loop per call in one process (progress between).
BATCH_CHUNK = 1000
#: Problems per Ray task at most (a task should last long against what Ray costs a task, about
#: 0.1 s here with moving its inputs and results, and there should be several per worker so
#: that a slow chunk does not idle the others).
MAX_TASK_CHUNK = 25_000
#: How far a placement's rotation part may be from a rotation matrix (largest entry of
#: R^T R - I, unitless).
ROTATION_TOL = 1e-6


@dataclass
class BatchIKResult:
    """What :func:`solve_ik_batch` returns: one row per problem, in input order."""

    #: (N, nq) the best configuration found; an invalid item's start (``q_ref`` when its start
    #: was the bad part)
    q: np.ndarray
    success: np.ndarray  #: (N,) bool: every target within ``tolerance`` on every axis
    iterations: np.ndarray  #: (N,) Levenberg-Marquardt iterations, all restarts together
    time: np.ndarray  #: (N,) seconds spent on each problem
    #: (N, targets) each target's largest masked axis error at ``q`` [m or rad]; inf if invalid
    errors: np.ndarray
    #: Items refused before any work, by index: why (their ``success`` is False).
    invalid: dict[int, str] = field(default_factory=dict)


def _target_kinds(targets: Sequence[Task]) -> str:
    return ", ".join(type(t).__name__ for t in targets)


def _item_goal(item: Any, targets: Sequence[Task]) -> np.ndarray:
    """One problem's goals as a (targets, 4, 4) array, or ValueError saying why not."""
    n_targets = len(targets)
    if isinstance(item, pin.SE3):
        item = item.homogeneous
    elif isinstance(item, (list, tuple)) and item and isinstance(item[0], pin.SE3):
        item = [g.homogeneous if isinstance(g, pin.SE3) else g for g in item]
    try:
        g = np.asarray(item, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("not an array of numbers") from None
    if g.shape == (3,) and n_targets == 1 and isinstance(targets[0], PositionTask):
        point, g = g, np.eye(4)
        g[:3, 3] = point
    if g.shape == (4, 4) and n_targets == 1:
        g = g[None]
    if g.shape != (n_targets, 4, 4):
        raise ValueError(
            f"shape {g.shape}, expected ({n_targets}, 4, 4) for the stack's targets "
            f"({_target_kinds(targets)})" + (" or (4, 4)" if n_targets == 1 else "")
        )
    return g


def _goals(goals: Any, targets: Sequence[Task]) -> tuple[np.ndarray, dict[int, str]]:
    """``goals`` as an (N, targets, 4, 4) array and the items refused (index: why)."""
    n_targets = len(targets)
    invalid: dict[int, str] = {}
    if isinstance(goals, np.ndarray):
        G = np.asarray(goals, dtype=float)
        point = n_targets == 1 and isinstance(targets[0], PositionTask)
        if G.ndim == 2 and G.shape[1] == 3 and point:
            points, G = G, np.tile(np.eye(4), (G.shape[0], 1, 1))
            G[:, :3, 3] = points
        if G.ndim == 3 and n_targets == 1:
            G = G[:, None]
        if G.ndim != 4 or G.shape[1:] != (n_targets, 4, 4):
            raise InvalidInputError(
                f"solve_ik_batch: goals must have shape (N, {n_targets}, 4, 4) for the stack's "
                f"{n_targets} target(s) (or (N, 4, 4) for one, (N, 3) points for one position "
                f"task), got {G.shape}"
            )
    else:
        try:
            items = list(goals)
        except TypeError:
            raise InvalidInputError(
                "solve_ik_batch: goals must be an array of placements (N, 4, 4) or "
                "(N, targets, 4, 4), a sequence of such items (pinocchio.SE3 too), or points "
                "(N, 3) for one position task"
            ) from None
        G = np.tile(np.eye(4), (len(items), n_targets, 1, 1))
        for i, item in enumerate(items):
            try:
                G[i] = _item_goal(item, targets)
            except ValueError as error:
                invalid[i] = f"goals[{i}]: {error}"
    # Only what each target reads is checked: a position target's rotation part and an
    # orientation target's translation are set to the identity's, whatever they held.
    rotation = np.array([not isinstance(t, PositionTask) for t in targets])
    translation = np.array([not isinstance(t, OrientationTask) for t in targets])
    G = G.copy()
    G[:, ~rotation, :3, :3] = np.eye(3)
    G[:, ~translation, :3, 3] = 0.0
    G[:, :, 3] = (0.0, 0.0, 0.0, 1.0)
    for i in np.flatnonzero(~np.isfinite(G.reshape(G.shape[0], -1)).all(axis=1)):
        invalid.setdefault(int(i), f"goals[{i}] has non-finite entries")
    R = np.nan_to_num(G[:, :, :3, :3])
    off = np.abs(np.einsum("ntji,ntjk->ntik", R, R) - np.eye(3)).max(axis=(1, 2, 3), initial=0)
    det = np.linalg.det(R).min(axis=1, initial=1.0)
    for i in np.flatnonzero((off > ROTATION_TOL) | (det < 0)):
        invalid.setdefault(int(i), f"goals[{i}]: the rotation part is not a rotation matrix")
    return G, invalid


def _starts(robot: Robot, q0: Any, n: int, invalid: dict[int, str]) -> np.ndarray:
    if q0 is None:
        return np.tile(robot.q_ref, (n, 1))
    Q0 = np.asarray(q0, dtype=float)
    if Q0.ndim == 1 and Q0.shape == (robot.nq,):
        if not np.isfinite(Q0).all():
            raise InvalidInputError("solve_ik_batch: q0 has non-finite entries")
        return np.tile(Q0, (n, 1))
    if Q0.shape != (n, robot.nq):
        raise InvalidInputError(
            f"solve_ik_batch: q0 must be (nq,) = ({robot.nq},) or (N, nq) = ({n}, "
            f"{robot.nq}); got shape {Q0.shape}"
        )
    Q0 = Q0.copy()
    for i in np.flatnonzero(~np.isfinite(Q0).all(axis=1)):
        invalid.setdefault(int(i), f"q0[{i}] has non-finite entries")
        Q0[i] = robot.q_ref
    return Q0


def _plan(robot: Robot, stack: Stack) -> tuple[pose_ik.PosePlan, list[FrameTask]]:
    """The pose loop of ``stack`` and its targets, or the error saying why it takes none."""
    targets = [t for t in stack.tasks if isinstance(t, FrameTask) and not t.is_inequality]
    plan = pose_ik.plan(robot, stack, targets) if targets else None
    if plan is None:
        raise InvalidInputError(
            "solve_ik_batch: the stack must hold frame, position or orientation equality tasks "
            "and, besides them, only posture or damping tasks, with nothing hard and only joint "
            "or velocity limits (the pose loop's stacks; solve_ik takes any other stack)"
        )
    return plan, targets


def solve_chunk(
    robot: Robot,
    stack: StackOrFactory,
    q0s: np.ndarray,
    goals: np.ndarray,
    seeds: np.ndarray,
    settings: dict[str, Any],
) -> tuple[np.ndarray, ...]:
    """One chunk of problems in one native call (what each Ray task runs)."""
    built = stack if isinstance(stack, Stack) else stack(robot)
    return _plan(robot, built)[0].solve_batch(q0s, goals, seeds, **settings)


def solve_ik_batch(
    robot: Robot,
    stack: StackOrFactory,
    goals: Any,
    q0: np.ndarray | None = None,
    *,
    tolerance: float = 1e-5,
    max_iterations: int = 200,
    time_budget: float | None = None,
    restarts: int | None = None,
    rng: np.random.Generator | None = None,
    damping: float = 1e-12,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
    address: str | None = None,
    chunk_size: int | None = None,
) -> BatchIKResult:
    """Global IK on many pose targets in native calls (the GIL released while they run).

    The stack is what :func:`solve_ik`'s pose loop takes: frame, position and orientation
    equality tasks, no hard task, only posture or damping tasks besides them; or a function
    ``stack(robot)`` that builds it (called in each task, for stacks that do not pickle).
    ``goals`` gives each problem's targets in the stack's order of those tasks: an array of
    (N, 4, 4) placements for one target ((N, 3) points for one position task) or
    (N, targets, 4, 4); or a sequence of N items, each a (4, 4) placement, a
    ``pinocchio.SE3``, a point or a (targets, 4, 4) array. A position target reads the
    translation, an orientation target the rotation. ``q0`` is one start (nq,) for all, or one
    per problem (N, nq); default ``robot.q_ref``. The settings mean what they mean in
    :func:`solve_ik` (``time_budget`` per problem; by default restarts fill it). Each answer equals :func:`solve_ik`'s on
    the same problem without restarts.

    An item that cannot be solved as given (a goal of the wrong shape, non-finite, a rotation
    part that is not a rotation; a non-finite start row) is reported in ``invalid`` by index,
    with ``success`` False and ``errors`` inf; the other items are solved.

    ``workers`` (tasks at a time) or ``address`` (a running Ray cluster) run the chunks on
    Ray (:mod:`wbik.distributed`; without an address a local cluster is started on this
    machine's cores and stopped at the end, unless ``ray.init`` was called before).
    ``chunk_size`` problems go to each call (default :data:`BATCH_CHUNK` in one process, about
    a quarter of a worker's share on Ray, 1,000 to 25,000). ``progress(done, total)`` is called after each
    chunk (``total``: the valid items). The answers do not depend on the chunks or workers: each problem's restart seed is
    drawn from ``rng`` before any work (bit for bit equal without a time budget).

    Raises
    ------
    InvalidInputError
        A stack the pose loop cannot take (naming why), goals or starts whose array shape
        fits no reading, bad ``workers`` or ``chunk_size``.
    MissingDependencyError
        ``workers`` or ``address`` without Ray installed.
    """
    check_workers(workers)
    restarts = resolve_restarts(restarts, time_budget, "solve_ik_batch")
    if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
        raise InvalidInputError(f"solve_ik_batch: chunk_size must be >= 1, got {chunk_size!r}")
    built = stack if isinstance(stack, Stack) else stack(robot)
    targets = _plan(robot, built)[1]
    G, invalid = _goals(goals, targets)
    n = G.shape[0]
    Q0 = _starts(robot, q0, n, invalid)
    rng = np.random.default_rng() if rng is None else rng
    seeds = np.asarray(rng.integers(2**63, size=n, dtype=np.uint64))
    settings = {
        "tolerance": tolerance, "max_iterations": max_iterations, "time_budget": time_budget,
        "restarts": restarts, "damping": damping,
    }  # fmt: skip
    out = BatchIKResult(
        Q0.copy(), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64), np.zeros(n),
        np.full((n, len(targets)), np.inf), dict(sorted(invalid.items())),
    )  # fmt: skip
    todo = np.setdiff1d(np.arange(n), np.fromiter(invalid, dtype=np.int64, count=len(invalid)))
    distributed = workers is not None or address is not None
    solved = [0]

    def run(tasks_at_once: int) -> None:
        size = chunk_size
        if size is None:
            share = math.ceil(todo.size / (4 * tasks_at_once)) if distributed else BATCH_CHUNK
            size = min(max(share, BATCH_CHUNK), MAX_TASK_CHUNK)
        chunks = [todo[i : i + size] for i in range(0, todo.size, size)]

        def store(k: int, answer: tuple[np.ndarray, ...]) -> None:
            idx = chunks[k]
            out.q[idx], out.success[idx], out.iterations[idx], out.time[idx] = answer[:4]
            out.errors[idx] = answer[4]
            solved[0] += idx.size
            if progress is not None:
                progress(solved[0], todo.size)

        payload = stack if distributed and not isinstance(stack, Stack) else built
        inputs = [(robot, payload, Q0[idx], G[idx], seeds[idx], settings) for idx in chunks]
        if distributed:
            map_tasks(solve_chunk, inputs, workers=workers, address=address, on_result=store)
        else:
            for k, args in enumerate(inputs):
                store(k, solve_chunk(*args))

    if distributed:
        with cluster(workers, address) as c:  # chunks sized by the workers it has
            run(c.workers)
    else:
        run(1)
    return out
