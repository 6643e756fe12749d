"""The ``[tasks.NAME]`` tables of a scenario file: the task registry and the reading context.

Nothing here knows a task type. ``type = "..."`` is looked up in
:func:`wbik.tasks.base.task_kinds` (every :class:`~wbik.Task` subclass that declares a
``toml_kind``), the table's keys are checked against the class's ``toml_keys``, and
``cls.from_toml(table, context)`` makes the task with a :class:`TaskContext`, whose readers
raise :class:`~wbik.scenario.ScenarioError` naming the file, line and key.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from wbik._checks import did_you_mean
from wbik.configuration import Configuration
from wbik.exceptions import InvalidInputError
from wbik.robot import Robot
from wbik.scenario.motions import Target
from wbik.scenario.reader import KeyPath, Reader, ScenarioError, describe
from wbik.scenario.runner import BoxObstacle
from wbik.scenario.targets import TargetReader
from wbik.tasks import Task
from wbik.tasks.base import task_kinds
from wbik.tasks.keys import ABSENT, Key

if TYPE_CHECKING:
    from wbik.collision.obstacles import Obstacle


class TaskContext:
    """What :meth:`wbik.Task.from_toml` reads its table with.

    Attributes
    ----------
    name : str
        The task's name (``NAME`` of ``[tasks.NAME]``).
    key : tuple
        Its key path, ``("tasks", NAME)``; a key of the table is ``key + ("frame",)``.
    robot : Robot
    obstacles : list of BoxObstacle
        The scenario's ``[[obstacles]]``.

    The readers take a value and its full key path and return the value checked (or raise a
    located error): :meth:`number`, :meth:`integer`, :meth:`boolean`, :meth:`string`,
    :meth:`vector`, :meth:`scalar_or_vector`, :meth:`table`, :meth:`names`, and the ones that
    know the robot and the scene: :meth:`frame`, :meth:`frames`, :meth:`joint`,
    :meth:`joints`, :meth:`mask`, :meth:`bound`, :meth:`obstacles`.
    """

    def __init__(
        self, reader: Reader, robot: Robot, obstacles: list[BoxObstacle], name: str
    ) -> None:
        self.r = reader
        self.robot = robot
        self.scene = obstacles
        self.name = name
        self.key: KeyPath = ("tasks", name)

    # ------------------------------------------------------------------ the table
    def keywords(
        self, cls: type[Task], table: Mapping[str, Any], *, exclude: Collection[str] = ()
    ) -> dict[str, Any]:
        """Constructor keywords: ``name`` and every key of ``cls.toml_keys`` (but the target
        and ``exclude``) that is in ``table`` or has a default, read by its :class:`Key`."""
        kw: dict[str, Any] = {"name": self.name}
        for name, spec in cls.toml_keys.items():
            if spec.target is None and name not in exclude:
                value = self.value(table, name, spec)
                if value is not ABSENT:
                    kw[spec.arg or name] = value
        return kw

    def value(self, table: Mapping[str, Any], name: str, spec: Key) -> Any:
        """Key ``name`` of ``table`` read by ``spec``; its default, or ``ABSENT``, when absent
        (a required key: a ``missing key`` error)."""
        if name in table:
            return spec.read(self, table[name], self.key + (name,))
        if spec.required:
            self.r.get(table, name, self.key)  # raises "missing key"
        if spec.default is ABSENT:
            return ABSENT
        return spec.read(self, spec.default, self.key + (name,))

    def error(self, key: KeyPath, message: str) -> ScenarioError:
        """A :class:`~wbik.scenario.ScenarioError` at ``key`` (a full key path)."""
        return self.r.error(key, message)

    describe = staticmethod(describe)

    # ------------------------------------------------------------------ plain values
    def number(self, value: Any, key: KeyPath, **options: Any) -> float:
        return self.r.number(value, key, **options)

    def integer(self, value: Any, key: KeyPath, **options: Any) -> int:
        return self.r.integer(value, key, **options)

    def boolean(self, value: Any, key: KeyPath) -> bool:
        return self.r.boolean(value, key)

    def string(self, value: Any, key: KeyPath, choices: Sequence[str] | None = None) -> str:
        return self.r.string(value, key, choices)

    def vector(
        self,
        value: Any,
        key: KeyPath,
        size: int | None = None,
        *,
        unit: str = "",
        finite: bool = True,
    ) -> np.ndarray:
        return self.r.vector(value, key, size, unit=unit, finite=finite)

    def scalar_or_vector(
        self, value: Any, key: KeyPath, *, unit: str = "", finite: bool = True
    ) -> float | np.ndarray:
        return self.r.scalar_or_vector(value, key, unit=unit, finite=finite)

    def table(self, value: Any, key: KeyPath) -> dict:
        return self.r.table(value, key)

    def names(self, value: Any, key: KeyPath, what: str = "names") -> list[str]:
        return self.r.names(value, key, what)

    # ------------------------------------------------------------------ task values
    def mask(self, value: Any, key: KeyPath) -> np.ndarray:
        """An array of booleans."""
        if not isinstance(value, list) or not all(isinstance(x, bool) for x in value):
            raise self.error(key, f"expected an array of booleans, got {describe(value)}")
        return np.array(value, dtype=bool)

    def bound(self, value: Any, key: KeyPath, side: str) -> float | np.ndarray:
        """A ``lower`` or ``upper`` bound: a number or an array; an infinite side is open."""
        empty = math.inf if side == "lower" else -math.inf
        out = self.r.scalar_or_vector(value, key, finite=False)
        if np.any(np.asarray(out) == empty):
            raise self.error(
                key,
                f"{side} = {empty:g} leaves nothing feasible (an open side is "
                f"{-empty:g}, or leave {side} out)",
            )
        return out

    def frame(self, value: Any, key: KeyPath) -> str:
        """The name of a frame of the robot."""
        return self.r.frame(value, key, self.robot)

    def joint(self, value: Any, key: KeyPath) -> str:
        """The name of a joint of the robot."""
        return self.r.joint(value, key, self.robot)

    def frames(self, value: Any, key: KeyPath) -> list[str]:
        """An array of frame names of the robot."""
        names = self.r.names(value, key, "frame names")
        for i, f in enumerate(names):
            self.frame(f, key + (i,))
        return names

    def joints(self, value: Any, key: KeyPath) -> list[str]:
        """An array of joint names of the robot."""
        names = self.r.names(value, key, "joint names")
        for i, j in enumerate(names):
            self.joint(j, key + (i,))
        return names

    def obstacles(self, value: Any, key: KeyPath) -> list[Obstacle]:
        """Names of the scenario's obstacles (None: all), as :class:`wbik.Obstacle` s."""
        names = [ob.name for ob in self.scene]
        wanted = self.r.names(names if value is None else value, key, "obstacle names")
        out = []
        for i, n in enumerate(wanted):
            if n not in names:
                raise self.error(
                    key + (i,),
                    f"no obstacle named {n!r}{did_you_mean(n, names)}; "
                    f"obstacles: {', '.join(names) or 'none ([[obstacles]] tables)'}",
                )
            out.append(next(o for o in self.scene if o.name == n).to_collision())
        return out


def make_task(
    reader: Reader,
    robot: Robot,
    obstacles: list[BoxObstacle],
    targets: TargetReader,
    tname: str,
    spec: dict,
    conf: Configuration,
) -> tuple[Task, Target | None]:
    """The task of table ``[tasks.tname]`` (bound to ``robot``, its target set) and the
    :class:`Target` that moves it, if any."""
    r = reader
    key = ("tasks", tname)
    kinds = task_kinds()
    if "type" not in spec:
        raise r.error(
            key,
            f"missing key 'type' in tasks.{tname}; expected one of: {', '.join(kinds)}",
        )
    kind = r.string(spec["type"], key + ("type",), list(kinds))
    cls = kinds[kind]
    r.keys(spec, ("type", *cls.toml_keys), key, f"a {kind!r} task")
    try:
        task = cls.from_toml(spec, TaskContext(r, robot, obstacles, tname))
        task.bind(robot)
    except ScenarioError:
        raise
    except InvalidInputError as exc:
        raise r.error(key, str(exc)) from None
    try:
        target = targets.read(kind, task, spec, key, conf)
    except ScenarioError:
        raise
    except InvalidInputError as exc:  # a target the task refuses (e.g. not finite)
        raise r.error(key + ("target",), str(exc)) from None
    return task, target
