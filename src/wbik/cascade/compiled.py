"""The compiled closed-form cascade: the common step (every level's closed form feasible) in
one call into the native core (``ClosedForm`` of :mod:`wbik.native`, ``src/native/closed_form.cpp``),
behind one entry, :meth:`CompiledCascade.solve`.

The native code writes the default joint box when asked, factorises the weighted equality rows
above the last level (one Householder QR), computes each level's closed form in the free space
and checks it against the box and the inequality rows, with the thresholds of
:mod:`wbik.cascade.records`; with ProxQP, a level that fails the check goes to its QP there
(``src/native/level_qp.cpp``). When some level needs more (a QP not certified, rank-revealing
pivots), the NumPy cascade (:func:`wbik.cascade.solve_cascade`) takes over: the step is the
same (a QP level's, the same optimum; ``tests/cascade/test_compiled.py`` and
``tests/cascade/test_native_step.py`` compare the two), only the time differs.
"""

from __future__ import annotations

import enum

import numpy as np

from wbik import native
from wbik.cascade.layout import RowLayout
from wbik.cascade.records import (
    DEGENERACY_RELAX,
    FEAS_TOL,
    RANK_RTOL,
    START_TOL,
    CascadeResult,
    LevelInfo,
)
from wbik.cascade.smoothing import REVERSAL_SWING
from wbik.limits import OUTSIDE_TOL
from wbik.qp import polish
from wbik.qp.proxqp_backend import (
    PROXQP_EPS_FLOOR,
    PROXQP_INFEASIBILITY_EPS,
    PROXQP_MAX_ITER,
    PROXQP_MAX_ITER_IN,
)

#: The report's status of a level whose QP the native core solved and certified.
NATIVE_QP_STATUS = "PROXQP_SOLVED+polished (native)"


class KernelCode(enum.IntEnum):
    """The native closed form's return codes: ``DONE``, or ``INFEASIBLE - k`` when level k's
    closed form is infeasible, or ``k >= 0`` when level k's rows need the NumPy cascade."""

    DONE = native.DONE
    INFEASIBLE = native.INFEASIBLE


def handed_over(code: int) -> int | None:
    """The level found infeasible in closed form, from a code other than ``DONE`` (it goes
    straight to its QP), or ``None`` (the NumPy cascade decides from the first level)."""
    return KernelCode.INFEASIBLE - code if code <= KernelCode.INFEASIBLE else None


class CompiledCascade:
    """The compiled closed form of one :class:`~wbik.cascade.layout.RowLayout` on one robot.

    Parameters
    ----------
    layout : RowLayout
    robot : Robot
        For the limited coordinates of the default joint box.
    """

    def __init__(self, layout: RowLayout, robot):
        self.layout = layout
        n = robot.nv
        L = len(layout.levels)
        meta = [L, layout.last, *map(int, layout.eq_offsets), *map(int, layout.in_offsets)]
        box_lim = np.ascontiguousarray(np.vstack([robot.lower, robot.upper]), dtype=float)
        box_idx = np.ascontiguousarray(np.vstack([robot.limited_q, robot.limited_v]), np.int64)
        # The equality rows [start, stop) of each task the smoothing examines, flattened.
        task_off = [
            int(off) + bound for off, lev in zip(layout.eq_offsets, layout.levels)
            for sl in lev.tasks for bound in (sl.start, sl.stop)
        ]  # fmt: skip
        self._native = native.ClosedForm(
            meta, n, box_lim, box_idx, rank_rtol=RANK_RTOL, feas_tol=FEAS_TOL,
            outside_tol=OUTSIDE_TOL, task_off=task_off,
        )  # fmt: skip
        # The native level QPs: ProxQP with the Python backend's settings, polished with
        # the Python polish's thresholds (wbik.qp.proxqp_backend, wbik.qp.polish).
        self._native.set_level_qp(
            PROXQP_MAX_ITER, PROXQP_MAX_ITER_IN, PROXQP_INFEASIBILITY_EPS, *polish.ACTIVE_TOLS,
            polish.DUAL_ACTIVE_RTOL, polish.FEAS_TOL, polish.KKT_RTOL, DEGENERACY_RELAX,
        )  # fmt: skip
        self._qp_eps: float | None = None
        self._eps_damping: float | None = None
        self._n = n
        self._box_params = np.zeros(8)
        self._params_key: tuple | None = None
        self._eps = np.zeros(L)
        self._ranks = np.zeros(L, dtype=np.int64)
        self._sigma = np.zeros(L)
        self._added = np.zeros(L)
        self._trusted = np.zeros(L, dtype=np.int64)
        self._qp_iters = np.zeros(L, dtype=np.int64)
        self._empty = [lev.empty for lev in layout.levels]
        self._last_ranks: list[int] | None = None
        self._infos: list[LevelInfo] = []

    @property
    def applies(self) -> bool:
        """Whether the closed form can hold at all: fewer equality rows above the last level
        than velocity coordinates (else some level has no freedom, a NumPy case)."""
        return self._native.rows_above_last < self._n

    def use_level_qp(self, eps: float | None) -> None:
        """Solve the level QPs natively (ProxQP to ``eps``, then polished and certified) when
        a level's closed form is stopped by the box or inequality rows; ``None``: leave them
        to the NumPy cascade."""
        self._qp_eps = None if eps is None else max(float(eps), PROXQP_EPS_FLOOR)

    @property
    def level_qp_eps(self) -> float | None:
        """ProxQP's ``eps`` for the native level QP (floored as the Python backend floors it),
        or ``None`` when it is off (:meth:`use_level_qp`)."""
        return self._qp_eps

    def reset_level_qp(self) -> None:
        """Forget the native level QP's warm start."""
        self._native.reset_level_qp()

    def smoothing_of(self, k: int) -> tuple[float | None, float, bool]:
        """Level ``k``'s smoothing as the last :meth:`solve` found it: ``(sigma_min or None,
        added damping, rule 3 acted)``. For the level it handed to its QP (``qp_from``), the
        native code had applied every rule before the box stopped it: the NumPy cascade takes
        these instead of working them out again."""
        sigma = float(self._sigma[k])
        return (sigma if sigma >= 0.0 else None), float(self._added[k]), bool(self._trusted[k])

    def solve(self, configuration, dt, lb, ub, damping, box=None, smoothing=None, trust=False):
        """The compiled cascade at ``configuration``.

        ``smoothing``: a :class:`~wbik.cascade.smoothing.Smoothing`, whose rules the native
        code applies (rule 3 with ``trust``, the solver's state for it).

        Returns ``(result, qp_from, outside)``: ``result`` the cascade's step, or ``None`` when
        the NumPy cascade must run, ``qp_from`` then the level found infeasible in closed form
        (it goes straight to its QP; ``None`` if unknown). With ``box = (scale dt, margin)``,
        the default joint box is written into ``lb``, ``ub`` first; ``outside`` says a joint
        was outside its limits (the caller names it).
        """
        layout = self.layout
        eps = self._eps
        eps.fill(damping)
        for k in layout.damped_levels:
            eps[k] += layout.levels[k].mu
        self._eps_damping = None  # (written here: set_damping writes it again)
        threshold = smoothing.threshold if smoothing is not None else 0.0
        key = (
            box, threshold, smoothing.null_space if smoothing is not None else 0.0, trust,
            self._qp_eps,
        )  # fmt: skip
        if key != self._params_key:  # written when they change (a NumPy item costs ~1 us)
            self._params_key = key
            self._box_params[:] = (
                1.0 if box is not None else 0.0,
                *(box if box is not None else (0.0, 0.0)),
                threshold,
                key[2],
                1.0 if trust else 0.0,
                1.0 if self._qp_eps is not None else 0.0,
                self._qp_eps or 0.0,
            )
        params = self._box_params
        x = np.empty(self._n)  # a new array each step: the result keeps it
        J, lo, hi, w = layout.arrays
        code, outside = self._native.solve(
            J, lo, hi, w, eps, lb, ub, configuration.q, configuration.robot.velocity_limit,
            params, x, self._ranks, self._sigma, self._added, self._trusted, self._qp_iters,
        )  # fmt: skip
        if code != KernelCode.DONE:
            return None, handed_over(code), outside
        detailed = threshold > 0.0 or trust
        return (
            CascadeResult(
                x,
                self.levels(
                    self._ranks,
                    self._sigma,
                    self._added,
                    self._trusted,
                    self._qp_iters,
                    detailed,
                ),
            ),
            None,
            outside,
        )

    def levels(
        self, ranks, sigma, added, trusted, qp_iters, detailed: bool, cache: bool = True
    ) -> list[LevelInfo]:
        """The level reports of a compiled cascade that is done, from its per-level outputs
        (``detailed``: with smoothing's figures, else the shared reports; a level the native
        QP solved reports it, with its iterations). ``cache=False`` leaves the shared reports
        alone (a report built after its step, maybe on another thread)."""
        rank_list = [int(r) for r in ranks.tolist()]
        infos = self._infos
        if rank_list != self._last_ranks:  # the reports' shape, reused while the ranks are equal
            infos = [
                LevelInfo("empty") if empty else LevelInfo("closed_form", rank=rank)
                for empty, rank in zip(self._empty, rank_list)
            ]
            if cache:
                self._last_ranks, self._infos = rank_list, infos
        iters = [int(i) for i in qp_iters.tolist()]
        if not detailed and max(iters) < 0:  # nothing per step
            return list(infos)
        return [
            LevelInfo(
                "qp" if it >= 0 else i.method, NATIVE_QP_STATUS if it >= 0 else "",
                max(it, 0), i.rank, s if s >= 0.0 else None, a, t != 0,
            )
            for i, s, a, t, it in zip(infos, sigma.tolist(), added.tolist(), trusted.tolist(), iters)
        ]  # fmt: skip

    def set_damping(self, damping: float) -> None:
        """Every level's damping for :meth:`step_kernel`'s steps (a layout without damped
        levels: :meth:`solve` writes it with their ``mu`` otherwise), written when it
        changed since this or :meth:`solve` wrote it."""
        if damping != self._eps_damping:
            self._eps.fill(damping)
            self._eps_damping = damping

    def step_kernel(
        self, rows, lb: np.ndarray, ub: np.ndarray, robot, reversal: bool, refine: list[int],
        max_iterations: int,
    ):  # fmt: skip
        """A :class:`wbik.native.StepKernel` that works in this cascade's arrays, the layout's
        rows and the box ``lb``, ``ub`` (:mod:`wbik.cascade.native_step`); ``rows`` the
        layout's :class:`wbik.native.TaskRows` or ``None``; ``reversal``: rule 3's trigger
        (smoothing's ``trust_region == "after_reversal"``); ``refine``: the native indices
        of the hard tasks it refines, at most ``max_iterations`` times."""
        layout = self.layout
        J, lo, hi, w = layout.arrays
        eq0, hard = layout.hard
        e0, i0 = int(layout.eq_offsets[0]), int(layout.in_offsets[0])
        return native.StepKernel(
            rows, self._native, J, lo, hi, w, self._eps, lb, ub, robot.velocity_limit,
            self._ranks, self._sigma, self._added, self._trusted, self._qp_iters, robot.nq,
            (e0, e0 + eq0.m, i0, i0 + hard.m), reversal, REVERSAL_SWING, START_TOL, refine,
            max_iterations,
        )  # fmt: skip
