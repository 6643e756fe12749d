"""ProxQP (proxsuite) dense backend: one QP object per shape, updated and warm-started."""

from __future__ import annotations

from typing import Any

import numpy as np
from proxsuite import proxqp

from wbik.qp.base import QPBackend, QPSolution

_SOLVED = {proxqp.QPSolverOutput.PROXQP_SOLVED}
_ANY = np.logical_or.reduce
#: The default 1e-4 infeasibility thresholds fire falsely on IK QPs, whose variables are
#: displacements of 1e-4 to 1e-2 (the cascade's QPs are feasible by construction).
PROXQP_INFEASIBILITY_EPS = 1e-8
#: On a degenerate vertex ProxQP can crawl for 10k iterations: stop early, polish the last
#: iterate, and let the solver's fallback backend take over when that fails.
PROXQP_MAX_ITER = 500
#: Like OSQP, ProxQP crawls on degenerate IK vertices below about 1e-7 (while 1e-7 solves them
#: in tens of iterations): the solver's polishing then makes the answer exact on its active set.
PROXQP_EPS_FLOOR = 1e-7
#: Inner (semi-smooth Newton) iterations per outer one: the default 1500 lets one stalled QP
#: take millions of iterations (seconds) before giving up.
PROXQP_MAX_ITER_IN = 20


class ProxQPBackend(QPBackend):
    """proxsuite's dense ProxQP with box constraints passed as such."""

    name = "proxqp"

    def __init__(self, eps: float = 1e-9, max_iter: int = PROXQP_MAX_ITER) -> None:
        super().__init__(max(eps, PROXQP_EPS_FLOOR), max_iter)
        self._qp: Any = None  # a proxqp.dense.QP for the last shape
        self._shape: tuple[int, int, int, bool] | None = None

    def reset(self) -> None:
        self._qp = None
        self._shape = None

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
        n, n_eq, n_in = H.shape[0], A.shape[0], C.shape[0]
        # No box when every bound is infinite (the cascade's levels below the first, whose box
        # became rows): ProxQP's box mode then only slows it down, 3x on the retargeter's levels.
        box = bool(_ANY(np.isfinite(lb)) or _ANY(np.isfinite(ub)))
        args = (
            H,
            g,
            A if n_eq else None,
            b if n_eq else None,
            C if n_in else None,
            l if n_in else None,
            u if n_in else None,
            *((lb, ub) if box else ()),
        )
        shape = (n, n_eq, n_in, box)
        fresh = self._qp is None or self._shape != shape or not warm
        if fresh:
            self._init(args, shape)
        else:
            self._qp.update(*args)
        self._qp.solve()
        res = self._qp.results
        if res.info.status not in _SOLVED and not fresh:
            # A warm start from another step's active set can stall ProxQP on a problem it
            # solves cold in a few iterations: retry cold once.
            self._init(args, shape)
            self._qp.solve()
            res = self._qp.results
        status = res.info.status
        solved = status in _SOLVED
        z = res.z
        # z holds the inequality rows' multipliers, then the box's (when a box was given).
        duals = (res.y.copy(), z[:n_in].copy(), z[n_in:].copy() if z.size > n_in else np.zeros(n))
        return QPSolution(
            res.x.copy() if solved else None,
            str(status).rsplit(".", 1)[-1],
            int(res.info.iter),
            None if solved else res.x.copy(),
            duals,
        )

    def _init(self, args, shape) -> None:
        qp = proxqp.dense.QP(*shape)  # (n, n_eq, n_in, box)
        qp.settings.eps_abs = self.eps
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = PROXQP_MAX_ITER_IN
        qp.settings.eps_primal_inf = PROXQP_INFEASIBILITY_EPS
        qp.settings.eps_dual_inf = PROXQP_INFEASIBILITY_EPS
        qp.settings.verbose = False
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(*args)
        self._qp, self._shape = qp, shape
