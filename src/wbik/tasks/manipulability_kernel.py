"""Yoshikawa's manipulability index and its gradient, compiled (numba): one call instead of
dozens of array operations (:mod:`wbik.tasks.manipulability_task` drives it).

Compiled on first use and cached on disk (``cache=True``); :func:`wbik.warm_up` compiles it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from wbik.linalg_kernels import FASTMATH, cho_solve, cholesky


@njit(cache=True, fastmath=FASTMATH)
def _weight_matrix(Jr: np.ndarray, chol_rtol: float, M: np.ndarray) -> float:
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
    if cholesky(G):
        lo, hi, w = np.inf, 0.0, 1.0
        for i in range(g):
            lo = min(lo, G[i, i])
            hi = max(hi, G[i, i])
            w *= G[i, i]  # det(B B^T) = prod(diag(L))^2
        if lo > chol_rtol * hi:
            rhs = np.empty(g)
            for j in range(c):
                for i in range(g):
                    rhs[i] = B[i, j]
                x = cho_solve(G, rhs)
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


@njit(cache=True, fastmath=FASTMATH)
def manipulability_gradient(
    J: np.ndarray,
    active: np.ndarray,
    r0: int,
    m: int,
    keep: np.ndarray,
    AT: np.ndarray,
    last: np.ndarray,
    chol_rtol: float,
    grad: np.ndarray,
) -> float:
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
