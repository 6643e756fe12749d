"""Any solver that qpsolvers reaches (daqp, quadprog, piqp, clarabel, ...), rebuilt each call.

Every iterative solver gets an explicit iteration bound (:data:`MAX_ITER`, passed under the
solver's own keyword: qpsolvers forwards keyword arguments to the solver), so that no QP runs
unbounded: ProxQP's own default, for one, is 10,000 outer iterations of up to 1,500 inner ones
each (seconds to minutes on a degenerate vertex). A solver that stops at its bound returns no
solution, which the cascade reports as a failed level (and hands to the solver's fallback).
"""

from __future__ import annotations

import warnings

import numpy as np
import qpsolvers

from wbik.qp.base import QPBackend, QPSolution, QuietStdout

#: Iteration bound per solver, and the keyword that carries it. ProxQP: outer iterations
#: (ProxQP through qpsolvers has no ``max_iter_in``: proxsuite's ``dense.solve`` takes only
#: ``max_iter``, so each outer iteration may take up to 1,500 inner ones; the IK QPs need at
#: most about 20 outer iterations, and 50 bound a stalled QP to about 75,000 Newton steps
#: instead of 15 million). The others: their iteration counts (OSQP first order, PIQP and
#: Clarabel interior point, DAQP active set). quadprog's active set ends in finitely many steps
#: and takes no bound.
MAX_ITER = {
    "proxqp": ("max_iter", 50),
    "osqp": ("max_iter", 20000),
    "piqp": ("max_iter", 250),
    "clarabel": ("max_iter", 200),
    "daqp": ("iter_limit", 1000),
}


def _tolerances(solver: str, eps: float) -> dict:
    """Solver-specific keyword arguments that tighten iterative solvers to ``eps``."""
    if solver in ("proxqp", "piqp"):
        return {"eps_abs": eps, "eps_rel": 0.0}
    if solver == "osqp":
        return {"eps_abs": eps, "eps_rel": eps, "polishing": True, "verbose": False}
    if solver == "clarabel":
        return {"tol_gap_abs": eps, "tol_gap_rel": eps, "tol_feas": eps}
    return {}


def solver_options(solver: str, eps: float, max_iter: int | None = None) -> dict:
    """The keyword arguments handed to ``qpsolvers.solve_qp`` for ``solver``: its tolerances
    (:func:`_tolerances`) and its iteration bound (``max_iter``, default :data:`MAX_ITER`)."""
    options = _tolerances(solver, eps)
    if solver in MAX_ITER:
        key, default = MAX_ITER[solver]
        options[key] = default if max_iter is None else int(max_iter)
    return options


class QPSolversBackend(QPBackend):
    """``qpsolvers.solve_qp`` with the named solver, warm-started from the last solution.

    ``max_iter`` overrides the solver's iteration bound (:data:`MAX_ITER`, in the solver's own
    unit: ProxQP's outer iterations, DAQP's active-set iterations, ...).
    """

    def __init__(self, solver: str, eps: float = 1e-9, max_iter: int | None = None) -> None:
        default = MAX_ITER.get(solver, (None, None))[1]
        super().__init__(eps, default if max_iter is None else int(max_iter))
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        self.exact = solver in ("quadprog", "qpoases")  # daqp stops at ~1e-7: polished
        self._last: np.ndarray | None = None

    def reset(self) -> None:
        self._last = None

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
        up, lo = np.isfinite(u), np.isfinite(l)
        G = np.vstack([C[up], -C[lo]])
        h = np.concatenate([u[up], -l[lo]])
        box_lb: np.ndarray | None = lb
        box_ub: np.ndarray | None = ub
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
                    **solver_options(self.solver, self.eps, self.max_iter),
                )
            except Exception as exc:  # a backend error is a failed solve, never a crash
                return QPSolution(None, f"error: {type(exc).__name__}: {exc}")
        if x is None or not np.all(np.isfinite(x)):
            return QPSolution(None, "no solution")
        self._last = x
        return QPSolution(np.asarray(x, dtype=float), "solved")
