"""The strict-priority cascade over one QP backend.

Decision variable: the displacement ``x = dq = v dt`` (nv,). Level k solves

    min  1/2 |W_k (A_k x - b_k)|^2 + 1/2 |W_s s|^2 + eps_k/2 |x - x*_{k-1}|^2
    s.t. l_k <= C_k x - s <= u_k                       (this level's inequality rows, slack s)
         Q x = Q x*_{k-1}                              (every equality level above, compressed)
         l_j' <= C_j x <= u_j'                         (inequality levels above, at their slack)
         hard rows and box bounds lb <= x <= ub

``Q`` has orthonormal rows spanning the row space of the levels above restricted to what was
still free, found by an SVD with a relative threshold: redundant rows and singular directions
are dropped instead of freezing a tolerance-sized residual, so lower levels never become
infeasible through drift. ``N`` is the orthonormal complement (the null space still free).

When the level's equality least-squares solution inside the null space ``x*_{k-1} + N z``
satisfies every bound and inequality row, it is the exact optimum of the QP above (a convex
problem whose unconstrained minimiser is feasible), so the QP backend is skipped for that level
(``shortcut=True``). Otherwise the backend solves the level.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wbik.qp.base import QPBackend

#: Relative singular-value threshold below which a direction is not frozen.
RANK_RTOL = 1e-9
#: Slack allowed on inequality rows when checking the closed-form solution.
FEAS_TOL = 1e-12


@dataclass
class LevelRows:
    """The rows of one level, assembled from its tasks for one step."""

    A: np.ndarray  # (m_e, n) equality rows
    b: np.ndarray  # (m_e,)
    w: np.ndarray  # (m_e,) per-row cost
    C: np.ndarray  # (m_i, n) inequality rows
    lo: np.ndarray  # (m_i,)
    hi: np.ndarray  # (m_i,)
    wc: np.ndarray  # (m_i,) per-row slack cost
    mu: float = 0.0  # Levenberg-Marquardt damping of the level

    @property
    def empty(self) -> bool:
        return self.A.shape[0] == 0 and self.C.shape[0] == 0


@dataclass
class LevelInfo:
    """How one level was solved: ``"closed_form"``, ``"qp"``, ``"qp_failed"`` or ``"empty"``."""

    method: str
    qp_status: str = ""
    iterations: int = 0
    rank: int = 0


@dataclass
class CascadeResult:
    x: np.ndarray
    levels: list[LevelInfo] = field(default_factory=list)


def _rows_ok(C: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> bool:
    if C.shape[0] == 0:
        return True
    c = C @ x
    return bool((c >= lo - FEAS_TOL).all() and (c <= hi + FEAS_TOL).all())


def _damped_solve(M: np.ndarray, r: np.ndarray, eps: float) -> np.ndarray:
    """argmin |M z - r|^2 + eps |z|^2 by the smaller normal equations; SVD if singular."""
    m, d = M.shape
    try:
        if m >= d:
            H = M.T @ M
            H.flat[:: d + 1] += eps
            z = np.linalg.solve(H, M.T @ r)
        else:
            G = M @ M.T
            G.flat[:: m + 1] += eps
            z = M.T @ np.linalg.solve(G, r)
        if np.isfinite(z).all():
            return z
    except np.linalg.LinAlgError:
        pass
    U, S, Vt = np.linalg.svd(M, full_matrices=False)
    return Vt.T @ (_svd_gain(S, eps) * (U.T @ r))


def _svd_gain(S: np.ndarray, eps: float) -> np.ndarray:
    den = S * S + eps
    out = np.zeros_like(S)
    np.divide(S, den, out=out, where=den > 0)
    return out


def solve_cascade(
    levels: list[LevelRows],
    C_hard: np.ndarray,
    lo_hard: np.ndarray,
    hi_hard: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    backends: list[QPBackend],
    *,
    damping: float = 1e-12,
    shortcut: bool = True,
) -> CascadeResult:
    """Solve the levels in order; returns the displacement and per-level information.

    ``lb <= 0 <= ub`` and ``lo_hard <= 0 <= hi_hard`` must hold, so that ``x = 0`` is feasible
    for the hard constraints and every level's QP is feasible.
    """
    n = lb.shape[0]
    x = np.zeros(n)
    N = None  # orthonormal basis of the free null space; None means the identity
    Q = np.zeros((0, n))
    C_all, lo_all, hi_all = C_hard, lo_hard, hi_hard
    infos: list[LevelInfo] = []
    last = max((k for k, lev in enumerate(levels) if not lev.empty), default=-1)
    for k, lev in enumerate(levels):
        if lev.empty:
            infos.append(LevelInfo("empty"))
            continue
        me, mi = lev.A.shape[0], lev.C.shape[0]
        eps = damping + lev.mu
        d = n if N is None else N.shape[1]
        WA = lev.w[:, None] * lev.A if me else lev.A
        freeze = me and d and k < last
        x_try = x
        if me and d:
            r = lev.w * (lev.b - lev.A @ x)
            M = WA if N is None else WA @ N
            if freeze:
                U, S, Vt = np.linalg.svd(M, full_matrices=True)
                z = Vt[: S.size].T @ (_svd_gain(S, eps) * (U[:, : S.size].T @ r))
            else:
                z = _damped_solve(M, r, eps)
            x_try = x + (z if N is None else N @ z)
        closed = (
            shortcut
            and (x_try >= lb).all()
            and (x_try <= ub).all()
            and _rows_ok(C_all, lo_all, hi_all, x_try)
            and _rows_ok(lev.C, lev.lo, lev.hi, x_try)
        )
        if closed:
            x_new = x_try
            info = LevelInfo("closed_form")
        else:
            x_new, info = _solve_level_qp(lev, WA, eps, x, Q, C_all, lo_all, hi_all, lb, ub, backends[k])
        if freeze and S.size:
            # Freeze this level's row space (above a relative threshold) for the levels below.
            rank = int(np.count_nonzero(S > max(RANK_RTOL * S[0], 1e-14)))
            V = Vt.T
            rows = V[:, :rank] if N is None else N @ V[:, :rank]
            Q = np.vstack([Q, rows.T])
            N = V[:, rank:] if N is None else N @ V[:, rank:]
            info.rank = rank
        if mi and k < last:
            c = lev.C @ x_new
            C_all = np.vstack([C_all, lev.C])
            lo_all = np.concatenate([lo_all, np.minimum(lev.lo, c)])
            hi_all = np.concatenate([hi_all, np.maximum(lev.hi, c)])
        x = x_new
        infos.append(info)
    return CascadeResult(np.clip(x, lb, ub), infos)


def _solve_level_qp(lev, WA, eps, x, Q, C_all, lo_all, hi_all, lb, ub, backend):
    """The level's QP in (x, s), handed to the backend; falls back to ``x`` on failure."""
    n = x.shape[0]
    mi = lev.C.shape[0]
    reg = max(eps, 1e-12)
    H = np.zeros((n + mi, n + mi))
    g = np.zeros(n + mi)
    if WA.shape[0]:
        H[:n, :n] = WA.T @ WA
        g[:n] = -WA.T @ (lev.w * lev.b)
    diag = np.arange(n + mi)
    H[diag[:n], diag[:n]] += reg
    H[diag[n:], diag[n:]] = np.maximum(lev.wc**2, 1e-12)
    g[:n] -= reg * x
    A_eq = np.zeros((Q.shape[0], n + mi))
    A_eq[:, :n] = Q
    b_eq = Q @ x
    nc = C_all.shape[0]
    C_qp = np.zeros((nc + mi, n + mi))
    C_qp[:nc, :n] = C_all
    C_qp[nc:, :n] = lev.C
    C_qp[nc:, n:] = -np.eye(mi)
    lo_qp = np.concatenate([lo_all, lev.lo])
    hi_qp = np.concatenate([hi_all, lev.hi])
    lb_qp = np.concatenate([lb, np.full(mi, -np.inf)])
    ub_qp = np.concatenate([ub, np.full(mi, np.inf)])
    sol = backend.solve(H, g, A_eq, b_eq, C_qp, lo_qp, hi_qp, lb_qp, ub_qp)
    if sol.ok:
        return np.clip(sol.x[:n], lb, ub), LevelInfo("qp", sol.status, sol.iterations)
    # Keep the levels above intact: fall back to the previous level's optimum.
    return x, LevelInfo("qp_failed", sol.status, sol.iterations)
