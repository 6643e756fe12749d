"""Writing a stack back to a scenario file: :func:`save_stack`, the inverse of
:func:`~wbik.load_stack`.

Every number is written as Python's shortest repr, so it reads back to the last bit; a
rotation is written as roll-pitch-yaw when those give it back exactly, else as its matrix.
What a file cannot say (a task class with no scenario type, a sphere obstacle, a limit of
your own, a robot built from a bare model) is refused before anything is written, named.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
import tomlkit

from wbik._checks import check_dt, keyword_defaults
from wbik.atomic_files import atomic_write
from wbik.cascade.smoothing import Smoothing
from wbik.collision.obstacles import Obstacle
from wbik.configuration import Configuration
from wbik.exceptions import InvalidInputError
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.robot import Robot
from wbik.scenario.loader import SOLVER_KEYS
from wbik.scenario.motions import Circle, Fixed, Line, Target, Waypoints
from wbik.scenario.results import Criteria
from wbik.scenario.runner import Scenario
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import Task
from wbik.tasks.base import task_kinds
from wbik.tasks.keys import plain

#: ``[solver]`` keys read from the :class:`~wbik.Solver` attribute of the same name (smoothing,
#: a table of its own, apart).
_PLAIN_SOLVER_KEYS = tuple(k for k in SOLVER_KEYS if k != "smoothing")


def save_stack(
    source: Scenario | Stack | Solver,
    path: str | Path,
    *,
    robot: Robot | None = None,
    q0: Configuration | np.ndarray | None = None,
    duration: float | None = None,
    dt: float | None = None,
    qp: str | None = None,
    name: str | None = None,
    description: str | None = None,
) -> Path:
    """Write ``source`` as a scenario file that :func:`~wbik.load_stack` reads back into the
    same stack: the same rows, limits, solver settings and targets, so the same steps to the
    last bit.

    Parameters
    ----------
    source : Scenario, Stack or Solver
        A loaded :class:`~wbik.Scenario` (its targets' motions, obstacles, solver settings
        and ``[success]`` criteria are written too), a :class:`~wbik.Stack` (each task's
        current target is written as a fixed one), or a :class:`~wbik.Solver` (its stack, its
        backend and every setting that differs from the defaults).
    path : str or Path
        The TOML file to write (its folder is made if needed; written whole or not at all).
    robot : Robot, optional
        For a stack or solver: the robot (default: the one its tasks are bound to). It must
        come from :func:`~wbik.load_robot` (a registry name, written as such, or a robot
        file, written relative to ``path``).
    q0 : Configuration or array (nq,), optional
        For a stack or solver: the initial configuration (default: the robot's reference).
    duration, dt : float, optional
        Seconds (default: the scenario's; for a stack or solver 1.0 and 0.01).
    qp : str, optional
        The backend (default: the scenario's or solver's; ``"proxqp"`` for a stack).
    name, description : str, optional
        Default: the scenario's, or ``path``'s stem and nothing.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InvalidInputError
        Before writing anything: what a scenario file cannot say, named (a task whose class
        has no scenario-file ``type``, a robot not loaded by :func:`~wbik.load_robot`, an
        obstacle that is not a fixed box, a limit of your own, a solver with a
        ``backend_factory``).

    Notes
    -----
    A scenario's line, circle and waypoint targets start where their task is at the initial
    configuration, as the file format says; a stack's targets are written where they are now.
    A posture target is written as ``"reference"``, ``"initial"`` or the joints that differ
    from the reference (the base of a floating robot is no posture row and is not written).

    Examples
    --------
    >>> wbik.save_stack(wbik.load_stack("ur5_reach"), "my_reach.toml")
    >>> wbik.save_stack(solver, "talos_stack.toml", q0=configuration)
    """
    out = Path(path)
    doc = _Document(source, out, robot, q0, duration, dt, qp, name, description).build()
    text = "# Written by wbik.save_stack; wbik.load_stack reads it back.\n" + tomlkit.dumps(doc)
    return atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))


class _Document:
    """The parts of one scenario file, gathered and checked before anything is written."""

    def __init__(
        self,
        source: Scenario | Stack | Solver,
        out: Path,
        robot: Robot | None,
        q0: Configuration | np.ndarray | None,
        duration: float | None,
        dt: float | None,
        qp: str | None,
        name: str | None,
        description: str | None,
    ) -> None:
        self.out = out
        self.scenario = source if isinstance(source, Scenario) else None
        self.solver_options: dict[str, Any] = {}
        if isinstance(source, Scenario):
            if robot is not None or q0 is not None:
                raise InvalidInputError(
                    "save_stack: a scenario has its own robot and initial configuration "
                    "(robot= and q0= are for a stack or solver)"
                )
            self.stack = source.stack
            self.robot = source.robot
            self.q0 = np.array(source.q0, dtype=float)
            self.tasks = dict(source.tasks)
            self.solver_options = dict(source.solver_options)
            self.qp = qp or source.qp
            self.duration = source.duration if duration is None else duration
            self.dt = source.dt if dt is None else dt
            self.name = name or source.name
            self.description = source.description if description is None else description
            self._check_times()
            return
        if isinstance(source, Solver):
            self.solver_options = _solver_options(source)
            stack, qp = source.stack, qp or source.qp
        elif isinstance(source, Stack):
            stack = source
        else:
            raise InvalidInputError(
                f"save_stack: expected a Scenario, a Stack or a Solver, got {type(source).__name__}"
            )
        self.stack = stack
        self.robot = robot if robot is not None else _bound_robot(stack)
        for task in stack.tasks:
            if task.robot is not None and task.robot is not self.robot:
                raise InvalidInputError(
                    f"save_stack: task {task.name!r} is bound to robot {task.robot.name!r}, "
                    f"not to robot= {self.robot.name!r}"
                )
        if isinstance(q0, Configuration):
            q0 = q0.q
        self.q0 = np.array(self.robot.q_ref if q0 is None else q0, dtype=float)
        try:  # the configuration's own checks: shape, finite, unit quaternions
            Configuration(self.robot, self.q0)
        except InvalidInputError as exc:
            raise InvalidInputError(f"save_stack: q0: {exc}") from None
        # A file's [initial] joints lie inside their limits (the loader refuses others).
        lo, hi = self.robot.lower, self.robot.upper
        q = self.q0[self.robot.limited_q]
        outside = np.flatnonzero((q < lo) | (q > hi))
        if outside.size:
            i = int(outside[0])
            raise InvalidInputError(
                f"save_stack: q0: coordinate {int(self.robot.limited_q[i])} is {q[i]:g}, outside "
                f"its limits [{lo[i]:g}, {hi[i]:g}] (a scenario file starts inside them)"
            )
        self.tasks = {t.name: t for t in stack.tasks}
        self.qp = qp or "proxqp"
        self.duration = 1.0 if duration is None else duration
        self.dt = 0.01 if dt is None else dt
        self._check_times()
        self.name = name or out.stem
        self.description = description or ""

    def _check_times(self) -> None:
        self.duration = check_dt(self.duration, "save_stack: duration")
        self.dt = check_dt(self.dt, "save_stack: dt")
        if self.dt > self.duration:
            raise InvalidInputError(
                f"save_stack: dt ({self.dt:g} s) must be at most the duration ({self.duration:g} s)"
            )

    # ------------------------------------------------------------------ the file
    def build(self) -> dict[str, Any]:
        names = {id(t): n for n, t in self.tasks.items()}
        doc: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "robot": self._robot(),
            "duration": float(self.duration),
            "dt": float(self.dt),
            "qp": self.qp,
            "hard": [names[id(t)] for t in self.stack.hard],
            "levels": [[names[id(t)] for t in level] for level in self.stack.levels[1:]],
        }
        initial = self._initial()
        if initial:
            doc["initial"] = {"joints": initial}
        solver = self._solver()
        if solver:
            doc["solver"] = solver
        limits = self._limits()
        if limits is not None:
            doc["limits"] = limits
        obstacles = self._obstacles()
        if obstacles:
            doc["obstacles"] = obstacles
        doc["tasks"] = {n: self._task(n, t) for n, t in self.tasks.items()}
        if self.scenario is not None:
            success = _criteria(self.scenario.criteria)
            if success:
                doc["success"] = success
        return doc

    def _robot(self) -> str:
        source = self.robot.source
        if source is None:
            raise InvalidInputError(
                f"save_stack: robot {self.robot.name!r} was not loaded by wbik.load_robot, so a "
                "file cannot name it: write it to a URDF or a robot TOML file and load that"
            )
        if not os.path.isabs(source):
            return source  # a registry name
        try:
            return Path(os.path.relpath(source, self.out.resolve().parent)).as_posix()
        except ValueError:  # another drive
            return Path(source).as_posix()

    def _initial(self) -> dict[str, Any]:
        """The joints whose initial values differ from the reference, exactly."""
        return _joint_values(self.robot, self.q0, include_base=True)

    def _solver(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in self.solver_options.items():
            if key == "fallback":
                out[key] = "none" if value is None else value
            elif key == "smoothing":
                smoothing = _smoothing(value)
                if smoothing is not None:
                    out[key] = smoothing
            elif key in _PLAIN_SOLVER_KEYS:
                out[key] = plain(value)
            else:
                raise InvalidInputError(
                    f"save_stack: a scenario file has no solver setting {key!r}"
                )
        return out

    def _limits(self) -> dict[str, Any] | None:
        """``[limits]``, or None for the default box (joint and velocity limits)."""
        seen: dict[type, Any] = {}
        for i, limit in enumerate(self.stack.limits):
            kind = type(limit)
            if kind not in (JointLimits, VelocityLimits, AccelerationLimits):
                raise InvalidInputError(
                    f"save_stack: limits[{i}] is a {kind.__name__}, which a scenario file cannot "
                    "say (its [limits] has joint, velocity and acceleration limits)"
                )
            if kind in seen:
                raise InvalidInputError(f"save_stack: limits has two {kind.__name__}")
            seen[kind] = limit
        joints, velocity = seen.get(JointLimits), seen.get(VelocityLimits)
        accel = seen.get(AccelerationLimits)
        out: dict[str, Any] = {
            "joints": False if joints is None else (joints.margin or True),
            "velocity": False
            if velocity is None
            else (True if velocity.scale == 1.0 else velocity.scale),
        }
        if accel is not None:
            a = np.asarray(accel.a_max, dtype=float)
            out["acceleration"] = float(a) if a.ndim == 0 else plain(a)
        if out == {"joints": True, "velocity": True}:
            return None
        return out

    def _obstacles(self) -> list[dict[str, Any]]:
        """Every box: the scenario's, then those of the collision tasks (as they are now)."""
        boxes: dict[str, tuple[np.ndarray, pin.SE3]] = {}
        if self.scenario is not None:
            for ob in self.scenario.obstacles:
                boxes[ob.name] = (np.asarray(ob.size, dtype=float), ob.placement)
        task_boxes: dict[str, tuple[np.ndarray, pin.SE3]] = {}
        for task in self.tasks.values():
            for obstacle in getattr(task, "obstacles", None) or ():
                if not isinstance(obstacle, Obstacle):
                    continue
                box = _box_of(obstacle, task.name)
                other = task_boxes.get(obstacle.name)
                if other is not None and not _same_box(box, other):
                    raise InvalidInputError(
                        f"save_stack: two different obstacles are named {obstacle.name!r}; a "
                        "scenario file names each obstacle once"
                    )
                task_boxes[obstacle.name] = box
        boxes.update(task_boxes)
        out = []
        for name, (size, placement) in boxes.items():
            table: dict[str, Any] = {
                "name": name,
                "type": "box",
                "size": plain(size),
                "position": plain(placement.translation),
            }
            table.update(_rotation_keys(placement.rotation, identity_absent=True))
            out.append(table)
        return out

    # ------------------------------------------------------------------ tasks
    def _task(self, name: str, task: Task) -> dict[str, Any]:
        cls = type(task)
        kind = cls.__dict__.get("toml_kind")
        if kind is None or task_kinds().get(kind) is not cls:
            raise InvalidInputError(
                f"save_stack: task {name!r} is a {cls.__qualname__}, which has no scenario-file "
                "type (a task class declares one with toml_kind and toml_keys: "
                "docs/scenarios.md, 'Adding a task type')"
            )
        table: dict[str, Any] = {"type": kind}
        table.update(task.to_toml())
        spec = cls.toml_keys.get("target")
        if spec is not None and spec.target is not None:
            target = self._target(task, spec.target)
            if target is not None:
                table["target"] = target
        return table

    def _target(self, task: Task, kind: str) -> Any:
        if kind == "posture":
            return self._posture(task)
        moving = None
        if self.scenario is not None:
            moving = next((t for t in self.scenario.targets if t.task is task), None)
        if moving is not None:
            return _motion_table(moving)
        current = getattr(task, "target", None)
        if current is None:
            return None  # the loader takes the value at the initial configuration
        if kind == "orientation":
            return {"motion": "fixed", **_rotation_keys(np.asarray(current))}
        if kind == "pose":
            return {
                "motion": "fixed",
                "position": plain(current.translation),
                **_rotation_keys(current.rotation),
            }
        return {"motion": "fixed", "position": plain(np.asarray(current, dtype=float))}

    def _posture(self, task: Task) -> Any:
        target = getattr(task, "target", None)
        if target is None or _same_bits(target, self.robot.q_ref):
            return "reference"
        if _same_bits(target, self.q0):
            return "initial"
        return {"joints": _joint_values(self.robot, np.asarray(target), include_base=False)}


# ---------------------------------------------------------------------- pieces


def _bound_robot(stack: Stack) -> Robot:
    robots = {id(t.robot): t.robot for t in stack.tasks if t.robot is not None}
    if len(robots) != 1:
        raise InvalidInputError(
            "save_stack: pass robot= (the stack's tasks are bound to "
            f"{'no robot' if not robots else 'several robots'})"
        )
    return next(iter(robots.values()))


def _joint_values(robot: Robot, q: np.ndarray, *, include_base: bool) -> dict[str, Any]:
    """``{joint: value}`` for the joints where ``q`` differs from the reference: a number for
    a one-coordinate joint, the joint's coordinates otherwise (kept to the bit)."""
    model, ref = robot.model, robot.q_ref
    out: dict[str, Any] = {}
    first = 2 if robot.base != "fixed" and not include_base else 1
    for jid in range(first, model.njoints):
        j = model.joints[jid]
        piece = q[j.idx_q : j.idx_q + j.nq]
        if _same_bits(piece, ref[j.idx_q : j.idx_q + j.nq]):
            continue
        out[model.names[jid]] = float(piece[0]) if j.nq == 1 else plain(piece)
    return out


def _same_bits(a: Any, b: Any) -> bool:
    """Equal to the bit (``-0.0`` is not ``0.0``: it can change a step's last digits)."""
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _rotation_keys(R: np.ndarray, *, identity_absent: bool = False) -> dict[str, Any]:
    """``rpy`` when roll-pitch-yaw give ``R`` back to the bit, else ``rotation`` (rows)."""
    R = np.asarray(R, dtype=float)
    if identity_absent and _same_bits(R, np.eye(3)):
        return {}
    rpy = pin.rpy.matrixToRpy(R)
    if _same_bits(pin.rpy.rpyToMatrix(*rpy), R):
        return {"rpy": plain(rpy)}
    return {"rotation": plain(R)}


def _motion_table(target: Target) -> dict[str, Any]:
    """A scenario target's ``target`` table (points absolute, in the target's axes)."""
    motion = target.motion
    table: dict[str, Any]
    if isinstance(motion, Fixed):
        table = {"motion": "fixed", "position": plain(motion.point)}
    elif isinstance(motion, Line):
        table = {
            "motion": "line",
            "position": plain(motion.end),
            "start_time": motion.start_time,
            "end_time": motion.end_time,
            "interpolation": motion.interpolation,
        }
    elif isinstance(motion, Circle):
        table = {
            "motion": "circle",
            "radius": motion.radius,
            "period": motion.period,
            "plane": motion.plane,
            "start_time": motion.start_time,
        }
    elif isinstance(motion, Waypoints):
        table = {
            "motion": "waypoints",
            "points": plain(motion.points),
            "times": plain(motion.times),
            "interpolation": motion.interpolation,
        }
    else:
        raise InvalidInputError(
            f"save_stack: task {getattr(target.task, 'name', '?')!r} moves along a "
            f"{type(motion).__name__}, which a scenario file cannot say (fixed, line, circle, "
            "waypoints)"
        )
    if target.kind == "pose" and target.rotation is not None:
        table.update(_rotation_keys(target.rotation))
    return table


def _box_of(obstacle: Obstacle, task: str) -> tuple[np.ndarray, pin.SE3]:
    if not isinstance(obstacle.geometry, coal.Box):
        raise InvalidInputError(
            f"save_stack: obstacle {obstacle.name!r} of task {task!r} is a "
            f"{type(obstacle.geometry).__name__}; a scenario file has boxes only"
        )
    if np.any(obstacle.velocity != 0.0):
        raise InvalidInputError(
            f"save_stack: obstacle {obstacle.name!r} of task {task!r} moves (its velocity is "
            "not zero); a scenario file's boxes are fixed"
        )
    return 2.0 * np.asarray(obstacle.geometry.halfSide, dtype=float), pin.SE3(obstacle.pose)


def _same_box(a: tuple[np.ndarray, pin.SE3], b: tuple[np.ndarray, pin.SE3]) -> bool:
    return _same_bits(a[0], b[0]) and _same_bits(a[1].homogeneous, b[1].homogeneous)


def _solver_options(solver: Solver) -> dict[str, Any]:
    """The settings of ``solver`` that differ from :class:`~wbik.Solver`'s defaults."""
    if solver.backend_factory is not None:
        raise InvalidInputError(
            "save_stack: the solver has a backend_factory, which a scenario file cannot say"
        )
    defaults = keyword_defaults(Solver)
    out: dict[str, Any] = {}
    for key in _PLAIN_SOLVER_KEYS:
        value = getattr(solver, key)
        if value != defaults[key]:
            out[key] = value
    if solver.smoothing != Smoothing():
        out["smoothing"] = solver.smoothing
    return out


def _smoothing(value: bool | Smoothing) -> bool | dict[str, Any] | None:
    """``[solver] smoothing``: None for the default rules, false for none, else a table."""
    if value is True or value == Smoothing():
        return None
    if value is False or value is None or value == Smoothing.off():
        return False
    if not isinstance(value, Smoothing):
        raise InvalidInputError(f"save_stack: solver smoothing {value!r} is not a wbik.Smoothing")
    default = Smoothing()
    return {
        f.name: plain(getattr(value, f.name))
        for f in dataclasses.fields(value)
        if getattr(value, f.name) != getattr(default, f.name)
    }


def _criteria(crit: Criteria) -> dict[str, Any]:
    default = Criteria()
    out: dict[str, Any] = {}
    for f in dataclasses.fields(crit):
        value = getattr(crit, f.name)
        if value != getattr(default, f.name) and value is not None:
            out[f.name] = dict(value) if isinstance(value, Mapping) else plain(value)
    return out


__all__ = ["save_stack"]
