"""One level's QP: built in the free space the levels above leave, handed to the backend,
and used only once certified (polished, retried cold, or re-solved by the fallback)."""

from __future__ import annotations

import numpy as np

from wbik.cascade.records import DEGENERACY_RELAX, LevelInfo
from wbik.qp.certify import certify
from wbik.qp.polish import polish as _polish

_EMPTY = np.zeros(0)


def solve_level_qp(
    lev, WA, eps, x, N, C_all, lo_all, hi_all, lb, ub, backend, polish, fallback, smoothing=None
):
    """The level's QP, handed to the backend; falls back to ``x`` on failure.

    ``smoothing = (lam, B)``: the damping ``lam |B^T (x - x_prev)|^2`` that
    :mod:`wbik.cascade.smoothing` adds, acting only in the level's projected row space ``B``
    (n, r), so that it never competes with the slack of the level's inequality rows along
    directions its equality rows do not span.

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
    if smoothing is not None:
        lam, B = smoothing
        NB = B if N is None else N.T @ B  # (d, r)
        H[:d, :d] += lam * (NB @ NB.T)
    if N is None:
        g_x = -WA.T @ (lev.w * lev.b) - reg * x if me else -reg * x
        if smoothing is not None:  # proximal to x: lam B B^T (z - x) in the variables z = x'
            g_x = g_x - smoothing[0] * (NB @ (NB.T @ x))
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
    z, status, iterations = solve_certified(backend, qp, polish)
    if z is None and fallback is not None:
        # The backend gave up (ProxQP can stall or claim infeasibility on degenerate vertices):
        # the fallback solves the same QP, and the report names both.
        z, status_fb, iterations = solve_certified(fallback, qp, polish)
        status = f"{fallback.name} fallback: {status_fb} (after {status})"
    if z is not None:
        x_new = z[:n] if N is None else x + N @ z[:d]
        return np.minimum(np.maximum(x_new, lb), ub), LevelInfo("qp", status, iterations)
    # Keep the levels above intact: fall back to the previous level's optimum.
    return x, LevelInfo("qp_failed", status, iterations)


def solve_certified(backend, qp, polish):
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
