"""A lean Levenberg-Marquardt loop for :func:`wbik.solve_ik` on pose targets.

:func:`wbik.solve_ik` hands a stack to this loop when its targets are frame, position or
orientation tasks (equalities), nothing is hard, and the only other tasks are regularisers
(posture, damping), which cannot change whether a target is reached. Each iteration is one
kinematics pass and one small solve, with no QP and no per-task bookkeeping:

    e = stacked target errors (the tasks' own errors: log6, p - p_t, log3)
    J = stacked frame Jacobians (LOCAL for frame and orientation, world-aligned for position)
    dq = -J^T (J J^T + lambda I)^-1 e,   lambda = 1e-2 |e|^2 + floor     (Levenberg-Marquardt)

``dq`` is shortened to at most ``MAX_STEP`` rad (2-norm). Joint limits are handled as a
projected step: when the step leaves the box, the joints that crossed a limit are put on it and
the step is solved again for the remaining joints with the residual error. An attempt ends on
success, after ``max_iterations`` or when ``STALL`` iterations in a row did not halve the
squared error; the next attempt starts from a configuration drawn uniformly inside the limits,
while ``restarts`` and the time budget allow.

Success is the TRAC-IK criterion on every masked axis of every target: ``|e_i| <= tolerance``
(metres and radians); a frame target also needs its position error in the target's axes,
``R_t^T (p - p_t)``, within the tolerance (it differs from log6's linear part at second order).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, TypeGuard

import numpy as np
import pinocchio as pin
from scipy.linalg import blas as _blas
from scipy.linalg import lapack as _lapack

from wbik import native

if TYPE_CHECKING:
    from wbik.robot import Robot
    from wbik.stack import Stack
    from wbik.tasks import FrameTask
    from wbik.tasks.base import Task

#: Levenberg-Marquardt damping per unit squared error (m^2 and rad^2 alike).
LM_SCALE = 1e-2
#: Smallest damping added to J J^T (keeps singular configurations solvable).
LM_FLOOR = 1e-10
#: Longest step of one iteration, 2-norm [rad or m].
MAX_STEP = 2.0
#: An attempt stops after this many iterations in a row that did not halve the squared error.
STALL = 4

#: The clock of time budgets and reported times (seconds). :func:`use_clock` swaps it.
clock: Callable[[], float] = time.perf_counter

_FRAME, _POSITION, _ORIENTATION = 0, 1, 2
#: The clocks the native loop reads itself: the monotonic wall clock, or process CPU time.
_NATIVE_CLOCKS: dict[Callable[[], float], bool] = {
    time.perf_counter: False,
    time.process_time: True,
}
_dposv = _lapack.dposv
_dsyrk = _blas.dsyrk


@contextmanager
def use_clock(fn: Callable[[], float]) -> Iterator[None]:
    """Measure budgets and times with ``fn`` (e.g. ``time.process_time``) inside the block."""
    global clock
    saved, clock = clock, fn
    try:
        yield
    finally:
        clock = saved


class _Target:
    """One pose target: its frame, kind, masked rows; the task is read again at every solve."""

    __slots__ = ("task", "kind", "fid", "rows", "full", "ref", "name")

    def __init__(self, task: FrameTask, robot: Robot) -> None:
        from wbik.tasks import FrameTask, OrientationTask, PositionTask

        task.bind(robot)
        self.task = task
        self.fid = robot.frame_id(task.frame)
        self.kind = {FrameTask: _FRAME, PositionTask: _POSITION, OrientationTask: _ORIENTATION}[
            type(task)
        ]
        mask = np.asarray(task.mask, dtype=bool)
        self.full = bool(mask.all())
        self.rows = np.flatnonzero(mask)
        self.ref = pin.LOCAL_WORLD_ALIGNED if self.kind == _POSITION else pin.LOCAL

    def error(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray | None]:
        """The task's error (masked) and, for a frame, R_t^T (p - p_t) (masked)."""
        T = data.oMf[self.fid]
        # An SE3, a point or a rotation by kind; set (PosePlan.solve requires it first).
        target: Any = self.task.target
        if self.kind == _FRAME:
            M = target.actInv(T)
            e, extra = pin.log6(M).vector, M.translation
            if not self.full:
                extra = extra[self.rows[self.rows < 3]]
        elif self.kind == _POSITION:
            e, extra = T.translation - target, None
        else:
            e, extra = pin.log3(target.T @ T.rotation), None
        return (e if self.full else e[self.rows]), extra

    def jacobian(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
        J = pin.computeFrameJacobian(model, data, q, self.fid, self.ref)
        if self.kind == _POSITION:
            J = J[:3]
        elif self.kind == _ORIENTATION:
            J = J[3:]
        return J if self.full else J[self.rows]


def _eligible(targets: Sequence[Task], stack: Stack) -> TypeGuard[Sequence[FrameTask]]:
    """Whether the loop can take ``targets`` on ``stack``: pose equality targets (frame,
    position, orientation tasks), nothing hard, only regularisers besides, joint and velocity
    limits only."""
    from wbik.limits import JointLimits, VelocityLimits
    from wbik.tasks import DampingTask, FrameTask, OrientationTask, PositionTask, PostureTask

    pose = (FrameTask, PositionTask, OrientationTask)
    if not targets or stack.levels[0]:
        return False
    if any(type(t) not in pose or t.is_inequality for t in targets):
        return False
    ids = {id(t) for t in targets}
    for task in stack.tasks:
        if id(task) not in ids and type(task) not in (PostureTask, DampingTask):
            return False
    return all(isinstance(lim, (JointLimits, VelocityLimits)) for lim in stack.limits)


class PosePlan:
    """What one (robot, stack, targets) needs, computed once: bounds, frames, scratch data."""

    def __init__(self, robot: Robot, stack: Stack, targets: Sequence[FrameTask]) -> None:
        from wbik.limits import JointLimits

        self.robot, self.stack, self.targets = robot, stack, list(targets)
        model = robot.model
        self.data = model.createData()
        nq = model.nq
        lo, hi = np.full(nq, -np.inf), np.full(nq, np.inf)
        limits = [lim for lim in stack.limits if isinstance(lim, JointLimits)]
        if limits and robot.limited_q.size:
            margin = max(lim.margin for lim in limits)
            lo[robot.limited_q] = robot.lower + margin
            hi[robot.limited_q] = robot.upper - margin
        self.lo, self.hi = lo, hi
        self.tg = [_Target(t, robot) for t in targets]
        self.m = sum(t.rows.size for t in self.tg)
        self.eye = np.eye(self.m)
        self.simple = model.nq == model.nv
        finite = np.isfinite(lo) & np.isfinite(hi)
        self.r_lo = np.where(finite, lo, -np.pi)
        self.r_span = np.where(finite, hi - lo, 2.0 * np.pi)
        single = self.tg[0] if len(self.tg) == 1 else None
        self.single = single
        self.frame = single is not None and single.kind == _FRAME and single.full
        self._native: native.PoseIK | None = None
        self._settings_cache: tuple[tuple, native.PoseSettings] | None = None

    # ------------------------------------------------------------------ the native loop
    def _native_plan(self) -> native.PoseIK:
        """The C++ loop of this plan (src/native/pose_ik.cpp), built on first use."""
        if self._native is None:
            robot = self.robot
            free_v = np.setdiff1d(np.arange(robot.base_nv, robot.nv), robot.limited_v)
            self._native = native.PoseIK(
                native.serialize_model(robot.model), [t.kind for t in self.tg],
                [int(t.fid) for t in self.tg], [t.rows.tolist() for t in self.tg],
                self.lo, self.hi, robot.q_ref, robot.lower, robot.upper,
                robot.limited_q.tolist(), robot.limited_v.tolist(), free_v.tolist(),
                robot.base_nv, self.r_lo, self.r_span,
            )  # fmt: skip
        return self._native

    def _goal(self, k: int) -> np.ndarray:
        """Target ``k`` as the 4 x 4 placement the native loop reads (position targets: its
        translation; orientation targets: its rotation)."""
        t = self.tg[k]
        target = t.task.target
        assert target is not None  # solve() called require_target()
        if t.kind == _FRAME:
            return np.ascontiguousarray(target.homogeneous)
        goal = np.eye(4)
        if t.kind == _POSITION:
            goal[:3, 3] = target
        else:
            goal[:3, :3] = target
        return np.ascontiguousarray(goal)

    def _settings(
        self, tolerance: float, max_iterations: int, time_budget: float | None,
        restarts: int, damping: float, cpu_clock: bool,
    ) -> native.PoseSettings:  # fmt: skip
        key = (tolerance, max_iterations, time_budget, restarts, damping, cpu_clock)
        if self._settings_cache is not None and self._settings_cache[0] == key:
            return self._settings_cache[1]  # repeated solves with the same settings
        settings = native.PoseSettings(
            tolerance=float(tolerance), max_iterations=int(max_iterations),
            time_budget=-1.0 if time_budget is None else float(time_budget),
            restarts=int(min(restarts, 2**62)), damping=float(damping), cpu_clock=cpu_clock,
            lm_scale=LM_SCALE, lm_floor=LM_FLOOR, max_step=MAX_STEP, stall=STALL,
        )  # fmt: skip
        self._settings_cache = (key, settings)
        return settings

    def solve(
        self,
        q0: np.ndarray,
        *,
        tolerance: float,
        max_iterations: int,
        time_budget: float | None,
        restarts: int,
        rng: np.random.Generator,
        damping: float,
    ) -> tuple[np.ndarray, bool, dict[str, float], int, int, float, list[float]]:
        """Run the loop; returns ``(q, success, errors, iterations, restarts, time, history)``.

        ``errors`` holds each target's largest masked axis error at ``q``; ``history`` the
        largest axis error of all targets at every iteration (as the QP path's). The loop runs
        in C++ (its restarts draw from a seed taken from ``rng``), except under a clock other
        than ``time.perf_counter`` or ``time.process_time`` (:func:`use_clock`), which only
        the Python loop (:meth:`solve_reference`) can read.
        """
        cpu = _NATIVE_CLOCKS.get(clock)
        if cpu is None:
            return self.solve_reference(
                q0, tolerance=tolerance, max_iterations=max_iterations,
                time_budget=time_budget, restarts=restarts, rng=rng, damping=damping,
            )  # fmt: skip
        for t in self.tg:
            t.task.require_target()
        loop = self._native_plan()
        for k in range(len(self.tg)):
            loop.set_goal(k, self._goal(k))
        settings = self._settings(tolerance, max_iterations, time_budget, restarts, damping, cpu)
        q, success, iterations, attempts, elapsed, errors, history = loop.solve(
            np.ascontiguousarray(q0, dtype=float), settings, int(rng.bit_generator.random_raw())
        )
        names = {t.task.name: float(e) for t, e in zip(self.tg, errors)}
        return q, bool(success), names, int(iterations), int(attempts), elapsed, history

    def solve_batch(
        self,
        q0s: np.ndarray,
        goals: np.ndarray,
        seeds: np.ndarray,
        *,
        tolerance: float = 1e-5,
        max_iterations: int = 200,
        time_budget: float | None = None,
        restarts: int = 0,
        damping: float = 1e-12,
        cpu_clock: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Many problems in one native call (the GIL released): ``q0s`` (N, nq) starts,
        ``goals`` (N, targets, 4, 4) placements (as :meth:`_goal` builds them; the time budget
        applies to each problem), ``seeds`` (N,) the restarts' random seed of each problem (so an
        answer does not depend on which call solved it). Returns ``(Q, success, iterations,
        time, errors)``, one row each; ``errors`` (N, targets) is each target's largest masked
        axis error at ``Q``."""
        q0s = np.ascontiguousarray(q0s, dtype=float)
        n_targets = len(self.tg)
        goals = np.ascontiguousarray(goals, dtype=float)
        if goals.shape != (q0s.shape[0], n_targets, 4, 4):
            raise ValueError(
                f"solve_batch: goals must be (N, {n_targets}, 4, 4) for N = {q0s.shape[0]} "
                f"starts, got {goals.shape}"
            )
        seeds = np.ascontiguousarray(seeds, dtype=np.uint64)
        settings = self._settings(
            tolerance, max_iterations, time_budget, restarts, damping, cpu_clock
        )
        Q, success, iterations, times, errors = self._native_plan().solve_batch(
            q0s, goals.reshape(q0s.shape[0], 4 * n_targets, 4), settings, seeds
        )
        return Q, success.astype(bool), iterations, times, errors

    # ------------------------------------------------------------------ the Python reference
    def solve_reference(
        self,
        q0: np.ndarray,
        *,
        tolerance: float,
        max_iterations: int,
        time_budget: float | None,
        restarts: int,
        rng: np.random.Generator,
        damping: float,
    ) -> tuple[np.ndarray, bool, dict[str, float], int, int, float, list[float]]:
        """The same loop in Python (NumPy and Pinocchio's Python API): the reference the native
        loop is tested against. Returns what :meth:`solve` returns."""
        t0 = clock()
        deadline = np.inf if time_budget is None else t0 + time_budget
        for t in self.tg:
            t.task.require_target()
        robot, model, data = self.robot, self.robot.model, self.data
        lo, hi, eye, tg = self.lo, self.hi, self.eye, self.tg
        single, simple = self.single, self.simple
        n, m = model.nv, self.m
        tol, tol2 = float(tolerance), float(tolerance) ** 2
        floor = max(float(damping), LM_FLOOR)
        max_step2 = MAX_STEP * MAX_STEP
        fk, ufp = pin.forwardKinematics, pin.updateFramePlacement
        frame = self.frame
        if frame:
            assert single is not None  # a frame plan has its one target
            act, log6, fid = single.task.require_target().actInv, pin.log6, single.fid
            cfj, local = pin.computeFrameJacobian, pin.LOCAL

        q = np.minimum(np.maximum(q0, lo), hi)
        history: list[np.ndarray] = []  # the error vectors, reduced at the end
        iterations = attempts = 0
        best_q, best_e2 = q, np.inf
        success = False

        while True:
            best, bad = np.inf, 0
            for _ in range(max_iterations + 1):
                fk(model, data, q)
                # ---- errors
                if frame:
                    M = act(ufp(model, data, fid))
                    e = log6(M).vector
                    e2 = e @ e
                    if e2 <= 6.0 * tol2:
                        e_max = float(abs(e).max())
                        success = max(e_max, abs(M.translation).max()) <= tol
                else:
                    parts, worst = [], 0.0
                    for t in tg:
                        ufp(model, data, t.fid)
                        err, extra = t.error(data)
                        parts.append(err)
                        if extra is not None and extra.size:
                            worst = max(worst, float(abs(extra).max()))
                    e = parts[0] if single is not None else np.concatenate(parts)
                    e2 = e @ e
                    if e2 <= m * tol2 and max(worst, float(abs(e).max())) <= tol:
                        success = True
                history.append(e)
                if success:
                    best_q = q
                    break
                if e2 < best_e2:
                    best_q, best_e2 = q, e2
                if e2 < 0.5 * best:
                    best, bad = e2, 0
                else:
                    bad += 1
                    if bad >= STALL:
                        break
                if iterations & 3 == 0 and clock() > deadline:
                    break
                # ---- one damped step
                if frame:
                    J = cfj(model, data, q, fid, local)
                elif single is not None:
                    J = single.jacobian(model, data, q)
                else:
                    J = np.vstack([t.jacobian(model, data, q) for t in tg])
                lam = LM_SCALE * e2 + floor
                dq = _dposv(_dsyrk(1.0, J, beta=lam, c=eye), e)[1] @ J
                s = dq @ dq
                if s > max_step2:
                    dq *= MAX_STEP / s**0.5
                iterations += 1
                # Every branch below makes a new array: best_q keeps its values.
                if simple:
                    qn = q - dq
                    qc = np.minimum(np.maximum(qn, lo), hi)
                    d = qc - qn
                    if d @ d > 0.0:
                        # Projected step: joints that crossed a limit stay on it, the others
                        # take the step that best does the rest.
                        out = d != 0.0
                        free = ~out
                        if free.any():
                            Jf = J[:, free]
                            r = e - J[:, out] @ (q - qc)[out]
                            dqf = _dposv(_dsyrk(1.0, Jf, beta=lam, c=eye), r)[1] @ Jf
                            s = dqf @ dqf
                            if s > max_step2:
                                dqf *= MAX_STEP / s**0.5
                            qc[free] = q[free] - dqf
                            np.minimum(qc, hi, out=qc)
                            np.maximum(qc, lo, out=qc)
                    q = qc
                else:
                    q = pin.integrate(model, q, -dq)
                    np.minimum(q, hi, out=q)
                    np.maximum(q, lo, out=q)
            if success or attempts >= restarts or clock() > deadline:
                break
            attempts += 1
            if simple:
                q = self.r_lo + self.r_span * rng.random(n)
            else:
                q = np.minimum(np.maximum(robot.random_configuration(rng), lo), hi)
        elapsed = clock() - t0
        q = best_q.copy()
        if success and frame:
            assert single is not None
            errors = {single.task.name: e_max}
        else:
            fk(model, data, q)
            errors = {}
            for t in tg:
                ufp(model, data, t.fid)
                err, _ = t.error(data)
                errors[t.task.name] = float(abs(err).max()) if err.size else 0.0
        per_iteration = (
            np.abs(np.array(history)).max(axis=1) if history and m else np.zeros(len(history))
        )
        return q, success, errors, iterations, attempts, elapsed, per_iteration.tolist()


#: (robot, stack, plan) by the identities of the problem (the objects kept to check them).
_PLANS: dict[tuple, tuple[object, object, PosePlan | None]] = {}
_PLAN_CACHE_SIZE = 32


def plan(robot: Robot, stack: Stack, targets: Sequence[Task]) -> PosePlan | None:
    """The :class:`PosePlan` of this problem, or ``None`` when the loop cannot take it.

    Cached on the identities of the robot, the stack (and its version), the targets and the
    limits, so repeated calls on one stack with new targets cost no set-up.
    """
    key = (
        id(robot), id(stack), stack.version, *map(id, targets),
        *((id(lim), getattr(lim, "margin", None)) for lim in stack.limits),
    )  # fmt: skip
    entry = _PLANS.get(key)
    if entry is not None and entry[0] is robot and entry[1] is stack:
        return entry[2]
    result = PosePlan(robot, stack, targets) if _eligible(targets, stack) else None
    if len(_PLANS) >= _PLAN_CACHE_SIZE:
        _PLANS.clear()
    _PLANS[key] = (robot, stack, result)
    return result
