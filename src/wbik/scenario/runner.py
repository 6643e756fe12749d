"""A loaded scenario and its run: :class:`Scenario` (robot, initial configuration, stack,
targets, criteria, obstacles) and :meth:`Scenario.run`, which steps it.

Time convention of a run: at step ``k`` (time ``t_k = k dt``) every moving target is set to
its value at ``t_{k+1}``, the solver steps, and the configuration is integrated to ``t_{k+1}``;
task errors are then measured there against those targets. Errors are recorded at
``t_0, t_1, ..., t_N`` (``N + 1`` samples).
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from wbik._checks import check_dt
from wbik.configuration import Configuration
from wbik.exceptions import InvalidInputError
from wbik.limits import VelocityLimits
from wbik.robot import Robot
from wbik.scenario.motions import Target
from wbik.scenario.results import Criteria, ScenarioResult, clearance, evaluate, step_status
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import Task

if TYPE_CHECKING:
    from wbik.collision.obstacles import Obstacle

#: Relative tolerance of the ``within_limits`` criterion on velocities.
VELOCITY_LIMIT_RTOL = 1e-6
#: Most control steps of one run, ``duration / dt`` (a run records q and every task's error at
#: each step: a million TALOS steps keep about 0.4 GB).
MAX_STEPS = 1_000_000


@dataclass
class BoxObstacle:
    """A box of a scenario file: ``size`` (full edge lengths, m) at ``placement`` (world).

    :meth:`to_collision` gives the :class:`wbik.Obstacle` that collision tasks use.
    """

    name: str
    size: np.ndarray
    placement: pin.SE3
    shape: str = "box"

    @property
    def homogeneous(self) -> np.ndarray:
        return self.placement.homogeneous

    def to_collision(self) -> Obstacle:
        """The same box as a :class:`wbik.collision.Obstacle` (``Obstacle.box``)."""
        from wbik.collision import Obstacle

        return Obstacle.box(self.size, self.placement, name=self.name)


class Scenario:
    """A loaded scenario: robot, initial configuration, stack, targets, criteria.

    Built by :func:`load_stack`; every attribute is an ordinary wbik object a user could have
    written by hand (``scenario.stack`` is a :class:`~wbik.Stack`, ``scenario.tasks["hand"]``
    a task, ``scenario.targets`` the :class:`Target` trajectories).

    Attributes
    ----------
    name, description : str
    path : Path or None
        The file it was loaded from.
    robot : Robot
    q0 : ndarray (nq,)
        Initial configuration (``robot.q_ref`` with the ``[initial]`` overrides).
    stack : Stack
    tasks : dict of str to Task
        By the names used in the file (also their report names).
    targets : list of Target
    duration, dt : float
        Seconds, finite and > 0, with ``duration / dt`` at most :data:`MAX_STEPS` steps.
    qp : str
        Default backend.
    solver_options : dict
        Keyword arguments of :class:`~wbik.Solver` (``damping``, ``shortcut``, ...).
    obstacles : list of BoxObstacle
    criteria : Criteria
    """

    def __init__(
        self,
        *,
        name: str,
        robot: Robot,
        q0: np.ndarray,
        stack: Stack,
        tasks: dict[str, Task],
        targets: list[Target],
        duration: float,
        dt: float,
        qp: str = "proxqp",
        solver_options: dict | None = None,
        obstacles: list[BoxObstacle] | None = None,
        criteria: Criteria | None = None,
        description: str = "",
        path: Path | None = None,
    ) -> None:
        self.name = name
        self.description = description
        self.path = path
        self.robot = robot
        self.q0 = np.array(q0, dtype=float)
        self.stack = stack
        self.tasks = tasks
        self.targets = targets
        self.duration = check_dt(duration, "Scenario: duration")
        self.dt = check_dt(dt, "Scenario: dt")
        _check_steps(self.duration / self.dt, "Scenario")
        self.qp = qp
        self.solver_options = dict(solver_options or {})
        self.obstacles = list(obstacles or [])
        self.criteria = criteria or Criteria()

    @property
    def steps(self) -> int:
        """Number of control steps, ``round(duration / dt)``."""
        return max(int(round(self.duration / self.dt)), 1)

    def configuration(self) -> Configuration:
        """A fresh configuration at the initial posture."""
        return Configuration(self.robot, self.q0)

    def make_solver(self, qp: str | None = None) -> Solver:
        """The :class:`~wbik.Solver` of this scenario (``qp`` overrides the file's backend)."""
        return Solver(self.stack, qp or self.qp, **self.solver_options)

    def set_targets(self, t: float) -> None:
        """Set every task target to its value at time ``t`` [s]."""
        for target in self.targets:
            target.apply(t)

    def level_of(self, name: str) -> int:
        """The level of task ``name`` in the stack (0: hard)."""
        return self.stack.level_of(self.tasks[name])

    def run(
        self,
        qp: str | None = None,
        *,
        steps: int | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> ScenarioResult:
        """Step the scenario from its initial configuration; see the module's time convention.

        Parameters
        ----------
        qp : str, optional
            Backend name (default: the file's ``qp``).
        steps : int, optional
            Number of steps (default: ``duration / dt``), 1 to :data:`MAX_STEPS`.
        progress : callable, optional
            Called as ``progress(done, total)`` after every step.
        """
        if steps is not None and (
            isinstance(steps, bool) or not isinstance(steps, numbers.Integral)
        ):
            raise InvalidInputError(f"Scenario.run: steps must be an integer, got {steps!r}")
        n = self.steps if steps is None else int(steps)
        if n < 1:
            raise InvalidInputError("Scenario.run: steps must be >= 1")
        _check_steps(n, "Scenario.run")
        solver = self.make_solver(qp)
        conf = self.configuration()
        robot, dt = self.robot, self.dt
        names = list(self.tasks)
        tasks = [self.tasks[k] for k in names]
        markers = [
            (k, tg) for k, tg in zip(names, self._targets_by_name()) if tg is not None and tg.world
        ]
        errors = np.zeros((n + 1, len(tasks)))
        qs = np.zeros((n + 1, robot.nq))
        points = {k: np.zeros((n + 1, 3)) for k, _ in markers}
        solve_times = np.zeros(n)
        statuses: list[str] = []
        notes: dict[str, int] = {}
        vmax = self._velocity_bound()
        vel_excess = np.zeros(n)
        pos_excess = np.zeros(n + 1)

        def record(i: int, t: float) -> None:
            qs[i] = conf.q
            for j, task in enumerate(tasks):
                errors[i, j] = task.violation(conf)
            for k, tg in markers:
                points[k][i] = tg.point(t)
            ql = conf.q[robot.limited_q]
            if ql.size:
                pos_excess[i] = max(
                    float(np.max(robot.lower - ql)), float(np.max(ql - robot.upper)), 0.0
                )

        wall = time.perf_counter()
        self.set_targets(0.0)
        record(0, 0.0)
        for k in range(n):
            t = (k + 1) * dt
            self.set_targets(t)
            res = solver.step(conf, dt)
            conf.integrate_inplace(res.velocity, dt)
            solve_times[k] = res.solve_time
            statuses.append(step_status(res))
            for note in res.violated:
                notes.setdefault(note, k)
            excess = np.abs(res.velocity) - vmax
            vel_excess[k] = max(float(np.max(excess)), 0.0) if excess.size else 0.0
            record(k + 1, t)
            if progress is not None:
                progress(k + 1, n)
        wall = time.perf_counter() - wall
        result = ScenarioResult(
            scenario=self,
            qp=solver.qp,
            times=np.arange(n + 1) * dt,
            q=qs,
            errors={k: errors[:, j] for j, k in enumerate(names)},
            solve_times=solve_times,
            statuses=statuses,
            notes=notes,
            position_limit_excess=pos_excess,
            velocity_limit_excess=vel_excess,
            targets=points,
            wall_time=wall,
        )
        if self.obstacles:
            result.clearance = clearance(result)
        result.checks = evaluate(result)
        return result

    def _targets_by_name(self) -> list[Target | None]:
        by_task = {id(tg.task): tg for tg in self.targets}
        return [by_task.get(id(self.tasks[k])) for k in self.tasks]

    def _velocity_bound(self) -> np.ndarray:
        scale = [lim.scale for lim in self.stack.limits if isinstance(lim, VelocityLimits)]
        vmax = np.asarray(self.robot.velocity_limit, dtype=float)
        if not scale:
            return np.full(self.robot.nv, np.inf)
        return vmax * min(scale) * (1.0 + VELOCITY_LIMIT_RTOL) + 1e-12

    def __repr__(self) -> str:
        return (
            f"Scenario({self.name!r}, robot={self.robot.name!r}, {self.steps} steps of "
            f"{self.dt * 1e3:g} ms, tasks={list(self.tasks)})"
        )


def _check_steps(n: float, what: str) -> None:
    if not n <= MAX_STEPS:
        raise InvalidInputError(
            f"{what}: {n:.3g} steps; a run has at most {MAX_STEPS:,} steps (duration / dt)"
        )
