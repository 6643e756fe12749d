"""What a scenario run gives: :class:`ScenarioResult` (time series, per-task errors,
summaries), the success criteria (:class:`Criteria`, :class:`Check`, :func:`evaluate`), the
clearance to obstacles, and :func:`step_status`, how a step's status is counted.

One idea, the result of a run and its judgement; about 450 lines because
:class:`ScenarioResult` carries its text and JSON reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.violations import ViolationKind

if TYPE_CHECKING:
    from wbik.report import StepResult
    from wbik.scenario.runner import Scenario

#: Tolerance of the ``within_limits`` criterion on joint positions [rad or m].
POSITION_LIMIT_TOL = 1e-9


@dataclass
class Criteria:
    """Success criteria of a scenario (the ``[success]`` table)."""

    final_error: dict[str, float] = field(default_factory=dict)
    max_error: dict[str, float] = field(default_factory=dict)
    max_drift: dict[str, float] = field(default_factory=dict)
    min_travel: dict[str, float] = field(default_factory=dict)
    min_clearance: float | None = None
    within_limits: bool = True
    max_infeasible_steps: int = 0
    max_degraded_steps: int = 0


@dataclass
class Check:
    """One success criterion after a run."""

    name: str
    value: float
    threshold: float
    passed: bool
    relation: str = "<="

    def __str__(self) -> str:
        mark = "PASS" if self.passed else "FAIL"
        return f"{mark}  {self.name}: {_fmt(self.value)} {self.relation} {_fmt(self.threshold)}"


def _fmt(x: float) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if x == 0:
        return "0"
    return f"{x:.3g}" if 1e-3 <= abs(x) < 1e4 else f"{x:.2e}"


@dataclass
class ScenarioResult:
    """What :meth:`Scenario.run` returns.

    Attributes
    ----------
    scenario : Scenario
    qp : str
        Backend used.
    times : ndarray (N + 1,)
        Sample times [s]; sample 0 is the initial configuration.
    q : ndarray (N + 1, nq)
        Configurations.
    errors : dict of str to ndarray (N + 1,)
        Per task, ``task.violation(configuration)`` at each sample against the targets of that
        time (equality tasks: the norm of the masked error, in the task's units; inequality
        tasks: the distance outside the band).
    solve_times : ndarray (N,)
        ``StepResult.solve_time`` of each step [s].
    statuses : list of str
        Per step: ``StepResult.status``, except that a step reported ``"infeasible"`` only
        because it started outside a joint limit or a hard inequality task (the overshoot of
        the step before, which ``position_limit_excess`` and the task errors measure) counts as
        ``"ok"``.
    notes : dict of str to int
        Each distinct ``StepResult.violated`` entry and the first step that reported it.
    position_limit_excess : ndarray (N + 1,)
        How far q was outside the joint position limits [rad or m] (0 inside).
    velocity_limit_excess : ndarray (N,)
        How far the velocity exceeded the limits the stack enforces [rad/s or m/s].
    targets : dict of str to ndarray (N + 1, 3)
        World target points of the tasks that have one (for plots and replays).
    checks : list of Check
        The success criteria.
    clearance : ndarray (N + 1,)
        Distance from the robot to the nearest obstacle at each sample [m] (see
        :func:`clearance`); empty without obstacles.
    """

    scenario: Scenario
    qp: str
    times: np.ndarray
    q: np.ndarray
    errors: dict[str, np.ndarray]
    solve_times: np.ndarray
    statuses: list[str]
    notes: dict[str, int]
    position_limit_excess: np.ndarray
    velocity_limit_excess: np.ndarray
    targets: dict[str, np.ndarray]
    wall_time: float
    checks: list[Check] = field(default_factory=list)
    clearance: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def steps(self) -> int:
        """Control steps run."""
        return len(self.statuses)

    @property
    def passed(self) -> bool:
        """True when every success criterion holds."""
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        """The success criteria that failed."""
        return [c for c in self.checks if not c.passed]

    @property
    def infeasible_steps(self) -> int:
        """Steps whose hard constraints conflicted (start-state notes aside, see ``statuses``)."""
        return sum(s == "infeasible" for s in self.statuses)

    @property
    def degraded_steps(self) -> int:
        """Steps in which a level's QP failed (the levels above it held)."""
        return sum(s == "degraded" for s in self.statuses)

    def final_error(self, task: str) -> float:
        """Error of ``task`` at the end of the run (its units)."""
        return float(self.errors[task][-1])

    def worst_error(self, task: str) -> float:
        """Largest error of ``task`` over the run (its units)."""
        return float(np.max(self.errors[task]))

    def step_time_percentiles(self) -> dict[str, float]:
        """Per-step solve time percentiles p50, p99 and the maximum [s]."""
        st = self.solve_times
        return {
            "p50": float(np.percentile(st, 50)),
            "p99": float(np.percentile(st, 99)),
            "max": float(np.max(st)),
        }

    def frame_positions(self, frame: str) -> np.ndarray:
        """World position (N + 1, 3) of ``frame`` at every sample [m]."""
        robot = self.scenario.robot
        fid = robot.frame_id(frame)
        data = robot.model.createData()
        pos = np.zeros((len(self.q), 3))
        for i, q in enumerate(self.q):
            pin.framesForwardKinematics(robot.model, data, q)
            pos[i] = data.oMf[fid].translation
        return pos

    def summary(self) -> str:
        """A plain-text table: per-task final and worst errors, step times, violations, checks."""
        sc = self.scenario
        lines = [
            f"scenario {sc.name}: {sc.robot.name}, {self.steps} steps of {sc.dt * 1e3:g} ms "
            f"({self.times[-1]:g} s), qp {self.qp}"
        ]
        rows = [("task", "level", "type", "final error", "worst error")]
        for name in sc.tasks:
            task = sc.tasks[name]
            rows.append(
                (
                    name,
                    str(sc.stack.level_of(task)),
                    type(task).__name__,
                    _fmt(self.final_error(name)),
                    _fmt(self.worst_error(name)),
                )
            )
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        for r in rows:
            lines.append(
                "  "
                + "  ".join(
                    c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))
                )
            )
        p = self.step_time_percentiles()
        lines.append(
            f"step time: p50 {p['p50'] * 1e3:.3f} ms, p99 {p['p99'] * 1e3:.3f} ms, "
            f"max {p['max'] * 1e3:.3f} ms; wall {self.wall_time:.2f} s"
        )
        pos = float(self.position_limit_excess.max())
        vel = float(self.velocity_limit_excess.max()) if self.steps else 0.0
        lines.append(
            f"constraint violations: {self.infeasible_steps} infeasible step(s), "
            f"{self.degraded_steps} degraded; joint position "
            f"limits exceeded by {_fmt(pos)}; velocity limits exceeded by {_fmt(vel)}"
        )
        if self.clearance.size:
            lines.append(
                f"clearance to obstacles: min {_fmt(float(self.clearance.min()))} m "
                f"(robot collision hulls)"
            )
        for note, step in list(self.notes.items())[:5]:
            lines.append(f"  from step {step}: {note}")
        if len(self.notes) > 5:
            lines.append(f"  ... and {len(self.notes) - 5} more")
        lines.append("success criteria:")
        lines += [f"  {c}" for c in self.checks]
        n_ok = sum(c.passed for c in self.checks)
        lines.append(
            f"result: {'PASS' if self.passed else 'FAIL'} ({n_ok}/{len(self.checks)} criteria)"
        )
        return "\n".join(lines)

    def failure_reason(self) -> str:
        """One line naming the failed criteria ('' when the run passed)."""
        return "; ".join(
            f"{c.name} {_fmt(c.value)} (needs {c.relation} {_fmt(c.threshold)})"
            for c in self.failures
        )

    def to_dict(self, series: bool = True) -> dict:
        """A JSON-ready dictionary of the run (``series``: include the time series)."""
        sc = self.scenario
        out: dict[str, Any] = {
            "scenario": sc.name,
            "robot": sc.robot.name,
            "qp": self.qp,
            "dt": sc.dt,
            "steps": self.steps,
            "passed": self.passed,
            "tasks": {
                name: {
                    "level": sc.stack.level_of(sc.tasks[name]),
                    "type": type(sc.tasks[name]).__name__,
                    "final_error": self.final_error(name),
                    "worst_error": self.worst_error(name),
                }
                for name in sc.tasks
            },
            "step_time": self.step_time_percentiles(),
            "wall_time": self.wall_time,
            "infeasible_steps": self.infeasible_steps,
            "degraded_steps": self.degraded_steps,
            "notes": self.notes,
            "position_limit_excess": float(self.position_limit_excess.max()),
            "velocity_limit_excess": float(self.velocity_limit_excess.max()),
            "min_clearance": float(self.clearance.min()) if self.clearance.size else None,
            "checks": [
                {
                    "name": c.name,
                    "value": float(c.value),
                    "threshold": float(c.threshold),
                    "relation": c.relation,
                    "passed": c.passed,
                }
                for c in self.checks
            ],
        }
        if series:
            out["series"] = {
                "time": self.times.tolist(),
                "solve_time": self.solve_times.tolist(),
                "errors": {k: v.tolist() for k, v in self.errors.items()},
                "q": self.q.tolist(),
            }
        return out


def step_status(res: StepResult) -> str:
    """A step's status, not counting the records about the state it started from: ``"ok"``
    when only those are reported, ``"degraded"`` when besides them only a level's QP failed
    (decided on the records' kinds, :class:`wbik.ViolationKind`)."""
    kinds = [v.kind for v in res.violations]
    if res.status == "recovering" or (
        res.status == "infeasible" and all(k.about_start for k in kinds)
    ):
        return "ok"
    if res.status == "infeasible" and all(
        k.about_start or k is ViolationKind.QP_FAILED for k in kinds
    ):
        return "degraded"
    return res.status


def evaluate(result: ScenarioResult) -> list[Check]:
    """Check a run against its scenario's success criteria."""
    crit = result.scenario.criteria
    checks: list[Check] = []
    for name, tol in crit.final_error.items():
        checks.append(
            Check(
                f"final error of {name}",
                result.final_error(name),
                tol,
                result.final_error(name) <= tol,
            )
        )
    for name, tol in crit.max_error.items():
        worst = result.worst_error(name)
        checks.append(Check(f"worst error of {name}", worst, tol, worst <= tol))
    for frame, tol in crit.max_drift.items():
        pos = result.frame_positions(frame)
        drift = float(np.max(np.linalg.norm(pos - pos[0], axis=1)))
        checks.append(Check(f"drift of {frame} (m)", drift, tol, drift <= tol))
    for frame, dist in crit.min_travel.items():
        pos = result.frame_positions(frame)
        value = float(np.linalg.norm(pos[-1] - pos[0]))
        checks.append(Check(f"travel of {frame} (m)", value, dist, value >= dist, ">="))
    if crit.min_clearance is not None:
        closest = min_clearance(result)
        checks.append(
            Check("clearance to obstacles (m)", closest, crit.min_clearance,
                  closest >= crit.min_clearance, ">=")
        )  # fmt: skip
    if crit.within_limits:
        pos_excess = float(result.position_limit_excess.max())
        vel_excess = float(result.velocity_limit_excess.max()) if result.steps else 0.0
        checks.append(
            Check("joint position limit excess", pos_excess, POSITION_LIMIT_TOL,
                  pos_excess <= POSITION_LIMIT_TOL)
        )  # fmt: skip
        checks.append(Check("velocity limit excess", vel_excess, 0.0, vel_excess <= 0.0))
    checks.append(
        Check(
            "infeasible steps",
            result.infeasible_steps,
            crit.max_infeasible_steps,
            result.infeasible_steps <= crit.max_infeasible_steps,
        )
    )
    checks.append(
        Check(
            "degraded steps (a QP failed)",
            result.degraded_steps,
            crit.max_degraded_steps,
            result.degraded_steps <= crit.max_degraded_steps,
        )
    )
    return checks


def clearance(result: ScenarioResult) -> np.ndarray:
    """Distance [m] between the robot's collision geometry and the nearest obstacle, per sample.

    Measured with :class:`wbik.CollisionAvoidanceTask`'s exact distances on the convex hulls of
    the collision meshes (a hull contains its mesh: the true clearance is at least this). Empty
    when the scenario has no obstacle.
    """
    sc = result.scenario
    if not sc.obstacles:
        return np.zeros(0)
    from wbik.tasks.collision_task import CollisionAvoidanceTask

    probe = CollisionAvoidanceTask(
        self_collision=False, obstacles=[o.to_collision() for o in sc.obstacles]
    )
    conf = sc.configuration()
    out = np.zeros(len(result.q))
    for i, q in enumerate(result.q):
        conf.update(q)
        d = probe.distances(conf)
        out[i] = float(d.min()) if d.size else np.inf
    return out


def min_clearance(result: ScenarioResult) -> float:
    """Smallest :func:`clearance` over the run [m] (``inf`` without obstacles)."""
    c = result.clearance if result.clearance.size else clearance(result)
    return float(c.min()) if c.size else float("inf")
