"""Bad input is refused up front with a clear :class:`wbik.InvalidInputError` (issue 12, items
7 to 12): non-finite numbers, non-unit quaternions and (cos, sin) pairs, non-rotation
targets, malformed stacks, out-of-range frame ids, time steps of the wrong kind, backends that
raise or run unbounded, and scenario files whose values would end in tracebacks.

Each test reproduces the issue's case on a real robot and asserts the error type and that the
message names the bad argument (and, for scenario files, the ``file, line N: key:``
location and the exit code 2 of ``wbik run``).
"""

from __future__ import annotations

import numpy as np
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik import InvalidInputError

NAN, INF = float("nan"), float("inf")


def _posture(robot):
    task = wbik.PostureTask(cost=0.01)
    task.set_target(robot.q_ref)
    return task


def _raises(call, *fragments, error=InvalidInputError):
    """``call()`` raises ``error`` whose message holds every fragment; returns the message."""
    with pytest.raises(error) as info:
        call()
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


# ====================================================================== 10: dt
GOOD_DT = [np.float32(0.01), np.float64(0.01), np.int64(1), 1, 0.01]
BAD_DT = [True, False, np.True_, NAN, INF, -INF, 0, 0.0, -0.01, "0.01", None, np.array([0.01])]


@pytest.mark.parametrize("dt", GOOD_DT, ids=repr)
def test_step_and_integrate_accept_any_real_dt(dt):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    reach = wbik.PositionTask("tool0")
    reach.set_target(conf.frame_pose("tool0").translation + [0.01, 0.0, 0.0])
    solver = wbik.Solver(wbik.Stack([[reach], [_posture(robot)]]))
    res = solver.step(conf, dt)
    ref = wbik.Solver(wbik.Stack([[reach], [_posture(robot)]])).step(conf, float(dt))
    assert res.status == "ok"
    np.testing.assert_allclose(res.velocity, ref.velocity, rtol=1e-6, atol=1e-12)
    q_new = conf.integrate(res.velocity, dt)
    conf.integrate_inplace(res.velocity, dt)
    np.testing.assert_allclose(conf.q, q_new)
    assert np.linalg.norm(res.velocity) > 0  # the step did move


@pytest.mark.parametrize("dt", BAD_DT, ids=repr)
def test_step_and_integrate_reject_bool_nan_inf_and_non_positive_dt(dt):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    solver = wbik.Solver(wbik.Stack([[_posture(robot)]]))
    v = np.zeros(robot.nv)
    for call, what in (
        (lambda: solver.step(conf, dt), "step: dt"),
        (lambda: conf.integrate(v, dt), "integrate: dt"),
        (lambda: conf.integrate_inplace(v, dt), "integrate_inplace: dt"),
    ):
        _raises(call, what, repr(dt))
    np.testing.assert_array_equal(conf.q, robot.q_ref)  # nothing was integrated


def test_solve_ik_takes_numpy_dt_and_refuses_a_bool():
    robot = cached_robot("ur5")
    joint = wbik.JointTask({"elbow_joint": 1.0})
    stack = wbik.Stack([[joint]])  # not a pose stack: solve_ik iterates Solver.step
    res = wbik.solve_ik(robot, stack, dt=np.float32(1.0))
    assert res.success
    _raises(lambda: wbik.solve_ik(robot, stack, dt=True), "dt", "True")
