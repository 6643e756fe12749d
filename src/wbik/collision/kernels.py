"""The compiled (numba) kernels of the collision rows: one call per step for the hot paths.

* :func:`advance_bounds`: the motion broad phase; :func:`may_be_under`: the screen of the
  post-step correction.
* :func:`activation_changes` and :func:`read_results`: the queries' active pairs and their
  results, read in place (views of :mod:`wbik.collision.coal_views`).
* :func:`collision_block`: distances, the cut to ``max_rows`` (:func:`stable_order`), the rows
  and bounds through :func:`distance_rows`, the tilt candidates; :func:`tilt_rows`.

The maths is in ``docs/collision.md``. Compiled on first use and cached on disk
(``cache=True``); :func:`wbik.warm_up` compiles them all up front. This module is imported when
the first :class:`~wbik.collision.scene.CollisionScene` is built, not on ``import wbik``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from wbik.linalg_kernels import FASTMATH


@njit(cache=True, fastmath=FASTMATH)
def distance_rows(
    idx: np.ndarray, P: np.ndarray, N: np.ndarray, d: np.ndarray, Jw: np.ndarray,
    relmask: np.ndarray, damper: np.ndarray, snap: float, J: np.ndarray, lo: np.ndarray,
) -> None:  # fmt: skip
    """Velocity-damper rows of the pairs ``idx``, written into ``J[:m]`` and ``lo[:m]``.

    Row of pair k: ``n . v_2(p) - n . v_1(p)`` with ``n . v(p) = n . J_lin + (p x n) . J_ang``
    over the columns that move only one of the bodies (``-relmask[k]`` signed: +1 second, -1
    first). One witness point ``p`` serves both bodies: the other one is ``p + d n`` and a
    shift along ``n`` leaves ``p x n`` unchanged. Bound ``lo = -beta (d - d_s) - (1 - beta)
    max(d - d_i, 0)``, 0 for a pair at ``d_s`` to ``snap``. ``P``, ``N`` (m, 3): first witness
    points and normals; ``d`` (m,) distances; ``Jw`` Pinocchio's WORLD joint Jacobians (6, nv);
    ``damper[k]`` = (d_s, d_i, beta).
    """
    nv = Jw.shape[1]
    for r in range(idx.size):
        k = idx[r]
        n0, n1, n2 = N[r, 0], N[r, 1], N[r, 2]
        p0, p1, p2 = P[r, 0], P[r, 1], P[r, 2]
        c0 = p1 * n2 - p2 * n1
        c1 = p2 * n0 - p0 * n2
        c2 = p0 * n1 - p1 * n0
        for j in range(nv):
            w = relmask[k, j]
            if w != 0.0:
                J[r, j] = -w * (
                    n0 * Jw[0, j] + n1 * Jw[1, j] + n2 * Jw[2, j]
                    + c0 * Jw[3, j] + c1 * Jw[4, j] + c2 * Jw[5, j]
                )  # fmt: skip
            else:
                J[r, j] = 0.0
        dk = d[r]
        gap = dk - damper[k, 0]
        beta = damper[k, 2]
        low = (beta - 1.0) * max(dk - damper[k, 1], 0.0) - beta * gap
        if -snap < gap < 0.0:  # at d_s up to round-off: hold, do not push
            low = 0.0
        lo[r] = low


@njit(cache=True, fastmath=FASTMATH)
def advance_bounds(
    low: np.ndarray, R: np.ndarray, step: np.ndarray, thr: np.ndarray, out: np.ndarray
) -> int:
    """Lower the pairs' distance bounds by the motion bound ``R |step|``; write the pairs whose
    bound is at most their threshold (they need a query) into ``out``; return their count."""
    n, nv = R.shape
    c = 0
    for k in range(n):
        s = 0.0
        for j in range(nv):
            s += R[k, j] * abs(step[j])
        low[k] -= s
        if low[k] <= thr[k]:
            out[c] = k
            c += 1
    return c


@njit(cache=True, fastmath=FASTMATH)
def may_be_under(
    idx: np.ndarray, dist: np.ndarray, R: np.ndarray, step: np.ndarray, limit: np.ndarray,
    out: np.ndarray,
) -> int:  # fmt: skip
    """Write into ``out`` the pairs of ``idx`` whose distance may have dropped to ``limit``
    after ``step`` (``dist - R |step| <= limit``); return their count."""
    nv = R.shape[1]
    c = 0
    for i in range(idx.size):
        k = idx[i]
        s = 0.0
        for j in range(nv):
            s += R[k, j] * abs(step[j])
        if dist[k] - s <= limit[k]:
            out[c] = k
            c += 1
    return c


@njit(cache=True)
def activation_changes(
    cand: np.ndarray, active: np.ndarray, on: np.ndarray, off: np.ndarray
) -> tuple[int, int]:
    """Make ``active`` (bool, per pair) the set ``cand``; write the pairs switched on and off
    into ``on`` and ``off``; return their counts."""
    a = 0
    b = 0
    want = np.zeros(active.size, dtype=np.bool_)
    for i in range(cand.size):
        want[cand[i]] = True
    for k in range(active.size):
        if want[k] and not active[k]:
            on[a] = k
            a += 1
        elif active[k] and not want[k]:
            off[b] = k
            b += 1
        active[k] = want[k]
    return a, b


@njit(cache=True)
def read_results(
    cand: np.ndarray, Dv: np.ndarray, Nv: np.ndarray, Pv: np.ndarray, thr: np.ndarray,
    huge: float, D: np.ndarray, PN: np.ndarray,
) -> int:  # fmt: skip
    """Distances of the pairs ``cand`` into ``D`` and, for those nearer than ``thr``, the
    first witness point and the normal into ``PN`` (2 rows a pair), read from views of coal's
    distance results. Returns the number of those pairs, or -1 when a distance is not valid
    (coal's EPA gave up: the caller asks again pair by pair)."""
    h = 0
    for i in range(cand.size):
        k = cand[i]
        x = Dv[k]
        if not -huge < x < huge:
            return -1
        D[i] = x
        if x < thr[k]:
            for a in range(3):
                PN[2 * h, a] = Pv[k, a]
                PN[2 * h + 1, a] = Nv[k, a]
            h += 1
    return h


@njit(cache=True)
def stable_order(keys: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``keys[:n]`` in increasing order, ties in index order (an insertion sort:
    the few dozen rows of a step, and much quicker to compile than ``np.argsort``)."""
    order = np.arange(n)
    for i in range(1, n):
        j = order[i]
        a = i - 1
        while a >= 0 and keys[order[a]] > keys[j]:
            order[a + 1] = order[a]
            a -= 1
        order[a + 1] = j
    return order


@njit(cache=True)
def collision_block(
    cand: np.ndarray, D: np.ndarray, PN: np.ndarray, thr: np.ndarray, low: np.ndarray,
    dist: np.ndarray, d_s: np.ndarray, Jw: np.ndarray, relmask: np.ndarray,
    damper: np.ndarray, snap: float, max_rows: int, tilt_under: np.ndarray, J: np.ndarray,
    lo: np.ndarray, idx: np.ndarray, d: np.ndarray, Po: np.ndarray, No: np.ndarray,
    need: np.ndarray,
) -> tuple[int, int, int]:  # fmt: skip
    """The rows of one step from the queried pairs ``cand`` (distances ``D``; ``PN[2i]``,
    ``PN[2i + 1]``: the first witness point and the normal of the i-th pair nearer than its
    threshold ``thr``, in ``cand`` order). See
    :meth:`wbik.collision.scene.CollisionScene.rows_into`.

    Stores the distances in ``low`` and ``dist``; keeps at most ``max_rows`` pairs, the nearest
    by ``d - d_s``; writes their rows into ``J``/``lo`` and their pair, distance, witness and
    normal into ``idx``, ``d``, ``Po``, ``No``; writes the rows that are tilt candidates (``d <
    tilt_under``) into ``need``, nearest first. Returns ``(rows, pairs cut, tilt candidates)``.
    """
    hits = np.empty(cand.size, dtype=np.int64)
    h = 0
    for i in range(cand.size):
        k = cand[i]
        x = D[i]
        low[k] = x
        dist[k] = x
        if x < thr[k]:
            hits[h] = k
            h += 1
    m = min(h, max_rows)
    if h > max_rows:
        gap = np.empty(h)
        for i in range(h):
            gap[i] = dist[hits[i]] - d_s[hits[i]]
        order = stable_order(gap, h)
    else:
        order = np.arange(h)
    for r in range(m):
        i = order[r]
        k = hits[i]
        idx[r] = k
        d[r] = dist[k]
        for a in range(3):
            Po[r, a] = PN[2 * i, a]
            No[r, a] = PN[2 * i + 1, a]
    distance_rows(idx[:m], Po, No, d, Jw, relmask, damper, snap, J, lo)
    c = 0
    gaps = np.empty(m)
    for r in range(m):
        k = idx[r]
        if d[r] < tilt_under[k]:
            need[c] = r
            gaps[c] = d[r] - d_s[k]
            c += 1
    if c > 1:
        sorted_need = need[:c][stable_order(gaps, c)]
        need[:c] = sorted_need
    return m, h - m, c


@njit(cache=True, fastmath=FASTMATH)
def _tilt_reach(
    B: np.ndarray, V: np.ndarray, V2: np.ndarray, a0: int, cnt: int, infl: float, slope: float,
    eps_p: float,
) -> float:  # fmt: skip
    r"""Largest distance [m] to the witness of the tracked vertices that one step's rotation
    could bring level, valid while the witness moves less than
    :data:`~wbik.collision.tilt.TILT_EPS_P` and the normal less than
    :data:`~wbik.collision.tilt.TILT_EPS_N` on the tracked body (add the motion).

    ``B = [n_l, p_l]`` (3, 2): normal towards the other body and witness, in the tracked
    geometry's frame. A vertex v counts when its depth below the witness plane (its
    inflation deducted) is at most :math:`(\theta + \epsilon_n)|v - p| + (\theta +
    \epsilon_n + 1)\epsilon_p`: every vertex near for a witness and normal within
    those tolerances is then counted, and its distance to the new witness is at most the
    returned value plus the witness's displacement.

    The pair's tracked vertices are ``V[a0:a0+cnt]`` (``V2`` their squared norms), ``infl``
    their inflation, ``slope`` = theta + epsilon_n.
    """
    nl_pl = B[0, 0] * B[0, 1] + B[1, 0] * B[1, 1] + B[2, 0] * B[2, 1]
    pl_pl = B[0, 1] * B[0, 1] + B[1, 1] * B[1, 1] + B[2, 1] * B[2, 1]
    best = -1.0
    for i in range(a0, a0 + cnt):
        xn = V[i, 0] * B[0, 0] + V[i, 1] * B[1, 0] + V[i, 2] * B[2, 0]
        xp = V[i, 0] * B[0, 1] + V[i, 1] * B[1, 1] + V[i, 2] * B[2, 1]
        depth = (nl_pl - infl) - xn
        dist2 = max(V2[i] - 2.0 * xp + pl_pl, 0.0)
        if depth <= slope * np.sqrt(dist2) + (slope + 1.0) * eps_p + 1e-9 and dist2 > best:
            best = dist2
    return np.sqrt(best) if best >= 0.0 else 0.0


@njit(cache=True, fastmath=FASTMATH)
def tilt_rows(
    need: np.ndarray, m: int, placements: np.ndarray, geom: np.ndarray, idx: np.ndarray,
    d: np.ndarray, lo: np.ndarray, J: np.ndarray, P: np.ndarray, N: np.ndarray,
    which: np.ndarray, theta: np.ndarray, beta: np.ndarray, d_s: np.ndarray,
    relmask: np.ndarray, Jw: np.ndarray, V: np.ndarray, V2: np.ndarray, start: np.ndarray,
    count: np.ndarray, infl: np.ndarray, cache_B: np.ndarray, cache_reach: np.ndarray,
    cache_ok: np.ndarray, max_tilt: int, eps_p: float, eps_n: float, signs: np.ndarray,
) -> int:  # fmt: skip
    """The tilt rows (``docs/collision.md``, "Tilt rows") of
    :meth:`~wbik.collision.scene.CollisionScene.rows_into` for the candidate rows ``need``
    (nearest first), appended after the ``m`` witness rows. The pose of pair k's tracked
    geometry is row ``geom[k]`` of ``placements``: its rotation, column-major, then
    its translation (the layout of Pinocchio's ``GeometryData.oMg``).

    Each tilted row of ``J`` is replaced by one of its four, the three others go to rows
    ``m + t ...`` of ``J``, ``lo``, ``idx``, ``d`` (the same bound, pair and distance); the
    per-pair cache (``cache_B``, ``cache_reach``, ``cache_ok``) is updated. Returns how many
    tilt rows were added, at most ``3 max_tilt``.
    """
    nv = J.shape[1]
    t = 0
    B = np.empty((3, 2))
    n = np.empty(3)
    p = np.empty(3)
    for q in range(need.size):
        if t >= 3 * max_tilt:
            break
        r = need[q]
        k = idx[r]
        s = 1.0 if which[k] == 1 else -1.0
        shift = 0.0 if which[k] == 1 else d[r]  # the second witness is p + d n
        T = placements[geom[k]]  # R[i, j] = T[3 j + i], translation T[9:12]
        for i in range(3):
            n[i] = s * N[r, i]
            p[i] = P[r, i] + shift * N[r, i] - T[9 + i]
        # Normal (towards the other body) and witness in the tracked geometry's frame.
        for i in range(3):
            B[i, 0] = T[3 * i] * n[0] + T[3 * i + 1] * n[1] + T[3 * i + 2] * n[2]
            B[i, 1] = T[3 * i] * p[0] + T[3 * i + 1] * p[1] + T[3 * i + 2] * p[2]
        dp = 0.0
        hit = cache_ok[k]
        if hit:
            dn = 0.0
            for i in range(3):
                dn += (B[i, 0] - cache_B[k, i, 0]) ** 2
                dp += (B[i, 1] - cache_B[k, i, 1]) ** 2
            if dn > eps_n * eps_n or dp > eps_p * eps_p:
                hit = False
        if not hit:
            cache_reach[k] = _tilt_reach(
                B, V, V2, start[k], count[k], infl[k], theta[k] + eps_n, eps_p
            )
            cache_B[k] = B
            cache_ok[k] = True
            dp = 0.0
        rho = cache_reach[k] + np.sqrt(dp)  # the witness moved by sqrt(dp) on the body
        if rho < 1e-6:
            continue
        # A thin margin only: the worst tilt error rho theta must exceed what the step
        # leaves, (1 - beta)(d - d_s), for the single witness row not to be enough.
        if (1.0 - beta[k]) * (d[r] - d_s[k]) >= rho * theta[k]:
            continue
        # Orthonormal t1, t2 spanning the plane normal to n (Duff et al. 2017).
        nx, ny, nz = n[0], n[1], n[2]
        sg = 1.0 if nz >= 0.0 else -1.0
        c = -1.0 / (sg + nz)
        e = nx * ny * c
        t1 = (rho * (1.0 + sg * nx * nx * c), rho * sg * e, -rho * sg * nx)
        t2 = (rho * e, rho * (sg + ny * ny * c), -rho * ny)
        row = m + t
        for j in range(nv):
            w = relmask[k, j]
            a = (t1[0] * Jw[3, j] + t1[1] * Jw[4, j] + t1[2] * Jw[5, j]) * w
            b = (t2[0] * Jw[3, j] + t2[1] * Jw[4, j] + t2[2] * Jw[5, j]) * w
            jr = J[r, j]
            J[r, j] = jr - a - b
            for u in range(3):
                J[row + u, j] = signs[u, 0] * a + signs[u, 1] * b + jr
        for u in range(3):
            lo[row + u] = lo[r]
            idx[row + u] = k
            d[row + u] = d[r]
        t += 3
    return t
