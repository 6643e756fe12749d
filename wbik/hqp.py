"""The strict-priority cascade over one QP backend.

Decision variable: the displacement ``x = dq = v dt`` (nv,). Level k solves

    min  1/2 |W_k (A_k x - b_k)|^2 + 1/2 |W_s s|^2 + eps_k/2 |x - x*_{k-1}|^2
    s.t. l_k <= C_k x - s <= u_k                       (this level's inequality rows, slack s)
         Q x = Q x*_{k-1}                              (every equality level above, compressed)
         l_j' <= C_j x <= u_j'                         (inequality levels above, at their slack)
         hard rows and box bounds lb <= x <= ub

The equality levels above are eliminated. One Householder QR of every non-last level's weighted
rows, stacked in priority order, gives each level's row basis in the free space the levels
above leave (its own columns of Q) and the free space below it (the columns after them)
(:class:`_Stacked`). When a level's block is rank deficient (redundant rows, a singular
configuration, rows the levels above already pin down), the levels are projected one by one
instead and each level's basis comes from a column-pivoted, rank-revealing QR with a relative
threshold (:class:`_Projected`). Either way redundant rows and singular directions are dropped
instead of freezing a tolerance-sized residual, and lower levels never become infeasible
through drift: ``Q x = Q x*_{k-1}`` above holds by construction, x = x*_{k-1} + N z.

When the level's equality least-squares solution inside the free space satisfies every bound
and inequality row, it is the exact optimum of the QP above (a convex problem whose
unconstrained minimiser is feasible), so the QP backend is skipped for that level
(``shortcut=True``). Otherwise the backend solves the level, in the coordinates ``z``. The
compiled path of :mod:`wbik._kernel` computes the same closed forms in one call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack as _lapack

from wbik.qp.base import QPBackend
from wbik.qp.certify import certify
from wbik.qp.polish import polish as _polish

#: Relative threshold (on the pivoted-QR diagonal, close to the singular values) under which a
#: direction of a level is not frozen: the level has no real authority there.
RANK_RTOL = 1e-7
#: Slack allowed on inequality rows when checking the closed-form solution.
FEAS_TOL = 1e-12
#: Relaxation (m, rad) of the frozen rows and bounds of a level QP below the first: negligible
#: next to any tolerance, and the joint-limit box is restored exactly by the final clip.
DEGENERACY_RELAX = 1e-12
_ALL = np.logical_and.reduce  # .all() without the Python wrapper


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
    return bool(_ALL(c >= lo - FEAS_TOL) and _ALL(c <= hi + FEAS_TOL))


def _posv(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve H x = rhs for symmetric positive definite H (LAPACK dposv; lstsq if it fails)."""
    _, x, info = _lapack.dposv(H, rhs)
    if info == 0:
        return x
    return np.linalg.lstsq(H, rhs, rcond=None)[0]


def _full_rank_step(
    MP: np.ndarray, r: np.ndarray, eps: float, Q: np.ndarray | None = None, ref: float = 0.0
) -> np.ndarray | None:
    """The damped least-squares step of rows ``MP`` that span the whole free space.

    ``(MP^T MP + s Q^T Q + eps I)^-1 MP^T r``: the frozen rows ``Q`` enter with the scale ``s``
    of ``MP^T MP`` so that the matrix is definite and its conditioning is that of the free
    block; the right-hand side lies in the free space, and so does the step. ``None`` unless
    the Cholesky pivots show a condition number under about 1e6, relative also to ``ref``, the
    size of the unprojected rows (rows that the levels above pin down entirely project to
    round-off, which must not count as full rank); the caller then uses the row basis.
    """
    H = MP.T @ MP
    if Q is not None:
        H += H.diagonal().max() * (Q.T @ Q)
    H.flat[:: H.shape[0] + 1] += eps
    c, x, info = _lapack.dposv(H, MP.T @ r)
    if info != 0:
        return None
    d = c.diagonal()
    low = d.min()
    # The pivots must show the rows, not the damping: rows that are all zero (a fixed frame)
    # have pivots sqrt(eps) only, and would otherwise pass for full rank and freeze everything.
    return x if low * low - eps > 1e-6 * max(d.max() ** 2, ref * ref) else None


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
    # Without pivoting the diagonal need not show the rows' size (a zero first row gives a zero
    # diagonal whatever follows): only a clean diagonal is trusted, the pivoted QR decides else.
    top = max(diag.max(), ref)
    if m <= n and top > 0.0 and diag.min() > 1e3 * RANK_RTOL * top:
        q, _, _ = _lapack.dorgqr(qr[:, :k], tau[:k])
        return q.T
    qr, _, tau, _, _ = _lapack.dgeqp3(MP.T)
    diag = np.abs(qr.diagonal()[:k])
    if diag[0] == 0.0:
        return np.zeros((0, n))
    rank = int(np.count_nonzero(diag > RANK_RTOL * max(diag[0], ref)))
    q, _, _ = _lapack.dorgqr(qr[:, :k], tau[:k])
    return q[:, :rank].T


def _rows_hold(x, lb, ub, C, lo, hi) -> bool:
    """Whether ``x`` is inside the box and the rows ``lo <= C x <= hi`` (to ``FEAS_TOL``)."""
    return bool(_ALL(lb <= x) and _ALL(x <= ub)) and _rows_ok(C, lo, hi, x)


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
    qp_from: int | None = None,
) -> CascadeResult:
    """Solve the levels in order; returns the displacement and per-level information.

    ``lb <= 0 <= ub`` and ``lo_hard <= 0 <= hi_hard`` must hold, so that ``x = 0`` is feasible
    for the hard constraints and every level's QP is feasible. ``qp_from``: a level already
    known to need its QP (the compiled closed form found its solution infeasible); when it is
    the last level, or the stacked bases apply, its closed-form candidate is not recomputed.

    Each level's closed-form candidate lives in the free space left by the levels above: it
    solves its damped least squares on the orthonormal basis of its own projected row space,
    which a non-last level then freezes (see :class:`_Stacked` and :class:`_Projected`). The
    step so has no component along frozen rows nor along directions no task spans.
    """
    n = lb.shape[0]
    x = np.zeros(n)
    C_all, lo_all, hi_all = C_hard, lo_hard, hi_hard
    infos: list[LevelInfo] = []
    last = len(levels) - 1
    while last >= 0 and levels[last].empty:
        last -= 1
    WAs = [lev.w[:, None] * lev.A if lev.A.shape[0] else lev.A for lev in levels]
    space = _Stacked.try_build(WAs, last, n) or _Projected(n)
    moved = False
    for k, lev in enumerate(levels):
        if lev.empty:
            infos.append(LevelInfo("empty"))
            continue
        me, mi = lev.A.shape[0], lev.C.shape[0]
        eps = damping + lev.mu
        WA = WAs[k]
        x_try = x
        known_qp = k == qp_from and (k == last or isinstance(space, _Stacked))
        if me and space.free(k) and not known_qp:
            r = lev.w * (lev.b - lev.A @ x) if moved else lev.w * lev.b
            step = space.candidate(k, WA, r, eps, k == last)
            if step is not None:
                x_try = x + step
        if (
            shortcut
            and not known_qp
            and _rows_hold(x_try, lb, ub, C_all, lo_all, hi_all)
            and (mi == 0 or _rows_ok(lev.C, lev.lo, lev.hi, x_try))
        ):
            x_new = x_try
            info = LevelInfo("closed_form")
        else:
            x_new, info = _solve_level_qp(
                lev, WA, eps, x, space.basis(k), C_all, lo_all, hi_all, lb, ub, backends[k],
                polish, fallbacks[k] if fallbacks else None,
            )  # fmt: skip
        if k < last:
            info.rank = space.freeze(k) if me else 0
            if mi:
                c = lev.C @ x_new
                C_all = np.vstack([C_all, lev.C])
                lo_all = np.concatenate([lo_all, np.minimum(lev.lo, c)])
                hi_all = np.concatenate([hi_all, np.maximum(lev.hi, c)])
        x = x_new
        moved = True
        infos.append(info)
    return CascadeResult(np.minimum(np.maximum(x, lb), ub), infos)


def _dls(M: np.ndarray, r: np.ndarray, eps: float, ref: float, Q: np.ndarray | None = None):
    """Damped least squares ``min |M s - r|^2 + eps |s|^2`` with ``s`` in the row space of ``M``.

    Returns ``(s, Qk)``: ``Qk`` (rank, d) orthonormal rows spanning that row space, or ``None``
    when the rows span the whole free space (the complement of the orthonormal rows ``Q``) and
    the normal equations, well conditioned, were solved directly. On the row basis the step is
    exactly ``M^T (M M^T + eps I)^-1 r``, without the squared conditioning of the normal
    equations in d variables. ``s`` is ``None`` when the rows have rank 0.
    """
    free = M.shape[1] if Q is None else M.shape[1] - Q.shape[0]
    if M.shape[0] >= free and (s := _full_rank_step(M, r, eps, Q, ref)) is not None:
        return s, None
    Qk = _row_basis(M, ref)
    if not Qk.shape[0]:
        return None, Qk
    return _dls_on(Qk.T, M, r, eps), Qk


def _dls_on(B: np.ndarray, M: np.ndarray, r: np.ndarray, eps: float) -> np.ndarray:
    """``B y`` with ``y = argmin |M B y - r|^2 + eps |y|^2``, for orthonormal columns ``B``."""
    C = M @ B
    H = C.T @ C
    H.flat[:: H.shape[0] + 1] += eps
    return B @ _posv(H, C.T @ r)


class _Stacked:
    """The free spaces of every level from one Householder QR of all non-last levels' rows.

    ``[W_0 A_0; W_1 A_1; ...]^T = Q R`` in priority order: the columns of ``Q`` that belong to
    level k span its rows projected on the complement of the levels above, which is exactly
    the row basis the level freezes, and the columns after them span the free space below it.
    One QR replaces a QR and two projections per level. Taken only when every level's block
    has full row rank (its QR pivots above the rank threshold, as :func:`_row_basis` decides);
    otherwise :class:`_Projected` handles the rank deficiencies level by level.
    """

    def __init__(self, Qf: np.ndarray, starts: list[int], ends: list[int]):
        self.Qf, self.starts, self.ends = Qf, starts, ends

    @classmethod
    def try_build(cls, WAs: list[np.ndarray], last: int, n: int) -> _Stacked | None:
        blocks = [WA for WA in WAs[:last] if WA.shape[0]]
        m = sum(WA.shape[0] for WA in blocks)
        if not blocks or m >= n:
            return None
        At = np.empty((n, m), order="F")
        starts, ends = [], []
        col = 0
        for k in range(last + 1):
            starts.append(col)
            if k < last and WAs[k].shape[0]:
                At[:, col : col + WAs[k].shape[0]] = WAs[k].T
                col += WAs[k].shape[0]
            ends.append(col)
        qr, tau, _, info = _lapack.dgeqrf(At, lwork=64 * n, overwrite_a=True)
        diag = np.abs(qr.diagonal())
        for k in range(last):
            a, b = starts[k], ends[k]
            if b > a:
                # Relative to the unprojected rows below the first block: a level that the
                # levels above pin down shows round-off pivots, a rank deficiency.
                ref = float(np.abs(WAs[k]).max()) if a else 0.0
                seg = diag[a:b]
                if seg.min() <= 1e3 * RANK_RTOL * max(seg.max(), ref):
                    return None
        full = np.zeros((n, n), order="F")
        full[:, :m] = qr
        Qf, _, _ = _lapack.dorgqr(full, tau, lwork=64 * n, overwrite_a=True)
        return cls(Qf, starts, ends)

    def free(self, k: int) -> int:
        return self.Qf.shape[0] - self.starts[k]

    def candidate(self, k, WA, r, eps, is_last):
        a, b = self.starts[k], self.ends[k]
        if not is_last:
            return _dls_on(self.Qf[:, a:b], WA, r, eps)
        # The last level: anything in the free space, in the coordinates of its basis N.
        N = self.Qf[:, a:]
        z, _ = _dls(WA @ N, r, eps, float(np.abs(WA).max()))
        return None if z is None else N @ z

    def basis(self, k: int) -> np.ndarray | None:
        a = self.starts[k]
        return self.Qf[:, a:] if a else None

    def freeze(self, k: int) -> int:
        return self.ends[k] - self.starts[k]


class _Projected:
    """The free space as the complement of frozen orthonormal rows ``Q``, level by level.

    Each level's rows are projected on it (``W A - (W A Q^T) Q``, two thin products), and
    its row basis (a rank-revealing QR, :func:`_row_basis`) joins ``Q`` when it freezes.
    """

    def __init__(self, n: int):
        self.n = n
        self.Q: np.ndarray | None = None  # (r, n); None: nothing frozen yet
        self._pending: np.ndarray | None = None

    def free(self, k: int) -> int:
        return self.n if self.Q is None else self.n - self.Q.shape[0]

    def candidate(self, k, WA, r, eps, is_last):
        Q = self.Q
        ref = 0.0 if Q is None else float(np.abs(WA).max())
        MP = WA if Q is None else WA - (WA @ Q.T) @ Q
        step, Qk = _dls(MP, r, eps, ref, Q)
        if Qk is None and not is_last:
            # Everything left is frozen: the complement of Q (or all of R^n).
            Qk = _eye(self.n) if Q is None else _null_basis(Q).T
        self._pending = Qk
        return step

    def basis(self, k: int) -> np.ndarray | None:
        return None if self.Q is None else _null_basis(self.Q)

    def freeze(self, k: int) -> int:
        Qk, self._pending = self._pending, None
        if Qk is None or not Qk.shape[0]:
            return 0
        self.Q = Qk if self.Q is None else np.vstack([self.Q, Qk])
        return Qk.shape[0]


_EMPTY = np.zeros(0)
_EYES: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A cached, read-only identity (n, n)."""
    if n not in _EYES:
        eye = np.eye(n)
        eye.flags.writeable = False
        _EYES[n] = eye
    return _EYES[n]


def _null_basis(Q: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, n - r) of the complement of the orthonormal rows ``Q`` (r, n)."""
    r, n = Q.shape
    qr, tau, _, _ = _lapack.dgeqrf(Q.T)
    full = np.zeros((n, n))
    full[:, :r] = qr
    q, _, _ = _lapack.dorgqr(full, tau)
    return q[:, r:]


def _solve_level_qp(lev, WA, eps, x, N, C_all, lo_all, hi_all, lb, ub, backend, polish, fallback):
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
    if N is None:
        d = n
        M = WA
    else:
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
    """(z or None, status, iterations): ``backend``'s answer to ``qp`` once it is certified.

    Every answer is checked (:func:`wbik.qp.certify.certify`: feasibility of every row and
    bound, and the KKT conditions, with the backend's multipliers when it returns them) before
    it is used; a backend's "solved" is never taken on trust. An answer that fails is polished
    (:mod:`wbik.qp.polish`: the exact optimum of the active set guessed from it, kept only
    under its own KKT certificate); a warm-started backend whose claimed solution fails both
    is asked again cold, as a warm start from another step's active set can end on a wrong
    point that its stopping test accepts. ``None`` when no certified point came out.
    """
    status, iterations = "", 0
    for warm in (True, False) if backend.warm_starts else (True,):
        sol = backend.solve(*qp, warm=warm)
        tried = sol.status if warm else f"cold: {sol.status}"
        status = tried if not status else f"{status}; {tried}"
        iterations += sol.iterations
        z = _certified(qp, sol, polish, backend.exact)
        if z is not None:
            return z, status if z is sol.x else status + "+polished", iterations
        if sol.x is None:
            # Out of iterations (or an error), not a wrong claim: a cold start would only
            # spend as long again; the fallback takes over.
            break
    return None, status + " (uncertified)", iterations


def _certified(qp, sol, polish, exact):
    """A certified point from ``sol``, or ``None``.

    An active-set backend's answer is checked first (its KKT certificate is cheap and usually
    holds); an iterative backend's answer is polished (its point is the optimum only to its
    tolerance, the polished one exactly), and kept as it is only without polishing, when its
    own certificate holds.
    """
    if exact and sol.x is not None and certify(qp, sol.x, sol.duals).ok:
        return sol.x
    start = sol.x if sol.x is not None else sol.candidate
    if polish and start is not None and np.isfinite(start).all():
        z = _polish_from(qp, sol, start)
        if z is not None:
            return z
    if not exact and not polish and sol.x is not None and certify(qp, sol.x, sol.duals).ok:
        # Raw answers only when asked for: one certified to a tolerance is not unique along
        # directions the level hardly weighs, so two runs could differ there (the polished
        # point, or the exact fallback's, is the same every time).
        return sol.x
    return None


def _polish_from(qp, sol, start):
    H, g, _A, _b, C, lo, hi, box_lo, box_hi = qp
    box = np.isfinite(box_lo) | np.isfinite(box_hi)
    duals = None
    if sol.duals is not None:
        duals = np.concatenate([sol.duals[1], sol.duals[2][box]])
    if box.any():
        C = np.vstack([C, np.eye(H.shape[0])[box]])
        lo = np.concatenate([lo, box_lo[box]])
        hi = np.concatenate([hi, box_hi[box]])
    return _polish(H, g, C, lo, hi, start, duals)
