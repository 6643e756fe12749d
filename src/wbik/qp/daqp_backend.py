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


def independent_rows(A: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Indices (sorted) of a linearly independent subset of the rows of ``A`` that spans them
    (QR with column pivoting of ``A^T``; a row whose pivot is below ``rtol`` times the largest
    is implied by the others)."""
    import scipy.linalg

    if A.shape[0] == 0:
        return np.zeros(0, dtype=int)
    _, R, piv = scipy.linalg.qr(A.T, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > rtol * max(float(d[0]) if d.size else 0.0, 1e-300)))
    return np.sort(piv[:rank])


class _Rows:
    """The rows as DAQP can start from them, and the way back for the duals.

    Vacuous rows (near zero, their band holding 0) are dropped, bands narrower than
    :data:`_BAND` become equalities, and the equalities are reduced to an independent set. A
    direction pinned by the levels above reaches a lower level as such rows (a band of width
    1e-12 on a row of norm 1e-11): DAQP takes a band that narrow for an equality and a
    dependent set of them as "overdetermined initial active set". The caller certifies the
    answer against every row it was given, dropped ones included.
    """

    def __init__(
        self,
        C: np.ndarray,
        l: np.ndarray,  # noqa: E741
        u: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
    ) -> None:
        self.mC, self.mA = C.shape[0], A.shape[0]
        norms = np.linalg.norm(C, axis=1)
        scale = max(float(norms.max()) if norms.size else 0.0, 1.0)
        vacuous = (norms <= 1e-9 * scale) & (l <= _BAND) & (u >= -_BAND)
        narrow = ~vacuous & (u - l <= _BAND)
        self.kept = np.flatnonzero(~(vacuous | narrow))
        self.narrow = np.flatnonzero(narrow)
        A_all = np.vstack([A, C[self.narrow]]) if self.narrow.size else A
        b_all = np.concatenate([b, 0.5 * (l[self.narrow] + u[self.narrow])])
        self.eq = independent_rows(A_all)
        self.C, self.l, self.u = C[self.kept], l[self.kept], u[self.kept]
        self.A, self.b = A_all[self.eq], b_all[self.eq]

    def duals(self, lam_C: np.ndarray, lam_A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Duals of the original C and A rows from those of the rows handed to DAQP."""
        yC = np.zeros(self.mC)
        yC[self.kept] = lam_C
        y_all = np.zeros(self.mA + self.narrow.size)
        y_all[self.eq] = lam_A
        yC[self.narrow] = y_all[self.mA :]
        return yC, y_all[: self.mA]


#: Width [m] under which a band is an equality for DAQP.
_BAND = 1e-10


def _setup_flag(result: object) -> int:
    """The exit flag of ``daqp.Model.setup`` (an int, or ``(flag, time)``)."""
    flag = result[0] if isinstance(result, tuple) else result
    return int(flag) if isinstance(flag, (int, np.integer)) else 0


def setup_failed(result: object) -> bool:
    """Whether ``daqp.Model.setup`` returned a failure."""
    return _setup_flag(result) < 0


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
        given = _Rows(C, l, u, A, b)
        C, l, u, A, b = given.C, given.l, given.u, given.A, given.b  # noqa: E741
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
            setup = model.setup(
                np.ascontiguousarray(H), np.ascontiguousarray(g),
                np.ascontiguousarray(rows) if rows.shape[0] else np.zeros((0, n)),
                bupper, blower, sense,
            )  # fmt: skip
            # setup() reports a failure (bounds crossing, a Hessian it cannot factor) in its
            # exit flag and leaves the model unusable: solve() would then raise.
            flag = _setup_flag(setup)
            x, info = None, {}
            if flag >= 0:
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
                setup = model.setup(
                    Hr, np.ascontiguousarray(g),
                    np.ascontiguousarray(rows) if rows.shape[0] else np.zeros((0, n)),
                    bupper, blower, sense,
                )  # fmt: skip
                flag = _setup_flag(setup)
                if flag >= 0:
                    x, _fval, flag, info = model.solve()
        except Exception as exc:  # a backend error is a failed solve, never a crash
            return QPSolution(None, f"error: {type(exc).__name__}: {exc}")
        status = _EXITS.get(int(flag), f"exit {int(flag)}")
        if x is None and flag < 0 and setup_failed(setup):
            status = f"setup failed ({status})"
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
            y_C, y_A = given.duals(lam[nb : nb + mi], lam[nb + mi :])
            duals = (y_A, y_C, zb)
        return QPSolution(np.asarray(x, dtype=float), status, iterations, duals=duals)
