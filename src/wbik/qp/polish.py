"""Active-set polishing of an approximate QP solution, with a KKT certificate.

First-order and interior-point backends (ProxQP, OSQP, Clarabel, PIQP) stop at a tolerance; on
the degenerate vertices that IK produces (many joints and frozen rows active at once) ProxQP can
stop 1e-4 away from the optimum or report a false infeasibility. Polishing guesses the active set
from the approximate point, solves the equality-constrained QP on it exactly, and accepts the
result only when it is feasible and its KKT multipliers have the right signs (found by
non-negative least squares, so degenerate, linearly dependent active sets are handled). A polish
that cannot certify its point returns ``None``; the cascade then retries the backend cold or
hands the level to its fallback (:func:`wbik.cascade.level_qp.solve_certified`).

For ``min 1/2 x^T H x + g^T x  s.t.  l <= C x <= u`` a point is optimal iff it is feasible and
``H x + g = C_l^T y_l - C_u^T y_u`` with ``y >= 0`` over the rows active at ``l`` and ``u``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack as _lapack

from wbik import native
from wbik._checks import all_finite

#: Distances to a bound under which a row is guessed active, tried in order.
ACTIVE_TOLS = (1e-7, 1e-5)
#: Multipliers above this share of the largest one mark a row active (the dual guess).
DUAL_ACTIVE_RTOL = 1e-6
#: Feasibility slack and relative KKT residual a polished point must meet.
FEAS_TOL = 1e-10
KKT_RTOL = 1e-9


_EMPTY = np.zeros(0)


def polish(
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    duals: np.ndarray | None = None,
) -> np.ndarray | None:
    """Exact optimum on the active set guessed from ``x``, or ``None`` if not certified
    (the arguments of :func:`reference_polish`).

    The native core decides every guess (about 60 us instead of 270 on the retargeter's
    levels): at once when the active rows are independent and their multipliers need no sign
    fixing, else by its own non-negative least squares (Lawson and Hanson's, the problem the
    reference hands to ``scipy.optimize.nnls``); one that runs past its iterations goes to
    :func:`reference_polish`. ``tests/qp/test_polish.py`` holds the two to the same answers.
    """
    if H.shape[0] == 0 or not all_finite(x):  # no variable, or no point to polish
        return None
    out = np.empty(H.shape[0])
    # Multipliers of another shape give no dual guess, as in the reference.
    given = _EMPTY if duals is None or duals.shape != lo.shape else duals
    code = native.polish(
        H, g, C, lo, hi, x, given, *ACTIVE_TOLS,
        DUAL_ACTIVE_RTOL, FEAS_TOL, KKT_RTOL, out,
    )  # fmt: skip
    if code == native.POLISH_CERTIFIED:
        return out
    if code == native.POLISH_REJECTED:
        return None
    return reference_polish(H, g, C, lo, hi, x, duals)


def reference_polish(
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    duals: np.ndarray | None = None,
) -> np.ndarray | None:
    """Exact optimum on the active set guessed from ``x``, or ``None`` if not certified (the
    NumPy reference of :func:`polish`).

    Parameters
    ----------
    H, g : (n, n), (n,)
        Positive definite Hessian and gradient.
    C, lo, hi : (m, n), (m,), (m,)
        Inequality rows ``lo <= C x <= hi`` (infinite entries mean no bound; box bounds as
        identity rows).
    x : (n,)
        The backend's approximate solution.
    duals : (m,) or None
        The backend's multipliers of the rows (positive at ``hi``, negative at ``lo``), when
        it has them: the rows they push on are tried as the active set first.
    """
    if not np.isfinite(x).all():
        return None
    if C.shape[0] == 0:  # unconstrained: the exact minimiser
        try:
            return _solve_on_active(H, g, C, lo, hi, np.zeros(0, bool), np.zeros(0, bool))
        except np.linalg.LinAlgError:
            return None
    for at_lo, at_hi in _guesses(C @ x, lo, hi, duals):
        try:
            x_star = _solve_on_active(H, g, C, lo, hi, at_lo, at_hi)
        except np.linalg.LinAlgError:
            continue
        if x_star is not None:
            return x_star
    return None


def _guesses(r, lo, hi, duals):
    """Active sets to try, in order: the rows the multipliers push on (they often name the
    active set where the point, 1e-4 off, cannot), then the rows near a bound at each of
    :data:`ACTIVE_TOLS`."""
    finite_lo, finite_hi = np.isfinite(lo), np.isfinite(hi)
    if duals is not None and duals.shape == lo.shape and np.isfinite(duals).all():
        big = DUAL_ACTIVE_RTOL * max(float(np.abs(duals).max(initial=0.0)), 1e-300)
        yield finite_lo & (duals < -big), finite_hi & (duals > big)
    for tol in ACTIVE_TOLS:
        yield (
            finite_lo & (r - lo <= tol * (1.0 + np.abs(lo))),
            finite_hi & (hi - r <= tol * (1.0 + np.abs(hi))),
        )


def _solve_on_active(H, g, C, lo, hi, at_lo, at_hi) -> np.ndarray | None:
    rows = np.flatnonzero(at_lo | at_hi)
    n = H.shape[0]
    if rows.size == 0:
        x = np.linalg.solve(H, -g)
    else:
        Ca = C[rows]
        # A row active at both ends (lo == hi) is pinned to lo; otherwise to its active bound.
        ba = np.where(at_lo[rows], lo[rows], hi[rows])
        # Column-pivoted QR of the active rows (rank-revealing; dependent rows are checked by
        # the residual below): Ca[perm] = R^T Q^T, so the first ``rank`` columns of Q span
        # the rows and the others the null space in which the objective is minimised.
        qr, perm, tau, _, info = _lapack.dgeqp3(Ca.T)
        if info != 0:
            raise np.linalg.LinAlgError("dgeqp3 failed")
        k = min(Ca.shape)
        diag = np.abs(qr.diagonal()[:k])
        rank = int(np.count_nonzero(diag > 1e-10 * max(diag[0] if k else 0.0, 1.0)))
        full = np.zeros((n, n), order="F")
        full[:, :k] = qr[:, :k]
        Q, _, info = _lapack.dorgqr(full, tau[:k])
        if info != 0:
            raise np.linalg.LinAlgError("dorgqr failed")
        if rank:
            y, info = _lapack.dtrtrs(qr[:rank, :rank], ba[perm[:rank] - 1], lower=0, trans=1)
            if info != 0:
                raise np.linalg.LinAlgError("dtrtrs failed")
            x_p = Q[:, :rank] @ y
        else:
            x_p = np.zeros(n)
        if np.abs(Ca @ x_p - ba).max() > FEAS_TOL * (1.0 + np.abs(ba).max()):
            return None  # the guessed rows cannot all hold: wrong active set
        Z = Q[:, rank:]
        if Z.shape[1]:
            ZH = Z.T @ H
            _, w, info = _lapack.dposv(ZH @ Z, ZH @ x_p + Z.T @ g)
            if info != 0:
                raise np.linalg.LinAlgError("reduced Hessian not positive definite")
            x = x_p - Z @ w
        else:
            x = x_p
    c = C @ x
    with np.errstate(invalid="ignore"):  # inf - inf on unbounded rows compares False
        if (c < lo - FEAS_TOL * (1 + np.abs(lo))).any() or (
            c > hi + FEAS_TOL * (1 + np.abs(hi))
        ).any():
            return None
    grad = H @ x + g
    if rows.size == 0:
        return x if np.abs(grad).max() <= KKT_RTOL * (1.0 + np.abs(g).max()) else None
    lo_rows, hi_rows = np.flatnonzero(at_lo), np.flatnonzero(at_hi)
    M = np.hstack([C[lo_rows].T, -C[hi_rows].T])
    from scipy.optimize import nnls  # imported here: scipy.optimize adds ~0.5 s to every start

    _, resid = nnls(M, grad, maxiter=50 * (M.shape[1] + 1))
    scale = 1.0 + np.abs(g).max() + np.abs(H).max() * (1.0 + np.abs(x).max())
    if resid > KKT_RTOL * scale * np.sqrt(n):
        return None
    return x
