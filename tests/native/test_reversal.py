"""The native reversal test of smoothing rule 3 (wbik.native.reversal_and_keep) against its
NumPy reference, wbik.cascade.smoothing.reversed_between_bounds, on random boxes: bounds at
zero (a joint resting on its limit), infinite sides, steps on and inside their bounds."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wbik import native
from wbik.cascade.smoothing import REVERSAL_SWING, reversed_between_bounds


@st.composite
def _box_and_step(draw):
    n = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    lb = -rng.uniform(0.0, 2.0, n)
    ub = rng.uniform(0.0, 2.0, n)
    lb[rng.random(n) < 0.15] = -np.inf
    ub[rng.random(n) < 0.15] = np.inf
    lb[rng.random(n) < 0.1] = 0.0
    ub[rng.random(n) < 0.1] = 0.0
    # A step on a bound, the other bound, or inside, per coordinate.
    choice = rng.integers(0, 3, n)
    finite_lb, finite_ub = np.where(np.isfinite(lb), lb, -1.0), np.where(np.isfinite(ub), ub, 1.0)
    dq = np.where(
        choice == 0, finite_lb, np.where(choice == 1, finite_ub, rng.uniform(finite_lb, finite_ub))
    )
    return lb, ub, dq


@settings(max_examples=300, deadline=None)
@given(
    now=_box_and_step(),
    before=_box_and_step(),
    swing=st.sampled_from([REVERSAL_SWING, 0.25, 1.0]),
)
def test_native_reversal_equals_the_numpy_reference_and_keeps_the_step(now, before, swing):
    lb, ub, dq = now
    lbp, ubp, dqp = before
    n = min(len(dq), len(dqp))
    lb, ub, dq, lbp, ubp, dqp = (a[:n].copy() for a in (lb, ub, dq, lbp, ubp, dqp))
    expected = reversed_between_bounds(dq, lb, ub, dqp, lbp, ubp, swing)
    kept = (dqp.copy(), lbp.copy(), ubp.copy())
    assert native.reversal_and_keep(dq, lb, ub, *kept, swing) is expected
    for a, b in zip(kept, (dq, lb, ub)):
        assert a.tobytes() == b.tobytes()


def test_a_joint_swinging_from_a_velocity_limit_past_zero_is_a_reversal():
    """Bound to bound, and from a bound by half the box's width or more, are reversals; a
    smaller swing, or one with neither end on a bound, is not."""
    lb, ub = np.array([-1.0, -1.0]), np.array([1.0, 1.0])

    def rev(x0, x1, swing=REVERSAL_SWING):
        prev = (np.array([x0, 0.2]), lb.copy(), ub.copy())
        return native.reversal_and_keep(np.array([x1, 0.3]), lb, ub, *prev, swing)

    assert rev(1.0, -1.0) and rev(-1.0, 1.0)  # bound to bound
    assert rev(1.0, -0.5) and rev(-0.2, 1.0)  # a bound at one end, a swing of the width / 2
    assert not rev(1.0, -0.5, swing=1.0)  # only bound to bound counts at swing 1
    assert not rev(0.1, -0.85)  # neither end on a bound
    assert not rev(1.0, 0.5) and not rev(1.0, -0.0)  # no sign change
    assert not rev(0.5, -0.4)  # inside, small
