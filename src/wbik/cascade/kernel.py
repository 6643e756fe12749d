"""The cascade's closed-form path, compiled (numba): one call per step instead of dozens.

:func:`closed_form` computes what :func:`wbik.cascade.solve_cascade` computes when every level's
damped least-squares solution is feasible and every level's rows are well conditioned (the
common control step), with the same thresholds. It returns at the first level where that does
not hold, and the solver then runs :func:`~wbik.cascade.solve_cascade` (QP levels, rank-deficient
or pivoted rows) from the start: the answer never depends on whether this path was taken,
only the time does (``tests/test_kernel.py`` compares the two).

The maths is that of :class:`wbik.cascade.spaces.StackedBasis`: one Householder QR of every non-last level's
weighted rows, ``[W_0 A_0; ...; W_{L-1} A_{L-1}]^T = Q R``; level k solves its damped least
squares on its own columns of ``Q``; the last level works in the coordinates of the remaining
columns (the free space), by Cholesky when its rows span it, else on its row basis.

Compiled on first use and cached on disk (``cache=True``): seconds once per install
(:func:`wbik.warm_up` compiles them all up front). The collision rows' kernels are in
:mod:`wbik.collision.kernels`, the manipulability's in
:mod:`wbik.tasks.manipulability_kernel`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from wbik.cascade.records import FEAS_TOL, RANK_RTOL
from wbik.limits import OUTSIDE_TOL
from wbik.linalg_kernels import FASTMATH, cho_solve, cholesky

#: Return codes of :func:`closed_form` besides a level index k >= 0 (the level's rows need the
#: NumPy cascade: rank-revealing pivots): every level solved, or ``INFEASIBLE - k`` when level
#: k's closed-form solution leaves the box or its inequality rows (the level needs a QP).
DONE = -1
INFEASIBLE = -2


@njit(cache=True)
def _dls_small(C, r, eps):
    """``(C^T C + eps I)^-1 C^T r`` by Cholesky, for a full-column-rank ``C``."""
    H = C.T @ C
    for i in range(H.shape[0]):
        H[i, i] += eps
    if not cholesky(H):
        return np.zeros(0), False
    return cho_solve(H, C.T @ r), True


@njit(cache=True, fastmath=FASTMATH)
def _feasible(x, lb, ub, C, lo, hi, start, stop):
    """Box exactly; rows ``start:stop`` of ``C`` to ``FEAS_TOL``."""
    for i in range(x.size):
        if x[i] < lb[i] or x[i] > ub[i]:
            return False
    for i in range(start, stop):
        c = 0.0
        for j in range(x.size):
            c += C[i, j] * x[j]
        if c < lo[i] - FEAS_TOL or c > hi[i] + FEAS_TOL:
            return False
    return True


@njit(cache=True)
def _max_abs(A):
    top = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            v = abs(A[i, j])
            if v > top:
                top = v
    return top


@njit(cache=True)
def _default_box(q, box_lim, box_idx, vlim, params, lb, ub):
    """The default limit pair into ``lb``, ``ub`` (as :func:`wbik.limits.write_default_pair`);
    True when some joint starts outside its limits (the caller then names them)."""
    vdt, margin = params[1], params[2]
    for i in range(lb.size):
        ub[i] = vlim[i] * vdt
        lb[i] = -ub[i]
    outside = False
    for k in range(box_idx.shape[1]):
        qk = q[box_idx[0, k]]
        lo = box_lim[0, k] - qk + margin
        hi = box_lim[1, k] - qk - margin
        if lo > OUTSIDE_TOL or hi < -OUTSIDE_TOL:
            outside = True
        i = box_idx[1, k]
        lb[i] = max(lb[i], min(lo, 0.0))
        ub[i] = min(ub[i], max(hi, 0.0))
    return outside


@njit(cache=True)
def closed_form(J, lo, hi, w, meta, eps, lb, ub, q, box_lim, box_idx, vlim, params, Qt, Rt):
    """The box (optionally) and the closed-form cascade; returns ``(code, x, ranks, outside)``.

    ``code`` is :data:`DONE` when every level was solved in closed form (``x`` is the step,
    clipped to the box, ``ranks[k]`` the rank each non-last level froze), ``INFEASIBLE - k``
    when level k's closed-form solution is not feasible, else the index of the first level
    whose rows this path does not handle (``x`` is then meaningless).

    Rows: ``J``, ``lo``, ``hi``, ``w`` hold every level's equality rows (target ``lo``, cost
    ``w``) then every level's inequality rows (bounds ``lo``, ``hi``). ``meta`` is
    ``[L, last, eq_off[0..L], in_off[0..L]]`` (row offsets into ``J``), ``last`` the last level
    with rows; level 0's inequality rows are the hard ones (clipped so that x = 0 holds them).
    With ``params[0] == 1`` the default limit pair is written into ``lb``, ``ub`` first, from
    ``q`` and the limited coordinates (``box_lim`` lower/upper, ``box_idx`` q/v indices,
    ``vlim`` velocity limits, ``params[1:]`` = scale dt, margin); else ``lb``, ``ub`` are given.
    With ``m = eq_off[last] > 0`` equality rows above the last level, ``Rt`` (m, n) is the
    transpose of LAPACK's Householder QR of their weighted transpose (R's diagonal is read) and
    ``Qt`` (n, n) the transpose of the completed orthogonal factor (its rows are the basis
    vectors: row slices stay contiguous); else both are unused. Both are passed C-ordered
    whatever m, so that one compiled specialisation serves every stack.
    """
    n = J.shape[1]
    L = meta[0]
    last = meta[1]
    eq_off = meta[2 : 3 + L]
    in_off = meta[3 + L : 4 + 2 * L]
    outside = False
    if params[0] != 0.0:
        outside = _default_box(q, box_lim, box_idx, vlim, params, lb, ub)
    ranks = np.zeros(L, dtype=np.int64)
    x = np.zeros(n)
    if last < 0:
        return DONE, x, ranks, outside
    me_all = eq_off[L]
    WA = np.empty((me_all, n))
    for i in range(me_all):
        for j in range(n):
            WA[i, j] = w[i] * J[i, j]
    wb = w[:me_all] * lo[:me_all]
    lo_w = lo.copy()  # inequality bounds, hard ones clipped, frozen ones widened
    hi_w = hi.copy()
    for i in range(in_off[0], in_off[1]):
        lo_w[i] = min(lo_w[i], 0.0)
        hi_w[i] = max(hi_w[i], 0.0)
    m = eq_off[last]  # equality rows above the last level
    if m >= n:
        return 0, x, ranks, outside
    for k in range(last):
        a, b = eq_off[k], eq_off[k + 1]
        if b > a:
            # Rank of each level's block from its QR pivots, relative to its unprojected rows
            # below the first block (as wbik.cascade.spaces.StackedBasis decides).
            top = _max_abs(WA[a:b]) if a > 0 else 0.0
            low = np.inf
            for i in range(a, b):
                v = abs(Rt[i, i])
                top = max(top, v)
                low = min(low, v)
            if low <= 1e3 * RANK_RTOL * top:
                return k, x, ranks, outside
    for k in range(last + 1):
        a, b = eq_off[k], eq_off[k + 1]
        if b > a:
            r = wb[a:b] - WA[a:b] @ x
            if k < last:
                Qk = Qt[a:b].T
                y, ok = _dls_small(WA[a:b] @ Qk, r, eps[k])
                if not ok:
                    return k, x, ranks, outside
                x = x + Qk @ y
                ranks[k] = b - a
            else:
                d = n - m
                # The free space: the columns of Q after the frozen ones (all of R^n if none).
                ref = _max_abs(WA[a:b]) if m > 0 else 0.0
                me = b - a
                if me >= d:
                    if m > 0:
                        M = WA[a:b] @ Qt[m:].T
                        H = M.T @ M
                        rhs = M.T @ r
                    else:  # no frozen rows: the level's own rows, no copy
                        H = WA[a:b].T @ WA[a:b]
                        rhs = WA[a:b].T @ r
                    for i in range(d):
                        H[i, i] += eps[k]
                    if not cholesky(H):
                        return k, x, ranks, outside
                    low, high = np.inf, 0.0
                    for i in range(d):
                        low = min(low, H[i, i])
                        high = max(high, H[i, i])
                    if low * low <= 1e-6 * max(high * high, ref * ref):
                        return k, x, ranks, outside
                    z = cho_solve(H, rhs)
                else:
                    # Fewer rows than free directions: its row basis (rank-revealing) is the
                    # NumPy cascade's job.
                    return k, x, ranks, outside
                x = x + (Qt[m:].T @ z if m > 0 else z)
        if not _feasible(x, lb, ub, J, lo_w, hi_w, in_off[0], in_off[k + 1]):
            return INFEASIBLE - k, x, ranks, outside
        if 0 < k < last:
            for i in range(in_off[k], in_off[k + 1]):
                c = J[i] @ x
                lo_w[i] = min(lo_w[i], c)
                hi_w[i] = max(hi_w[i], c)
    for i in range(n):
        x[i] = min(max(x[i], lb[i]), ub[i])
    return DONE, x, ranks, outside
