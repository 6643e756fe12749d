"""OSQP backend through osqp's own API: set up once per shape, then updated and warm-started.

The matrices are dense blocks stored with a fixed sparsity pattern (every entry, explicit
zeros included), so ``update(Px=..., Ax=...)`` can refresh their values without a new setup.
Polishing is on, so solutions on an identified active set are accurate far below ``eps``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
from scipy import sparse

from wbik.qp.base import QPBackend, QPSolution, QuietStdout

#: OSQP is first order: below this tolerance it crawls (tens of thousands of iterations when a
#: bound switches). Polishing then recovers an accurate solution on the identified active set.
OSQP_EPS_FLOOR = 1e-7


class OSQPBackend(QPBackend):
    """osqp with ``eps_abs = eps_rel = max(eps, 1e-7)`` and solution polishing."""

    name = "osqp"

    # Degenerate vertices (more active rows than free variables, common when joints sit on
    # their limits below a frozen level) take OSQP 10k to 25k iterations: allow them.
    def __init__(self, eps: float = 1e-9, max_iter: int = 40000) -> None:
        super().__init__(max(eps, OSQP_EPS_FLOOR), max_iter)
        self.reset()

    def reset(self) -> None:
        self._solver: Any = None  # an osqp.OSQP set up for the last shape
        self._shape: tuple[Any, ...] | None = None

    def _solve(
        self,
        H: np.ndarray,
        g: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        C: np.ndarray,
        l: np.ndarray,  # noqa: E741
        u: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        warm: bool,
    ) -> QPSolution:
        n = H.shape[0]
        m = A.shape[0] + C.shape[0]
        M = np.vstack([A, C]) if m else np.zeros((0, n))
        lo = np.concatenate([b, l, lb])
        hi = np.concatenate([b, u, ub])
        if self._solver is None or self._shape != (n, m) or not warm:
            rows, cols = np.triu_indices(n)
            order = np.lexsort((rows, cols))
            self._p_idx = (rows[order], cols[order])
            P = sparse.csc_matrix((H[self._p_idx], self._p_idx), shape=(n, n))
            # Full pattern: every column holds its m dense entries then the identity's one.
            Ad = sparse.csc_matrix(np.ones((m, n)))
            Afull = sparse.vstack([Ad, sparse.identity(n, format="csc")], format="csc")
            data = Afull.data.reshape(n, m + 1)
            data[:, :m] = M.T
            solver = osqp.OSQP()
            solver.setup(
                P,
                g,
                Afull,
                lo,
                hi,
                eps_abs=self.eps,
                eps_rel=self.eps,
                polishing=True,
                max_iter=self.max_iter,
                verbose=False,
                warm_starting=True,
            )
            self._solver, self._shape = solver, (n, m)
            self._afull = Afull
        else:
            Ax = self._afull.data.reshape(n, m + 1)
            Ax[:, :m] = M.T
            self._solver.update(q=g, l=lo, u=hi, Px=H[self._p_idx], Ax=self._afull.data)
        with QuietStdout():
            res = self._solver.solve(raise_error=False)
        status = res.info.status
        ok = status in ("solved", "solved inaccurate") or res.info.status_val in (1, 2)
        x = None if res.x is None else np.array(res.x, dtype=float)
        return QPSolution(x if ok else None, str(status), int(res.info.iter), None if ok else x)
