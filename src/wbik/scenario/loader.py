"""Loading a scenario file: :func:`load_stack` builds the robot, initial configuration, tasks,
stack, limits, solver settings and criteria that a user would write by hand."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik._checks import did_you_mean
from wbik._resources import tasks_dir
from wbik.cascade.smoothing import Smoothing
from wbik.configuration import Configuration, unit_norm_groups
from wbik.exceptions import InvalidInputError
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.robot import is_robot_file, load_robot, robot_names
from wbik.scenario.motions import Target
from wbik.scenario.reader import KeyPath, Reader, ScenarioError, describe, format_key
from wbik.scenario.results import Criteria
from wbik.scenario.runner import MAX_STEPS, BoxObstacle, Scenario
from wbik.scenario.targets import TargetReader
from wbik.scenario.task_tables import make_task
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import Task

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


#: A base quaternion or (cos, sin) pair typed in ``[initial]`` is renormalised when its norm is
#: within this of 1 (digits typed by hand); further off it is an error (it would scale the
#: robot).
INITIAL_UNIT_TOL = 1e-3
#: A norm this close to 1 is unit to rounding: the values are kept as they are.
UNIT_ROUNDING = 4e-16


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
#: The keys of a scenario file's ``[solver]`` table (:class:`~wbik.Solver` keywords).
SOLVER_KEYS = (
    "damping", "shortcut", "strict", "tolerance", "eps", "contact_refinement", "polish",
    "fallback", "jit", "smoothing",
)  # fmt: skip
_SMOOTHING_KEYS = tuple(f.name for f in dataclasses.fields(Smoothing))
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
    def __init__(self, path: Path, text: str, doc: dict[str, Any]) -> None:
        self.path = path
        self.r = Reader(path, text)
        self.doc = doc

    def build(self) -> Scenario:
        r, doc = self.r, self.doc
        r.keys(doc, _TOP_KEYS, (), "a scenario file")
        name = r.string(r.get(doc, "name", ("name",), self.path.stem), ("name",))
        description = r.string(r.get(doc, "description", (), ""), ("description",))
        robot_name = r.string(r.get(doc, "robot", ()), ("robot",))
        if is_robot_file(robot_name):  # your own robot: a path relative to this file
            robot_file = (Path(self.path).parent / robot_name).resolve()
            if not robot_file.is_file():
                raise r.error(("robot",), f"no such robot file: {robot_file}")
            try:
                self.robot = robot = load_robot(robot_file)
            except InvalidInputError as exc:
                raise r.error(("robot",), str(exc)) from None
        elif robot_name not in robot_names():
            raise r.error(
                ("robot",),
                f"unknown robot {robot_name!r}{did_you_mean(robot_name, robot_names())}; "
                f"expected one of: {', '.join(robot_names())}, or a robot file (.urdf, .xml, "
                ".toml) relative to this file",
            )
        else:
            self.robot = robot = load_robot(robot_name)
        self.duration = r.number(r.get(doc, "duration", ()), ("duration",), positive=True, unit="s")
        dt = r.number(r.get(doc, "dt", (), 0.01), ("dt",), positive=True, unit="s")
        if dt > self.duration:
            raise r.error(("dt",), f"expected dt <= duration ({self.duration:g} s), got {dt:g}")
        steps = self.duration / dt
        if steps > MAX_STEPS:
            # Blame dt when the duration alone would be fine at the default 0.01 s.
            key: KeyPath = (
                ("dt",) if "dt" in doc and self.duration / 0.01 <= MAX_STEPS else ("duration",)
            )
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
        sections: list[tuple[KeyPath, list[str]]] = [(("hard",), hard)]
        sections += [(("levels", i), lv) for i, lv in enumerate(levels)]
        for key, names in sections:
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
        target_reader = TargetReader(r, robot, q0, self.duration)
        for tname, spec in task_specs.items():
            table = r.table(spec, ("tasks", tname))
            task, target = make_task(r, robot, self.obstacles, target_reader, tname, table, conf)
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

    def _unit_pieces(
        self, jname: str, joint: pin.JointModel, vals: np.ndarray, key: KeyPath
    ) -> np.ndarray:
        """``vals`` (the joint's nq values) with its quaternion or (cos, sin) pair renormalised
        when its norm is within ``INITIAL_UNIT_TOL`` of 1; a located error otherwise."""
        vals = vals.copy()
        for name, kind, start, size in unit_norm_groups(self.robot.model):
            if name != jname:
                continue
            i = start - joint.idx_q
            norm = float(np.linalg.norm(vals[i : i + size]))
            if abs(norm - 1.0) <= UNIT_ROUNDING:
                continue  # unit to rounding (a saved file): the values are kept to the bit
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
            r.keys(ob, ("name", "type", "size", "position", "rpy", "rotation"), key, "an obstacle")
            name = r.string(r.get(ob, "name", key, f"obstacle{i}"), key + ("name",))
            r.string(r.get(ob, "type", key, "box"), key + ("type",), ["box"])
            size = r.vector(r.get(ob, "size", key), key + ("size",), 3, unit="m")
            if np.any(size <= 0):
                raise r.error(key + ("size",), "expected box lengths > 0 (m)")
            pos = r.vector(r.get(ob, "position", key), key + ("position",), 3, unit="m")
            R = r.rotation(ob, key)
            out.append(BoxObstacle(name, size, pin.SE3(np.eye(3) if R is None else R, pos)))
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
        r.keys(spec, SOLVER_KEYS, ("solver",), "[solver]")
        out: dict[str, Any] = {}
        if "damping" in spec:
            out["damping"] = r.number(spec["damping"], ("solver", "damping"), minimum=0.0)
        for k in ("tolerance", "eps"):
            if k in spec:
                out[k] = r.number(spec[k], ("solver", k), positive=True)
        for k in ("shortcut", "strict", "contact_refinement", "polish", "jit"):
            if k in spec:
                out[k] = r.boolean(spec[k], ("solver", k))
        if "fallback" in spec:
            # A backend name, or "none" (TOML has no null) to report uncertified levels.
            name = r.string(spec["fallback"], ("solver", "fallback"))
            if name != "none":
                from wbik.qp import make_backend

                try:
                    make_backend(name, 1e-9)
                except InvalidInputError as exc:
                    raise r.error(("solver", "fallback"), str(exc)) from None
            out["fallback"] = None if name == "none" else name
        if "smoothing" in spec:
            out["smoothing"] = self._smoothing(spec["smoothing"])
        return out

    def _smoothing(self, value: Any) -> bool | Smoothing:
        """``[solver] smoothing``: true (the default rules), false (off) or a table of
        :class:`~wbik.Smoothing`'s fields."""
        r, key = self.r, ("solver", "smoothing")
        if isinstance(value, bool):
            return value
        table = r.table(value, key)
        r.keys(table, _SMOOTHING_KEYS, key, "a smoothing table (or true / false)")
        kw: dict[str, Any] = {}
        for k in ("threshold", "null_space"):
            if k in table:
                kw[k] = r.number(table[k], key + (k,), minimum=0.0)
        if "trust_region" in table:
            kw["trust_region"] = r.string(
                table["trust_region"],
                key + ("trust_region",),
                ["after_reversal", "always", "never"],
            )
        if "release" in table:
            kw["release"] = r.integer(table["release"], key + ("release",), minimum=1)
        return Smoothing(**kw)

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
                r.frame(frame, key, self.robot)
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
