"""Small dense linear algebra for the compiled kernels (numba): a Cholesky factorisation in
place and its solve, shared by the cascade's and the manipulability's kernels."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Reassociation and fused multiply-add let the loops vectorise; NaN and inf keep their IEEE
#: meaning (the callers' non-finite checks rely on it).
_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST)
def cholesky(H):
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
def cho_solve(L, b):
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
