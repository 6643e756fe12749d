"""The free space each level leaves to the levels below, and the damped least squares in it.

:class:`StackedBasis` takes every non-last level's row basis from one Householder QR of their
weighted rows stacked in priority order; :class:`ProjectedBasis` projects the levels one by one
and takes each basis from a rank-revealing QR, for rank-deficient levels. The derivation is in
``docs/cascade.md``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack as _lapack

from wbik.cascade.records import RANK_RTOL


def posv(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve H x = rhs for symmetric positive definite H (LAPACK dposv; lstsq if it fails)."""
    _, x, info = _lapack.dposv(H, rhs)
    if info == 0:
        return x
    return np.linalg.lstsq(H, rhs, rcond=None)[0]


def full_rank_step(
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


def row_basis(MP: np.ndarray, ref: float = 0.0) -> np.ndarray:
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


def dls(M: np.ndarray, r: np.ndarray, eps: float, ref: float, Q: np.ndarray | None = None):
    """Damped least squares ``min |M s - r|^2 + eps |s|^2`` with ``s`` in the row space of ``M``.

    Returns ``(s, Qk)``: ``Qk`` (rank, d) orthonormal rows spanning that row space, or ``None``
    when the rows span the whole free space (the complement of the orthonormal rows ``Q``) and
    the normal equations, well conditioned, were solved directly. On the row basis the step is
    exactly ``M^T (M M^T + eps I)^-1 r``, without the squared conditioning of the normal
    equations in d variables. ``s`` is ``None`` when the rows have rank 0.
    """
    free = M.shape[1] if Q is None else M.shape[1] - Q.shape[0]
    if M.shape[0] >= free and (s := full_rank_step(M, r, eps, Q, ref)) is not None:
        return s, None
    Qk = row_basis(M, ref)
    if not Qk.shape[0]:
        return None, Qk
    return dls_on(Qk.T, M, r, eps), Qk


def dls_on(B: np.ndarray, M: np.ndarray, r: np.ndarray, eps: float) -> np.ndarray:
    """``B y`` with ``y = argmin |M B y - r|^2 + eps |y|^2``, for orthonormal columns ``B``."""
    C = M @ B
    H = C.T @ C
    H.flat[:: H.shape[0] + 1] += eps
    return B @ posv(H, C.T @ r)


class StackedBasis:
    """The free spaces of every level from one Householder QR of all non-last levels' rows.

    ``[W_0 A_0; W_1 A_1; ...]^T = Q R`` in priority order: the columns of ``Q`` that belong to
    level k span its rows projected on the complement of the levels above, which is exactly
    the row basis the level freezes, and the columns after them span the free space below it.
    One QR replaces a QR and two projections per level. Taken only when every level's block
    has full row rank (its QR pivots above the rank threshold, as :func:`row_basis` decides);
    otherwise :class:`ProjectedBasis` handles the rank deficiencies level by level.
    """

    def __init__(self, Qf: np.ndarray, starts: list[int], ends: list[int]):
        self.Qf, self.starts, self.ends = Qf, starts, ends
        #: The rank of the last level's rows on the free space (set by its candidate).
        self.last_rank: int | None = None

    @classmethod
    def try_build(cls, WAs: list[np.ndarray], last: int, n: int) -> StackedBasis | None:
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
            return dls_on(self.Qf[:, a:b], WA, r, eps)
        # The last level: anything in the free space, in the coordinates of its basis N.
        N = self.Qf[:, a:]
        z, Qk = dls(WA @ N, r, eps, float(np.abs(WA).max()))
        self.last_rank = N.shape[1] if Qk is None else Qk.shape[0]
        return None if z is None else N @ z

    def basis(self, k: int) -> np.ndarray | None:
        a = self.starts[k]
        return self.Qf[:, a:] if a else None

    def level_basis(self, k: int, WA: np.ndarray, is_last: bool) -> np.ndarray:
        """Orthonormal columns (n, r) spanning level k's rows projected on its free space."""
        a, b = self.starts[k], self.ends[k]
        if not is_last:
            return self.Qf[:, a:b]
        N = self.Qf[:, a:]
        return N @ row_basis(WA @ N, float(np.abs(WA).max())).T

    def freeze(self, k: int) -> int:
        return self.ends[k] - self.starts[k]


class ProjectedBasis:
    """The free space as the complement of frozen orthonormal rows ``Q``, level by level.

    Each level's rows are projected on it (``W A - (W A Q^T) Q``, two thin products), and
    its row basis (a rank-revealing QR, :func:`row_basis`) joins ``Q`` when it freezes.
    """

    def __init__(self, n: int):
        self.n = n
        self.Q: np.ndarray | None = None  # (r, n); None: nothing frozen yet
        #: The rank of the last level's rows on the free space (set by its candidate).
        self.last_rank: int | None = None
        self._pending: np.ndarray | None = None

    def free(self, k: int) -> int:
        return self.n if self.Q is None else self.n - self.Q.shape[0]

    def candidate(self, k, WA, r, eps, is_last):
        Q = self.Q
        ref = 0.0 if Q is None else float(np.abs(WA).max())
        MP = WA if Q is None else WA - (WA @ Q.T) @ Q
        step, Qk = dls(MP, r, eps, ref, Q)
        if is_last:
            self.last_rank = self.free(k) if Qk is None else Qk.shape[0]
        if Qk is None and not is_last:
            # Everything left is frozen: the complement of Q (or all of R^n).
            Qk = eye(self.n) if Q is None else null_basis(Q).T
        self._pending = Qk
        return step

    def basis(self, k: int) -> np.ndarray | None:
        return None if self.Q is None else null_basis(self.Q)

    def level_basis(self, k: int, WA: np.ndarray, is_last: bool) -> np.ndarray:
        """Orthonormal columns (n, r) spanning level k's rows projected on its free space."""
        Q = self.Q
        if Q is None:
            return row_basis(WA).T
        return row_basis(WA - (WA @ Q.T) @ Q, float(np.abs(WA).max())).T

    def freeze(self, k: int) -> int:
        Qk, self._pending = self._pending, None
        if Qk is None or not Qk.shape[0]:
            return 0
        self.Q = Qk if self.Q is None else np.vstack([self.Q, Qk])
        return Qk.shape[0]


_EYES: dict[int, np.ndarray] = {}


def eye(n: int) -> np.ndarray:
    """A cached, read-only identity (n, n)."""
    if n not in _EYES:
        eye = np.eye(n)
        eye.flags.writeable = False
        _EYES[n] = eye
    return _EYES[n]


def null_basis(Q: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, n - r) of the complement of the orthonormal rows ``Q`` (r, n)."""
    r, n = Q.shape
    qr, tau, _, _ = _lapack.dgeqrf(Q.T)
    full = np.zeros((n, n))
    full[:, :r] = qr
    q, _, _ = _lapack.dorgqr(full, tau)
    return q[:, r:]
