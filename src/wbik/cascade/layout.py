"""Where each task's rows live: the stack's row layout, built once per stack shape.

Every level's equality rows, then every level's inequality rows (level 0's are the hard
ones), sit in four preallocated arrays ``J, lo, hi, w`` that the tasks fill in place each step
(:meth:`~wbik.tasks.Task.fill_rows`). Row blocks (:class:`RowBlock`) and the levels handed to
the cascade (:class:`~wbik.cascade.records.LevelRows`) are views into them, so one step
allocates no row storage; the compiled path takes the arrays as they are.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from wbik.cascade.records import LevelRows

if TYPE_CHECKING:
    from wbik.cascade.native_rows import NativeRows

_EMPTY = np.zeros(0)


class RowBlock:
    """Rows of some tasks (one level's equalities or inequalities), views into the layout's
    arrays.

    ``fill`` has each task write its rows in place; the per-row costs are constant and written
    once. For an equality block ``hi is lo`` (its targets).

    Attributes
    ----------
    tasks : list of Task
    slices : list of slice
        Each task's rows within the block.
    rows : list of slice
        Each task's rows within the layout's arrays.
    m : int
        Number of rows.
    J, lo, hi, cost : ndarray
        The block's views.
    damped : list
        ``(task, its target rows, its costs)`` of the Levenberg-Marquardt damped tasks.
    """

    def __init__(self, tasks: list, J: np.ndarray, lo: np.ndarray, hi: np.ndarray, cost, offset=0):
        self.tasks = tasks
        dims = [int(np.count_nonzero(t.mask)) for t in tasks]
        ends = np.cumsum([0, *dims])
        self.slices = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
        self.m = int(ends[-1])
        self.rows = [slice(s.start + offset, s.stop + offset) for s in self.slices]
        self.equality = hi is lo
        self.J, self.lo, self.hi, self.cost = J, lo, hi, cost
        if tasks:
            cost[:] = np.concatenate([t.cost[t.mask] for t in tasks])
        self._views = [(t, J[s], lo[s], hi[s]) for t, s in zip(tasks, self.slices)]
        self.damped = [
            (t, lo[s], cost[s]) for t, s in zip(tasks, self.slices) if t.lm_damping
        ] if self.equality else []  # fmt: skip

        self._python_views = self._views

    def fill(self, configuration, dt: float, native: bool = False) -> None:
        """Each task writes its rows; with ``native``, only those the native rows leave."""
        for task, J, lo, hi in self._python_views if native else self._views:
            task.fill_rows(configuration, dt, J, lo, hi)

    def leave_to_native(self, tasks: set[int]) -> None:
        """The tasks (by ``id``) whose rows :class:`~wbik.cascade.native_rows.NativeRows`
        writes: :meth:`fill` with ``native`` skips them."""
        self._python_views = [v for v in self._views if id(v[0]) not in tasks]

    @property
    def has_python_tasks(self) -> bool:
        """Whether some task of the block fills its rows in Python (after
        :meth:`leave_to_native`)."""
        return bool(self._python_views)


class RowLayout:
    """The rows of a stack's levels for a robot with ``nv`` velocity coordinates.

    Attributes
    ----------
    arrays : (J, lo, hi, w)
        ``J`` (m, nv), targets or lower bounds ``lo``, upper bounds ``hi``, costs ``w``.
    blocks : list of (RowBlock, RowBlock)
        Each level's equality and inequality blocks.
    levels : list of LevelRows
        What the cascade solves (level 0's inequalities are passed as hard rows instead).
    numbered : list of (int, RowBlock)
        The non-empty blocks with their level.
    eq_offsets, in_offsets : ndarray
        Each level's first equality and inequality row (and the end), in the arrays.
    last : int
        The last level with rows (-1 if none).
    """

    def __init__(self, levels: list[list], nv: int):
        # Which tasks are equalities and which inequalities, per level, decided once.
        plan = [
            ([t for t in level if not t.is_inequality], [t for t in level if t.is_inequality])
            for level in levels
        ]

        def rows(tasks) -> int:
            return sum(int(np.count_nonzero(t.mask)) for t in tasks)

        eq_off = np.cumsum([0, *(rows(eq) for eq, _ in plan)])
        in_off = eq_off[-1] + np.cumsum([0, *(rows(ineq) for _, ineq in plan)])
        total = int(in_off[-1])
        self.arrays = (np.zeros((total, nv)), np.zeros(total), np.zeros(total), np.zeros(total))
        J, lo, hi, w = self.arrays
        self.blocks: list[tuple[RowBlock, RowBlock]] = []
        for k, (eq, ineq) in enumerate(plan):
            e, i = slice(eq_off[k], eq_off[k + 1]), slice(in_off[k], in_off[k + 1])
            b = lo[e]  # one view for lo and hi: an equality block
            self.blocks.append(
                (
                    RowBlock(eq, J[e], b, b, w[e], int(eq_off[k])),
                    RowBlock(ineq, J[i], lo[i], hi[i], w[i], int(in_off[k])),
                )
            )
        self._filled = [b for pair in self.blocks for b in pair if b.m]
        self.numbered = [(k, b) for k, pair in enumerate(self.blocks) for b in pair if b.m]
        no_rows = np.zeros((0, nv))
        self.levels: list[LevelRows] = []
        for k, (eq_block, in_block) in enumerate(self.blocks):
            C, c_lo, c_hi, wc = (
                (no_rows, _EMPTY, _EMPTY, _EMPTY)
                if k == 0
                else (in_block.J, in_block.lo, in_block.hi, in_block.cost)
            )
            self.levels.append(
                LevelRows(
                    eq_block.J, eq_block.lo, eq_block.cost, C, c_lo, c_hi, wc,
                    tasks=tuple(
                        sl
                        for task, sl in zip(eq_block.tasks, eq_block.slices)
                        if not task.constant_jacobian
                    ),
                )
            )  # fmt: skip
        self._damped = [(k, b.damped) for k, (b, _) in enumerate(self.blocks) if b.damped]
        self.damped_levels = [k for k, _ in self._damped]
        self.eq_offsets, self.in_offsets = eq_off, in_off
        last = len(self.levels) - 1
        while last >= 0 and self.levels[last].empty:
            last -= 1
        self.last = last
        self._native: NativeRows | None = None
        self._python_blocks = self._filled

    @property
    def hard(self) -> tuple[RowBlock, RowBlock]:
        """Level 0's equality and inequality blocks (the hard tasks)."""
        return self.blocks[0]

    def use_native_rows(self, robot) -> None:
        """Have the native core write the rows of the tasks it knows
        (:func:`~wbik.cascade.native_rows.takes_native_rows`) when :meth:`fill` is asked to."""
        from wbik.cascade.native_rows import NativeRows, takes_native_rows

        placed = [
            (task, rows.start)
            for block in self._filled
            for task, rows in zip(block.tasks, block.rows)
            if takes_native_rows(task)
        ]
        self._native = NativeRows(placed, robot, self.arrays[:3]) if placed else None
        native_ids = {id(task) for task, _ in placed}
        for block in self._filled:
            block.leave_to_native(native_ids)
        self._python_blocks = [b for b in self._filled if b.has_python_tasks]

    @property
    def native_rows(self) -> NativeRows | None:
        """The native rows of :meth:`use_native_rows` (``None`` when no task takes them)."""
        return self._native

    def fill(self, configuration, dt: float, native: bool = False) -> None:
        """Every task writes its rows at ``configuration`` (with ``native``, the native core
        those it knows, after :meth:`use_native_rows`); the damped levels' ``mu``."""
        native = native and self._native is not None
        if native and self._native is not None:
            self._native.fill(configuration)
        for block in self._filled:
            block.fill(configuration, dt, native)
        for k, damped in self._damped:
            mu = 0.0
            for task, r, cost in damped:
                we = cost * r
                mu += task.lm_damping * float(we @ we)
            self.levels[k].mu = mu

    @property
    def python_tasks(self) -> bool:
        """Whether some task fills its rows in Python after :meth:`use_native_rows`."""
        return bool(self._python_blocks)

    def fill_python(self, configuration, dt: float) -> None:
        """The rows of the tasks the native rows leave (after :meth:`use_native_rows`), for
        a native caller that fills the others itself; no Levenberg-Marquardt ``mu`` (a layout
        with damped levels takes :meth:`fill`)."""
        for block in self._python_blocks:
            block.fill(configuration, dt, True)

    def nonfinite_task(self):
        """The first task whose rows are not finite (``None`` if all are)."""
        for block in self._filled:
            for task, sl in zip(block.tasks, block.slices):
                J, lo, hi = block.J[sl], block.lo[sl], block.hi[sl]
                if not np.isfinite(J).all() or np.isnan(lo).any() or np.isnan(hi).any():
                    return task
        return None
