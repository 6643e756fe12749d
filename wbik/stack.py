"""A stack of tasks in strict priority levels.

Level 0 is hard: its equality tasks (contacts) and inequality tasks are constraints that hold
at every level below. Levels 1, 2, ... are solved in order; each level's optimum is never
degraded by the levels below it. Tasks inside one level are weighted by their costs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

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
        limits: Sequence | None = None,
    ):
        self.levels: list[list[Task]] = [[]]
        #: Incremented on every change, so solvers know when to rebind.
        self.version = 0
        self.limits = default_limits() if limits is None else list(limits)
        for task in hard:
            self.add(task, level=0)
        for k, tasks in enumerate(levels, start=1):
            for task in tasks:
                self.add(task, level=k)

    def add(self, task: Task, level: int) -> Task:
        """Add ``task`` at ``level`` (0 is hard). Returns the task."""
        if not isinstance(task, Task):
            raise InvalidInputError(f"Stack.add: expected a wbik task, got {type(task).__name__}")
        if not isinstance(level, int) or level < 0:
            raise InvalidInputError(f"Stack.add: level must be an int >= 0, got {level!r}")
        if any(task is t for t in self.tasks):
            raise InvalidInputError(f"Stack.add: task {task.name!r} is already in the stack")
        names = {t.name for t in self.tasks}
        if task.name in names:
            base, i = task.name, 2
            while f"{base}#{i}" in names:
                i += 1
            task.name = f"{base}#{i}"
        while len(self.levels) <= level:
            self.levels.append([])
        self.levels[level].append(task)
        self.version += 1
        return task

    @property
    def tasks(self) -> list[Task]:
        return [t for level in self.levels for t in level]

    @property
    def hard(self) -> list[Task]:
        return self.levels[0]

    def level_of(self, task: Task) -> int:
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
