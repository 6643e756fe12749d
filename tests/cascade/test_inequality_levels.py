"""A soft level of inequalities is never degraded by the levels below it: the rows it satisfied
stay satisfied and its excess does not grow, whatever the level below pulls toward (random
bands, both cascade paths, two backends)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import wbik

ROBOT = wbik.load_robot("panda")
NV = ROBOT.nv


def _excess(A: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray) -> np.ndarray:
    Av = A @ v
    return np.maximum(lo - Av, 0.0) + np.maximum(Av - hi, 0.0)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(1, 5),
    jit=st.booleans(),
    qp=st.sampled_from(["daqp", "proxqp"]),
)
def test_a_band_level_keeps_its_optimum_under_the_levels_below(seed, rows, jit, qp):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(rows, NV))
    centre = rng.normal(scale=0.3, size=rows)
    width = rng.uniform(0.0, 0.2, size=rows)
    lo, hi = centre - width, centre + width  # [rad/s]: A v in [lo, hi]
    conf = wbik.Configuration(ROBOT)
    q_goal = ROBOT.q_ref + rng.normal(scale=0.5, size=ROBOT.nq)
    q_goal = np.clip(q_goal, ROBOT.model.lowerPositionLimit, ROBOT.model.upperPositionLimit)

    def solve(with_posture: bool) -> np.ndarray:
        band = wbik.LinearTask(A, lower=lo, upper=hi, name="band")
        levels = [[band]]
        if with_posture:
            posture = wbik.PostureTask(cost=1.0, name="posture")
            posture.set_target(q_goal)
            levels.append([posture])
        stack = wbik.Stack(levels, limits=[])
        return wbik.Solver(stack, qp, jit=jit, smoothing=False).step(conf, 0.01).velocity

    alone = _excess(A, lo, hi, solve(False))
    full = _excess(A, lo, hi, solve(True))
    tol = 1e-6 * (1.0 + np.abs(centre).max())
    # Rows the band level satisfied stay satisfied, and its excess does not grow.
    assert np.all(full[alone <= tol] <= tol), (alone, full)
    assert np.linalg.norm(full) <= np.linalg.norm(alone) + tol


@pytest.mark.parametrize("jit", [True, False])
def test_a_satisfiable_band_holds_exactly_below_a_conflicting_posture(jit):
    """Every row satisfiable (centre 0 inside each band): the band holds at every row even
    though the posture below wants the opposite."""
    A = np.eye(NV)[:3]
    conf = wbik.Configuration(ROBOT)
    q_goal = ROBOT.q_ref.copy()
    q_goal[:3] += 1.0  # the posture wants +100 rad/s on the first three joints
    band = wbik.LinearTask(A, lower=-0.1, upper=0.1, name="band")
    posture = wbik.PostureTask(cost=1.0, name="posture")
    posture.set_target(q_goal)
    stack = wbik.Stack([[band], [posture]], limits=[])
    v = wbik.Solver(stack, "daqp", jit=jit, smoothing=False).step(conf, 0.01).velocity
    np.testing.assert_allclose(v[:3], 0.1, atol=1e-9)  # at the band's edge, not beyond
