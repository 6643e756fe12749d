"""The compiled closed-form cascade: the common step (every level's closed form feasible) in
one compiled call (:func:`wbik.cascade.kernel.closed_form`), behind one entry, :meth:`CompiledCascade.solve`.

The equality rows above the last level are weighted and factorised here (one Householder QR by
LAPACK, in preallocated buffers); the kernel then computes each level's closed form in the
free space, checks it against the box and the inequality rows, and writes the default joint
box when asked. When some level needs more (a QP, rank-revealing pivots), the NumPy cascade
(:func:`wbik.cascade.solve_cascade`) takes over.
"""

from __future__ import annotations

import enum

import numpy as np
from scipy.linalg import lapack as _lapack

from wbik.cascade.layout import RowLayout
from wbik.cascade.records import CascadeResult, LevelInfo


class KernelCode(enum.IntEnum):
    """The kernel's return codes (kept here so that importing wbik does not import numba):
    ``DONE``, or ``INFEASIBLE - k`` when level k's closed form is infeasible, or ``k >= 0``
    when level k's rows need the NumPy cascade."""

    DONE = -1
    INFEASIBLE = -2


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
        last = layout.last
        self._meta = np.array([L, last, *layout.eq_offsets, *layout.in_offsets], dtype=np.int64)
        m = int(layout.eq_offsets[last]) if last >= 0 else 0
        self._m_above = m
        self._w_above = layout.arrays[3][:m, None]
        self._WA_above = np.zeros((m, n))
        self._Qfull = np.zeros((n, n), order="F")
        self._qr_dummy = np.zeros((n, 0), order="F")
        self._box_lim = np.vstack([robot.lower, robot.upper])
        self._box_idx = np.vstack([robot.limited_q, robot.limited_v]).astype(np.int64)
        self._box_params = np.zeros(3)
        self._eps = np.zeros(L)
        self._empty = [lev.empty for lev in layout.levels]
        self._last_ranks: list[int] | None = None
        self._infos: list[LevelInfo] = []
        self._kernel = None

    @property
    def applies(self) -> bool:
        """Whether the closed form can hold at all: fewer equality rows above the last level
        than velocity coordinates (else some level has no freedom, a NumPy case)."""
        return self._m_above < self._Qfull.shape[0]

    def solve(self, configuration, dt, lb, ub, damping, box=None):
        """The compiled cascade at ``configuration``.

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
        m, n = self._m_above, lb.shape[0]
        Q, qr = self._Qfull, self._qr_dummy
        if m:
            np.multiply(layout.arrays[0][:m], self._w_above, out=self._WA_above)
            # In place: the transposed C-order block is Fortran-ordered, as LAPACK wants it.
            qr, tau, _, info = _lapack.dgeqrf(self._WA_above.T, lwork=64 * n, overwrite_a=1)
            Q[:, :m] = qr
            Q, _, _ = _lapack.dorgqr(Q, tau, lwork=64 * n, overwrite_a=1)
        if self._kernel is None:
            from wbik.cascade import kernel  # numba loads on the first step, not on `import wbik`

            self._kernel = kernel
        params = self._box_params
        if box is not None:
            params[0] = 1.0
            params[1], params[2] = box
        else:
            params[0] = 0.0
        code, x, ranks, outside = self._kernel.closed_form(
            *layout.arrays, self._meta, eps, lb, ub, configuration.q, self._box_lim,
            self._box_idx, configuration.robot.velocity_limit, params, Q.T, qr.T,
        )  # fmt: skip
        if code != KernelCode.DONE:
            qp_from = KernelCode.INFEASIBLE - code if code <= KernelCode.INFEASIBLE else None
            return None, qp_from, bool(outside)
        ranks = ranks.tolist()
        if ranks != self._last_ranks:  # the reports of a closed-form step, reused while equal
            self._last_ranks = ranks
            self._infos = [
                LevelInfo("empty") if empty else LevelInfo("closed_form", rank=rank)
                for empty, rank in zip(self._empty, ranks)
            ]
        return CascadeResult(x, list(self._infos)), None, bool(outside)
