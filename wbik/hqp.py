"""The strict-priority cascade over one QP backend.

Decision variable: the displacement ``x = dq = v dt`` (nv,). Level k solves

    min  1/2 |W_k (A_k x - b_k)|^2 + 1/2 |W_s s|^2 + eps_k/2 |x - x*_{k-1}|^2
    s.t. l_k <= C_k x - s <= u_k                       (this level's inequality rows, slack s)
         Q x = Q x*_{k-1}                              (every equality level above, compressed)
         l_j' <= C_j x <= u_j'                         (inequality levels above, at their slack)
         hard rows and box bounds lb <= x <= ub

``Q`` has orthonormal rows spanning the row space of the levels above restricted to what was
still free (a Householder QR of each level's projected rows, column-pivoted and rank-revealing
when a pivot is small, with a relative threshold): redundant rows and singular directions are
dropped instead of freezing a tolerance-sized residual, so lower levels never become
infeasible through drift. ``P = I - Q^T Q`` projects onto the free space.

When the level's equality least-squares solution inside the free space ``x*_{k-1} + P z``
satisfies every bound and inequality row, it is the exact optimum of the QP above (a convex
problem whose unconstrained minimiser is feasible), so the QP backend is skipped for that level
(``shortcut=True``). Otherwise the backend solves the level.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack as _lapack

from wbik.qp.base import QPBackend
from wbik.qp.polish import polish as _polish

#: Relative threshold (on the pivoted-QR diagonal, close to the singular values) under which a
#: direction of a level is not frozen: the level has no real authority there.
RANK_RTOL = 1e-7
#: Slack allowed on inequality rows when checking the closed-form solution.
FEAS_TOL = 1e-12
#: Relaxation (m, rad) of the frozen rows and bounds of a level QP below the first: negligible
#: next to any tolerance, and the joint-limit box is restored exactly by the final clip.
DEGENERACY_RELAX = 1e-12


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


def _posv(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve H x = rhs for symmetric positive definite H (LAPACK dposv; lstsq if it fails)."""
    _, x, info = _lapack.dposv(H, rhs)
    if info == 0:
        return x
    return np.linalg.lstsq(H, rhs, rcond=None)[0]


_EYES: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A cached, read-only identity (n, n)."""
    if n not in _EYES:
        eye = np.eye(n)
        eye.flags.writeable = False
        _EYES[n] = eye
    return _EYES[n]


def _full_rank_step(WA: np.ndarray, r: np.ndarray, eps: float) -> np.ndarray | None:
    """``(WA^T WA + eps I)^-1 WA^T r`` when ``WA`` has full column rank with a condition number
    under 1e3 (Cholesky pivots), else ``None`` (the caller then uses the row basis)."""
    H = WA.T @ WA
    H.flat[:: H.shape[0] + 1] += eps
    c, x, info = _lapack.dposv(H, WA.T @ r)
    if info != 0:
        return None
    d = np.abs(c.diagonal())
    return x if d.min() > 1e-3 * d.max() else None


def _row_basis(MP: np.ndarray, ref: float = 0.0) -> np.ndarray:
    """Orthonormal rows (r, n) spanning the row space of ``MP`` (QR, relative rank).

    A plain Householder QR is tried first; when its diagonal shows a small pivot (a rank
    deficiency or a bad ordering), the column-pivoted, rank-revealing QR decides. The rank is
    relative to ``max(largest pivot, ref)``: with ``ref`` the size of the unprojected rows, a
    level that the levels above already pin down entirely (``MP`` only round-off) gets rank 0
    instead of a basis of noise pointing out of the free space.
    """
    m, n = MP.shape
    k = min(m, n)
    if k == 0:
        return np.zeros((0, n))
    qr, tau, _, _ = _lapack.dgeqrf(MP.T)
    diag = np.abs(qr.diagonal()[:k])
    top = max(diag.max(), ref)
    if top == 0.0:
        return np.zeros((0, n))
    if m <= n and diag.min() > 1e3 * RANK_RTOL * top:
        q, _, _ = _lapack.dorgqr(qr[:, :k], tau[:k])
        return q.T
    qr, _, tau, _, _ = _lapack.dgeqp3(MP.T)
    diag = np.abs(qr.diagonal()[:k])
    rank = int(np.count_nonzero(diag > RANK_RTOL * max(diag[0], ref)))
    q, _, _ = _lapack.dorgqr(qr[:, :k], tau[:k])
    return q[:, :rank].T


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
    polish: bool = True,
    fallbacks: list[QPBackend] | None = None,
) -> CascadeResult:
    """Solve the levels in order; returns the displacement and per-level information.

    ``lb <= 0 <= ub`` and ``lo_hard <= 0 <= hi_hard`` must hold, so that ``x = 0`` is feasible
    for the hard constraints and every level's QP is feasible.

    Each level's closed-form candidate lives in the free space left by the levels above
    (projector ``P = I - Q^T Q``): each level solves its damped least squares on the
    orthonormal basis of its own projected row space (which a non-last level then freezes), so
    the step has no component along the frozen rows nor along directions no task spans.
    """
    n = lb.shape[0]
    x = np.zeros(n)
    P = None  # projector onto the free space; None means the identity
    Q = _NO_ROWS[n] if n in _NO_ROWS else _NO_ROWS.setdefault(n, np.zeros((0, n)))
    C_all, lo_all, hi_all = C_hard, lo_hard, hi_hard
    infos: list[LevelInfo] = []
    last = len(levels) - 1
    while last >= 0 and levels[last].empty:
        last -= 1
    moved = False
    for k, lev in enumerate(levels):
        if lev.empty:
            infos.append(LevelInfo("empty"))
            continue
        me, mi = lev.A.shape[0], lev.C.shape[0]
        eps = damping + lev.mu
        WA = lev.w[:, None] * lev.A if me else lev.A
        Qk = None
        N_free = None  # basis of the free space, when this level's closed form computed it
        x_try = x
        if me:
            r = lev.w * (lev.b - lev.A @ x) if moved else lev.w * lev.b
            MP = WA if P is None else WA @ P
            # Damped least squares on an orthonormal basis of the level's projected row space:
            # exactly J^T (J J^T + eps I)^-1 r inside the free space, without the squared
            # conditioning of the normal equations in n variables.
            if P is None and me >= n and (x_ne := _full_rank_step(WA, r, eps)) is not None:
                # Rows spanning every direction (a posture task, typically): the row space is
                # R^n and the normal equations are well conditioned, so solve them directly.
                Qk = _eye(n)
                x_try = x + x_ne
            elif (
                k == last
                and P is not None
                and me >= n - Q.shape[0] > 0
                and (y := _full_rank_step(WA @ (N_free := _null_basis(Q)), r, eps)) is not None
            ):
                # The same for a last level (posture) that spans the whole free space: solve in
                # the coordinates of an orthonormal basis of that space.
                x_try = x + N_free @ y
            else:
                Qk = _row_basis(MP, 0.0 if P is None else float(np.abs(WA).max()))
            if Qk is not None and Qk.shape[0] and x_try is x:
                C = MP @ Qk.T
                H = C.T @ C
                H.flat[:: H.shape[0] + 1] += eps
                x_try = x + Qk.T @ _posv(H, C.T @ r)
        if (
            shortcut
            and (x_try >= lb).all()
            and (x_try <= ub).all()
            and _rows_ok(C_all, lo_all, hi_all, x_try)
            and _rows_ok(lev.C, lev.lo, lev.hi, x_try)
        ):
            x_new = x_try
            info = LevelInfo("closed_form")
        else:
            x_new, info = _solve_level_qp(
                lev, WA, eps, x, Q, C_all, lo_all, hi_all, lb, ub, backends[k], polish,
                fallbacks[k] if fallbacks else None, N_free,
            )  # fmt: skip
        if Qk is not None and Qk.shape[0] and k < last:
            # Freeze this level's row space for the levels below.
            Q = np.vstack([Q, Qk]) if Q.shape[0] else Qk
            P = (np.eye(n) if P is None else P) - Qk.T @ Qk
            info.rank = Qk.shape[0]
        if mi and k < last:
            c = lev.C @ x_new
            C_all = np.vstack([C_all, lev.C])
            lo_all = np.concatenate([lo_all, np.minimum(lev.lo, c)])
            hi_all = np.concatenate([hi_all, np.maximum(lev.hi, c)])
        x = x_new
        moved = True
        infos.append(info)
    return CascadeResult(np.minimum(np.maximum(x, lb), ub), infos)


_NO_ROWS: dict[int, np.ndarray] = {}
_EMPTY = np.zeros(0)


def _null_basis(Q: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, n - r) of the complement of the orthonormal rows ``Q`` (r, n)."""
    r, n = Q.shape
    qr, tau, _, _ = _lapack.dgeqrf(Q.T)
    full = np.zeros((n, n))
    full[:, :r] = qr
    q, _, _ = _lapack.dorgqr(full, tau)
    return q[:, r:]


def _solve_level_qp(
    lev, WA, eps, x, Q, C_all, lo_all, hi_all, lb, ub, backend, polish, fallback, N_free=None
):
    """The level's QP, handed to the backend; falls back to ``x`` on failure.

    Without levels above, the variables are ``(x, s)`` and the box goes to the backend as box
    constraints. Below a level, the frozen equalities are eliminated: ``x = x_prev + N z`` with
    ``N`` an orthonormal basis of the free space, so the QP is small, has no equality rows and
    stays well conditioned for first-order solvers (the box becomes rows on ``z``).

    With ``polish``, the backend's point (or its last iterate, when it gave up) is refined on
    its active set and kept only when a KKT certificate holds (:mod:`wbik.qp.polish`).
    """
    n = x.shape[0]
    mi = lev.C.shape[0]
    me = WA.shape[0]
    if Q.shape[0] == 0:
        N = None
        d = n
        M = WA
    else:
        N = _null_basis(Q) if N_free is None else N_free
        d = N.shape[1]
        if d == 0:
            return x, LevelInfo("no_freedom")
        M = WA @ N if me else np.zeros((0, d))
    nz = d + mi
    H = np.zeros((nz, nz))
    if me:
        H[:d, :d] = M.T @ M
    # Proximal damping towards the previous level's optimum: the user's damping (Pink's
    # semantics, so a one-level stack gives Pink's step), floored so that H stays definite.
    reg = max(eps, 1e-12)
    H.flat[: d * (nz + 1) : nz + 1] += reg
    if N is None:
        g_x = -WA.T @ (lev.w * lev.b) - reg * x if me else -reg * x
    else:
        g_x = M.T @ (WA @ x - lev.w * lev.b) if me else np.zeros(d)
    if mi:
        H.flat[d * (nz + 1) :: nz + 1] = np.maximum(lev.wc**2, 1e-12)
    g = np.zeros(nz)
    g[:d] = g_x
    if N is None:
        nc = C_all.shape[0]
        C_qp = np.zeros((nc + mi, nz))
        C_qp[:nc, :n] = C_all
        C_qp[nc:, :n] = lev.C
        if nc:  # the rows above hold at x to the backend's tolerance: make x exactly feasible
            c = C_all @ x
            lo_qp = np.concatenate([np.minimum(lo_all, c), lev.lo])
            hi_qp = np.concatenate([np.maximum(hi_all, c), lev.hi])
        else:
            lo_qp, hi_qp = lev.lo, lev.hi
        box_lo = np.concatenate([lb, np.full(mi, -np.inf)])
        box_hi = np.concatenate([ub, np.full(mi, np.inf)])
        A_eq = np.zeros((0, nz))
    else:
        finite = np.isfinite(lb) | np.isfinite(ub)
        Nb = N[finite]
        CN = C_all @ N
        nb, nc = Nb.shape[0], CN.shape[0]
        C_qp = np.zeros((nb + nc + mi, nz))
        C_qp[:nb, :d] = Nb
        C_qp[nb : nb + nc, :d] = CN
        C_qp[nb + nc :, :d] = lev.C @ N
        # z = 0 (x itself) must be feasible, exactly: levels above hold their rows only to the
        # backend's tolerance, and a 1e-12 infeasibility makes active-set solvers give up.
        c = C_all @ x
        # Bounds at exactly 0 on more rows than free variables (a degenerate vertex) make dual
        # active-set solvers report "inconsistent": a 1e-12 relaxation removes the degeneracy.
        lo_qp = np.concatenate(
            [
                np.minimum(lb[finite] - x[finite], 0.0) - DEGENERACY_RELAX,
                np.minimum(lo_all - c, 0.0) - DEGENERACY_RELAX,
                lev.lo - lev.C @ x,
            ]
        )
        hi_qp = np.concatenate(
            [
                np.maximum(ub[finite] - x[finite], 0.0) + DEGENERACY_RELAX,
                np.maximum(hi_all - c, 0.0) + DEGENERACY_RELAX,
                lev.hi - lev.C @ x,
            ]
        )
        box_lo = np.full(nz, -np.inf)
        box_hi = np.full(nz, np.inf)
        A_eq = np.zeros((0, nz))
    if mi:
        C_qp[-mi:, d:] = -np.eye(mi)
    # Costs are squared weights (a posture cost of 0.1 makes H ~ 1e-2): normalise the objective
    # so a backend's absolute tolerance on its dual residual means the same for every stack.
    scale = H.diagonal().max()
    if scale > 0.0:
        H /= scale
        g /= scale
    qp = (H, g, A_eq, _EMPTY, C_qp, lo_qp, hi_qp, box_lo, box_hi)
    z, status, iterations = _solve_and_polish(backend, qp, polish)
    if z is None and fallback is not None:
        # The backend gave up (ProxQP can stall or claim infeasibility on degenerate vertices):
        # the fallback solves the same QP, and the report names both.
        z, status_fb, iterations = _solve_and_polish(fallback, qp, polish)
        status = f"{fallback.name} fallback: {status_fb} (after {status})"
    if z is not None:
        x_new = z[:n] if N is None else x + N @ z[:d]
        return np.minimum(np.maximum(x_new, lb), ub), LevelInfo("qp", status, iterations)
    # Keep the levels above intact: fall back to the previous level's optimum.
    return x, LevelInfo("qp_failed", status, iterations)


def _solve_and_polish(backend, qp, polish):
    """(z or None, status, iterations) of one backend on ``qp``, polished when asked."""
    H, g, _A, _b, C, lo, hi, box_lo, box_hi = qp
    sol = backend.solve(*qp)
    z, status = sol.x, sol.status
    start = z if z is not None else sol.candidate
    if polish and start is not None and (z is None or not backend.exact):
        box = np.isfinite(box_lo) | np.isfinite(box_hi)
        if box.any():
            C = np.vstack([C, np.eye(H.shape[0])[box]])
            lo = np.concatenate([lo, box_lo[box]])
            hi = np.concatenate([hi, box_hi[box]])
        z_pol = _polish(H, g, C, lo, hi, start)
        if z_pol is not None:
            status = status + "+polished" if z is not None else f"polished ({status})"
            z = z_pol
    if z is not None and not np.isfinite(z).all():
        z = None
    return z, status, sol.iterations
