"""What the compiled kernels (numba) share: their fastmath flags, and a Cholesky
factorisation in place with its solve (the cascade's and the manipulability's kernels)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: The fastmath flags of every wbik kernel: reassociation and fused multiply-add let the loops
#: vectorise; NaN and inf keep their IEEE meaning (no "nnan"/"ninf"), which the solver's
#: non-finite checks rely on.
FASTMATH = {"reassoc", "contract"}


@njit(cache=True, fastmath=FASTMATH)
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


@njit(cache=True, fastmath=FASTMATH)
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
