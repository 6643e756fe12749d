"""Declarative task stacks (scenarios): ``tasks/*.toml`` files, their loader and their runner.

A scenario file names a robot, its tasks, how the tasks are stacked in strict priority levels,
how their targets move over time, obstacles, a duration and a time step, and the success
criteria a run must meet. :func:`load_stack` turns it into the very Python objects a user
would write by hand (a :class:`~wbik.Stack` of :mod:`wbik.tasks` objects, a
:class:`~wbik.Solver` configuration, target trajectories); :meth:`Scenario.run` steps it and
returns a :class:`ScenarioResult` that checks the criteria. The file format is documented in
``docs/scenarios.md``; a short example::

    robot = "ur5"
    duration = 2.0              # s
    dt = 0.01                   # s
    hard = []
    levels = [["tool"], ["posture"]]

    [tasks.tool]
    type = "frame"
    frame = "tool0"
    target = { motion = "line", offset = [0.1, 0.0, -0.1], end_time = 1.5 }

    [tasks.posture]
    type = "posture"
    cost = 0.01

    [success]
    final_error = { tool = 1e-4 }

Time convention of a run: at step ``k`` (time ``t_k = k dt``) every moving target is set to
its value at ``t_{k+1}``, the solver steps, and the configuration is integrated to ``t_{k+1}``;
task errors are then measured there against those targets. Errors are recorded at
``t_0, t_1, ..., t_N`` (``N + 1`` samples).
"""

from __future__ import annotations

import difflib
import math
import numbers
import re
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik._checks import check_dt, range_terms
from wbik._resources import tasks_dir
from wbik.configuration import Configuration, unit_norm_groups
from wbik.exceptions import InvalidInputError
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.robot import Robot, load_robot, robot_names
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

__all__ = [
    "Check",
    "Circle",
    "Fixed",
    "Line",
    "BoxObstacle",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "Target",
    "Waypoints",
    "load_stack",
    "resolve_scenario",
    "scenario_names",
]

#: Tolerance of the ``within_limits`` criterion on joint positions [rad or m].
POSITION_LIMIT_TOL = 1e-9
#: Relative tolerance of the ``within_limits`` criterion on velocities.
VELOCITY_LIMIT_RTOL = 1e-6
#: Most control steps of one run, ``duration / dt`` (a run records q and every task's error at
#: each step: a million TALOS steps keep about 0.4 GB).
MAX_STEPS = 1_000_000
#: A base quaternion or (cos, sin) pair typed in ``[initial]`` is renormalised when its norm is
#: within this of 1 (digits typed by hand); further off it is an error (it would scale the
#: robot).
INITIAL_UNIT_TOL = 1e-3


# ====================================================================== errors and locations
class ScenarioError(InvalidInputError):
    """A scenario file is malformed. The message names the file, the line and the key.

    Attributes
    ----------
    path : str
        The file.
    key : str
        Dotted key path inside the file (``tasks.hand.frame``, ``levels[1][0]``), or ``""``.
    line : int or None
        1-based line of that key when it could be located.
    """

    def __init__(self, path: str | Path, key: str, message: str, line: int | None = None):
        self.path = str(path)
        self.key = key
        self.line = line
        self.reason = message
        where = self.path + (f", line {line}" if line else "") + (f": {key}" if key else "")
        super().__init__(f"{where}: {message}")


KeyPath = tuple  # of str (table keys) and int (array indices)


def format_key(key: KeyPath) -> str:
    """``("tasks", "hand", "frame")`` -> ``tasks.hand.frame``; ints become ``[i]``."""
    out = ""
    for part in key:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            bare = re.fullmatch(r"[A-Za-z0-9_-]+", part) is not None
            text = part if bare else f'"{part}"'
            out += f".{text}" if out else text
    return out


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'')
_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_KEY_LINE = re.compile(rf"^\s*({_KEY_PART}(?:\s*\.\s*{_KEY_PART})*)\s*=")
_HEADER = re.compile(r"^\s*(\[\[?)\s*(.+?)\s*(\]\]?)\s*(?:#.*)?$")


def _split_dotted(text: str) -> tuple[str, ...]:
    parts = re.findall(_KEY_PART, text)
    return tuple(p[1:-1] if p[:1] in "\"'" else p for p in parts)


def _balance(text: str) -> int:
    """Open brackets minus closed ones in a TOML value fragment (strings and comments out)."""
    text = _STRING.sub("", text).split("#", 1)[0]
    return text.count("[") + text.count("{") - text.count("]") - text.count("}")


class _Locator:
    """Line numbers of the keys and tables of a TOML text (best effort, for error messages)."""

    def __init__(self, text: str):
        self.lines: dict[tuple, int] = {}
        arrays: dict[tuple, int] = {}
        current: tuple = ()
        depth = 0
        multiline: str | None = None
        for n, raw in enumerate(text.splitlines(), start=1):
            if multiline is not None:
                if raw.count(multiline) % 2 == 1:
                    multiline = None
                continue
            if depth > 0:
                depth += _balance(raw)
                continue
            header = _HEADER.match(raw)
            if header and not _KEY_LINE.match(raw):
                parts = _split_dotted(header.group(2))
                resolved: tuple = ()
                for part in parts:
                    resolved += (part,)
                    if resolved in arrays and len(resolved) < len(parts):
                        resolved += (arrays[resolved] - 1,)
                if header.group(1) == "[[":
                    index = arrays.get(resolved, 0)
                    arrays[resolved] = index + 1
                    self.lines.setdefault(resolved, n)
                    current = resolved + (index,)
                else:
                    current = resolved
                self.lines[current] = n
                continue
            match = _KEY_LINE.match(raw)
            if match:
                path = current + _split_dotted(match.group(1))
                self.lines.setdefault(path, n)
                rest = raw[match.end() :]
                for quote in ('"""', "'''"):
                    if rest.count(quote) % 2 == 1:
                        multiline = quote
                if multiline is None:
                    depth = max(_balance(rest), 0)

    def line(self, key: KeyPath) -> int | None:
        key = tuple(key)
        for k in range(len(key), 0, -1):
            if key[:k] in self.lines:
                return self.lines[key[:k]]
        return None


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, int):
        return f"integer {value}"
    if isinstance(value, float):
        return f"number {value:g}"
    if isinstance(value, list):
        return f"an array of {len(value)} item(s)"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _did_you_mean(name: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


_REQUIRED = object()


class _Reader:
    """Typed access to the parsed TOML with errors that name the file, line and key."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.locator = _Locator(text)

    def error(self, key: KeyPath, message: str) -> ScenarioError:
        return ScenarioError(self.path, format_key(key), message, self.locator.line(key))

    def keys(self, table: Mapping, allowed: Iterable[str], key: KeyPath, what: str) -> None:
        allowed = list(allowed)
        for name in table:
            if name not in allowed:
                raise self.error(
                    key + (name,),
                    f"unknown key {name!r} in {what}{_did_you_mean(name, allowed)}; "
                    f"expected one of: {', '.join(allowed)}",
                )

    def get(self, table: Mapping, name: str, key: KeyPath, default: Any = _REQUIRED) -> Any:
        if name in table:
            return table[name]
        if default is _REQUIRED:
            where = format_key(key) or "the top level"
            raise self.error(key, f"missing key {name!r} in {where}")
        return default

    # ------------------------------------------------------------------ typed values
    def table(self, value: Any, key: KeyPath) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {_describe(value)}")
        return value

    def string(self, value: Any, key: KeyPath, choices: Sequence[str] | None = None) -> str:
        if not isinstance(value, str):
            expected = f"one of {', '.join(map(repr, choices))}" if choices else "a string"
            raise self.error(key, f"expected {expected}, got {_describe(value)}")
        if choices is not None and value not in choices:
            raise self.error(
                key,
                f"expected one of {', '.join(map(repr, choices))}, got {value!r}"
                + _did_you_mean(value, choices),
            )
        return value

    def boolean(self, value: Any, key: KeyPath) -> bool:
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {_describe(value)}")
        return value

    def number(
        self,
        value: Any,
        key: KeyPath,
        *,
        unit: str = "",
        minimum: float | None = None,
        positive: bool = False,
        maximum: float | None = None,
    ) -> float:
        conds = range_terms(positive, minimum, maximum)
        expected = "a number" + (" " + " and ".join(conds) if conds else "")
        expected += f" ({unit})" if unit else ""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected {expected}, got {_describe(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.error(key, f"expected a finite {expected[2:]}, got {x:g}")
        if (
            (positive and not x > 0)
            or (minimum is not None and x < minimum)
            or (maximum is not None and x > maximum)
        ):
            raise self.error(key, f"expected {expected}, got {x:g}")
        return x

    def integer(
        self, value: Any, key: KeyPath, *, minimum: int = 0, maximum: int | None = None
    ) -> int:
        expected = f"an integer >= {minimum}" + (f" and <= {maximum:,}" if maximum else "")
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or value < minimum
            or (maximum is not None and value > maximum)
        ):
            raise self.error(key, f"expected {expected}, got {_describe(value)}")
        return int(value)

    def vector(
        self, value: Any, key: KeyPath, size: int | None = None, *, unit: str = "", finite=True
    ) -> np.ndarray:
        what = f"an array of {size} numbers" if size else "an array of numbers"
        what += f" ({unit})" if unit else ""
        if (
            not isinstance(value, list)
            or (size is not None and len(value) != size)
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        ):
            raise self.error(key, f"expected {what}, got {_describe(value)}")
        arr = np.asarray(value, dtype=float)
        if np.isnan(arr).any() or (finite and not np.isfinite(arr).all()):
            raise self.error(key, f"expected {what} with finite entries")
        return arr

    def scalar_or_vector(self, value: Any, key: KeyPath, *, unit: str = "", finite=True):
        """A number or an array of numbers (per-axis costs, bounds)."""
        if isinstance(value, list):
            return self.vector(value, key, unit=unit, finite=finite)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(
                key, f"expected a number or an array of numbers, got {_describe(value)}"
            )
        if math.isnan(value) or (finite and not math.isfinite(value)):
            raise self.error(key, "expected a finite number")
        return float(value)

    def points(self, value: Any, key: KeyPath) -> np.ndarray:
        if not isinstance(value, list) or not value:
            raise self.error(
                key, f"expected a non-empty array of [x, y, z] points (m), got {_describe(value)}"
            )
        return np.array([self.vector(p, key + (i,), 3, unit="m") for i, p in enumerate(value)])

    def names(self, value: Any, key: KeyPath, what: str = "names") -> list[str]:
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise self.error(key, f"expected an array of {what} (strings), got {_describe(value)}")
        return list(value)


# ====================================================================== target motions
def _ease(s: float, interpolation: str) -> float:
    """Time scaling on [0, 1]: ``linear`` or ``smooth`` (minimum jerk, zero end velocity)."""
    if interpolation == "smooth":
        return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    return s


class Fixed:
    """A point that does not move: ``Fixed(p)(t) == p`` [m]."""

    def __init__(self, point: Sequence[float]):
        self.point = np.array(point, dtype=float)

    def __call__(self, t: float) -> np.ndarray:
        return self.point.copy()


class Line:
    """Straight segment from ``start`` to ``end`` [m] between ``start_time`` and ``end_time`` [s].

    ``interpolation`` is ``"linear"`` (constant speed) or ``"smooth"`` (minimum jerk:
    ``s(u) = 10u^3 - 15u^4 + 6u^5``, zero velocity and acceleration at both ends). The point
    rests at ``start`` before ``start_time`` and at ``end`` after ``end_time``.
    """

    def __init__(
        self,
        start: Sequence[float],
        end: Sequence[float],
        start_time: float = 0.0,
        end_time: float = 1.0,
        interpolation: str = "smooth",
    ):
        if not end_time > start_time:
            raise InvalidInputError("Line: end_time must be > start_time")
        if interpolation not in ("linear", "smooth"):
            raise InvalidInputError("Line: interpolation must be 'linear' or 'smooth'")
        self.start = np.array(start, dtype=float)
        self.end = np.array(end, dtype=float)
        self.start_time = float(start_time)
        self.end_time = float(end_time)
        self.interpolation = interpolation

    def __call__(self, t: float) -> np.ndarray:
        u = min(max((t - self.start_time) / (self.end_time - self.start_time), 0.0), 1.0)
        return self.start + _ease(u, self.interpolation) * (self.end - self.start)


_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.eye(3)[2]}


class Circle:
    r"""Circle through ``start`` [m] in an axis-aligned ``plane`` of the world.

    With ``plane = "ab"`` (two distinct letters of ``x``, ``y``, ``z``) and
    :math:`\varphi = 2\pi (t - t_0) / T` for :math:`t \ge t_0` (0 before):
    :math:`p(t) = p_0 + r\,[(\cos\varphi - 1)\,e_a + \sin\varphi\, e_b]`. The point leaves
    ``start`` along :math:`+e_b` at speed :math:`2\pi r / T`; the centre is
    :math:`p_0 - r e_a`.
    """

    def __init__(
        self,
        start: Sequence[float],
        radius: float,
        period: float,
        plane: str = "yz",
        start_time: float = 0.0,
    ):
        if not (radius > 0 and period > 0):
            raise InvalidInputError("Circle: radius and period must be > 0")
        if len(plane) != 2 or plane[0] == plane[1] or not set(plane) <= set("xyz"):
            raise InvalidInputError(f"Circle: plane must be two of 'x', 'y', 'z', got {plane!r}")
        self.start = np.array(start, dtype=float)
        self.radius = float(radius)
        self.period = float(period)
        self.plane = plane
        self.start_time = float(start_time)
        self._a, self._b = _AXES[plane[0]], _AXES[plane[1]]

    def __call__(self, t: float) -> np.ndarray:
        phi = 2.0 * np.pi * max(t - self.start_time, 0.0) / self.period
        return self.start + self.radius * ((np.cos(phi) - 1.0) * self._a + np.sin(phi) * self._b)


class Waypoints:
    """Points [m] reached at given times [s], interpolated in between.

    ``interpolation``: ``"linear"`` (straight segments at constant speed), ``"smooth"``
    (straight segments, minimum-jerk timing: the point stops at every waypoint) or ``"cubic"``
    (a C2 cubic spline through all points with zero velocity at the first and last). The point
    rests at the first point before the first time and at the last one after the last time.
    """

    def __init__(
        self,
        times: Sequence[float],
        points: Sequence[Sequence[float]],
        interpolation: str = "smooth",
    ):
        self.times = np.array(times, dtype=float)
        self.points = np.array(points, dtype=float)
        if self.points.ndim != 2 or self.points.shape != (self.times.size, 3):
            raise InvalidInputError("Waypoints: need one [x, y, z] point per time")
        if self.times.size < 2 or np.any(np.diff(self.times) <= 0):
            raise InvalidInputError("Waypoints: need at least 2 strictly increasing times")
        if interpolation not in ("linear", "smooth", "cubic"):
            raise InvalidInputError("Waypoints: interpolation is 'linear', 'smooth' or 'cubic'")
        self.interpolation = interpolation
        self._spline = None
        if interpolation == "cubic":
            from scipy.interpolate import CubicSpline

            self._spline = CubicSpline(self.times, self.points, bc_type="clamped")

    def __call__(self, t: float) -> np.ndarray:
        times = self.times
        if t <= times[0]:
            return self.points[0].copy()
        if t >= times[-1]:
            return self.points[-1].copy()
        if self._spline is not None:
            return np.asarray(self._spline(t), dtype=float)
        i = int(np.searchsorted(times, t, side="right")) - 1
        u = (t - times[i]) / (times[i + 1] - times[i])
        s = _ease(u, self.interpolation)
        return self.points[i] + s * (self.points[i + 1] - self.points[i])


Motion = Callable[[float], np.ndarray]


class Target:
    """A task's target over time: a motion of its point and a fixed rotation.

    ``kind`` is ``"point"`` (PositionTask, CoMTask: ``set_target(p)``) or ``"pose"``
    (FrameTask, RelativeFrameTask: ``set_target(SE3(rotation, p))``). ``world`` says whether
    the point is in world axes (False for a RelativeFrameTask, whose target is in its root).
    """

    def __init__(
        self,
        task: Task,
        kind: str,
        motion: Motion,
        rotation: np.ndarray | None = None,
        world: bool = True,
    ):
        self.task = task
        self.kind = kind
        self.motion = motion
        self.rotation = None if rotation is None else np.array(rotation, dtype=float)
        self.world = world

    @property
    def moving(self) -> bool:
        return not isinstance(self.motion, Fixed)

    def point(self, t: float) -> np.ndarray:
        return self.motion(t)

    def value(self, t: float):
        p = self.motion(t)
        return pin.SE3(self.rotation, p) if self.kind == "pose" else p

    def apply(self, t: float) -> None:
        """Set the task's target to its value at time ``t`` [s]."""
        self.task.set_target(self.value(t))


# ====================================================================== obstacles, criteria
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

    def to_collision(self):
        """The same box as a :class:`wbik.collision.Obstacle` (``Obstacle.box``)."""
        from wbik.collision import Obstacle

        return Obstacle.box(self.size, self.placement, name=self.name)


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


# ====================================================================== the scenario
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
    ):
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
            statuses.append(_classify(res))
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


# ====================================================================== results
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
        return len(self.statuses)

    @property
    def passed(self) -> bool:
        """True when every success criterion holds."""
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[Check]:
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
        return float(self.errors[task][-1])

    def worst_error(self, task: str) -> float:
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


_START_NOTES = ("(start outside, moving back)", "(violated at start, only moving back)")


def _classify(res) -> str:
    """A step's status, not counting notes about the state it started from."""
    if res.status == "recovering" or (
        res.status == "infeasible" and all(v.endswith(_START_NOTES) for v in res.violated)
    ):
        return "ok"
    if res.status == "infeasible" and all(
        v.endswith(_START_NOTES) or v.startswith("level ") for v in res.violated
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
        clearance = min_clearance(result)
        checks.append(
            Check("clearance to obstacles (m)", clearance, crit.min_clearance,
                  clearance >= crit.min_clearance, ">=")
        )  # fmt: skip
    if crit.within_limits:
        pos = float(result.position_limit_excess.max())
        vel = float(result.velocity_limit_excess.max()) if result.steps else 0.0
        checks.append(
            Check("joint position limit excess", pos, POSITION_LIMIT_TOL, pos <= POSITION_LIMIT_TOL)
        )
        checks.append(Check("velocity limit excess", vel, 0.0, vel <= 0.0))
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


# ====================================================================== loading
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
        + _did_you_mean(p.stem, names)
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
        self.r = _Reader(path, text)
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
                f"unknown robot {robot_name!r}{_did_you_mean(robot_name, robot_names())}; "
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
                f'[["hand"], ["posture"]], got {_describe(levels_raw)}',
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
                        f"no task named {tname!r} in [tasks]{_did_you_mean(tname, task_specs)}; "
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
                    + _did_you_mean(jname, robot.joint_names),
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
                ("obstacles",), f"expected an array of tables [[obstacles]], got {_describe(spec)}"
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
                    raise r.error(key, f"no task named {tname!r}{_did_you_mean(tname, tasks)}")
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
                f"unknown frame {name!r} on robot {self.robot.name!r}{_did_you_mean(name, frames)}",
            )
        return name

    def _joint(self, value: Any, key: KeyPath) -> str:
        name = self.r.string(value, key)
        if not self.robot.model.existJointName(name):
            raise self.r.error(
                key,
                f"unknown joint {name!r} on robot {self.robot.name!r}"
                + _did_you_mean(name, self.robot.joint_names),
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
                raise r.error(key + ("mask",), f"expected an array of booleans, got {_describe(m)}")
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
                    key + ("A",), f"expected an array of rows (nv numbers each), got {_describe(A)}"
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
                    f"no obstacle named {n!r}{_did_you_mean(n, names)}; "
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
