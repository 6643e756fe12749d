"""The same stacks through Pink and PlaCo, side by side with wbik, with ratios.

Both peers have two levels: hard equality tasks (Pink's ``constraints``, PlaCo's ``"hard"``)
and one weighted level (cost ``c`` in wbik is weight ``c**2`` in PlaCo, ``cost=c`` in Pink).
A scenario maps onto them only as it is:

* level 0 tasks become hard equalities and level 1 the weighted level; or, with nothing at
  level 0, level 1 becomes the hard equalities and level 2 the weighted level (the same
  solution as wbik's strict priorities while level 1 is feasible; a peer whose hard level is
  not feasible fails that step, which is reported); or a single level is weighted;
* a stack with more strict levels than that, an inequality task (bands, the support polygon,
  collision rows), a task type the peer lacks, per-axis costs or masks PlaCo cannot take, a
  hard position, orientation or masked task for Pink (its constraints take a task's whole
  error), acceleration limits, scaled velocity limits or limit margins, or a planar base
  (PlaCo's floating base is 6-D) is reported as not expressible, with the reason, and not run.

Every side is timed the same way: ``solve + integrate`` of each control step (kinematics
update included), the scenario's targets being set before the clock starts. Accuracy is
measured on every side with wbik's own tasks at the configuration reached (per-level error
norms, as in :mod:`wbik.bench.scenarios`). Ratios are ``peer / wbik`` (above 1: wbik faster).
"""

from __future__ import annotations

import functools
import importlib.util
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from wbik.bench.scenarios import level_errors, percentiles_us
from wbik.configuration import Configuration
from wbik.limits import JointLimits, VelocityLimits
from wbik.scenario import Scenario
from wbik.tasks import (
    CoMTask,
    DampingTask,
    FrameTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    RelativeFrameTask,
    Task,
)

#: Peer name -> (Python module that must import, what to install).
PEERS = {"pink": ("pink", "pin-pink"), "placo": ("placo", "placo>=0.10")}


class Side(Protocol):
    """One solver stepping a scenario (:class:`WbikSide`, :class:`PinkSide`,
    :class:`PlacoSide`): what :func:`drive` needs of it."""

    def sync(self) -> None:
        """Copy the scenario's current targets into the solver's own tasks."""
        ...

    def step(self, dt: float) -> None:
        """One control step: solve and integrate ``dt`` seconds."""
        ...

    @property
    def q(self) -> np.ndarray:
        """The configuration reached."""
        ...


class NotExpressible(Exception):
    """The stack cannot be written in the peer's terms (the message says why)."""


def peer_missing(name: str) -> str:
    """Why peer ``name`` cannot run here (``""`` when it can)."""
    if name not in PEERS:
        return f"unknown peer; known: {', '.join(PEERS)}"
    module, package = PEERS[name]
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    return "" if found else f"{module} is not installed (pip install {package})"


# ------------------------------------------------------------------------- the mapping
def two_levels(scenario: Scenario, peer: str) -> tuple[list[str], list[str], str]:
    """The scenario's tasks as (hard names, weighted names, how) or raise NotExpressible."""
    tasks, stack = scenario.tasks, scenario.stack
    bands = [n for n, t in tasks.items() if t.is_inequality]
    if bands:
        raise NotExpressible(
            f"inequality task(s) {', '.join(bands)}: {peer} takes equality tasks only"
        )
    for lim in stack.limits:
        if isinstance(lim, JointLimits) and lim.margin == 0.0:
            continue
        if isinstance(lim, VelocityLimits) and lim.scale == 1.0:
            continue
        raise NotExpressible(f"limit {type(lim).__name__} as configured has no {peer} equivalent")
    by_level = []
    for level in stack.levels:
        by_level.append([n for n, t in tasks.items() if any(t is u for u in level)])
    hard, soft = by_level[0], [names for names in by_level[1:] if names]
    if hard:
        if len(soft) > 1:
            raise NotExpressible(
                f"{1 + len(soft)} strict levels (hard + {len(soft)}): {peer} has two, hard "
                "equalities and one weighted level"
            )
        return hard, soft[0] if soft else [], "level 0 hard, level 1 weighted"
    if len(soft) > 2:
        raise NotExpressible(
            f"{len(soft)} strict levels: {peer} has two, hard equalities and one weighted level"
        )
    if len(soft) == 2:
        return soft[0], soft[1], "level 1 as hard equalities, level 2 weighted"
    return [], soft[0] if soft else [], "one weighted level"


def _axes_cost(task: Task) -> np.ndarray:
    return np.where(task.mask, task.cost, 0.0)


def _uniform(values: np.ndarray, what: str, peer: str) -> float:
    values = np.asarray(values, dtype=float)
    if values.size and np.ptp(values) > 0:
        raise NotExpressible(f"{what}: per-axis costs, {peer} takes one weight")
    return float(values[0]) if values.size else 0.0


# ------------------------------------------------------------------------- Pink
class PinkSide:
    """A scenario's stack as Pink tasks on the same Pinocchio model."""

    name = "pink"

    def __init__(self, scenario: Scenario, solver: str) -> None:
        import pink
        from pink import tasks as pt

        self.pink = pink
        self.scenario = scenario
        self.solver = solver
        hard, weighted, self.mapping = two_levels(scenario, "Pink")
        robot = scenario.robot
        self.configuration = pink.Configuration(
            robot.model, robot.model.createData(), scenario.q0.copy()
        )
        self.mirrors: list[tuple[Any, Any]] = []

        def make(name: str, hard: bool = False) -> Any:  # a Pink task
            task: Any = scenario.tasks[name]  # dispatched on type(task) below
            task.bind(robot)
            kind = type(task)
            if hard and (kind in (PositionTask, OrientationTask) or not np.all(task.mask)):
                # Pink's constraints take a task's whole error (6 rows for a frame): costs
                # and axes that select part of it do not apply there.
                raise NotExpressible(
                    f"{name}: a hard {kind.__name__} on some axes (Pink's constraints take "
                    "whole frame errors)"
                )
            common = {"lm_damping": task.lm_damping, "gain": task.gain}
            if kind is FrameTask:
                c = _axes_cost(task)
                p = pt.FrameTask(task.frame, position_cost=c[:3], orientation_cost=c[3:], **common)
            elif kind is PositionTask:
                p = pt.FrameTask(task.frame, _axes_cost(task), 0.0, **common)
            elif kind is OrientationTask:
                p = pt.FrameTask(task.frame, 0.0, _axes_cost(task), **common)
            elif kind is RelativeFrameTask:
                c = _axes_cost(task)
                p = pt.RelativeFrameTask(task.frame, task.root, c[:3], c[3:], **common)
            elif kind is CoMTask:
                p = pt.ComTask(_axes_cost(task), **common)
            elif kind is PostureTask:
                if task.joints is not None:
                    raise NotExpressible(f"{name}: a posture over some joints (Pink: all joints)")
                p = pt.PostureTask(_uniform(_axes_cost(task), name, "Pink"), **common)
            elif kind is DampingTask:
                p = pt.DampingTask(_uniform(task.cost, name, "Pink"))
            else:
                raise NotExpressible(f"{name}: Pink has no {kind.__name__}")
            self.mirrors.append((task, p))
            return p

        self.hard = [make(n, hard=True) for n in hard]
        self.weighted = [make(n) for n in weighted]
        self.sync()

    def sync(self) -> None:
        """Copy the wbik tasks' current targets into the Pink tasks."""
        for task, p in self.mirrors:
            kind = type(task)
            if kind in (FrameTask, RelativeFrameTask):
                p.set_target(task.target)
            elif kind is PositionTask:
                p.set_target(pin.SE3(np.eye(3), np.asarray(task.target, dtype=float)))
            elif kind is OrientationTask:
                p.set_target(pin.SE3(np.asarray(task.target, dtype=float), np.zeros(3)))
            elif kind in (CoMTask, PostureTask):
                p.set_target(np.asarray(task.target, dtype=float))

    def step(self, dt: float) -> None:
        v = self.pink.solve_ik(
            self.configuration, self.weighted, dt, solver=self.solver,
            constraints=self.hard or None, safety_break=False,
        )  # fmt: skip
        self.configuration.integrate_inplace(v, dt)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q


def pink_solver(qp: str) -> str:
    """The qpsolvers name Pink should use to match wbik backend ``qp``."""
    import qpsolvers

    name = qp.partition(":")[2] if qp.startswith("qpsolvers:") else qp
    if name in qpsolvers.available_solvers:
        return name
    for fallback in ("daqp", "quadprog", "proxqp", "osqp"):
        if fallback in qpsolvers.available_solvers:
            return fallback
    raise NotExpressible("qpsolvers has no solver Pink could use")


# ------------------------------------------------------------------------- PlaCo
class PlacoSide:
    """A scenario's stack as a PlaCo KinematicsSolver on the robot's URDF."""

    name = "placo"

    def __init__(self, scenario: Scenario) -> None:
        import placo

        from wbik._resources import example_robot_data_dir

        self.scenario = scenario
        robot = scenario.robot
        hard, weighted, self.mapping = two_levels(scenario, "PlaCo")
        if robot.base == "planar":
            raise NotExpressible("planar base: PlaCo's floating base is 6-D")
        model = robot.model
        first = 2 if robot.base == "free_flyer" else 1
        self.joints = []
        for jid in range(first, model.njoints):
            j = model.joints[jid]
            if j.nq != 1:
                raise NotExpressible(f"joint {model.names[jid]}: PlaCo reads 1-DoF joint values")
            self.joints.append((model.names[jid], j.idx_q))
        spec = robot.spec
        if "urdf" not in spec:
            raise NotExpressible("the robot has no URDF file for PlaCo")
        erd = example_robot_data_dir()
        urdf = erd / spec["urdf"]
        # PlaCo does not resolve package:// mesh names: hand it the text with absolute paths.
        text = urdf.read_text().replace("package://", f"{erd.parent.parent}/")
        self.robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions, text)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.enable_joint_limits(True)
        self.solver.enable_velocity_limits(
            any(isinstance(lim, VelocityLimits) for lim in scenario.stack.limits)
        )
        if robot.base != "free_flyer":
            self.solver.mask_fbase(True)
        names = {n for n, _ in self.joints}
        for jname in self.robot.joint_names():
            if jname not in names:  # locked in wbik's model: keep it still in PlaCo's
                self.solver.mask_dof(jname)
        for jname, _ in self.joints:
            jid = model.getJointId(jname)
            vmax = float(robot.velocity_limit[model.joints[jid].idx_v])
            if np.isfinite(vmax):
                self.robot.set_velocity_limit(jname, vmax)
        self.set_q(scenario.q0)
        self.mirrors: list[tuple[Any, Any]] = []
        for names_, priority in ((hard, "hard"), (weighted, "soft")):
            for n in names_:
                self.mirrors.append((scenario.tasks[n], self._make(n, priority)))
        self.sync()

    def _make(self, name: str, priority: str) -> Any:  # a PlaCo task
        task: Any = self.scenario.tasks[name]  # dispatched on type(task) below
        task.bind(self.scenario.robot)
        kind = type(task)
        if not np.all(task.mask) and kind is not DampingTask:
            raise NotExpressible(f"{name}: masked axes (PlaCo tasks take whole frames)")
        s = self.solver
        if kind is FrameTask:
            p = s.add_frame_task(task.frame, np.eye(4))
            wp = _uniform(task.cost[:3], name, "PlaCo")
            wo = _uniform(task.cost[3:], name, "PlaCo")
            p.configure(name, priority, wp**2, wo**2)
        elif kind is PositionTask:
            p = s.add_position_task(task.frame, np.zeros(3))
            p.configure(name, priority, _uniform(task.cost, name, "PlaCo") ** 2)
        elif kind is OrientationTask:
            p = s.add_orientation_task(task.frame, np.eye(3))
            p.configure(name, priority, _uniform(task.cost, name, "PlaCo") ** 2)
        elif kind is RelativeFrameTask:
            p = s.add_relative_frame_task(task.root, task.frame, np.eye(4))
            wp = _uniform(task.cost[:3], name, "PlaCo")
            wo = _uniform(task.cost[3:], name, "PlaCo")
            p.configure(name, priority, wp**2, wo**2)
        elif kind is CoMTask:
            p = s.add_com_task(np.zeros(3))
            p.configure(name, priority, _uniform(task.cost, name, "PlaCo") ** 2)
        elif kind is PostureTask:
            if task.joints is not None:
                raise NotExpressible(f"{name}: a posture over some joints")
            p = s.add_joints_task()
            p.configure(name, priority, _uniform(task.cost, name, "PlaCo") ** 2)
        elif kind is DampingTask and priority == "soft":
            p = s.add_regularization_task(_uniform(task.cost, name, "PlaCo") ** 2)
        else:
            raise NotExpressible(f"{name}: PlaCo has no {kind.__name__} at this level")
        return p

    def set_q(self, q: np.ndarray) -> None:
        """Put wbik configuration ``q`` into PlaCo's state."""
        for jname, iq in self.joints:
            self.robot.set_joint(jname, float(q[iq]))
        if self.scenario.robot.base == "free_flyer":
            self.robot.set_T_world_fbase(pin.XYZQUATToSE3(q[:7]).homogeneous)
        self.robot.update_kinematics()

    def sync(self) -> None:
        """Copy the wbik tasks' current targets into the PlaCo tasks."""
        for task, p in self.mirrors:
            kind = type(task)
            if kind in (FrameTask,):
                p.T_world_frame = task.target.homogeneous
            elif kind is RelativeFrameTask:
                p.T_a_b = task.target.homogeneous
            elif kind is PositionTask:
                p.target_world = np.asarray(task.target, dtype=float)
            elif kind is OrientationTask:
                p.R_world_frame = np.asarray(task.target, dtype=float)
            elif kind is CoMTask:
                p.target_world = np.asarray(task.target, dtype=float)
            elif kind is PostureTask:
                p.set_joints({n: float(task.target[iq]) for n, iq in self.joints})

    def step(self, dt: float) -> None:
        self.solver.dt = dt
        self.solver.solve(True)
        self.robot.update_kinematics()

    @property
    def q(self) -> np.ndarray:
        sc = self.scenario
        q = sc.robot.q_ref.copy()
        for jname, iq in self.joints:
            q[iq] = self.robot.get_joint(jname)
        if sc.robot.base == "free_flyer":
            q[:7] = pin.SE3ToXYZQUAT(pin.SE3(self.robot.get_T_world_fbase()))
        return q


# ------------------------------------------------------------------------- runs
class WbikSide:
    """wbik itself, as a user runs it (the scenario's solver options, shortcut on)."""

    name = "wbik"

    def __init__(self, scenario: Scenario, qp: str) -> None:
        self.solver = scenario.make_solver(qp)
        self.configuration = scenario.configuration()
        self.mapping = "the scenario's stack"

    def sync(self) -> None:
        pass

    def step(self, dt: float) -> None:
        res = self.solver.step(self.configuration, dt)
        self.configuration.integrate_inplace(res.velocity, dt)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q


def drive(scenario: Scenario, side: Side, steps: int | None = None) -> dict[str, Any]:
    """Step one side through the scenario; time ``solve + integrate``, measure wbik errors.

    ``position_limit_excess`` is the largest excursion outside the joint limits [rad or m].
    """
    n = scenario.steps if steps is None else int(steps)
    dt = scenario.dt
    names = list(scenario.tasks)
    tasks = [scenario.tasks[k] for k in names]
    probe = Configuration(scenario.robot, scenario.q0)
    errors = np.zeros((n + 1, len(names)))
    times = np.zeros(n)
    cpu = np.zeros(n)
    failed: dict[str, int] = {}
    robot = scenario.robot
    excess = np.zeros(n + 1)
    scenario.set_targets(0.0)
    for j, task in enumerate(tasks):
        errors[0, j] = task.violation(probe)
    for k in range(n):
        scenario.set_targets((k + 1) * dt)
        side.sync()
        c0, t0 = time.process_time(), time.perf_counter()
        try:
            side.step(dt)
        except Exception as exc:  # a failed step keeps the configuration
            key = f"{type(exc).__name__}: {' '.join(str(exc).split())[:80]}"
            failed[key] = failed.get(key, 0) + 1
        times[k] = time.perf_counter() - t0
        cpu[k] = time.process_time() - c0
        probe.update(side.q)
        for j, task in enumerate(tasks):
            errors[k + 1, j] = task.violation(probe)
        ql = probe.q[robot.limited_q]
        if ql.size:
            excess[k + 1] = max(
                float(np.max(robot.lower - ql)), float(np.max(ql - robot.upper)), 0.0
            )
    return {
        "steps": n,
        "step_time_us": percentiles_us(times),
        "step_cpu_us": percentiles_us(cpu),
        "levels": level_errors(scenario, {k: errors[:, j] for j, k in enumerate(names)}),
        "failed_steps": sum(failed.values()),
        "failure_causes": failed,
        "position_limit_excess": float(excess.max()),
    }


def _best_of(
    scenario: Scenario, make: Callable[[], Side], steps: int | None, repeats: int
) -> dict[str, Any]:
    best: dict[str, Any] | None = None
    for _ in range(max(int(repeats), 1)):
        out = drive(scenario, make(), steps)
        if best is None or out["step_time_us"]["p50"] < best["step_time_us"]["p50"]:
            best = out
    assert best is not None  # at least one repeat
    return best


def run_peers(
    scenarios: Sequence[Scenario],
    peers: Sequence[str],
    *,
    qp: str = "proxqp",
    steps: int | None = None,
    repeats: int = 1,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """wbik, Pink and PlaCo side by side on each scenario (see the module).

    Parameters
    ----------
    scenarios : sequence of Scenario
        Loaded scenarios.
    peers : sequence of str
        ``"pink"`` and/or ``"placo"`` (empty: both).
    qp : str
        wbik's backend; Pink uses the same solver through qpsolvers where it can.
    steps : int, optional
        Control steps per run (default: each scenario's duration).
    repeats : int
        Runs per side; the one with the lowest p50 is kept.
    log : callable, optional
        Receives one line per comparison.

    Returns
    -------
    list of dict
        Per scenario: ``scenario``, ``qp``, ``wbik`` (figures or ``None`` when no peer
        ran) and ``peers``: per peer ``status`` (``"ok"``, ``"not expressible"``,
        ``"missing"`` or ``"error"``), ``reason``, ``mapping``, figures and ``ratio_p50`` /
        ``ratio_p99`` (peer / wbik, wall clock), ``ratio_cpu_p50`` (CPU time).
    """
    say = log or (lambda line: None)
    names = list(peers) or list(PEERS)
    missing = {n: peer_missing(n) for n in names}
    for n, reason in missing.items():
        if reason:
            say(f"bench peers: {n} skipped: {reason}")
    out = []
    for scenario in scenarios:
        entry: dict[str, Any] = {"scenario": scenario.name, "qp": qp, "wbik": None, "peers": {}}
        makers: dict[str, Callable[[], Any]] = {}
        for n in names:
            if missing[n]:
                entry["peers"][n] = {"status": "missing", "reason": missing[n]}
                continue
            make: Callable[[], Any]
            try:
                if n == "pink":
                    solver = pink_solver(qp)
                    make = functools.partial(PinkSide, scenario, solver)
                else:
                    make = functools.partial(PlacoSide, scenario)
                side = make()  # raises NotExpressible before any run
                entry["peers"][n] = {"status": "ok", "mapping": side.mapping}
                if n == "pink":
                    entry["peers"][n]["solver"] = side.solver
                makers[n] = make
            except NotExpressible as exc:
                entry["peers"][n] = {"status": "not expressible", "reason": str(exc)}
            except Exception as exc:
                entry["peers"][n] = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
        if makers:
            wbik = _best_of(scenario, functools.partial(WbikSide, scenario, qp), steps, repeats)
            entry["wbik"] = wbik
            for n, make in makers.items():
                try:
                    fig = _best_of(scenario, make, steps, repeats)
                except Exception as exc:
                    entry["peers"][n] = {
                        "status": "error",
                        "reason": f"{type(exc).__name__}: {exc}",
                    }
                    continue
                p, w = fig["step_time_us"], wbik["step_time_us"]
                entry["peers"][n].update(fig)
                entry["peers"][n]["ratio_p50"] = p["p50"] / w["p50"]
                entry["peers"][n]["ratio_p99"] = p["p99"] / w["p99"]
                pc, wc = fig["step_cpu_us"], wbik["step_cpu_us"]
                entry["peers"][n]["ratio_cpu_p50"] = pc["p50"] / wc["p50"]
        for n, res in entry["peers"].items():
            if res["status"] == "ok":
                say(
                    f"bench peers {scenario.name} {n}: p50 {res['step_time_us']['p50']:.0f} us "
                    f"({res['ratio_p50']:.2f}x wbik)"
                )
            else:
                say(f"bench peers {scenario.name} {n}: {res['status']}: {res['reason']}")
        out.append(entry)
    return out
