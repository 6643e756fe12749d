"""ProxQP (proxsuite) dense backend: one QP object per shape, updated and warm-started."""

from __future__ import annotations

from proxsuite import proxqp

from wbik.qp.base import QPBackend, QPSolution

_SOLVED = {proxqp.QPSolverOutput.PROXQP_SOLVED}


class ProxQPBackend(QPBackend):
    """proxsuite's dense ProxQP with box constraints passed as such."""

    name = "proxqp"

    def __init__(self, eps: float = 1e-9, max_iter: int = 10000):
        super().__init__(eps, max_iter)
        self._qp = None
        self._shape = None

    def reset(self) -> None:
        self._qp = None
        self._shape = None

    def solve(self, H, g, A, b, C, l, u, lb, ub, warm=True):  # noqa: E741
        n, n_eq, n_in = H.shape[0], A.shape[0], C.shape[0]
        args = (
            H,
            g,
            A if n_eq else None,
            b if n_eq else None,
            C if n_in else None,
            l if n_in else None,
            u if n_in else None,
            lb,
            ub,
        )
        if self._qp is None or self._shape != (n, n_eq, n_in) or not warm:
            qp = proxqp.dense.QP(n, n_eq, n_in, True)
            qp.settings.eps_abs = self.eps
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = self.max_iter
            # The default 1e-4 infeasibility thresholds fire falsely on IK QPs, whose variables
            # are displacements of 1e-4 to 1e-2: the cascade guarantees feasibility anyway.
            qp.settings.eps_primal_inf = 1e-12
            qp.settings.eps_dual_inf = 1e-12
            qp.settings.verbose = False
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.init(*args)
            self._qp, self._shape = qp, (n, n_eq, n_in)
        else:
            self._qp.update(*args)
        self._qp.solve()
        res = self._qp.results
        status = res.info.status
        solved = status in _SOLVED
        return QPSolution(
            res.x.copy() if solved else None,
            str(status).rsplit(".", 1)[-1],
            int(res.info.iter),
            None if solved else res.x.copy(),
        )
