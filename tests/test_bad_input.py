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
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik import InvalidInputError
from wbik.collision import Obstacle
from wbik.qp import available_backends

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


# ====================================================================== 7: non-finite input
@pytest.mark.parametrize("bad", [NAN, INF])
def test_integrate_rejects_non_finite_v(bad):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    v = np.zeros(robot.nv)
    v[2] = bad
    _raises(lambda: conf.integrate_inplace(v, 0.01), "v has non-finite entries at indices [2]")
    _raises(lambda: conf.integrate(v, 0.01), "v has non-finite entries")
    np.testing.assert_array_equal(conf.q, robot.q_ref)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"margin": NAN}, "margin"),
        ({"margin": INF}, "margin"),
        ({"foot_size": (NAN, 0.1)}, "foot_size"),
        ({"foot_size": (0.2, INF)}, "foot_size"),
        ({"foot_size": (0.2, -0.1)}, "foot_size"),
        ({"foot_size": (0.2,)}, "foot_size"),
        ({"recompute_tolerance": NAN}, "recompute_tolerance"),
        ({"gain": NAN}, "gain"),
        ({"cost": NAN}, "cost"),
    ],
)
def test_com_polygon_rejects_non_finite_parameters(kwargs, fragment):
    feet = cached_robot("talos").frames["feet"]
    _raises(lambda: wbik.CoMPolygonTask(feet, **kwargs), "CoMPolygonTask", fragment)


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda: wbik.PositionTask("tool0", gain=NAN), "gain"),
        (lambda: wbik.PositionTask("tool0", gain=1.5), "gain"),
        (lambda: wbik.PositionTask("tool0", gain="1"), "gain"),
        (lambda: wbik.PositionTask("tool0", lm_damping=-1.0), "lm_damping"),
        (lambda: wbik.PositionTask("tool0", cost=[1.0, NAN, 1.0]), "cost"),
        (lambda: wbik.FrameTask("tool0", position_cost=INF), "position_cost"),
        (lambda: wbik.FrameTask("tool0", orientation_cost=-1.0), "orientation_cost"),
        (lambda: wbik.PositionTask("tool0", lower=[0.0, NAN, 0.0]), "lower bound has NaN"),
        (lambda: wbik.PositionTask("tool0", lower=INF), "lower = inf"),
        (lambda: wbik.PositionTask("tool0", upper=-INF), "upper = -inf"),
        (lambda: wbik.PositionTask("tool0", lower=1.0, upper=0.0), "lower > upper"),
        (lambda: wbik.LinearTask(np.eye(6), [0.0] * 5 + [NAN]), "b has non-finite"),
        (lambda: wbik.LinearTask(np.eye(6), np.zeros(5)), "b must have shape (6,)"),
        (lambda: wbik.JointTask({"elbow_joint": NAN}), "elbow_joint"),
        (lambda: wbik.ManipulabilityTask("tool0", alpha=NAN), "alpha"),
        (lambda: wbik.ManipulabilityConstraint("tool0", NAN), "w_min"),
        (lambda: wbik.JointLimits(NAN), "margin"),
        (lambda: wbik.VelocityLimits(INF), "scale"),
    ],
)
def test_task_and_limit_constructors_reject_non_finite_values(make, fragment):
    _raises(make, fragment)


def test_set_target_rejects_nan():
    joint = wbik.JointTask({"elbow_joint": 1.0})
    joint.bind(cached_robot("ur5"))
    _raises(lambda: joint.set_target({"elbow_joint": NAN}), "elbow_joint", "non-finite")
    assert joint.values == {"elbow_joint": 1.0}  # unchanged
    linear = wbik.LinearTask(np.eye(6), np.zeros(6))
    _raises(lambda: linear.set_target(np.full(6, NAN)), "b has non-finite entries")
    _raises(lambda: linear.set_target(np.zeros(3)), "b must have shape (6,)")
    np.testing.assert_array_equal(linear.b, np.zeros(6))
    for task, target in (
        (wbik.PositionTask("tool0"), [0.0, NAN, 0.0]),
        (wbik.CoMTask(), [INF, 0.0, 0.0]),
        (wbik.PostureTask(), np.full(6, NAN)),
        (wbik.FrameTask("tool0"), np.diag([1.0, 1.0, 1.0, NAN])),
        (wbik.OrientationTask("tool0"), np.full((3, 3), NAN)),
    ):
        _raises(lambda: task.set_target(target), task.name, "finite")


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda: Obstacle.halfspace((0.0, 0.0, 1.0), NAN), "halfspace offset"),
        (lambda: Obstacle.halfspace((0.0, 0.0, 1.0), INF), "halfspace offset"),
        (lambda: Obstacle.halfspace((0.0, NAN, 1.0), 0.0), "halfspace normal"),
        (lambda: Obstacle.floor(NAN), "halfspace offset"),
        (lambda: Obstacle.wall((NAN, 0.0, 0.0), (1.0, 0.0, 0.0)), "wall point"),
        (lambda: Obstacle.wall((0.0, 0.0, 0.0), (NAN, 0.0, 1.0)), "wall normal"),
        (lambda: Obstacle.sphere(NAN), "sphere radius"),
    ],
)
def test_obstacles_reject_non_finite_geometry(make, fragment):
    _raises(make, fragment)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"tolerance": NAN}, "Solver: tolerance"),
        ({"tolerance": 0.0}, "Solver: tolerance"),
        ({"eps": NAN}, "Solver: eps"),
        ({"eps": -1}, "Solver: eps"),
        ({"eps": INF}, "Solver: eps"),
        ({"damping": INF}, "Solver: damping"),
        ({"damping": -1.0}, "Solver: damping"),
    ],
)
def test_solver_rejects_bad_tolerances(kwargs, fragment):
    stack = wbik.Stack([[_posture(cached_robot("ur5"))]])
    value = repr(next(iter(kwargs.values())))
    _raises(lambda: wbik.Solver(stack, **kwargs), fragment, value)


@pytest.mark.parametrize("qp", ["proxqp", "osqp", "casadi:qpoases", "daqp"])
def test_gain_zero_keeps_an_infinite_bound_infinite(qp):
    """gain = 0 with an explicit infinite bound made 0 * inf = NaN rows, on which OSQP and
    qpOASES failed (degraded steps) and the others said ok by luck."""
    if qp not in available_backends():
        pytest.skip(f"{qp} not installed")
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    box = wbik.PositionTask.inside_box("tool0", [-INF] * 3, [INF, INF, p[2] + 0.1], gain=0.0)
    _, lo, hi, _ = box.compute_rows(conf, 0.01)
    np.testing.assert_array_equal(lo, [-INF] * 3)
    np.testing.assert_array_equal(hi, [INF, INF, 0.0])  # gain 0: the finite side holds still
    reach = wbik.PositionTask("tool0")
    reach.set_target(p + [0.05, 0.0, 0.05])
    solver = wbik.Solver(
        wbik.Stack([[box], [reach], [_posture(robot)]]), qp, shortcut=False, fallback=None
    )
    res = solver.step(conf, 0.01)
    assert res.status == "ok", res.violated
    assert all(level.method in ("qp", "empty") for level in res.levels)
    assert np.isfinite(res.dq).all()
    dz = conf.frame_jacobian("tool0", pin.LOCAL_WORLD_ALIGNED)[2] @ res.dq
    assert dz <= 1e-9  # the z row (gain 0: no motion up) holds
    assert np.linalg.norm(res.dq) > 1e-4  # and the reach moved in x
