"""Global IK: :func:`solve_ik` iterates steps towards static targets, with restarts.

Pose targets on a plain stack take the dedicated Levenberg-Marquardt loop of
:mod:`wbik.pose_ik` (native); every other stack iterates :meth:`wbik.Solver.step`.
:func:`wbik.solve_ik_batch` (:mod:`wbik.batch_ik`) runs the pose loop on many targets.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from wbik import pose_ik
from wbik._checks import check_dt
from wbik.configuration import Configuration, check_vector
from wbik.exceptions import InvalidInputError
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import CoMTask, FrameTask, JointTask

if TYPE_CHECKING:
    from wbik.robot import Robot
    from wbik.tasks.base import Task

#: How far (rad or m) a solve_ik answer may be outside a joint limit: rounding only.
LIMIT_TOL = 1e-9


@dataclass
class IKResult:
    """What :func:`solve_ik` returns."""

    q: np.ndarray
    success: bool
    errors: dict[str, float]
    iterations: int
    restarts: int
    time: float
    history: list[float] = field(default_factory=list)


def _limit_excess(robot: Robot, q: np.ndarray) -> float:
    """How far (rad or m) the limited coordinates of ``q`` are outside their limits, at most."""
    if not robot.limited_q.size:
        return 0.0
    qs = q[robot.limited_q]
    return float(max(np.max(robot.lower - qs), np.max(qs - robot.upper), 0.0))


def _target_error(task: Task, configuration: Configuration) -> float:
    e = task.compute_error(configuration)[task.mask]
    return float(np.max(np.abs(e))) if e.size else 0.0


#: Restarts when "as many as the time budget allows" (``restarts=None`` with a budget).
UNLIMITED_RESTARTS = 2**62


def resolve_restarts(restarts: int | None, time_budget: float | None, what: str) -> int:
    """The restarts to allow: ``restarts`` itself (an int >= 0), or with ``None`` (the
    default) as many as a given ``time_budget`` allows, and none without a budget."""
    if restarts is None:
        return UNLIMITED_RESTARTS if time_budget is not None else 0
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise InvalidInputError(f"{what}: restarts must be None or an int >= 0, got {restarts!r}")
    return int(restarts)


def solve_ik(
    robot: Robot,
    stack: Stack,
    q0: np.ndarray | None = None,
    *,
    qp: str = "proxqp",
    tolerance: float = 1e-5,
    max_iterations: int = 200,
    time_budget: float | None = None,
    restarts: int | None = None,
    rng: np.random.Generator | None = None,
    dt: float = 1.0,
    targets: Sequence[Task] | None = None,
    damping: float = 1e-12,
) -> IKResult:
    """Iterate steps towards static targets (global IK).

    Success when every target task's error is at most ``tolerance`` on every axis (the
    TRAC-IK criterion: metres and radians) at a configuration inside the joint limits (a
    start outside them is first projected inside; ``errors["joint limits"]`` gives what is left
    outside when that failed). Raises :class:`~wbik.InvalidInputError` when there are no
    targets. ``targets`` defaults to the stack's frame, position,
    orientation, relative-frame, CoM and joint tasks. After ``max_iterations`` without success
    or on stagnation, up to ``restarts`` new starts are drawn inside the limits, while the
    ``time_budget`` (s) lasts; by default (``restarts=None``) restarts fill a given budget,
    and there are none without one. The best configuration found is returned either way.

    Pose targets (frame, position and orientation tasks) on a stack with no hard task and
    only posture or damping tasks besides them take a dedicated Levenberg-Marquardt loop
    with projected joint-limit steps and random restarts (:mod:`wbik.pose_ik`; ``qp``
    and ``dt`` are then unused, ``damping`` is its smallest damping and regularisers do not
    steer it). Every other stack iterates :meth:`Solver.step`. ``history`` holds the largest
    axis error of the targets at each iteration.
    """
    t0 = time.perf_counter()
    dt = check_dt(dt, "solve_ik: dt")
    restarts = resolve_restarts(restarts, time_budget, "solve_ik")
    rng = np.random.default_rng() if rng is None else rng
    if targets is None:
        targets = [
            t
            for t in stack.tasks
            if isinstance(t, (FrameTask, CoMTask, JointTask)) and not t.is_inequality
        ]
    if not targets:
        raise InvalidInputError(
            "solve_ik: no targets (the stack has no frame, position, orientation, CoM or joint "
            "equality task, or targets=[] was given): success would mean nothing"
        )
    pose_plan = pose_ik.plan(robot, stack, targets)
    if pose_plan is not None:
        q_start = robot.q_ref if q0 is None else np.asarray(q0, dtype=float)
        if q_start.shape != (robot.nq,) or not np.isfinite(q_start @ q_start):
            q_start = check_vector(q_start, robot.nq, "q0")
        out = pose_plan.solve(
            q_start, tolerance=tolerance, max_iterations=max_iterations,
            time_budget=time_budget, restarts=restarts, rng=rng, damping=damping,
        )  # fmt: skip
        return IKResult(*out)
    solver = Solver(stack, qp, damping=damping)
    configuration = Configuration(robot, robot.q_ref if q0 is None else q0)
    if _limit_excess(robot, configuration.q) > 0.0:
        # A start outside the limits is projected inside (as the pose loop does): the steps
        # only allow motion back in, nothing would push it there.
        q = configuration.q.copy()
        q[robot.limited_q] = np.clip(q[robot.limited_q], robot.lower, robot.upper)
        configuration.update(q)
    best_q, best_err = configuration.q.copy(), np.inf
    history: list[float] = []
    iterations = 0
    attempt = 0

    def out_of_time() -> bool:
        return time_budget is not None and time.perf_counter() - t0 > time_budget

    while True:
        prev, stalled = np.inf, 0
        for _ in range(max_iterations):
            err = max((_target_error(t, configuration) for t in targets), default=0.0)
            history.append(err)
            # A configuration outside the joint limits is no solution, however near the
            # targets: its excess counts as error, and the steps move it back inside.
            excess = _limit_excess(robot, configuration.q)
            if excess > LIMIT_TOL:
                err = max(err, excess, 2.0 * tolerance)
            if err < best_err:
                best_q, best_err = configuration.q.copy(), err
            if err <= tolerance or out_of_time():
                break
            stalled = stalled + 1 if err > 0.99 * prev else 0
            if stalled >= 10:  # stagnation (local minimum, limits): a restart does better
                break
            prev = err
            res = solver.step(configuration, dt)
            configuration.integrate_inplace(res.velocity, dt)
            iterations += 1
        if best_err <= tolerance or attempt >= restarts or out_of_time():
            break
        attempt += 1
        solver.reset()
        configuration.update(robot.random_configuration(rng))
    configuration.update(best_q)
    errors = {t.name: _target_error(t, configuration) for t in targets}
    excess = _limit_excess(robot, best_q)
    if excess > LIMIT_TOL:
        errors["joint limits"] = excess
    return IKResult(
        best_q,
        best_err <= tolerance,
        errors,
        iterations,
        attempt,
        time.perf_counter() - t0,
        history,
    )
