"""Loading a scenario file: :func:`load_stack` builds the robot, initial configuration, tasks,
stack, limits, solver settings and criteria that a user would write by hand."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik._checks import did_you_mean
from wbik._resources import tasks_dir
from wbik.configuration import Configuration, unit_norm_groups
from wbik.exceptions import InvalidInputError
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.robot import load_robot, robot_names
from wbik.scenario.motions import Circle, Fixed, Line, Motion, Target, Waypoints
from wbik.scenario.reader import KeyPath, Reader, ScenarioError, describe, format_key
from wbik.scenario.results import Criteria
from wbik.scenario.runner import MAX_STEPS, BoxObstacle, Scenario
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import (
    CoMPolygonTask,
    CoMTask,
    DampingTask,
    FrameTask,
    JointTask,
    LinearTask,
    ManipulabilityConstraint,
    ManipulabilityTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    RelativeFrameTask,
    Task,
)
from wbik.tasks.collision_task import MAX_ROWS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


#: A base quaternion or (cos, sin) pair typed in ``[initial]`` is renormalised when its norm is
#: within this of 1 (digits typed by hand); further off it is an error (it would scale the
#: robot).
INITIAL_UNIT_TOL = 1e-3


def scenario_names() -> list[str]:
    """Names of the shipped scenarios (``tasks/NAME.toml``)."""
    try:
        folder = tasks_dir()
    except FileNotFoundError:
        return []
    return sorted(p.stem for p in folder.glob("*.toml"))


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A scenario file: an existing path, or the name of a shipped scenario."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.suffix != ".toml" and len(p.parts) == 1:
        try:
            candidate = tasks_dir() / f"{p.name}.toml"
        except FileNotFoundError:
            candidate = None
        if candidate is not None and candidate.is_file():
            return candidate
    names = scenario_names()
    raise InvalidInputError(
        f"no scenario file {str(name_or_path)!r}; shipped scenarios: {', '.join(names)}"
        + did_you_mean(p.stem, names)
    )


_TOP_KEYS = (
    "name", "description", "robot", "duration", "dt", "qp", "hard", "levels", "tasks",
    "initial", "solver", "limits", "obstacles", "success",
)  # fmt: skip
_COMMON = ("type", "cost", "gain", "mask", "lower", "upper", "lm_damping")
_TASK_KEYS: dict[str, tuple[str, ...]] = {
    "frame": _COMMON + ("frame", "position_cost", "orientation_cost", "target"),
    "position": _COMMON + ("frame", "target"),
    "orientation": _COMMON + ("frame", "target"),
    "relative_frame": _COMMON + ("frame", "root", "position_cost", "orientation_cost", "target"),
    "com": _COMMON + ("target",),
    "com_polygon": ("type", "cost", "gain", "lm_damping", "contacts", "foot_size", "margin"),
    "posture": _COMMON + ("joints", "target"),
    "joint": _COMMON + ("joints",),
    "damping": ("type", "cost"),
    "linear": ("type", "cost", "mask", "lower", "upper", "A", "b"),
    "collision": (
        "type", "cost", "obstacles", "links", "self_collision", "security_distance",
        "influence_distance", "xi", "max_rows", "max_tilt",
    ),
    "manipulability": ("type", "cost", "gain", "frame", "rows", "alpha", "max_step", "joints"),
    "manipulability_constraint": ("type", "cost", "gain", "frame", "w_min", "rows", "joints"),
}  # fmt: skip
_MOTIONS = ("fixed", "line", "circle", "waypoints")
_MOTION_KEYS = {
    "fixed": ("motion", "position", "offset", "rpy"),
    "line": ("motion", "position", "offset", "rpy", "start_time", "end_time", "interpolation"),
    "circle": ("motion", "rpy", "radius", "period", "plane", "start_time"),
    "waypoints": ("motion", "points", "offsets", "times", "rpy", "interpolation"),
}
_SOLVER_KEYS = ("damping", "shortcut", "strict", "tolerance", "eps", "contact_refinement")
_SUCCESS_KEYS = (
    "final_error", "max_error", "max_drift", "min_travel", "min_clearance", "within_limits",
    "max_infeasible_steps", "max_degraded_steps",
)  # fmt: skip


def load_stack(source: str | Path) -> Scenario:
    """Load a scenario file into the Python objects a user would write by hand.

    Parameters
    ----------
    source : str or Path
        A path to a TOML file, or the name of a shipped scenario (``wbik run --list``).

    Returns
    -------
    Scenario
        ``scenario.stack`` (a :class:`~wbik.Stack`), ``scenario.tasks``, ``scenario.targets``,
        the robot and its initial configuration; ``scenario.run()`` steps it.

    Raises
    ------
    ScenarioError
        When the file is malformed: the message names the file, the line and the key, and says
        what was expected (unknown robot, frame or joint, missing key, wrong type, ...).
    """
    path = resolve_scenario(source)
    text = path.read_text(encoding="utf-8")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise ScenarioError(
            path, "", f"invalid TOML: {exc}", int(match.group(1)) if match else None
        ) from None
    return _Loader(path, text, doc).build()


class _Loader:
    def __init__(self, path: Path, text: str, doc: dict):
        self.path = path
        self.r = Reader(path, text)
        self.doc = doc

    def build(self) -> Scenario:
        r, doc = self.r, self.doc
        r.keys(doc, _TOP_KEYS, (), "a scenario file")
        name = r.string(r.get(doc, "name", ("name",), self.path.stem), ("name",))
        description = r.string(r.get(doc, "description", (), ""), ("description",))
        robot_name = r.string(r.get(doc, "robot", ()), ("robot",))
        if robot_name not in robot_names():
            raise r.error(
                ("robot",),
                f"unknown robot {robot_name!r}{did_you_mean(robot_name, robot_names())}; "
                f"expected one of: {', '.join(robot_names())}",
            )
        self.robot = robot = load_robot(robot_name)
        self.duration = r.number(r.get(doc, "duration", ()), ("duration",), positive=True, unit="s")
        dt = r.number(r.get(doc, "dt", (), 0.01), ("dt",), positive=True, unit="s")
        if dt > self.duration:
            raise r.error(("dt",), f"expected dt <= duration ({self.duration:g} s), got {dt:g}")
        steps = self.duration / dt
        if steps > MAX_STEPS:
            # Blame dt when the duration alone would be fine at the default 0.01 s.
            key = ("dt",) if "dt" in doc and self.duration / 0.01 <= MAX_STEPS else ("duration",)
            raise r.error(
                key,
                f"duration / dt = {self.duration:g} s / {dt:g} s = {steps:.3g} steps; a run has "
                f"at most {MAX_STEPS:,} steps (raise dt or shorten the duration)",
            )
        qp = r.string(r.get(doc, "qp", (), "proxqp"), ("qp",))
        q0 = self._initial(r.get(doc, "initial", (), {}))
        try:
            conf = Configuration(robot, q0)
        except InvalidInputError as exc:
            raise r.error(("initial",), str(exc)) from None
        self.obstacles = self._obstacles(r.get(doc, "obstacles", (), []))

        task_specs = r.table(r.get(doc, "tasks", ()), ("tasks",))
        if not task_specs:
            raise r.error(("tasks",), "expected at least one task")
        hard = r.names(r.get(doc, "hard", (), []), ("hard",), "task names")
        levels_raw = r.get(doc, "levels", ())
        if not isinstance(levels_raw, list) or not all(isinstance(lv, list) for lv in levels_raw):
            raise r.error(
                ("levels",),
                "expected an array of levels, each an array of task names, e.g. "
                f'[["hand"], ["posture"]], got {describe(levels_raw)}',
            )
        levels = [r.names(lv, ("levels", i), "task names") for i, lv in enumerate(levels_raw)]
        placed: dict[str, KeyPath] = {}
        for key, names in [(("hard",), hard)] + [
            (("levels", i), lv) for i, lv in enumerate(levels)
        ]:
            for j, tname in enumerate(names):
                if tname not in task_specs:
                    raise r.error(
                        key + (j,),
                        f"no task named {tname!r} in [tasks]{did_you_mean(tname, task_specs)}; "
                        f"tasks: {', '.join(task_specs)}",
                    )
                if tname in placed:
                    raise r.error(
                        key + (j,),
                        f"task {tname!r} is already placed at {format_key(placed[tname])}",
                    )
                placed[tname] = key + (j,)
        for tname in task_specs:
            if tname not in placed:
                raise r.error(
                    ("tasks", tname),
                    f"task {tname!r} is in no level: add it to 'hard' or to one of 'levels'",
                )

        tasks: dict[str, Task] = {}
        targets: list[Target] = []
        for tname, spec in task_specs.items():
            task, target = self._task(tname, r.table(spec, ("tasks", tname)), conf)
            tasks[tname] = task
            if target is not None:
                targets.append(target)
        limits = self._limits(r.get(doc, "limits", (), None))
        try:
            stack = Stack(
                hard=[tasks[t] for t in hard],
                levels=[[tasks[t] for t in lv] for lv in levels],
                limits=limits,
            )
        except InvalidInputError as exc:
            raise r.error(("levels",), str(exc)) from None
        solver_options = self._solver(r.get(doc, "solver", (), {}))
        try:
            Solver(stack, qp, **solver_options)
        except InvalidInputError as exc:
            raise r.error(("qp",), str(exc)) from None
        criteria = self._criteria(r.get(doc, "success", (), {}), tasks)
        scenario = Scenario(
            name=name,
            description=description,
            path=self.path,
            robot=robot,
            q0=q0,
            stack=stack,
            tasks=tasks,
            targets=targets,
            duration=self.duration,
            dt=dt,
            qp=qp,
            solver_options=solver_options,
            obstacles=self.obstacles,
            criteria=criteria,
        )
        try:
            scenario.set_targets(0.0)
        except InvalidInputError as exc:
            raise r.error(("tasks",), str(exc)) from None
        return scenario

    # ------------------------------------------------------------------ sections
    def _initial(self, spec: Any) -> np.ndarray:
        r, robot = self.r, self.robot
        spec = r.table(spec, ("initial",))
        r.keys(spec, ("joints",), ("initial",), "[initial]")
        q = robot.q_ref.copy()
        joints = r.table(r.get(spec, "joints", (), {}), ("initial", "joints"))
        for jname, value in joints.items():
            key = ("initial", "joints", jname)
            if not robot.model.existJointName(jname):
                raise r.error(
                    key,
                    f"unknown joint {jname!r} on robot {robot.name!r}"
                    + did_you_mean(jname, robot.joint_names),
                )
            j = robot.model.joints[robot.model.getJointId(jname)]
            if isinstance(value, list):
                vals = r.vector(value, key, j.nq)
                vals = self._unit_pieces(jname, j, vals, key)
            else:
                x = r.number(value, key, unit="rad or m")
                if j.nq == 1:
                    vals = np.array([x])
                elif j.nq == 2 and j.nv == 1:
                    vals = np.array([np.cos(x), np.sin(x)])
                else:
                    raise r.error(key, f"expected an array of {j.nq} numbers for joint {jname!r}")
            q[j.idx_q : j.idx_q + j.nq] = vals
            if j.nq == 1:
                lo = robot.model.lowerPositionLimit[j.idx_q]
                hi = robot.model.upperPositionLimit[j.idx_q]
                if j.idx_q in robot.limited_q and not lo <= vals[0] <= hi:
                    raise r.error(
                        key,
                        f"expected a value inside the joint limits [{lo:g}, {hi:g}], "
                        f"got {vals[0]:g}",
                    )
        return q

    def _unit_pieces(self, jname: str, joint, vals: np.ndarray, key: KeyPath) -> np.ndarray:
        """``vals`` (the joint's nq values) with its quaternion or (cos, sin) pair renormalised
        when its norm is within ``INITIAL_UNIT_TOL`` of 1; a located error otherwise."""
        vals = vals.copy()
        for name, kind, start, size in unit_norm_groups(self.robot.model):
            if name != jname:
                continue
            i = start - joint.idx_q
            norm = float(np.linalg.norm(vals[i : i + size]))
            if not abs(norm - 1.0) <= INITIAL_UNIT_TOL:
                raise self.r.error(
                    key,
                    f"expected the {kind} (entries {i} to {i + size - 1}) to have unit norm, "
                    f"got {vals[i : i + size].tolist()} (norm {norm:.6g})",
                )
            vals[i : i + size] /= norm
        return vals

    def _obstacles(self, spec: Any) -> list[BoxObstacle]:
        r = self.r
        if not isinstance(spec, list):
            raise r.error(
                ("obstacles",), f"expected an array of tables [[obstacles]], got {describe(spec)}"
            )
        out = []
        for i, ob in enumerate(spec):
            key = ("obstacles", i)
            ob = r.table(ob, key)
            r.keys(ob, ("name", "type", "size", "position", "rpy"), key, "an obstacle")
            name = r.string(r.get(ob, "name", key, f"obstacle{i}"), key + ("name",))
            r.string(r.get(ob, "type", key, "box"), key + ("type",), ["box"])
            size = r.vector(r.get(ob, "size", key), key + ("size",), 3, unit="m")
            if np.any(size <= 0):
                raise r.error(key + ("size",), "expected box lengths > 0 (m)")
            pos = r.vector(r.get(ob, "position", key), key + ("position",), 3, unit="m")
            rpy = r.vector(r.get(ob, "rpy", key, [0.0, 0.0, 0.0]), key + ("rpy",), 3, unit="rad")
            out.append(BoxObstacle(name, size, pin.SE3(pin.rpy.rpyToMatrix(*rpy), pos)))
        return out

    def _limits(self, spec: Any) -> list | None:
        if spec is None:
            return None
        r = self.r
        spec = r.table(spec, ("limits",))
        r.keys(spec, ("joints", "velocity", "acceleration"), ("limits",), "[limits]")
        limits: list = []
        joints = r.get(spec, "joints", (), True)
        if isinstance(joints, bool):
            if joints:
                limits.append(JointLimits())
        else:
            limits.append(
                JointLimits(
                    r.number(joints, ("limits", "joints"), minimum=0, unit="margin, rad or m")
                )
            )
        vel = r.get(spec, "velocity", (), True)
        if isinstance(vel, bool):
            if vel:
                limits.append(VelocityLimits())
        else:
            limits.append(
                VelocityLimits(r.number(vel, ("limits", "velocity"), positive=True, unit="scale"))
            )
        if "acceleration" in spec:
            a = r.scalar_or_vector(spec["acceleration"], ("limits", "acceleration"), finite=False)
            if np.any(np.asarray(a) <= 0):
                raise r.error(("limits", "acceleration"), "expected accelerations > 0 (rad/s^2)")
            if np.ndim(a) and np.size(a) != self.robot.nv:
                raise r.error(
                    ("limits", "acceleration"), f"expected a number or {self.robot.nv} numbers (nv)"
                )
            limits.append(AccelerationLimits(a))
        return limits

    def _solver(self, spec: Any) -> dict:
        r = self.r
        spec = r.table(spec, ("solver",))
        r.keys(spec, _SOLVER_KEYS, ("solver",), "[solver]")
        out: dict[str, Any] = {}
        if "damping" in spec:
            out["damping"] = r.number(spec["damping"], ("solver", "damping"), minimum=0.0)
        for k in ("tolerance", "eps"):
            if k in spec:
                out[k] = r.number(spec[k], ("solver", k), positive=True)
        for k in ("shortcut", "strict", "contact_refinement"):
            if k in spec:
                out[k] = r.boolean(spec[k], ("solver", k))
        return out

    def _criteria(self, spec: Any, tasks: dict[str, Task]) -> Criteria:
        r = self.r
        spec = r.table(spec, ("success",))
        r.keys(spec, _SUCCESS_KEYS, ("success",), "[success]")
        crit = Criteria()
        for k in ("final_error", "max_error"):
            table = r.table(r.get(spec, k, (), {}), ("success", k))
            for tname, tol in table.items():
                key = ("success", k, tname)
                if tname not in tasks:
                    raise r.error(key, f"no task named {tname!r}{did_you_mean(tname, tasks)}")
                getattr(crit, k)[tname] = r.number(tol, key, minimum=0.0)
        for k in ("max_drift", "min_travel"):
            table = r.table(r.get(spec, k, (), {}), ("success", k))
            for frame, tol in table.items():
                key = ("success", k, frame)
                self._frame(frame, key)
                getattr(crit, k)[frame] = r.number(tol, key, minimum=0.0, unit="m")
        if "min_clearance" in spec:
            crit.min_clearance = r.number(
                spec["min_clearance"], ("success", "min_clearance"), unit="m"
            )
        if "within_limits" in spec:
            crit.within_limits = r.boolean(spec["within_limits"], ("success", "within_limits"))
        for k in ("max_infeasible_steps", "max_degraded_steps"):
            if k in spec:
                setattr(crit, k, r.integer(spec[k], ("success", k)))
        return crit

    # ------------------------------------------------------------------ names on the robot
    def _frame(self, value: Any, key: KeyPath) -> str:
        name = self.r.string(value, key)
        if not self.robot.model.existFrame(name):
            frames = [f.name for f in self.robot.model.frames]
            raise self.r.error(
                key,
                f"unknown frame {name!r} on robot {self.robot.name!r}{did_you_mean(name, frames)}",
            )
        return name

    def _joint(self, value: Any, key: KeyPath) -> str:
        name = self.r.string(value, key)
        if not self.robot.model.existJointName(name):
            raise self.r.error(
                key,
                f"unknown joint {name!r} on robot {self.robot.name!r}"
                + did_you_mean(name, self.robot.joint_names),
            )
        return name

    # ------------------------------------------------------------------ tasks
    def _task(self, tname: str, spec: dict, conf: Configuration) -> tuple[Task, Target | None]:
        r = self.r
        key = ("tasks", tname)
        if "type" not in spec:
            raise r.error(
                key,
                f"missing key 'type' in tasks.{tname}; expected one of: {', '.join(_TASK_KEYS)}",
            )
        kind = r.string(spec["type"], key + ("type",), list(_TASK_KEYS))
        r.keys(spec, _TASK_KEYS[kind], key, f"a {kind!r} task")
        kw: dict[str, Any] = {"name": tname}
        if "cost" in spec:
            kw["cost"] = r.scalar_or_vector(spec["cost"], key + ("cost",))
        if "gain" in spec:
            kw["gain"] = r.number(spec["gain"], key + ("gain",), minimum=0.0, maximum=1.0)
        if "lm_damping" in spec:
            kw["lm_damping"] = r.number(spec["lm_damping"], key + ("lm_damping",), minimum=0.0)
        if "mask" in spec:
            m = spec["mask"]
            if not isinstance(m, list) or not all(isinstance(x, bool) for x in m):
                raise r.error(key + ("mask",), f"expected an array of booleans, got {describe(m)}")
            kw["mask"] = np.array(m, dtype=bool)
        for side, empty in (("lower", math.inf), ("upper", -math.inf)):
            if side in spec:
                kw[side] = r.scalar_or_vector(spec[side], key + (side,), finite=False)
                if np.any(np.asarray(kw[side]) == empty):
                    raise r.error(
                        key + (side,),
                        f"{side} = {empty:g} leaves nothing feasible (an open side is "
                        f"{-empty:g}, or leave {side} out)",
                    )
        try:
            task = self._make(kind, spec, key, kw)
            task.bind(self.robot)
        except ScenarioError:
            raise
        except InvalidInputError as exc:
            raise r.error(key, str(exc)) from None
        try:
            target = self._target(kind, task, spec, key, conf)
        except ScenarioError:
            raise
        except InvalidInputError as exc:  # a target the task refuses (e.g. not finite)
            raise r.error(key + ("target",), str(exc)) from None
        return task, target

    def _make(self, kind: str, spec: dict, key: KeyPath, kw: dict) -> Task:
        r = self.r
        if kind in ("frame", "relative_frame"):
            for k in ("position_cost", "orientation_cost"):
                if k in spec:
                    kw[k] = r.scalar_or_vector(spec[k], key + (k,))
        if kind == "frame":
            return FrameTask(self._frame(r.get(spec, "frame", key), key + ("frame",)), **kw)
        if kind == "position":
            return PositionTask(self._frame(r.get(spec, "frame", key), key + ("frame",)), **kw)
        if kind == "orientation":
            return OrientationTask(self._frame(r.get(spec, "frame", key), key + ("frame",)), **kw)
        if kind == "relative_frame":
            frame = self._frame(r.get(spec, "frame", key), key + ("frame",))
            root = self._frame(r.get(spec, "root", key), key + ("root",))
            return RelativeFrameTask(frame, root, **kw)
        if kind == "com":
            return CoMTask(**kw)
        if kind == "com_polygon":
            contacts = r.names(r.get(spec, "contacts", key), key + ("contacts",), "frame names")
            for i, f in enumerate(contacts):
                self._frame(f, key + ("contacts", i))
            if "foot_size" in spec:
                fs = r.vector(spec["foot_size"], key + ("foot_size",), 2, unit="m")
                if np.any(fs <= 0):
                    raise r.error(key + ("foot_size",), "expected [length, width] > 0 (m)")
                kw["foot_size"] = tuple(fs)
            if "margin" in spec:
                kw["margin"] = r.number(spec["margin"], key + ("margin",), unit="m")
            return CoMPolygonTask(contacts, **kw)
        if kind == "posture":
            if "joints" in spec:
                names = r.names(spec["joints"], key + ("joints",), "joint names")
                for i, j in enumerate(names):
                    self._joint(j, key + ("joints", i))
                kw["joints"] = names
            return PostureTask(**kw)
        if kind == "joint":
            table = r.table(r.get(spec, "joints", key), key + ("joints",))
            values = {}
            for j, v in table.items():
                self._joint(j, key + ("joints", j))
                values[j] = r.number(v, key + ("joints", j), unit="rad or m")
            if not values:
                raise r.error(key + ("joints",), "expected at least one joint = value")
            return JointTask(values, **kw)
        if kind == "damping":
            return DampingTask(**kw)
        if kind == "linear":
            A = r.get(spec, "A", key)
            if not isinstance(A, list) or not A:
                raise r.error(
                    key + ("A",), f"expected an array of rows (nv numbers each), got {describe(A)}"
                )
            rows = [r.vector(row, key + ("A", i), self.robot.nv) for i, row in enumerate(A)]
            b = r.vector(spec["b"], key + ("b",), len(rows)) if "b" in spec else None
            return LinearTask(np.array(rows), b, **kw)
        if kind == "collision":
            return self._collision(spec, key, kw)
        if kind in ("manipulability", "manipulability_constraint"):
            return self._manipulability(kind, spec, key, kw)
        raise AssertionError(kind)  # pragma: no cover

    def _manipulability(self, kind: str, spec: dict, key: KeyPath, kw: dict) -> Task:
        r = self.r
        frame = self._frame(r.get(spec, "frame", key), key + ("frame",))
        if "rows" in spec:
            kw["rows"] = r.string(spec["rows"], key + ("rows",), ["all", "translation", "rotation"])
        if "joints" in spec:
            names = r.names(spec["joints"], key + ("joints",), "joint names")
            for i, j in enumerate(names):
                self._joint(j, key + ("joints", i))
            kw["joints"] = names
        if kind == "manipulability_constraint":
            units = 'm^3, or 1 for rows = "rotation"'
            w_min = r.number(r.get(spec, "w_min", key), key + ("w_min",), minimum=0.0, unit=units)
            return ManipulabilityConstraint(frame, w_min, **kw)
        if "alpha" in spec:
            kw["alpha"] = r.number(spec["alpha"], key + ("alpha",), minimum=0.0, unit="rad^2")
        if "max_step" in spec:
            kw["max_step"] = r.number(
                spec["max_step"], key + ("max_step",), positive=True, unit="rad"
            )
        return ManipulabilityTask(frame, **kw)

    def _collision(self, spec: dict, key: KeyPath, kw: dict) -> Task:
        r = self.r
        try:
            from wbik.tasks.collision_task import CollisionAvoidanceTask
        except ImportError:  # pragma: no cover - depends on the optional module
            raise r.error(key + ("type",), "collision tasks need wbik.collision") from None
        names = [ob.name for ob in self.obstacles]
        wanted = r.names(
            r.get(spec, "obstacles", key, names), key + ("obstacles",), "obstacle names"
        )
        obstacles = []
        for i, n in enumerate(wanted):
            if n not in names:
                raise r.error(
                    key + ("obstacles", i),
                    f"no obstacle named {n!r}{did_you_mean(n, names)}; "
                    f"obstacles: {', '.join(names) or 'none ([[obstacles]] tables)'}",
                )
            obstacles.append(next(o for o in self.obstacles if o.name == n).to_collision())
        if "links" in spec:
            links = spec["links"]
            kw["links"] = (
                links if links == "all" else r.names(links, key + ("links",), "link names")
            )
        if "self_collision" in spec:
            kw["self_collision"] = r.boolean(spec["self_collision"], key + ("self_collision",))
        for k, unit in (("security_distance", "m"), ("influence_distance", "m"), ("xi", "m/s")):
            if k in spec:
                kw[k] = r.number(spec[k], key + (k,), minimum=0.0, unit=unit)
        for k in ("max_rows", "max_tilt"):
            if k in spec:
                kw[k] = r.integer(spec[k], key + (k,), minimum=0, maximum=MAX_ROWS)
        if "cost" in kw and np.ndim(kw["cost"]):
            raise r.error(key + ("cost",), "expected a number (slack cost, 1/m)")
        return CollisionAvoidanceTask(obstacles=obstacles, **kw)

    # ------------------------------------------------------------------ targets
    def _target(
        self, kind: str, task: Task, spec: dict, key: KeyPath, conf: Configuration
    ) -> Target | None:
        r = self.r
        tkey = key + ("target",)
        raw = spec.get("target")
        if kind == "posture":
            return self._posture_target(task, raw, tkey)
        if kind in (
            "joint", "damping", "linear", "com_polygon", "collision", "manipulability",
            "manipulability_constraint",
        ):  # fmt: skip
            return None
        if kind in ("position", "com") and task.is_inequality and raw is None:
            task.set_target(np.zeros(3))  # bounds are then world coordinates
            return None
        task.set_target_from_configuration(conf)
        if raw is None:
            return None
        t = r.table(raw, tkey)
        motion = r.string(t.get("motion", "fixed"), tkey + ("motion",), _MOTIONS)
        r.keys(t, _MOTION_KEYS[motion], tkey, f"a {motion!r} target")
        if kind == "orientation":
            if motion != "fixed" or set(t) - {"motion", "rpy"}:
                raise r.error(
                    tkey, "an orientation target takes only rpy = [roll, pitch, yaw] (rad)"
                )
            if "rpy" in t:
                task.set_target(
                    pin.rpy.rpyToMatrix(*r.vector(t["rpy"], tkey + ("rpy",), 3, unit="rad"))
                )
            return None
        if "rpy" in t and kind not in ("frame", "relative_frame"):
            raise r.error(tkey + ("rpy",), f"a {kind!r} task has no orientation target")
        current = task.target
        if kind in ("frame", "relative_frame"):
            p0, rotation = current.translation.copy(), current.rotation.copy()
            if "rpy" in t:
                rotation = pin.rpy.rpyToMatrix(*r.vector(t["rpy"], tkey + ("rpy",), 3, unit="rad"))
            tkind = "pose"
        else:
            p0, rotation, tkind = np.array(current, dtype=float), None, "point"
        motion_obj = self._motion(motion, t, tkey, p0)
        target = Target(task, tkind, motion_obj, rotation, world=kind != "relative_frame")
        target.apply(0.0)
        return target

    def _end_point(self, t: dict, key: KeyPath, p0: np.ndarray) -> np.ndarray:
        r = self.r
        if "position" in t and "offset" in t:
            raise r.error(key + ("offset",), "give either position (absolute) or offset, not both")
        if "position" in t:
            return r.vector(t["position"], key + ("position",), 3, unit="m")
        if "offset" in t:
            return p0 + r.vector(t["offset"], key + ("offset",), 3, unit="m")
        return p0.copy()

    def _motion(self, motion: str, t: dict, key: KeyPath, p0: np.ndarray) -> Motion:
        r = self.r
        if motion == "fixed":
            return Fixed(self._end_point(t, key, p0))
        start = r.number(t.get("start_time", 0.0), key + ("start_time",), minimum=0.0, unit="s")
        if motion == "line":
            if "position" not in t and "offset" not in t:
                raise r.error(
                    key, "a line target needs position = [x, y, z] or offset = [dx, dy, dz] (m)"
                )
            end = r.number(t.get("end_time", self.duration), key + ("end_time",), unit="s")
            if not end > start:
                raise r.error(key + ("end_time",), f"expected end_time > start_time ({start:g} s)")
            interp = r.string(
                t.get("interpolation", "smooth"), key + ("interpolation",), ["linear", "smooth"]
            )
            return Line(p0, self._end_point(t, key, p0), start, end, interp)
        if motion == "circle":
            radius = r.number(r.get(t, "radius", key), key + ("radius",), positive=True, unit="m")
            period = r.number(r.get(t, "period", key), key + ("period",), positive=True, unit="s")
            plane = r.string(
                t.get("plane", "yz"), key + ("plane",), ["xy", "yx", "xz", "zx", "yz", "zy"]
            )
            return Circle(p0, radius, period, plane, start)
        # waypoints
        if ("points" in t) == ("offsets" in t):
            raise r.error(
                key, "a waypoints target needs points = [[x, y, z], ...] or offsets = [...] (m)"
            )
        pts_key = "points" if "points" in t else "offsets"
        pts = r.points(t[pts_key], key + (pts_key,))
        if pts_key == "offsets":
            pts = pts + p0
        times = r.vector(r.get(t, "times", key), key + ("times",), len(pts), unit="s")
        if np.any(np.diff(times) <= 0) or times[0] < 0:
            raise r.error(key + ("times",), "expected increasing times >= 0 (s)")
        if times[0] > 0:  # start from where the task is
            times, pts = np.concatenate([[0.0], times]), np.vstack([p0, pts])
        if len(times) < 2:
            raise r.error(key + ("times",), "expected at least two waypoints")
        interp = r.string(
            t.get("interpolation", "smooth"),
            key + ("interpolation",),
            ["linear", "smooth", "cubic"],
        )
        return Waypoints(times, pts, interp)

    def _posture_target(self, task: Task, raw: Any, key: KeyPath) -> None:
        r, robot = self.r, self.robot
        if raw is None or raw == "reference":
            task.set_target(robot.q_ref)
            return None
        if raw == "initial":
            task.set_target(self._q0_cache())
            return None
        if isinstance(raw, str):
            raise r.error(
                key, f"expected 'reference', 'initial' or {{ joints = {{ ... }} }}, got {raw!r}"
            )
        t = r.table(raw, key)
        r.keys(t, ("joints",), key, "a posture target")
        q = robot.q_ref.copy()
        for jname, v in r.table(r.get(t, "joints", key), key + ("joints",)).items():
            self._joint(jname, key + ("joints", jname))
            j = robot.model.joints[robot.joint_id(jname)]
            x = r.number(v, key + ("joints", jname), unit="rad or m")
            if j.nq == 1:
                q[j.idx_q] = x
            elif j.nq == 2 and j.nv == 1:
                q[j.idx_q : j.idx_q + 2] = np.cos(x), np.sin(x)
            else:
                raise r.error(key + ("joints", jname), f"joint {jname!r} is not a 1-DoF joint")
        task.set_target(q)
        return None

    def _q0_cache(self) -> np.ndarray:
        return self._initial(self.doc.get("initial", {}))
