"""The strict-priority cascade in NumPy: every level in order, closed form or QP.

Decision variable: the displacement ``x = dq = v dt`` (nv,). Level k solves

    min  1/2 |W_k (A_k x - b_k)|^2 + 1/2 |W_s s|^2 + eps_k/2 |x - x*_{k-1}|^2
    s.t. l_k <= C_k x - s <= u_k                       (this level's inequality rows, slack s)
         Q x = Q x*_{k-1}                              (every equality level above, compressed)
         l_j' <= C_j x <= u_j'                         (inequality levels above, at their slack)
         hard rows and box bounds lb <= x <= ub

The equality levels above are eliminated. One Householder QR of every non-last level's weighted
rows, stacked in priority order, gives each level's row basis in the free space the levels
above leave (its own columns of Q) and the free space below it (the columns after them)
(:class:`~wbik.cascade.spaces.StackedBasis`). When a level's block is rank deficient (redundant rows, a singular
configuration, rows the levels above already pin down), the levels are projected one by one
instead and each level's basis comes from a column-pivoted, rank-revealing QR with a relative
threshold (:class:`~wbik.cascade.spaces.ProjectedBasis`). Either way redundant rows and singular directions are dropped
instead of freezing a tolerance-sized residual, and lower levels never become infeasible
through drift: ``Q x = Q x*_{k-1}`` above holds by construction, x = x*_{k-1} + N z.

When the level's equality least-squares solution inside the free space satisfies every bound
and inequality row, it is the exact optimum of the QP above (a convex problem whose
unconstrained minimiser is feasible), so the QP backend is skipped for that level
(``shortcut=True``). Otherwise the backend solves the level, in the coordinates ``z``. The
compiled path of :mod:`wbik.cascade.compiled` (native) computes the same closed forms in one call.
"""

from __future__ import annotations

import numpy as np

from wbik.cascade.level_qp import solve_level_qp
from wbik.cascade.records import FEAS_TOL, CascadeResult, LevelInfo, LevelRows
from wbik.cascade.smoothing import LevelSpectrum, Smoothing, fit_in_box, task_sigma
from wbik.cascade.spaces import ProjectedBasis, StackedBasis
from wbik.qp.base import QPBackend

_ALL = np.logical_and.reduce  # .all() without the Python wrapper


def _rows_ok(C: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> bool:
    if C.shape[0] == 0:
        return True
    c = C @ x
    return bool(_ALL(c >= lo - FEAS_TOL) and _ALL(c <= hi + FEAS_TOL))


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
    smoothing: Smoothing | None = None,
    trust_region: bool = False,
    last_smoothing: tuple[float | None, float, bool] | None = None,
) -> CascadeResult:
    """Solve the levels in order; returns the displacement and per-level information.

    ``lb <= 0 <= ub`` and ``lo_hard <= 0 <= hi_hard`` must hold, so that ``x = 0`` is feasible
    for the hard constraints and every level's QP is feasible. ``qp_from``: a level already
    known to need its QP (the compiled closed form found its solution infeasible); when it is
    the last level, or the stacked bases apply, its closed-form candidate is not recomputed.

    Each level's closed-form candidate lives in the free space left by the levels above: it
    solves its damped least squares on the orthonormal basis of its own projected row space,
    which a non-last level then freezes (see :class:`~wbik.cascade.spaces.StackedBasis` and :class:`~wbik.cascade.spaces.ProjectedBasis`). The
    step so has no component along frozen rows nor along directions no task spans.

    With ``smoothing`` (:class:`~wbik.cascade.smoothing.Smoothing`), every level below level
    0 is damped by its rules: near singularities, below near-singular levels, and (with
    ``trust_region``, rule 3) when its step would leave the box; each level's report then
    carries ``sigma_min``, ``damping`` and ``trust_region`` (rule 3 acted).

    ``last_smoothing = (sigma_min, damping, trust_region)``: with ``qp_from`` the last level,
    what the compiled closed form found for it when it applied the rules (the solver passes
    it): that level goes to its damped QP with it, its closed-form candidate and rules not
    worked out again.
    """
    n = lb.shape[0]
    x = np.zeros(n)
    C_all, lo_all, hi_all = C_hard, lo_hard, hi_hard
    infos: list[LevelInfo] = []
    last = len(levels) - 1
    while last >= 0 and levels[last].empty:
        last -= 1
    WAs = [lev.w[:, None] * lev.A if lev.A.shape[0] else lev.A for lev in levels]
    space = StackedBasis.try_build(WAs, last, n) or ProjectedBasis(n)
    moved = False
    smooth = smoothing is not None and smoothing.enabled
    above = 0.0  # the largest singular factor of the task levels above
    for k, lev in enumerate(levels):
        if lev.empty:
            infos.append(LevelInfo("empty"))
            continue
        me, mi = lev.A.shape[0], lev.C.shape[0]
        eps = damping + lev.mu
        WA = WAs[k]
        x_try = x
        sigma, added, B, trusted = None, 0.0, None, False
        known_qp = k == qp_from and (k == last or isinstance(space, StackedBasis)) and not smooth
        hinted = smooth and k > 0 and k == qp_from == last and last_smoothing is not None
        if hinted and me and space.free(k):
            assert last_smoothing is not None
            sigma, added, trusted = last_smoothing
            if added > 0.0:
                B = space.level_basis(k, WA, True)
                space.last_rank = B.shape[1]
            known_qp = True
        if me and space.free(k) and not known_qp:
            r = lev.w * (lev.b - lev.A @ x) if moved else lev.w * lev.b
            step = space.candidate(k, WA, r, eps, k == last)
            if smooth and k > 0 and smoothing is not None:
                step, sigma, added, f, B, trusted = _smoothed(
                    smoothing, space, k, k == last, WA, lev.w, lev.tasks, r, eps, above, step,
                    x, lb, ub, trust_region, (C_all, lo_all, hi_all),
                )  # fmt: skip
                above = max(above, f)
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
            x_new, info = solve_level_qp(
                lev, WA, eps, x, space.basis(k), C_all, lo_all, hi_all, lb, ub, backends[k],
                polish, fallbacks[k] if fallbacks else None, (added, B) if added else None,
            )  # fmt: skip
        info.sigma_min, info.damping, info.trust_region = sigma, added, trusted
        if k < last:
            info.rank = space.freeze(k) if me else 0
            if mi:
                c = lev.C @ x_new
                C_all = np.vstack([C_all, lev.C])
                lo_all = np.concatenate([lo_all, np.minimum(lev.lo, c)])
                hi_all = np.concatenate([hi_all, np.maximum(lev.hi, c)])
        elif me and space.free(k):
            if space.last_rank is None:  # the candidate was skipped (a known QP level)
                space.last_rank = space.level_basis(k, WA, True).shape[1]
            info.rank = space.last_rank
        x = x_new
        moved = True
        infos.append(info)
    return CascadeResult(np.minimum(np.maximum(x, lb), ub), infos)


def _smoothed(
    smoothing, space, k, is_last, WA, w, tasks, r, eps, above, step, x, lb, ub, trust, rows
):
    """Level k's step under :class:`~wbik.cascade.smoothing.Smoothing`.

    Returns ``(step, sigma_min, added damping, singular factor, B, rule 3 acted)``, ``B`` the
    orthonormal basis of the level's projected rows (where the damping acts); the step is the
    undamped candidate itself when no rule applies.
    """
    B = space.level_basis(k, WA, is_last)
    if not B.shape[1]:
        return step, None, 0.0, 0.0, B, False
    spectrum = LevelSpectrum(B, WA, r)
    # Rules 1 and 2 per task (a weak regulariser beside a strong task is not a singularity).
    sigma, f, added = np.inf, 0.0, 0.0
    for sl in tasks:
        wt = float(np.abs(w[sl]).max(initial=0.0))
        if wt <= 0.0:
            continue
        s_t = task_sigma(spectrum.C[sl], float(np.abs(WA[sl]).max(initial=0.0)))
        if s_t is None:
            continue
        f_t = smoothing.singular_factor(s_t, wt)
        sigma = min(sigma, s_t / wt)
        f = max(f, f_t)
        rt = r[sl]
        added = max(added, smoothing.damping(f_t, 0.0, float(rt @ rt), wt))
    if above > 0.0:
        wmax = float(np.abs(w).max())
        added += smoothing.damping(0.0, above, float(r @ r), wmax)
    if added > 0.0:
        step = spectrum.step(eps + added)
    trusted = False
    if trust and step is not None:
        if not _rows_hold(x + step, lb, ub, *rows):
            lam = fit_in_box(spectrum, eps + added, x, lb, ub, rows)
            added = lam - eps
            step = spectrum.step(lam)
            trusted = True
    return step, (None if sigma == np.inf else sigma), added, f, B, trusted
