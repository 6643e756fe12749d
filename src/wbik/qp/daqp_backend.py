"""DAQP (a dual active-set solver) through its own Python API, without qpsolvers' conversions.

DAQP takes two-sided rows and simple bounds directly (``blower <= [x; C x; A x] <= bupper``,
equalities flagged in ``sense``), so the cascade's QP is handed over as it is. Its primal
tolerance (default 1e-6: constraints violated by up to that) and the stopping tolerance of its
proximal iterations (default about 1e-6) are tightened to 1e-10, which makes its answer the
optimum of the active set it finds to that accuracy: no polishing (``exact``; the strictness
and agreement tests hold it to 1e-8 and 1e-5).
"""

from __future__ import annotations

import numpy as np

from wbik.qp.base import QPBackend, QPSolution

#: DAQP's constraint flags: an equality is an active constraint that may not leave the set.
_EQUALITY = 1 | 4
#: The retries after a false infeasibility, in order: DAQP's default tolerances, then a
#: Tikhonov term (relative to H's largest diagonal entry) with them.
_RETRIES = (
    ({"primal_tol": 1e-6, "eta_prox": 1e-6}, 0.0),
    ({"primal_tol": 1e-6, "eta_prox": 1e-6}, 1e-5),
)
_EXITS = {
    1: "solved",
    2: "solved (soft)",
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}


class DAQPBackend(QPBackend):
    """``daqp.Model``, set up for each QP; exact to its primal tolerance of 1e-10."""

    name = "daqp"
    exact = True
    warm_starts = False

    def __init__(self, eps: float = 1e-9, max_iter: int = 10000) -> None:
        super().__init__(eps, max_iter)
        import daqp

        self._daqp = daqp
        # DAQP's automatic proximal regularisation (its default) stays on: the cascade's H is
        # definite only by a 1e-12 floor, and the proximal iterations from 0 then give the
        # least-norm optimum, as the other backends do (without them DAQP returns another
        # minimiser, e.g. idle joints pushed to their bounds).
        self._settings = {
            "primal_tol": 1e-10,
            "iter_limit": max(int(max_iter), 1000),
            "eta_prox": 1e-10,
        }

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
        me = A.shape[0]
        boxed = bool(np.isfinite(lb).any() or np.isfinite(ub).any())
        rows = np.vstack([C, A]) if me else C
        upper = [u, b] if me else [u]
        lower = [l, b] if me else [l]
        if boxed:  # simple bounds first: DAQP reads the leading entries as bounds on x
            upper.insert(0, ub)
            lower.insert(0, lb)
        bupper = np.concatenate(upper)
        blower = np.concatenate(lower)
        sense = np.zeros(bupper.shape[0], dtype=np.int32)
        if me:
            sense[-me:] = _EQUALITY
        model = self._daqp.Model()
        try:
            model.settings = self._settings
            model.setup(
                np.ascontiguousarray(H), np.ascontiguousarray(g),
                np.ascontiguousarray(rows) if rows.shape[0] else np.zeros((0, n)),
                bupper, blower, sense,
            )  # fmt: skip
            x, _fval, flag, info = model.solve()
            for settings, reg in _RETRIES:
                if flag not in (-1, -2):
                    break
                # A Hessian definite only by the cascade's 1e-12 floor, or rows that are nearly
                # dependent (a joint box seen from a level's free space), can make DAQP report a
                # feasible QP infeasible or cycle: DAQP's own tolerances, then a Tikhonov term
                # relative to H, stop it. The caller certifies (and polishes) the answer
                # against the QP as it was given.
                Hr = np.array(H, dtype=float)
                Hr.flat[:: n + 1] += reg * max(float(Hr.diagonal().max()), 1.0)
                model = self._daqp.Model()
                model.settings = dict(self._settings, **settings)
                model.setup(
                    Hr, np.ascontiguousarray(g),
                    np.ascontiguousarray(rows) if rows.shape[0] else np.zeros((0, n)),
                    bupper, blower, sense,
                )  # fmt: skip
                x, _fval, flag, info = model.solve()
        except Exception as exc:  # a backend error is a failed solve, never a crash
            return QPSolution(None, f"error: {type(exc).__name__}: {exc}")
        status = _EXITS.get(int(flag), f"exit {int(flag)}")
        iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if flag < 1 or x is None or not np.isfinite(x).all():
            return QPSolution(None, status, iterations)
        duals = None
        lam = info.get("lam") if isinstance(info, dict) else None
        if lam is not None and len(lam) == bupper.shape[0]:
            lam = np.asarray(lam, dtype=float)  # [box (when given), C rows, A rows]
            nb = n if boxed else 0
            mi = C.shape[0]
            zb = lam[:n] if boxed else np.zeros(n)
            duals = (lam[nb + mi :], lam[nb : nb + mi], zb)
        return QPSolution(np.asarray(x, dtype=float), status, iterations, duals=duals)
