"""What a step returns: :class:`StepResult` (velocity, status, typed violations, levels) and
its per-task :class:`TaskReport`, computed from the velocity actually returned."""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from wbik.exceptions import WbikError
from wbik.violations import Violation

if TYPE_CHECKING:
    from wbik.cascade.layout import RowBlock
    from wbik.cascade.records import LevelInfo
    from wbik.robot import Robot
    from wbik.tasks.base import Task

    #: What a step keeps for its task reports: the numbered row blocks, ``J dq`` of the
    #: cascade, the row bounds ``lo`` and ``hi``, and the refined hard errors (or None).
    Snapshot = tuple[
        Sequence[tuple[int, RowBlock]],
        np.ndarray,
        np.ndarray,
        np.ndarray,
        Mapping[str, float] | None,
    ]
    #: The snapshot, the box ``(lb, ub)`` and the configuration the step was solved at.
    Copies = tuple[Snapshot, tuple[np.ndarray, np.ndarray] | None, np.ndarray | None]


@dataclass
class TaskReport:
    """One task after a step.

    ``error`` is |e(q)| **before** the step, at the configuration the step was solved at (the
    task's own units; for a band, the distance outside it): the error the step set out to
    correct. :meth:`StepResult.errors_after` measures each task after the step, at
    ``q + dq``. ``residual`` is what the step left undone in the linearised task,
    |J dq - (-gain e)| (equality) or the band excess (inequality); ``held`` says whether the
    residual is below the solver's tolerance.
    """

    name: str
    level: int
    error: float
    residual: float
    held: bool


class StepResult:
    """What :meth:`Solver.step` returns.

    Attributes
    ----------
    velocity : ndarray (nv,)
        Commanded velocity [m/s, rad/s]; ``dq = velocity * dt``.
    status : str
        ``"ok"``; ``"recovering"`` when the step holds every hard constraint but started
        outside some (a joint limit, a collision pair inside its security distance: named in
        ``violated``; the step only moves back); ``"infeasible"`` when hard constraints could
        not all hold (the motion is the least-violating one); ``"degraded"`` when a level's QP
        failed (its levels above hold).
    violations : list of Violation
        What could not hold, or was outside at the start, as typed records
        (:class:`wbik.Violation`: its ``kind``, the task, joint or level ``name``, how far off).
    violated : list of str
        The same as messages (``str`` of each violation), for people.
    levels : list of LevelInfo
        How each level was solved (closed form, QP, failed) and its rank.
    solve_time : float
        Wall time of the step [s].
    tasks, active
        Per-task reports, computed from the returned ``dq`` (after the contact refinement:
        the hard equality tasks' residuals are then their errors measured at ``q + dq``),
        and the active box bounds, computed on first access.
    """

    def __init__(
        self,
        velocity: np.ndarray,
        dq: np.ndarray,
        status: str,
        violations: list[Violation],
        levels: list[LevelInfo] | Callable[[], list[LevelInfo]],
        solve_time: float,
        snapshot: Snapshot | Callable[[], Copies],
        bounds: tuple[np.ndarray, np.ndarray] | None,
        robot: Robot,
        tol: float,
        q: np.ndarray | None = None,
    ) -> None:
        self.velocity = velocity
        self.dq = dq
        self.status = status
        self.violations: list[Violation] = violations
        # a list, or what makes it on first access (the native step's reports)
        self._levels = levels
        self.solve_time = solve_time
        # (numbered row blocks, J dq of the cascade, lo, hi): copies taken at the step; or
        # what gives (snapshot, bounds, q) on first use (views of the native step's copies).
        self._copies = snapshot if callable(snapshot) else (snapshot, bounds, q)
        self._robot, self._tol = robot, tol
        self._tasks: dict[str, TaskReport] | None = None

    def _copy(self) -> Copies:
        if callable(self._copies):
            self._copies = self._copies()
        return self._copies

    def __getstate__(self) -> dict:
        """Pickling and copies carry what the lazy parts make (not the native step)."""
        _ = self.levels
        self._copy()
        return dict(self.__dict__)

    @property
    def levels(self) -> list[LevelInfo]:
        """How each level was solved (:class:`~wbik.cascade.records.LevelInfo`)."""
        if callable(self._levels):
            self._levels = self._levels()
        return self._levels

    @property
    def violated(self) -> list[str]:
        """The violations as messages (``"joint limit X (start outside, moving back)"``)."""
        return [str(v) for v in self.violations]

    @property
    def tasks(self) -> dict[str, TaskReport]:
        """Per-task reports (:class:`TaskReport`) by name, computed from the returned ``dq`` on first access."""
        if self._tasks is None:
            self._tasks = {}
            numbered, Jx, lo, hi, measured = self._copy()[0]
            for k, block in numbered:
                # an equality block's bounds are its targets (lo) on both sides
                bounds = lo if block.equality else hi
                for task, sl in zip(block.tasks, block.rows):
                    report = task_report(task, k, Jx[sl], lo[sl], bounds[sl], self._tol)
                    if measured and task.name in measured:
                        # Refined hard equality: the error measured at q + dq, not linearised.
                        residual = measured[task.name]
                        report = TaskReport(
                            report.name, k, report.error, residual, residual <= self._tol
                        )
                    self._tasks[task.name] = report
        return self._tasks

    def errors_after(self) -> dict[str, float]:
        """Each task's error **after** the step, measured at ``q + dq`` (the configuration the
        step leads to), by task name.

        The measure is :meth:`wbik.Task.violation`'s, the same as :attr:`TaskReport.error`
        (which is the error before the step): |e| over the kept axes for an equality, the
        distance outside the band for an inequality, a collision task's security-distance
        shortfalls. Computed at each call: one kinematics pass at ``q + dq`` and each task's
        error there (a collision task's exact distance of every pair it watches, no broad
        phase: milliseconds on a humanoid's self-collision pairs). Each task is measured on a
        shallow copy and the exact queries put coal's warm starts back, so no task's or
        solver's state moves and the next step is the same.
        """
        snapshot, _, q = self._copy()
        if q is None:
            raise WbikError(
                "errors_after: this result does not know the configuration it was solved at"
            )
        from wbik.configuration import Configuration

        model = self._robot.model
        after = Configuration(self._robot, pin.integrate(model, q, self.dq))
        numbered = snapshot[0]
        # A shallow copy keeps the caches a measurement refills (a support polygon's) its own.
        return {
            task.name: copy.copy(task).violation(after)
            for _, block in numbered
            for task in block.tasks
        }

    @property
    def active(self) -> list[str]:
        """Box bounds active at the solution (``"<joint> upper bound"``): those the step's
        ``dq`` meets, a joint resting on its limit included."""
        bounds = self._copy()[1]
        assert bounds is not None  # given with the snapshot
        return active_bounds(self._robot, self.dq, *bounds)

    def level_residual(self, level: int) -> float:
        """Euclidean norm of the residuals of the tasks at ``level``."""
        return float(np.sqrt(sum(t.residual**2 for t in self.tasks.values() if t.level == level)))

    def __repr__(self) -> str:
        return f"StepResult(status={self.status!r}, violated={self.violated}, |v|={np.linalg.norm(self.velocity):.3g})"


def task_report(
    task: Task, level: int, Jx: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float
) -> TaskReport:
    residual = float(np.linalg.norm(np.maximum(lo - Jx, 0) + np.maximum(Jx - hi, 0)))
    g = task.gain if task.gain > 0 else 1.0
    if task.is_inequality:
        error = float(np.linalg.norm(np.maximum(lo, 0) + np.maximum(-hi, 0))) / g
    else:
        error = float(np.linalg.norm(lo)) / g
    return TaskReport(task.name, level, error, residual, residual <= tol)


def active_bounds(
    robot: Robot, dq: np.ndarray, lb: np.ndarray, ub: np.ndarray, tol: float = 1e-9
) -> list[str]:
    """The bounds of the box ``lb <= dq <= ub`` that ``dq`` meets (within ``tol``), named by
    joint: a joint resting on a limit (bound 0, ``dq`` 0) among them."""
    names: list[str] = []
    at_lo = np.flatnonzero(np.isfinite(lb) & (dq <= lb + tol))
    at_hi = np.flatnonzero(np.isfinite(ub) & (dq >= ub - tol))
    if at_lo.size or at_hi.size:
        owner: dict[int, str] = {}
        for jid in range(1, robot.model.njoints):
            j = robot.model.joints[jid]
            for i in range(j.idx_v, j.idx_v + j.nv):
                owner[i] = robot.model.names[jid]
        names += [f"{owner[i]} lower bound" for i in at_lo]
        names += [f"{owner[i]} upper bound" for i in at_hi]
    return names
