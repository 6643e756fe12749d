"""Any solver that qpsolvers reaches (daqp, quadprog, piqp, clarabel, ...), rebuilt each call."""

from __future__ import annotations

import warnings

import numpy as np
import qpsolvers

from wbik.qp.base import QPBackend, QPSolution, QuietStdout


def _tolerances(solver: str, eps: float) -> dict:
    """Solver-specific keyword arguments that tighten iterative solvers to ``eps``."""
    if solver in ("proxqp", "piqp"):
        return {"eps_abs": eps, "eps_rel": 0.0}
    if solver == "osqp":
        return {
            "eps_abs": eps,
            "eps_rel": eps,
            "polishing": True,
            "max_iter": 20000,
            "verbose": False,
        }
    if solver == "clarabel":
        return {"tol_gap_abs": eps, "tol_gap_rel": eps, "tol_feas": eps}
    return {}


class QPSolversBackend(QPBackend):
    """``qpsolvers.solve_qp`` with the named solver, warm-started from the last solution."""

    def __init__(self, solver: str, eps: float = 1e-9, max_iter: int = 10000):
        super().__init__(eps, max_iter)
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        self.exact = solver in ("quadprog", "qpoases")  # daqp stops at ~1e-7: polished
        self._last = None

    def reset(self) -> None:
        self._last = None

    def solve(self, H, g, A, b, C, l, u, lb, ub, warm=True):  # noqa: E741
        n = H.shape[0]
        up, lo = np.isfinite(u), np.isfinite(l)
        G = np.vstack([C[up], -C[lo]])
        h = np.concatenate([u[up], -l[lo]])
        box_lb, box_ub = lb, ub
        if not (np.isfinite(lb).all() and np.isfinite(ub).all()):
            # Some solvers reject infinite bounds and interior-point ones lose accuracy on huge
            # finite stand-ins: pass the finite bounds as rows instead.
            eye = np.eye(n)
            fu, fl = np.isfinite(ub), np.isfinite(lb)
            G = np.vstack([G, eye[fu], -eye[fl]])
            h = np.concatenate([h, ub[fu], -lb[fl]])
            box_lb = box_ub = None
        init = self._last if warm and self._last is not None and self._last.shape == (n,) else None
        with warnings.catch_warnings(), QuietStdout():
            warnings.simplefilter("ignore")
            try:
                x = qpsolvers.solve_qp(
                    H,
                    g,
                    G if G.shape[0] else None,
                    h if G.shape[0] else None,
                    A if A.shape[0] else None,
                    b if A.shape[0] else None,
                    box_lb,
                    box_ub,
                    solver=self.solver,
                    initvals=init,
                    **_tolerances(self.solver, self.eps),
                )
            except Exception as exc:  # a backend error is a failed solve, never a crash
                return QPSolution(None, f"error: {type(exc).__name__}: {exc}")
        if x is None or not np.all(np.isfinite(x)):
            return QPSolution(None, "no solution")
        self._last = x
        return QPSolution(np.asarray(x, dtype=float), "solved")
