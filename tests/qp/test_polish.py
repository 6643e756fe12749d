"""The active-set polish (wbik.qp.polish): the native core's decisions against the NumPy
reference (``reference_polish``), and both against DAQP's exact optimum of the same QP, on
random strictly convex QPs with active, pinned, duplicated and dependent rows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wbik import native
from wbik.qp import polish as P
from wbik.qp.daqp_backend import DAQPBackend


def _qp(seed: int, kind: str):
    """``(H, g, C, lo, hi)`` with a feasible point, and some rows active at the optimum."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    m = int(rng.integers(0, 3 * n))
    A = rng.normal(size=(n + 2, n))
    H = A.T @ A + 1e-3 * np.eye(n)
    g = rng.normal(size=n) * 3.0
    C = rng.normal(size=(m, n))
    if kind == "dependent" and m >= 4:
        C[1] = C[0]  # a duplicated row
        C[2] = C[0] - 2.0 * C[3]  # and one the others span
    x_f = rng.normal(size=n) * 0.1
    c = C @ x_f
    lo = c - rng.uniform(0.0, 0.5, m)
    hi = c + rng.uniform(0.0, 0.5, m)
    lo[rng.random(m) < 0.2] = -np.inf
    hi[rng.random(m) < 0.2] = np.inf
    if kind == "pinned" and m:
        k = int(rng.integers(0, m))
        lo[k] = hi[k] = c[k]  # an equality row
    return H, g, C, lo, hi


def _exact(H, g, C, lo, hi):
    """DAQP's optimum and row multipliers (positive at hi, negative at lo)."""
    n = H.shape[0]
    sol = DAQPBackend().solve(
        H, g, np.zeros((0, n)), np.zeros(0), C, lo, hi, np.full(n, -np.inf), np.full(n, np.inf)
    )
    assert sol.x is not None, sol.status
    return sol.x, sol.duals[1]


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    kind=st.sampled_from(["plain", "dependent", "pinned"]),
    noise=st.sampled_from([0.0, 1e-9, 1e-6, 1e-3]),
    with_duals=st.booleans(),
)
def test_polish_is_the_reference_and_the_exact_optimum(seed, kind, noise, with_duals):
    H, g, C, lo, hi = _qp(seed, kind)
    x_star, z = _exact(H, g, C, lo, hi)
    rng = np.random.default_rng(seed + 1)
    x0 = x_star + noise * rng.normal(size=x_star.size)
    duals = z + noise * rng.normal(size=z.size) if with_duals else None
    got = P.polish(H, g, C, lo, hi, x0, duals)
    ref = P.reference_polish(H, g, C, lo, hi, x0, duals)
    assert (got is None) == (ref is None)
    if got is not None:
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * (1 + np.abs(ref).max()))
        np.testing.assert_allclose(got, x_star, rtol=0, atol=1e-7 * (1 + np.abs(x_star).max()))
    if noise <= 1e-9 and kind == "plain":  # from the optimum itself the guess is right
        assert got is not None


def _code(H, g, C, lo, hi, x0, duals=None):
    out = np.empty(H.shape[0])
    code = native.polish(
        H, g, C, lo, hi, x0, np.zeros(0) if duals is None else duals, *P.ACTIVE_TOLS,
        P.DUAL_ACTIVE_RTOL, P.FEAS_TOL, P.KKT_RTOL, out,
    )  # fmt: skip
    return code, out


def test_the_native_core_decides_dependent_active_sets_too():
    """One active row: decided at once (the closed form x = -H^-1 g projected on it); the same
    row twice: its multipliers are not unique, and the native non-negative least squares
    decides as the reference's nnls does: certified at the optimum, rejected where the
    gradient pulls the point off the bound (a wrong-signed multiplier)."""
    H = np.diag([1.0, 2.0])
    g = np.array([-2.0, -2.0])  # unconstrained optimum (2, 1)
    C = np.array([[1.0, 0.0]])
    lo, hi = np.array([-np.inf]), np.array([1.0])  # x0 <= 1 binds: optimum (1, 1)
    code, x = _code(H, g, C, lo, hi, np.array([1.0, 1.0]))
    assert code == native.POLISH_CERTIFIED
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-15)
    C2, lo2, hi2 = np.vstack([C, C]), np.repeat(lo, 2), np.repeat(hi, 2)
    code, x = _code(H, g, C2, lo2, hi2, np.array([1.0, 1.0]))
    assert code == native.POLISH_CERTIFIED
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(P.reference_polish(H, g, C2, lo2, hi2, np.array([1.0, 1.0])), x)
    # the unconstrained optimum (0.5, 1) lies inside: at (1, 1) the bound's multiplier is -0.5
    g_in = np.array([-0.5, -2.0])
    code, _ = _code(H, g_in, C2, lo2, hi2, np.array([1.0, 1.0]))
    assert code == native.POLISH_REJECTED
    assert P.reference_polish(H, g_in, C2, lo2, hi2, np.array([1.0, 1.0])) is None
    # A wrong point far from the optimum guesses no active set: nothing certifies.
    assert P.polish(H, g, C, lo, hi, np.array([-5.0, 3.0])) is None


def test_bad_shapes_are_named():
    H, g = np.eye(2), np.zeros(2)
    with pytest.raises(ValueError, match="lo and hi"):
        _code(H, g, np.eye(2), np.zeros(1), np.ones(2), np.zeros(2))
    with pytest.raises(ValueError, match="n columns"):
        _code(H, g, np.eye(3), np.zeros(3), np.ones(3), np.zeros(2))


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_the_native_core_decides_every_guess(scale):
    """Over 300 random QPs started near their optimum, half with the multipliers (a third with
    dependent active rows, a third pinned), with multipliers of order 1 and of order 1e3 (a
    gradient scaled up: the non-negative least squares' round-off grows with it), the native
    core decides every one, and its answers agree with the reference's: the same certified or
    not, the same point."""
    codes = {native.POLISH_CERTIFIED: 0, native.POLISH_REJECTED: 0, native.POLISH_UNDECIDED: 0}
    for seed in range(300):
        kind = ("plain", "dependent", "pinned")[seed % 3]
        H, g, C, lo, hi = _qp(seed, kind)
        g = g * scale
        x_star, z = _exact(H, g, C, lo, hi)
        x0 = x_star + 1e-9 * np.random.default_rng(seed).normal(size=x_star.size)
        duals = z if seed % 2 else None
        code, x = _code(H, g, C, lo, hi, x0, duals)
        codes[code] += 1
        ref = P.reference_polish(H, g, C, lo, hi, x0, duals)
        assert (code == native.POLISH_CERTIFIED) == (ref is not None), (seed, kind)
        if ref is not None:
            np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * (1 + np.abs(ref).max()))
    assert codes[native.POLISH_CERTIFIED] > 150, codes
    assert codes[native.POLISH_UNDECIDED] == 0, codes


def test_no_variable_is_no_qp():
    """Zero variables: no point to polish (the reference's answer), and no crash."""
    args = (np.zeros((0, 0)), np.zeros(0), np.zeros((1, 0)), np.zeros(1), np.ones(1), np.zeros(0))
    assert P.polish(*args) is None
    assert _code(*args)[0] == native.POLISH_REJECTED
