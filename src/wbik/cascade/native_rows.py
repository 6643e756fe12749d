"""The built-in tasks whose rows the native core writes (``TaskRows`` of :mod:`wbik.native`,
``src/native/task_rows.cpp``): one kinematics pass and every such task's rows in one call.

A task takes this path when its class is one of :data:`KINDS` exactly (a subclass may change
the error or the rows), it keeps every axis, it is an equality (no bounds; a support polygon,
an inequality, keeps its bounds) and its gain is a number; every other task fills its rows in
Python, into the same arrays. ``Solver(jit=False)``
fills every task in Python: the reference the native rows are tested against.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wbik import native
from wbik.exceptions import InvalidInputError
from wbik.tasks import (
    CoMPolygonTask,
    CoMTask,
    DampingTask,
    FrameTask,
    JointTask,
    OrientationTask,
    PositionTask,
    PostureTask,
)
from wbik.tasks.base import Task

#: Task class -> the native kind (src/native/task_rows.hpp, ``RowKind``).
KINDS: dict[type, int] = {
    FrameTask: 0,
    PositionTask: 1,
    OrientationTask: 2,
    PostureTask: 3,
    JointTask: 3,
    CoMTask: 4,
    DampingTask: 5,
    CoMPolygonTask: 6,
}
#: The kind of a support polygon (its bounds handed over once, its polygon's settings each step).
POLYGON = 6

_NO_GOAL = np.zeros(0)


def takes_native_rows(task: Task) -> bool:
    """Whether the native core writes ``task``'s rows (see the module docstring)."""
    return (
        type(task) in KINDS
        and (task.fills_in_place if type(task) is not CoMPolygonTask else task.all_axes)
        and isinstance(task.gain, (int, float))
        and not isinstance(task.gain, bool)
    )


class NativeRows:
    """The native rows of some tasks of one layout on one robot.

    Parameters
    ----------
    placed : list of (Task, int)
        Each task that :func:`takes_native_rows` with its first row in the layout's arrays.
    robot : Robot
    arrays : (J, lo, hi)
        The layout's row arrays that the native call writes.
    """

    def __init__(self, placed: list[tuple[Task, int]], robot: Any, arrays: tuple) -> None:
        self._rows = native.TaskRows(native.serialize_model(robot.model))
        self._J, self._lo, self._hi = arrays
        self._tasks: list[tuple[Any, int, int]] = []  # (task, native index, kind)
        for task, row in placed:
            kind = KINDS[type(task)]
            frame = int(getattr(task, "frame_id", 0)) if kind <= 2 else 0
            if kind == 3:
                selection = [int(i) for i in task.indices]  # type: ignore[attr-defined]
            elif kind == 5:
                selection = list(range(robot.nv))
            elif kind == POLYGON:  # its contact frames
                selection = [robot.frame_id(f) for f in task.contacts]  # type: ignore[attr-defined]
            else:
                selection = []
            k = self._rows.add(kind, frame, row, selection)
            if kind == POLYGON:
                self._rows.set_bounds(k, *_bounds(task))
            self._tasks.append((task, k, kind))

    def index(self, task: Task) -> tuple[int, int] | None:
        """``(native index, kind)`` of a task whose rows this object writes, else ``None``."""
        for t, k, kind in self._tasks:
            if t is task:
                return k, kind
        return None

    def refine(
        self, configuration: Any, dq: np.ndarray, lb: np.ndarray, ub: np.ndarray,
        tolerance: float, hard: list[int], max_iterations: int,
    ) -> tuple[bool, bool, np.ndarray, list[float]]:  # fmt: skip
        """The native contact refinement of the hard tasks ``hard`` (native indices), from the
        rows the last :meth:`fill` wrote (see :class:`wbik.refinement.ContactRefinement`)."""
        return self._rows.refine(
            configuration.q, dq, lb, ub, tolerance, hard, self._J, self._lo, max_iterations
        )

    @property
    def task_rows(self) -> Any:
        """The native object (:class:`wbik.native.TaskRows`) that writes the rows, for a native
        caller that fills them itself (:mod:`wbik.cascade.native_step`)."""
        return self._rows

    def set_targets(self) -> None:
        """Hand each task's gain and target to the native object."""
        set_task = self._rows.set
        for task, k, kind in self._tasks:
            # (the target read each step: a pose changed in place is seen)
            if kind == POLYGON:
                set_task(k, float(task.gain), task.native_goal())
                continue
            target: Any = task.target if kind != 5 else _NO_GOAL
            if target is None:
                raise InvalidInputError(f"{task.name}: no target set (call set_target first)")
            if kind == 0:
                target = target.homogeneous.ravel()
            elif kind == 2:
                target = np.ravel(target)
            set_task(k, float(task.gain), target)

    def fill(self, configuration: Any) -> None:
        """Each task's gain and target, then the kinematics at ``configuration.q`` and the
        rows, in one native call."""
        self.set_targets()
        self._rows.fill(configuration.q, self._J, self._lo, self._hi)


def _bounds(task: Task) -> tuple[np.ndarray, np.ndarray]:
    """An inequality task's bounds on its error, one per row (+-inf: a side without bound)."""
    n = task.dim
    lower = np.full(n, -np.inf) if task.lower is None else np.asarray(task.lower, dtype=float)
    upper = np.full(n, np.inf) if task.upper is None else np.asarray(task.upper, dtype=float)
    return np.ascontiguousarray(lower), np.ascontiguousarray(upper)
