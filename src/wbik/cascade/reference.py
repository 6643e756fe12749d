"""The strict-priority cascade in NumPy: every level in order, closed form or QP.

Decision variable: the displacement ``x = dq = v dt`` (nv,). Level k solves

    min  1/2 |W_k (A_k x - b_k)|^2 + 1/2 |W_s s|^2 + eps_k/2 |x - x*_{k-1}|^2
    s.t. l_k <= C_k x - s <= u_k                       (this level's inequality rows, slack s)
         Q x = Q x*_{k-1}                              (every equality level above, compressed)
         l_j' <= C_j x <= u_j'                         (inequality levels above, at their slack)
         hard rows and box bounds lb <= x <= ub

The equality levels above are eliminated. One Householder QR of every non-last level's weighted
rows, stacked in priority order, gives each level's row basis in the free space the levels
above leave (its own columns of Q) and the free space below it (the columns after them)
(:class:`~wbik.cascade.spaces.StackedBasis`). When a level's block is rank deficient (redundant rows, a singular
configuration, rows the levels above already pin down), the levels are projected one by one
instead and each level's basis comes from a column-pivoted, rank-revealing QR with a relative
threshold (:class:`~wbik.cascade.spaces.ProjectedBasis`). Either way redundant rows and singular directions are dropped
instead of freezing a tolerance-sized residual, and lower levels never become infeasible
through drift: ``Q x = Q x*_{k-1}`` above holds by construction, x = x*_{k-1} + N z.

When the level's equality least-squares solution inside the free space satisfies every bound
and inequality row, it is the exact optimum of the QP above (a convex problem whose
unconstrained minimiser is feasible), so the QP backend is skipped for that level
(``shortcut=True``). Otherwise the backend solves the level, in the coordinates ``z``. The
compiled path of :mod:`wbik.cascade.compiled` (native) computes the same closed forms in one call.
"""

from __future__ import annotations

import numpy as np

from wbik.cascade.level_qp import solve_level_qp
from wbik.cascade.records import FEAS_TOL, CascadeResult, LevelInfo, LevelRows
from wbik.cascade.spaces import ProjectedBasis, StackedBasis
from wbik.qp.base import QPBackend

_ALL = np.logical_and.reduce  # .all() without the Python wrapper


def _rows_ok(C: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> bool:
    if C.shape[0] == 0:
        return True
    c = C @ x
    return bool(_ALL(c >= lo - FEAS_TOL) and _ALL(c <= hi + FEAS_TOL))


def _rows_hold(x, lb, ub, C, lo, hi) -> bool:
    """Whether ``x`` is inside the box and the rows ``lo <= C x <= hi`` (to ``FEAS_TOL``)."""
    return bool(_ALL(lb <= x) and _ALL(x <= ub)) and _rows_ok(C, lo, hi, x)


def solve_cascade(
    levels: list[LevelRows],
    C_hard: np.ndarray,
    lo_hard: np.ndarray,
    hi_hard: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    backends: list[QPBackend],
    *,
    damping: float = 1e-12,
    shortcut: bool = True,
    polish: bool = True,
    fallbacks: list[QPBackend] | None = None,
    qp_from: int | None = None,
) -> CascadeResult:
    """Solve the levels in order; returns the displacement and per-level information.

    ``lb <= 0 <= ub`` and ``lo_hard <= 0 <= hi_hard`` must hold, so that ``x = 0`` is feasible
    for the hard constraints and every level's QP is feasible. ``qp_from``: a level already
    known to need its QP (the compiled closed form found its solution infeasible); when it is
    the last level, or the stacked bases apply, its closed-form candidate is not recomputed.

    Each level's closed-form candidate lives in the free space left by the levels above: it
    solves its damped least squares on the orthonormal basis of its own projected row space,
    which a non-last level then freezes (see :class:`~wbik.cascade.spaces.StackedBasis` and :class:`~wbik.cascade.spaces.ProjectedBasis`). The
    step so has no component along frozen rows nor along directions no task spans.
    """
    n = lb.shape[0]
    x = np.zeros(n)
    C_all, lo_all, hi_all = C_hard, lo_hard, hi_hard
    infos: list[LevelInfo] = []
    last = len(levels) - 1
    while last >= 0 and levels[last].empty:
        last -= 1
    WAs = [lev.w[:, None] * lev.A if lev.A.shape[0] else lev.A for lev in levels]
    space = StackedBasis.try_build(WAs, last, n) or ProjectedBasis(n)
    moved = False
    for k, lev in enumerate(levels):
        if lev.empty:
            infos.append(LevelInfo("empty"))
            continue
        me, mi = lev.A.shape[0], lev.C.shape[0]
        eps = damping + lev.mu
        WA = WAs[k]
        x_try = x
        known_qp = k == qp_from and (k == last or isinstance(space, StackedBasis))
        if me and space.free(k) and not known_qp:
            r = lev.w * (lev.b - lev.A @ x) if moved else lev.w * lev.b
            step = space.candidate(k, WA, r, eps, k == last)
            if step is not None:
                x_try = x + step
        if (
            shortcut
            and not known_qp
            and _rows_hold(x_try, lb, ub, C_all, lo_all, hi_all)
            and (mi == 0 or _rows_ok(lev.C, lev.lo, lev.hi, x_try))
        ):
            x_new = x_try
            info = LevelInfo("closed_form")
        else:
            x_new, info = solve_level_qp(
                lev, WA, eps, x, space.basis(k), C_all, lo_all, hi_all, lb, ub, backends[k],
                polish, fallbacks[k] if fallbacks else None,
            )  # fmt: skip
        if k < last:
            info.rank = space.freeze(k) if me else 0
            if mi:
                c = lev.C @ x_new
                C_all = np.vstack([C_all, lev.C])
                lo_all = np.concatenate([lo_all, np.minimum(lev.lo, c)])
                hi_all = np.concatenate([hi_all, np.maximum(lev.hi, c)])
        x = x_new
        moved = True
        infos.append(info)
    return CascadeResult(np.minimum(np.maximum(x, lb), ub), infos)
