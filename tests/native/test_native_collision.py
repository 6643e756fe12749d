"""The collision rows' native kernels (wbik.native: MotionBounds, ResultReader, RowKernel,
stable_order) against NumPy written from docs/collision.md, on random inputs, and their input
checks. The tilt rows are held to finite differences in tests/collision (a face contact)."""

from __future__ import annotations

import numpy as np
import pytest

from wbik import native
from wbik.collision import velocity_damper_bound
from wbik.collision.pairs import SNAP
from wbik.collision.tilt import TILT_EPS_N, TILT_EPS_P, TILT_SIGNS

RNG = np.random.default_rng(0)
PAIRS, NV = 9, 7


def test_stable_order_is_numpys_stable_argsort():
    """The collision rows' cut and tilt order use an insertion sort: it must order as
    ``np.argsort(kind="stable")`` does, ties (equal gaps) included."""
    rng = np.random.default_rng(0)
    for n in range(40):
        keys = rng.integers(0, 5, size=n + 3).astype(float)  # many ties; entries past n ignored
        np.testing.assert_array_equal(
            native.stable_order(keys, n), np.argsort(keys[:n], kind="stable")
        )
    with pytest.raises(ValueError, match="n <= len"):
        native.stable_order(np.zeros(3), 4)


def test_motion_bounds_lower_each_bound_by_the_motion():
    R = RNG.uniform(0.0, 1.0, (PAIRS, NV))
    low, dist = RNG.uniform(0.0, 0.3, PAIRS), RNG.uniform(0.0, 0.3, PAIRS)
    out = np.zeros(PAIRS, dtype=np.int64)
    bounds = native.MotionBounds(R, low, dist, out)
    step, thr = RNG.normal(0.0, 0.02, NV), np.full(PAIRS, 0.1)
    expected = low - R @ np.abs(step)
    c = bounds.advance(step, thr)
    np.testing.assert_allclose(low, expected, rtol=0, atol=1e-15)  # low is written in place
    np.testing.assert_array_equal(out[:c], np.flatnonzero(low <= thr))
    idx = np.array([7, 1, 4, 0])
    limit = np.full(PAIRS, 0.12)
    c = bounds.may_be_under(idx, step, limit)
    keep = dist[idx] - R[idx] @ np.abs(step) <= limit[idx]
    np.testing.assert_array_equal(out[:c], idx[keep])
    with pytest.raises(ValueError, match="out of range"):
        bounds.may_be_under(np.array([PAIRS]), step, limit)
    with pytest.raises(ValueError, match="step"):
        bounds.advance(np.zeros(NV + 1), thr)
    with pytest.raises(TypeError):  # a registered array is never a converted copy
        native.MotionBounds(R, low.astype(np.float32), dist, out)


def test_result_reader_switches_the_active_pairs_and_reads_the_results():
    n = 6
    # Strided views, as of coal's results: one record of 8 doubles a pair.
    records = RNG.uniform(-1.0, 1.0, (n, 8))
    D, N, P = records[:, 0], records[:, 1:4], records[:, 4:7]
    active = np.zeros(n, dtype=bool)
    on, off = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    found, PN = np.zeros(n), np.zeros((2 * n, 3))
    reader = native.ResultReader(D, N, P, active, on, off, found, PN)
    a, b = reader.activate(np.array([1, 3, 4]))
    assert (a, b) == (3, 0) and on[:3].tolist() == [1, 3, 4] and active.sum() == 3
    a, b = reader.activate(np.array([3, 5]))
    assert on[:a].tolist() == [5] and off[:b].tolist() == [1, 4]
    assert np.flatnonzero(active).tolist() == [3, 5]
    cand, thr = np.array([5, 0, 3]), np.full(n, 0.2)
    h = reader.read(cand, thr, 1e6)
    near = cand[D[cand] < 0.2]
    assert h == len(near)
    np.testing.assert_array_equal(found[:3], D[cand])
    np.testing.assert_array_equal(PN[0 : 2 * h : 2], P[near])
    np.testing.assert_array_equal(PN[1 : 2 * h : 2], N[near])
    # A result coal could not compute sends the step back to one query per pair.
    D[0] = -np.finfo(float).max
    assert reader.read(cand, thr, 1e6) == -1
    D[0] = np.nan
    assert reader.read(cand, thr, 1e6) == -1
    with pytest.raises(ValueError, match="out of range"):
        reader.activate(np.array([n]))


def _kernel(relmask: np.ndarray, d_s: np.ndarray) -> native.RowKernel:
    """A row kernel without tracked bodies (no tilt rows)."""
    n = len(d_s)
    zeros = np.zeros(n, dtype=np.int64)
    return native.RowKernel(
        relmask, d_s, SNAP, zeros, zeros, zeros, zeros, np.zeros(n), np.zeros((0, 3)),
        np.zeros(0), TILT_EPS_P, TILT_EPS_N, TILT_SIGNS,
    )  # fmt: skip


def _damper_rows(idx, P, N, d, Jw, relmask, d_s, d_i, xi, dt):
    """docs/collision.md, "Rows": n^T (J_2 - J_1) over the columns moving one body only, with
    n^T v_p = [n; p x n]^T Jw v; the velocity-damper bound."""
    J = np.array(
        [-relmask[k] * (np.concatenate((N[r], np.cross(P[r], N[r]))) @ Jw) for r, k in enumerate(idx)]
    )  # fmt: skip
    return J, velocity_damper_bound(d, d_s[idx], d_i[idx], xi[idx], dt)


def test_row_kernel_writes_the_damper_rows_and_the_cut():
    relmask = RNG.choice([-1.0, 0.0, 1.0], (PAIRS, NV))
    d_s = np.full(PAIRS, 0.02)
    d_i, xi, dt = np.full(PAIRS, 0.1), np.full(PAIRS, 0.5), 0.01
    beta = np.minimum(1.0, xi * dt / (d_i - d_s))
    kernel = _kernel(relmask, d_s)
    with pytest.raises(ValueError, match="set_step first"):
        kernel.rows(np.array([0]), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1),
                    np.zeros((6, NV)), np.zeros((1, NV)), np.zeros(1))  # fmt: skip
    tilt_under = np.full(PAIRS, -np.inf)
    kernel.set_step(
        np.column_stack((d_s, d_i, beta)), np.zeros(PAIRS), tilt_under, np.zeros((PAIRS, 3, 2)),
        np.zeros(PAIRS), np.zeros(PAIRS, dtype=bool),
    )  # fmt: skip
    Jw = np.asfortranarray(RNG.normal(size=(6, NV)))  # Pinocchio's layout
    # rows: one row per given witness, the damper's bound (a pair at d_s to SNAP holds).
    idx = np.array([4, 0, 8, 2])
    P, N = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    d = np.array([0.05, 0.02 - 0.3 * SNAP, 0.3, -0.01])
    J, lo = np.empty((4, NV)), np.empty(4)
    kernel.rows(idx, P, N, d, Jw, J, lo)
    J_ref, lo_ref = _damper_rows(idx, P, N, d, Jw, relmask, d_s, d_i, xi, dt)
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(lo, lo_ref, rtol=0, atol=1e-15)
    assert lo[1] == 0.0
    # block: the pairs nearer than their threshold, at most max_rows of them, the nearest by
    # d - d_s (ties in candidate order); every queried distance goes to low and dist.
    cand = np.array([6, 1, 3, 7, 0, 5])
    D = np.array([0.04, 0.5, 0.04, 0.01, 0.08, 0.03])
    thr = np.full(PAIRS, 0.1)
    hits = cand[D < 0.1]
    PN = RNG.normal(size=(2 * len(hits), 3))
    low, dist = np.full(PAIRS, -np.inf), np.full(PAIRS, np.nan)
    index, distance = np.zeros(8, dtype=np.int64), np.zeros(8)
    Po, No, need = np.zeros((PAIRS, 3)), np.zeros((PAIRS, 3)), np.zeros(PAIRS, dtype=np.int64)
    kernel.set_scratch(index, distance, Po, No, need)
    J, lo = np.zeros((8, NV)), np.zeros(8)
    m, cut, c = kernel.block(cand, D, PN, thr, low, dist, Jw, 3, J, lo)
    assert (m, cut, c) == (3, len(hits) - 3, 0)
    order = np.argsort(D[D < 0.1], kind="stable")[:3]
    np.testing.assert_array_equal(index[:3], hits[order])
    np.testing.assert_array_equal(distance[:3], D[D < 0.1][order])
    np.testing.assert_array_equal(low[cand], D)
    np.testing.assert_array_equal(dist[cand], D)
    assert np.isinf(low[[2, 4, 8]]).all()
    J_ref, lo_ref = _damper_rows(
        index[:3], PN[0::2][order], PN[1::2][order], distance[:3], Jw, relmask, d_s, d_i, xi, dt
    )
    np.testing.assert_allclose(J[:3], J_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(lo[:3], lo_ref, rtol=0, atol=1e-15)
    # Tilt candidates: the rows below tilt_under, nearest first.
    tilt_under[:] = 0.05
    m, _, c = kernel.block(cand, D, PN, thr, low, dist, Jw, PAIRS, J, lo)
    rows = np.flatnonzero(distance[:m] < 0.05)
    assert c == len(rows)
    np.testing.assert_array_equal(need[:c], rows[np.argsort(distance[rows], kind="stable")])
    # The inputs are checked before anything is written.
    with pytest.raises(ValueError, match="out of range"):
        kernel.block(np.array([PAIRS]), D[:1], PN, thr, low, dist, Jw, 3, J, lo)
    with pytest.raises(ValueError, match="PN"):
        kernel.block(cand, D, PN[:2], thr, low, dist, Jw, 3, J, lo)
    with pytest.raises(ValueError, match="too short"):
        kernel.block(cand, D, PN, thr, low, dist, Jw, 3, J[:2], lo[:2])
    with pytest.raises(ValueError, match="Jw"):
        kernel.block(cand, D, PN, thr, low, dist, Jw[:3], 3, J, lo)
    with pytest.raises(TypeError):  # an output is never a converted copy
        kernel.block(cand, D, PN, thr, low, dist, Jw, 3, J.astype(np.float32), lo)
    with pytest.raises(ValueError, match="c <= m"):
        kernel.tilt(1, 2, np.zeros((1, 12)), Jw, J, lo, 1)
