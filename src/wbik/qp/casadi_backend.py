"""CasADi's conic interface (qpoases, hpipm, daqp, highs, ...): one solver per shape."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from wbik.qp.base import QPBackend, QPSolution, QuietStdout

_OPTIONS: dict[str, dict[str, Any]] = {
    "qpoases": {"printLevel": "none", "sparse": False},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True}},
    # ProxQP's default is 10,000 outer iterations of up to 1,500 inner ones (CasADi has no
    # max_iter_in): bound the outer ones as qpsolvers' ProxQP is (the others' defaults are
    # bounded: qpOASES 5 (n + m) working-set changes, OSQP 4,000, DAQP and qrqp 1,000).
    "proxqp": {"proxqp": {"eps_abs": 1e-9, "max_iter": 50}},
    "highs": {
        "highs": {
            "output_flag": False,
            "primal_feasibility_tolerance": 1e-9,
            "dual_feasibility_tolerance": 1e-9,
            # HiGHS's QP solver can cycle on degenerate IK vertices: fail instead of hanging.
            "time_limit": 0.5,
        }
    },
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "daqp": {},
}


class CasadiBackend(QPBackend):
    """``casadi.conic`` with the named plugin; dense sparsity patterns, built once per shape."""

    def __init__(self, plugin: str, eps: float = 1e-9, max_iter: int = 10000) -> None:
        super().__init__(eps, max_iter)
        self.plugin = plugin
        self.name = f"casadi:{plugin}"
        self.exact = plugin == "qpoases"
        self.reset()

    def reset(self) -> None:
        self._solver: Any = None  # a casadi.conic Function for the last shape
        self._shape: tuple[int, int] | None = None
        self._last: np.ndarray | None = None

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
        if self.plugin == "osqp":
            # CasADi's OSQP prints "Polishing not needed" with C printf (fd 1, beyond
            # QuietStdout) when its polish finds no active row; an equality row 0 = 0 always
            # counts as active, so it never does.
            A, b = np.vstack([A, np.zeros((1, n))]), np.append(b, 0.0)
        M = np.vstack([A, C])
        if M.shape[0] == 0:
            # Some plugins (daqp through CasADi 3.7/3.8) ignore lbx/ubx when there are no linear
            # rows and return the unconstrained minimiser: pass the box as identity rows then.
            C, l, u = np.eye(n), lb, ub  # noqa: E741
            lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
            M = C
        if self._solver is None or self._shape != (n, M.shape[0]):
            opts = {"error_on_fail": False, "print_time": False, "verbose": False}
            opts.update(_OPTIONS.get(self.plugin, {}))
            spec = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(M.shape[0], n)}
            with QuietStdout():  # qpOASES prints its licence banner on stdout at creation
                self._solver = ca.conic("wbik_qp", self.plugin, spec, opts)
            self._shape = (n, M.shape[0])
            self._last = None
        args = dict(
            h=H, g=g, a=M, lba=np.concatenate([b, l]), uba=np.concatenate([b, u]), lbx=lb, ubx=ub
        )
        if warm and self._last is not None:
            args["x0"] = self._last
        with QuietStdout():
            sol = self._solver(**args)
        stats = self._solver.stats()
        x = np.asarray(sol["x"], dtype=float).ravel()
        if not stats.get("success", False) or not np.all(np.isfinite(x)):
            return QPSolution(None, str(stats.get("return_status", "failed")))
        self._last = x
        return QPSolution(
            x, str(stats.get("return_status", "solved")), int(stats.get("iter_count", 0))
        )
