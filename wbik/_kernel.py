"""The hot paths, compiled (numba): one call per step instead of dozens.

* :func:`closed_form`: the cascade's closed-form path (below).
* :func:`manipulability_gradient`: Yoshikawa's index and its gradient
  (:mod:`wbik.tasks.manipulability_task`).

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
:mod:`wbik.collision.kernels`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from wbik.cascade.records import FEAS_TOL, RANK_RTOL
from wbik.limits import _OUTSIDE_TOL

#: Return codes of :func:`closed_form` besides a level index k >= 0 (the level's rows need the
#: NumPy cascade: rank-revealing pivots): every level solved, or ``INFEASIBLE - k`` when level
#: k's closed-form solution leaves the box or its inequality rows (the level needs a QP).
DONE = -1
INFEASIBLE = -2
#: Reassociation and fused multiply-add let the dot-product loops vectorise; NaN and inf keep
#: their IEEE meaning (no "nnan"/"ninf"), which the solver's non-finite checks rely on.
_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST)
def _cholesky(H):
    """In-place lower Cholesky factor of the SPD matrix ``H``; False when a pivot is <= 0."""
    k = H.shape[0]
    for j in range(k):
        s = H[j, j]
        for p in range(j):
            s -= H[j, p] * H[j, p]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        H[j, j] = d
        for i in range(j + 1, k):
            t = H[i, j]
            for p in range(j):
                t -= H[i, p] * H[j, p]
            H[i, j] = t / d
    return True


@njit(cache=True, fastmath=_FAST)
def _cho_solve(L, b):
    """Solve ``L L^T y = b`` with the lower factor ``L``."""
    k = b.size
    y = b.copy()
    for i in range(k):
        t = y[i]
        for p in range(i):
            t -= L[i, p] * y[p]
        y[i] = t / L[i, i]
    for i in range(k - 1, -1, -1):
        t = y[i]
        for p in range(i + 1, k):
            t -= L[p, i] * y[p]
        y[i] = t / L[i, i]
    return y


@njit(cache=True)
def _dls_small(C, r, eps):
    """``(C^T C + eps I)^-1 C^T r`` by Cholesky, for a full-column-rank ``C``."""
    H = C.T @ C
    for i in range(H.shape[0]):
        H[i, i] += eps
    if not _cholesky(H):
        return np.zeros(0), False
    return _cho_solve(H, C.T @ r), True


@njit(cache=True, fastmath=_FAST)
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
        if lo > _OUTSIDE_TOL or hi < -_OUTSIDE_TOL:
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
                    if not _cholesky(H):
                        return k, x, ranks, outside
                    low, high = np.inf, 0.0
                    for i in range(d):
                        low = min(low, H[i, i])
                        high = max(high, H[i, i])
                    if low * low <= 1e-6 * max(high * high, ref * ref):
                        return k, x, ranks, outside
                    z = _cho_solve(H, rhs)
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


@njit(cache=True, fastmath=_FAST)
def _weight_matrix(Jr, chol_rtol, M):
    r"""``w`` and ``M`` (written into ``M``, shape of ``Jr``) with ``dw = <M, dJr>_F`` for the
    (m, k) rows ``Jr`` of a Jacobian: :math:`w = \sqrt{\det(J J^T)}`, ``M = w (J^+)^T`` by a
    Cholesky solve of the Gram matrix at full rank, else :math:`\sum_i (\prod_{l \ne i}
    \sigma_l) u_i v_i^T` from the SVD (near a singularity: no 1/sigma)."""
    m, k = Jr.shape
    wide = m <= k
    B = Jr if wide else Jr.T  # (g, c): solve G x = B[:, c], G = B B^T
    g, c = B.shape
    G = np.empty((g, g))
    for i in range(g):
        for j in range(i + 1):
            t = 0.0
            for a in range(c):
                t += B[i, a] * B[j, a]
            G[i, j] = t
            G[j, i] = t
    if _cholesky(G):
        lo, hi, w = np.inf, 0.0, 1.0
        for i in range(g):
            lo = min(lo, G[i, i])
            hi = max(hi, G[i, i])
            w *= G[i, i]  # det(B B^T) = prod(diag(L))^2
        if lo > chol_rtol * hi:
            b = np.empty(g)
            for j in range(c):
                for i in range(g):
                    b[i] = B[i, j]
                x = _cho_solve(G, b)
                for i in range(g):
                    if wide:
                        M[i, j] = w * x[i]
                    else:
                        M[j, i] = w * x[i]
            return w
    U, s, Vt = np.linalg.svd(Jr, full_matrices=False)
    w = 1.0
    for i in range(s.size):
        w *= s[i]
    M[:, :] = 0.0
    for i in range(s.size):
        ci = 1.0
        for j in range(s.size):
            if j != i:
                ci *= s[j]
        for a in range(m):
            for b in range(k):
                M[a, b] += ci * U[a, i] * Vt[i, b]
    return w


@njit(cache=True, fastmath=_FAST)
def manipulability_gradient(J, active, r0, m, keep, AT, last, chol_rtol, grad):
    r"""Yoshikawa's index of rows ``r0 : r0 + m`` of the (6, k) support Jacobian ``J6 =
    J[:, active]`` (on its columns ``keep``) and its gradient, written into ``grad`` (k,);
    returns ``w``. ``J``: the frame's (6, nv) Jacobian as Pinocchio returns it.

    See :mod:`wbik.tasks.manipulability_task`: with ``M = [M_l; M_a]`` the weight matrix on
    the translation and rotation rows (zero on rows not in the index),
    :math:`\nabla w_j = \omega_j \cdot \sum_i A^T_{ij} (l_i \times M_{l,i} + \omega_i \times
    M_{a,i}) + l_j \cdot \sum_i T_{ij} (\omega_i \times M_{l,i})`, ``AT[i, j]`` = 1 when joint j
    is joint i or above it, ``last`` = ``AT`` (WORLD) or ``AT - 1`` (LOCAL_WORLD_ALIGNED).
    """
    k = active.size
    J6 = np.empty((6, k))
    for i in range(k):
        for a in range(6):
            J6[a, i] = J[a, active[i]]
    kk = keep.size
    Jr = np.empty((m, kk))
    for a in range(m):
        for b in range(kk):
            Jr[a, b] = J6[r0 + a, keep[b]]
    Mk = np.empty((m, kk))
    w = _weight_matrix(Jr, chol_rtol, Mk)
    M = np.zeros((6, k))
    for a in range(m):
        for b in range(kk):
            M[r0 + a, keep[b]] = Mk[a, b]
    u = np.empty((k, 3))
    v = np.empty((k, 3))
    for i in range(k):
        l0, l1, l2 = J6[0, i], J6[1, i], J6[2, i]
        o0, o1, o2 = J6[3, i], J6[4, i], J6[5, i]
        a0, a1, a2 = M[0, i], M[1, i], M[2, i]
        b0, b1, b2 = M[3, i], M[4, i], M[5, i]
        u[i, 0] = l1 * a2 - l2 * a1 + o1 * b2 - o2 * b1  # l x M_l + omega x M_a
        u[i, 1] = l2 * a0 - l0 * a2 + o2 * b0 - o0 * b2
        u[i, 2] = l0 * a1 - l1 * a0 + o0 * b1 - o1 * b0
        v[i, 0] = o1 * a2 - o2 * a1  # omega x M_l
        v[i, 1] = o2 * a0 - o0 * a2
        v[i, 2] = o0 * a1 - o1 * a0
    for j in range(k):
        s = 0.0
        for i in range(k):
            t = AT[i, j]
            if t != 0.0:
                s += t * (J6[3, j] * u[i, 0] + J6[4, j] * u[i, 1] + J6[5, j] * u[i, 2])
            t = last[i, j]
            if t != 0.0:
                s += t * (J6[0, j] * v[i, 0] + J6[1, j] * v[i, 1] + J6[2, j] * v[i, 2])
        grad[j] = s
    return w
