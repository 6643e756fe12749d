"""The common step in one native call (:class:`wbik.native.StepKernel`, ``src/native/step.cpp``).

When the joint box is the default pair and the closed form is compiled, one call fills the
built-in tasks' rows (the others are filled in Python first), writes the box, solves the
closed-form cascade, tests smoothing rule 3's trigger (and solves again with rule 3 on when it
fires), checks what a step's status needs, refines the hard tasks and copies what its report
keeps; with ProxQP it also solves a level's QP when the box or inequality rows stop its
closed form. Its
flags (:class:`StepFlag`) say what it found; whenever a step needs more than it did (a QP it
does not solve or certify, a joint outside its limits to name, hard tasks not held or refined
in Python, a non-finite answer), :meth:`wbik.Solver.step` goes on in Python from what it
wrote. The step is the same either way:
``tests/cascade/test_native_step.py`` holds it to the NumPy reference.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from wbik import native
from wbik.cascade.compiled import CompiledCascade
from wbik.cascade.layout import RowLayout
from wbik.cascade.records import LevelInfo
from wbik.refinement import MAX_ITERATIONS, ContactRefinement


class StepFlag(enum.IntFlag):
    """What :meth:`NativeStep.run` found (``src/native/step.hpp``); the hot path tests the
    plain ``int`` constants below, as an ``IntFlag`` operation costs microseconds."""

    OUTSIDE = native.STEP_OUTSIDE  # the box found a joint outside its limits
    REVERSED = native.STEP_REVERSED  # rule 3's trigger fired
    RESOLVED = native.STEP_RESOLVED  # ... and the step was solved again with rule 3 on
    TRUSTED = native.STEP_TRUSTED  # rule 3 acted on some level
    NON_FINITE = native.STEP_NON_FINITE  # dq is not finite
    HARD_OUTSIDE = native.STEP_HARD_OUTSIDE  # a hard inequality is violated at the start
    NOT_HELD = native.STEP_NOT_HELD  # the hard equalities are not held to the tolerance
    REFINED = native.STEP_REFINED  # the contact refinement ran natively: out holds its step
    HANDED_OVER = native.STEP_HANDED_OVER  # the contact refinement needs Python's
    OFF_AFTER_STEP = native.STEP_OFF_AFTER_STEP  # a refined hard task is off at q + dq


OUTSIDE: int = StepFlag.OUTSIDE.value
HANDED_OVER: int = StepFlag.HANDED_OVER.value
REVERSED: int = StepFlag.REVERSED.value
RESOLVED: int = StepFlag.RESOLVED.value
TRUSTED: int = StepFlag.TRUSTED.value
REFINED: int = StepFlag.REFINED.value
#: Flags under which the step's status is not plainly "ok": Python goes on from the kernel's work.
NOT_PLAIN: int = (
    StepFlag.OUTSIDE
    | StepFlag.NON_FINITE
    | StepFlag.HARD_OUTSIDE
    | StepFlag.NOT_HELD
    | StepFlag.HANDED_OVER
    | StepFlag.OFF_AFTER_STEP
).value
#: The closed form's code of a step it completed.
DONE: int = native.DONE


class NativeStep:
    """The native step of one solver binding: a layout, its compiled cascade, a robot.

    Parameters
    ----------
    layout : RowLayout
        Without damped levels (their ``mu`` is computed from the filled rows in Python).
    compiled : CompiledCascade
        The layout's compiled closed form.
    robot : Robot
    lb, ub : ndarray
        The solver's box, which the kernel writes.
    smoothing : Smoothing
    refinement : ContactRefinement
        The solver's contact refinement: the kernel runs it when its tasks all have native
        rows (:attr:`~wbik.refinement.ContactRefinement.native_tasks`).
    """

    def __init__(
        self, layout: RowLayout, compiled: CompiledCascade, robot: Any,
        lb: np.ndarray, ub: np.ndarray, smoothing: Any, refinement: ContactRefinement,
    ) -> None:  # fmt: skip
        self._layout = layout
        self._compiled = compiled
        self._rows = layout.native_rows
        self._python_tasks = layout.python_tasks
        self.reversal = smoothing.trust_region == "after_reversal"
        self.smoothing = smoothing
        self.detailed = smoothing.threshold > 0.0
        refined = refinement.native_tasks if self._rows is not None else None
        #: Whether the kernel refines the hard tasks itself (else Python must, if asked).
        self.refines = bool(refined)
        self._refined_tasks = list(layout.hard[0].tasks) if refined else []
        self._kernel = compiled.step_kernel(
            self._rows.task_rows if self._rows is not None else None, lb, ub, robot,
            self.reversal, refined or [], MAX_ITERATIONS,
        )  # fmt: skip

        self._kernel.set_smoothing(smoothing.threshold, smoothing.null_space)
        self._size = self._kernel.out_size
        n, nq = robot.nv, robot.nq
        m = layout.arrays[0].shape[0]
        L = len(layout.levels)
        self.n = n
        # Where each copy sits in the kernel's `out` (src/native/step.hpp).
        self.bounds_at = (2 * n, 3 * n, 4 * n)
        self.q_at = (4 * n, 4 * n + nq)
        rows = 4 * n + nq
        self.rows_at = (rows, rows + m, rows + 2 * m, rows + 3 * m)
        self.levels_at = rows + 3 * m, L
        self.residuals_at = rows + 3 * m + 5 * L
        self._box: tuple | None = None
        self._qp_eps: float | None = None

    def run(
        self, configuration: Any, dt: float, vdt: float, margin: float, trust: bool,
        damping: float, tolerance: float, box: tuple | None, refine: bool,
    ) -> tuple[int, int, np.ndarray, tuple | None]:  # fmt: skip
        """One step at ``configuration``: velocity bound ``vdt`` (scale times dt) and
        position margin ``margin`` of the default pair, rule 3 on with ``trust``, ``box`` the
        previous step's ``(dq, lb, ub)`` (``None``: none yet, or of another shape); with
        ``refine`` (and
        :attr:`refines`), the contact refinement of a step whose checks passed.

        Returns ``(code, flags, out, box)``: the closed form's code
        (:class:`~wbik.cascade.compiled.KernelCode`), the :class:`StepFlag` bits, the array
        holding the step and the report's copies (``out[n:2n]`` is ``dq``), and the box
        triple the kernel kept this step's in (new when ``box`` was ``None`` or of another
        shape).
        """
        have_prev = False
        if self.reversal:
            have_prev = box is not None and box[0].shape[0] == self.n
            if not have_prev:
                box = (np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
            if box is not self._box:
                self._kernel.keep_box_in(*box)  # type: ignore[misc]
                self._box = box
        self._compiled.set_damping(damping)
        eps = self._compiled.level_qp_eps  # the native level QP as the cascade has it
        if eps != self._qp_eps:
            self._kernel.set_level_qp(eps is not None, eps or 0.0)
            self._qp_eps = eps
        if self._python_tasks:
            self._layout.fill_python(configuration, dt)
        if self._rows is not None:
            self._rows.set_targets()
        out = np.empty(self._size)
        code, flags = self._kernel.step(
            configuration.q, dt, vdt, margin, trust, have_prev, tolerance, refine, out
        )
        return code, flags, out, box

    def residuals(self, out: np.ndarray) -> dict[str, float]:
        """Each refined hard task's error at ``q + dq`` (its name: the residual), from the
        ``out`` of a step the kernel refined (:data:`REFINED`)."""
        tasks = [t.name for t in self._refined_tasks if t.gain > 0]
        at = self.residuals_at
        return dict(zip(tasks, out[at : at + len(tasks)].tolist()))

    def copies(self, out: np.ndarray, measured: dict | None, numbered) -> tuple:
        """What a report keeps of a step, as :class:`~wbik.StepResult` reads it:
        ``((numbered, J dq, lo, hi, measured), (lb, ub), q)``, views of its ``out``
        (``measured``: :meth:`residuals` of a refined step, taken at the step)."""
        r, b, q = self.rows_at, self.bounds_at, self.q_at
        snapshot = (numbered, out[r[0] : r[1]], out[r[1] : r[2]], out[r[2] : r[3]], measured)
        return snapshot, (out[b[0] : b[1]], out[b[1] : b[2]]), out[q[0] : q[1]]

    def levels(self, out: np.ndarray, trust: bool) -> list[LevelInfo]:
        """The level reports of a step that is done, from its ``out``."""
        at, L = self.levels_at
        ranks, sigma, added, trusted, qp_iters = out[at : at + 5 * L].reshape(5, L)
        return self._compiled.levels(
            ranks, sigma, added, trusted, qp_iters, self.detailed or trust, cache=False
        )
