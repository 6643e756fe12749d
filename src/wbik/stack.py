"""A stack of tasks in strict priority levels.

Level 0 is hard: its equality tasks (contacts) and inequality tasks are constraints that hold
at every level below. Levels 1, 2, ... are solved in order; each level's optimum is never
degraded by the levels below it. Tasks inside one level are weighted by their costs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from wbik.exceptions import InvalidInputError
from wbik.limits import default_limits
from wbik.tasks.base import Task


class Stack:
    """Tasks by priority level, plus hard box limits.

    Parameters
    ----------
    levels : list of list of Task, optional
        Soft levels from highest to lowest priority (they become levels 1, 2, ...).
    hard : list of Task, optional
        Level-0 tasks (hard constraints: contacts, CoM in polygon, ...).
    limits : list, optional
        Box limits on dq; default ``[JointLimits(), VelocityLimits()]``. Pass ``[]`` for none.
        Each must be a limit object (:class:`~wbik.JointLimits`, :class:`~wbik.VelocityLimits`,
        :class:`~wbik.AccelerationLimits`, or any object with an
        ``apply(configuration, dt, lb, ub, v_prev, report)`` method).

    Raises
    ------
    InvalidInputError
        At construction, before any step: ``levels`` not a list of lists of tasks (a bare task
        where a level belongs is named, with the fix), ``hard`` not a list of tasks, a limit
        that is not a limit object, a task whose mask keeps no axis (it would have no rows), a
        task added twice, or two tasks with the same name.

    Notes
    -----
    Task names identify tasks in reports (``StepResult.tasks``) and in ``stack[name]``, so
    they must be unique within a stack: a second task with a taken name is refused (give it a
    ``name=``). A stack never renames a task: a task's name does not change because it is
    also in another stack.

    Examples
    --------
    >>> stack = Stack(hard=[left_foot, right_foot], levels=[[com, hand], [posture]])
    >>> stack.add(DampingTask(cost=1e-3), level=3)
    """

    def __init__(
        self,
        levels: Sequence[Iterable[Task]] = (),
        *,
        hard: Iterable[Task] = (),
        limits: Sequence[Any] | None = None,
    ) -> None:
        levels = _task_lists(levels)
        hard = _tasks_of(hard, "hard", "hard=[task]")
        self.levels: list[list[Task]] = [[]]
        #: Incremented on every change, so solvers know when to rebind.
        self.version = 0
        self.limits = default_limits() if limits is None else _check_limits(limits)
        for task in hard:
            self.add(task, level=0)
        for k, tasks in enumerate(levels, start=1):
            for task in tasks:
                self.add(task, level=k)

    def add(self, task: Task, level: int) -> Task:
        """Add ``task`` at ``level`` (0 is hard). Returns the task.

        Raises :class:`~wbik.InvalidInputError` when ``task`` is not a task, is already in the
        stack, has no rows (a mask that keeps no axis), or has the name of a task already in
        the stack (names are never changed: pass ``name=`` to one of them).
        """
        if not isinstance(task, Task):
            raise InvalidInputError(f"Stack.add: expected a wbik task, got {type(task).__name__}")
        if isinstance(level, bool) or not isinstance(level, int) or level < 0:
            raise InvalidInputError(f"Stack.add: level must be an int >= 0, got {level!r}")
        if any(task is t for t in self.tasks):
            raise InvalidInputError(f"Stack.add: task {task.name!r} is already in the stack")
        mask = getattr(task, "mask", None)  # tasks whose size is known before binding
        if mask is not None and not mask.any():
            raise InvalidInputError(
                f"Stack.add: task {task.name!r} has no rows (its mask {mask.tolist()} keeps no "
                "axis)"
            )
        for k, other in ((k, t) for k, lv in enumerate(self.levels) for t in lv):
            if other.name == task.name:
                raise InvalidInputError(
                    f"Stack.add: a task named {task.name!r} is already in the stack (level "
                    f"{k}); task names must be unique in a stack: give one of them a name=, "
                    f"e.g. {type(task).__name__}(..., name={task.name + ' 2'!r})"
                )
        while len(self.levels) <= level:
            self.levels.append([])
        self.levels[level].append(task)
        self.version += 1
        return task

    @property
    def tasks(self) -> list[Task]:
        """Every task, level by level (level 0 first)."""
        return [t for level in self.levels for t in level]

    @property
    def hard(self) -> list[Task]:
        """The tasks of level 0 (hard constraints)."""
        return self.levels[0]

    def level_of(self, task: Task) -> int:
        """The level of ``task`` (0: hard); raises when it is not in the stack."""
        for k, level in enumerate(self.levels):
            if any(task is t for t in level):
                return k
        raise InvalidInputError(f"task {task.name!r} is not in this stack")

    def __getitem__(self, name: str) -> Task:
        for t in self.tasks:
            if t.name == name:
                return t
        raise InvalidInputError(f"no task named {name!r}; tasks: {[t.name for t in self.tasks]}")

    @property
    def shape(self) -> tuple:
        """Rows per task per level: the solver rebuilds QP objects only when this changes."""
        return tuple(
            tuple((t.name, t.dim, t.is_inequality) for t in level) for level in self.levels
        )

    def __repr__(self) -> str:
        lines = ["Stack("]
        for k, level in enumerate(self.levels):
            tag = "hard" if k == 0 else f"L{k}"
            lines.append(f"  {tag}: {', '.join(t.name for t in level) or '-'}")
        lines.append(f"  limits: {', '.join(type(lim).__name__ for lim in self.limits)})")
        return "\n".join(lines)


def _kind(value: object) -> str:
    name = type(value).__name__
    return f"{'an' if name[0].lower() in 'aeiou' else 'a'} {name}"


def _tasks_of(value: object, what: str, hint: str) -> list[Task]:
    """``value`` as a list of tasks, or raise naming ``what`` and the first non-task."""
    if isinstance(value, Task):
        raise InvalidInputError(
            f"{what} must be a list of tasks; got {_kind(value)}; did you mean {hint}?"
        )
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise InvalidInputError(f"{what} must be a list of tasks; got {_kind(value)} {value!r}")
    tasks = list(value)
    for i, task in enumerate(tasks):
        if not isinstance(task, Task):
            raise InvalidInputError(
                f"{what} must be a list of tasks; got {_kind(task)} at {what}[{i}]"
            )
    return tasks


def _task_lists(levels: object) -> list[list[Task]]:
    """``levels`` as a list of lists of tasks, or raise saying where it is not one."""
    expected = "levels must be a list of lists of tasks"
    if isinstance(levels, Task):
        raise InvalidInputError(f"{expected}; got {_kind(levels)}; did you mean levels=[[task]]?")
    if isinstance(levels, (str, bytes)) or not isinstance(levels, Iterable):
        raise InvalidInputError(f"{expected}; got {_kind(levels)} {levels!r}")
    out = []
    for k, level in enumerate(levels):
        if isinstance(level, Task):
            raise InvalidInputError(
                f"{expected}; got {_kind(level)} at levels[{k}]; did you mean levels=[[task]]?"
            )
        out.append(_tasks_of(level, f"levels[{k}]", "levels=[[task]]"))
    return out


def _check_limits(limits: object) -> list[Any]:
    """``limits`` as a list of limit objects (anything with a callable ``apply``)."""
    if isinstance(limits, (str, bytes)) or not isinstance(limits, Iterable):
        hint = "; did you mean limits=[limit]?" if callable(getattr(limits, "apply", None)) else ""
        raise InvalidInputError(
            f"limits must be a list of limit objects; got {_kind(limits)}{hint}"
        )
    limits = list(limits)
    for i, limit in enumerate(limits):
        if not callable(getattr(limit, "apply", None)):
            raise InvalidInputError(
                f"limits[{i}] must be a limit object (JointLimits, VelocityLimits, "
                "AccelerationLimits, or one with an apply(configuration, dt, lb, ub, v_prev, "
                f"report) method); got {_kind(limit)} {limit!r}"
            )
    return limits
