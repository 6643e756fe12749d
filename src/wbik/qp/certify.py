"""KKT certificates: is a backend's point the optimum of the QP it was given?

For the dense QP of :mod:`wbik.qp.base`,

    min_x 1/2 x^T H x + g^T x   s.t.   A x = b,   l <= C x <= u,   lb <= x <= ub,

a point ``x`` is optimal iff it is feasible and there are multipliers ``(y, z, zb)`` with

    H x + g + A^T y + C^T z + zb = 0,
    z_i > 0 only where C_i x = u_i,   z_i < 0 only where C_i x = l_i   (same for zb and the box).

:func:`certify` checks these conditions to a relative tolerance. The multipliers come from the
backend when it returns them (ProxQP, DAQP), else they are estimated by non-negative least
squares on the rows active at ``x``. A backend's ``"solved"`` is never taken on trust: the
cascade keeps only certified points (see :func:`wbik.cascade.solve_cascade`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Scaled primal violation a certified point may have (displacements: 1e-10 m or rad at most
#: for unit-sized bounds).
PRIMAL_TOL = 1e-9
#: Scaled stationarity and complementarity residual a certified point may have.
DUAL_TOL = 1e-9
#: Distance (scaled) under which a row counts as active when multipliers are estimated.
ACTIVE_TOL = 1e-9


@dataclass(frozen=True)
class Certificate:
    """The scaled KKT residuals of a point; ``ok`` when all are within tolerance."""

    primal: float
    dual: float
    complementarity: float
    ok: bool


def _excess(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest violation of ``lo <= v <= hi``, relative to ``1 + |v|`` (infinite bounds never
    count: ``-inf - v`` and ``v - inf`` are ``-inf``)."""
    if not v.size:
        return 0.0
    return max(float((np.maximum(lo - v, v - hi) / (1.0 + np.abs(v))).max()), 0.0)


def primal_violation(qp: tuple, x: np.ndarray, c: np.ndarray | None = None) -> float:
    """Largest scaled violation of the equality, inequality and box rows at ``x`` (``c`` is
    ``C x`` when the caller has it)."""
    H, g, A, b, C, lo, hi, lb, ub = qp
    worst = _excess(x, lb, ub)
    if C.shape[0]:
        worst = max(worst, _excess(C @ x if c is None else c, lo, hi))
    if A.shape[0]:
        worst = max(worst, _excess(A @ x, b, b))
    return worst


def certify(
    qp: tuple,
    x: np.ndarray,
    duals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    *,
    primal_tol: float = PRIMAL_TOL,
    dual_tol: float = DUAL_TOL,
) -> Certificate:
    """The KKT certificate of ``x`` for ``qp = (H, g, A, b, C, l, u, lb, ub)``.

    Parameters
    ----------
    qp : tuple
        The QP as handed to :meth:`~wbik.qp.base.QPBackend.solve`.
    x : ndarray (n,)
        The point to check.
    duals : (y, z, zb) or None
        Multipliers of the equality rows, inequality rows and box in the sign convention
        above; ``None`` to estimate them (non-negative least squares on the active rows).
    """
    if x is None or x.shape != qp[1].shape or not np.isfinite(x).all():
        return Certificate(np.inf, np.inf, np.inf, False)
    H, g, A, b, C, lo, hi, lb, ub = qp
    c = C @ x if C.shape[0] else np.zeros(0)
    primal = primal_violation(qp, x, c)
    grad = H @ x + g
    gscale = (
        1.0
        + float(np.abs(g).max(initial=0.0))
        + float(np.abs(H).max(initial=0.0)) * (1.0 + float(np.abs(x).max(initial=0.0)))
    )
    if duals is not None:
        y, z, zb = duals
        if not (np.isfinite(y).all() and np.isfinite(z).all() and np.isfinite(zb).all()):
            return Certificate(primal, np.inf, np.inf, False)
        r = grad + (A.T @ y if A.shape[0] else 0.0) + (C.T @ z if C.shape[0] else 0.0) + zb
        dual = float(np.abs(r).max(initial=0.0)) / gscale
        comp = max(_complementarity(z, c, lo, hi), _complementarity(zb, x, lb, ub))
        comp /= gscale
    else:
        dual, comp = _estimated(grad, A, C, c, lo, hi, x, lb, ub), 0.0
        dual /= gscale
    ok = primal <= primal_tol and dual <= dual_tol and comp <= dual_tol
    return Certificate(primal, dual, comp, ok)


def _complementarity(z: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest ``|z_i| * gap_i`` (gaps capped at 1): a multiplier pushing on a row must sit on
    its bound; one on an infinite bound counts with its own size."""
    if not z.size:
        return 0.0
    up = np.maximum(z, 0.0) * np.minimum(np.abs(hi - c), 1.0)
    down = np.maximum(-z, 0.0) * np.minimum(np.abs(c - lo), 1.0)
    return float(np.maximum(up, down).max())


def _estimated(grad, A, C, c, lo, hi, x, lb, ub) -> float:
    """Stationarity residual with the best multipliers of the right signs on the active rows."""
    cols = [A.T, -A.T] if A.shape[0] else []
    for M, v, low, high in ((C, c, lo, hi), (None, x, lb, ub)):
        if v.size == 0:
            continue
        tol = ACTIVE_TOL * (1.0 + np.abs(v))
        at_lo = v - low <= tol  # never at an infinite bound: v + inf > tol
        at_hi = high - v <= tol
        if M is None:
            eye = np.eye(v.size)
            cols += [eye[:, at_lo], -eye[:, at_hi]]
        else:
            cols += [M[at_lo].T, -M[at_hi].T]
    cols = [m for m in cols if m.shape[1]]
    if not cols:
        return float(np.abs(grad).max(initial=0.0))
    # grad = sum(lambda_i * n_i), lambda >= 0 over the outward-normal columns (at a lower bound
    # the gradient may point into the row: +C_i; at an upper bound -C_i; equalities both).
    M = np.hstack(cols)
    from scipy.optimize import nnls  # imported here: scipy.optimize adds ~0.5 s to every start

    lam, _ = nnls(M, grad, maxiter=50 * (M.shape[1] + 1))
    return float(np.abs(M @ lam - grad).max(initial=0.0))
