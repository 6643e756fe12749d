"""Conflicting hard constraints and bad inputs.

* A hard task that the box limits forbid: status "infeasible", the task named in ``violated``,
  no NaN, and the least-violating motion, i.e. the bounded least-squares solution computed by
  ``scipy.optimize.lsq_linear`` with the same bounds (written from the model).
* ``strict=True`` raises :class:`wbik.InfeasibleError` carrying the names.
* Non-finite targets and configurations, unknown frames and unknown backends raise ValueError
  subclasses naming the problem, before any QP is solved.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import box_bounds
from scipy.optimize import lsq_linear

import wbik
import wbik.solver

BACKENDS = ["proxqp", "osqp", "daqp", "qpsolvers:quadprog", "qpsolvers:daqp"]
DT = 0.01


def _far_foot_case(backend, shortcut, contact_refinement=True):
    """ur5's tool0 as a hard FrameTask 20 cm away: velocity limits allow ~3 cm per 10 ms."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    frame = "tool0"
    target = pin.SE3(conf.frame_pose(frame))
    target.translation = target.translation + np.array([0.2, 0.0, 0.0])
    task = wbik.FrameTask(frame, name="hard tool")
    task.set_target(target)
    solver = wbik.Solver(
        wbik.Stack(hard=[task]), qp=backend, shortcut=shortcut,
        contact_refinement=contact_refinement,
    )  # fmt: skip
    return robot, conf, task, solver


def _lsq_reference(task, conf, lb, ub):
    J = task.compute_jacobian(conf)
    r = -task.gain * task.compute_error(conf)
    return lsq_linear(J, r, bounds=(lb, ub), method="bvls", tol=1e-15).x, J, r


@pytest.mark.parametrize("shortcut", [False, True], ids=["qp", "shortcut"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_hard_task_beyond_velocity_limits(backend, shortcut):
    robot, conf, task, solver = _far_foot_case(backend, shortcut)
    res = solver.step(conf, DT)
    assert res.status == "infeasible"
    assert "hard tool" in res.violated
    assert np.isfinite(res.dq).all() and np.isfinite(res.velocity).all()
    lb, ub = box_bounds(robot, conf.q, DT)
    x_ref, J, r = _lsq_reference(task, conf, lb, ub)
    assert np.linalg.norm(J @ x_ref - r) > 1e-2  # really infeasible
    assert np.all(res.dq >= lb - 1e-12) and np.all(res.dq <= ub + 1e-12)
    # 6x6 full-rank J: the bounded least-squares solution is unique
    np.testing.assert_allclose(res.dq, x_ref, rtol=0, atol=1e-6)
    assert np.linalg.norm(J @ res.dq - r) == pytest.approx(np.linalg.norm(J @ x_ref - r), abs=1e-8)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hard_task_beyond_velocity_limits_cascade_only(backend):
    """The same without the post-cascade contact refinement: the cascade's own answer."""
    robot, conf, task, solver = _far_foot_case(backend, False, contact_refinement=False)
    res = solver.step(conf, DT)
    assert res.status == "infeasible" and "hard tool" in res.violated
    lb, ub = box_bounds(robot, conf.q, DT)
    x_ref, _, _ = _lsq_reference(task, conf, lb, ub)
    np.testing.assert_allclose(res.dq, x_ref, rtol=0, atol=1e-6)


@pytest.mark.parametrize("shortcut", [False, True], ids=["qp", "shortcut"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_hard_joint_task_beyond_joint_limit(backend, shortcut):
    """panda_joint4 asked to go to +0.5 rad, its upper limit is -0.07: it stops at the limit
    (or at v_max dt), the other joints do not move (the least-norm least-violating motion)."""
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    task = wbik.JointTask({"panda_joint4": 0.5}, name="hard elbow")
    solver = wbik.Solver(wbik.Stack(hard=[task]), qp=backend, shortcut=shortcut)
    dt = 1.0
    res = solver.step(conf, dt)
    assert res.status == "infeasible" and "hard elbow" in res.violated
    assert np.isfinite(res.dq).all()
    lb, ub = box_bounds(robot, conf.q, dt)
    j = robot.model.joints[robot.joint_id("panda_joint4")]
    expected = np.zeros(robot.nv)
    expected[j.idx_v] = min(0.5 - conf.q[j.idx_q], ub[j.idx_v])  # closed form of the BVLS
    x_ref, J, r = _lsq_reference(task, conf, lb, ub)
    np.testing.assert_allclose(J @ x_ref, J @ expected, atol=1e-12)
    np.testing.assert_allclose(res.dq, expected, rtol=0, atol=1e-7)
    # the joint ends exactly on its limit or on its velocity bound, never past the limit
    q_next = pin.integrate(robot.model, conf.q, res.dq)
    assert q_next[j.idx_q] <= robot.model.upperPositionLimit[j.idx_q] + 1e-12


@pytest.mark.parametrize("backend", ["proxqp", "qpsolvers:quadprog"])
def test_strict_raises_with_the_violated_names(backend):
    _, conf, _, solver = _far_foot_case(backend, True)
    with pytest.raises(wbik.InfeasibleError) as info:
        solver.step(conf, DT, strict=True)
    assert "hard tool" in info.value.violated
    assert "hard tool" in str(info.value)
    strict = wbik.Solver(solver.stack, qp=backend, strict=True)
    with pytest.raises(wbik.InfeasibleError) as info:
        strict.step(conf, DT)
    assert "hard tool" in info.value.violated
    # and a feasible step does not raise: strict only reacts to infeasibility
    task = solver.stack["hard tool"]
    task.set_target_from_configuration(conf)
    res = strict.step(conf, DT)
    assert res.status == "ok" and np.abs(res.dq).max() < 1e-12


# ---------------------------------------------------------------------- bad inputs
@pytest.fixture
def no_solve(monkeypatch):
    """Any QP or cascade solve fails the test: errors must come before."""

    def boom(*args, **kwargs):
        raise AssertionError("a solve ran before the input was rejected")

    monkeypatch.setattr(wbik.solver, "solve_cascade", boom)
    return boom


def test_nan_frame_target_rejected():
    task = wbik.FrameTask("tool0")
    bad = pin.SE3.Identity()
    bad.translation = np.array([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        task.set_target(bad)
    M = np.eye(4)
    M[0, 3] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        task.set_target(M)
    assert task.target is None  # the bad target was not stored


@pytest.mark.parametrize(
    "make,target",
    [
        (lambda: wbik.PositionTask("tool0"), [0.1, np.nan, 0.2]),
        (lambda: wbik.CoMTask(), [np.nan, 0.0, 0.0]),
        (lambda: wbik.OrientationTask("tool0"), np.full((3, 3), np.nan)),
    ],
    ids=["position", "com", "orientation"],
)
def test_nan_point_targets_rejected(make, target):
    task = make()
    with pytest.raises(ValueError, match="finite") as info:
        task.set_target(target)
    assert task.name in str(info.value)


def test_nan_posture_and_joint_targets_rejected():
    robot = wbik.load_robot("ur5")
    posture = wbik.PostureTask()
    q = robot.q_ref.copy()
    q[2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        posture.set_target(q)
    with pytest.raises(ValueError, match="non-finite"):
        wbik.JointTask({"elbow_joint": np.nan})


def test_non_finite_configuration_rejected():
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    q[3] = np.nan
    with pytest.raises(ValueError, match=r"q has non-finite entries at indices \[3\]"):
        wbik.Configuration(robot, q)
    conf = wbik.Configuration(robot)
    q[3] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        conf.update(q)
    np.testing.assert_array_equal(conf.q, robot.q_ref)  # the configuration is unchanged


def test_unknown_frame_rejected_before_any_solve(no_solve):
    robot = wbik.load_robot("ur5")
    task = wbik.FrameTask("nope")
    task.set_target(pin.SE3.Identity())
    solver = wbik.Solver(wbik.Stack(levels=[[task]]))
    with pytest.raises(ValueError, match="'nope'") as info:
        solver.step(wbik.Configuration(robot), DT)
    assert "ur5" in str(info.value)


def test_missing_target_rejected_before_any_solve(no_solve):
    robot = wbik.load_robot("ur5")
    task = wbik.PositionTask("tool0", name="hand")
    solver = wbik.Solver(wbik.Stack(levels=[[task]]))
    with pytest.raises(ValueError, match="hand: no target set"):
        solver.step(wbik.Configuration(robot), DT)


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf])
def test_bad_dt_rejected_before_any_solve(no_solve, dt):
    robot = wbik.load_robot("ur5")
    task = wbik.PositionTask("tool0")
    conf = wbik.Configuration(robot)
    task.set_target_from_configuration(conf)
    with pytest.raises(ValueError, match="dt"):
        wbik.Solver(wbik.Stack(levels=[[task]])).step(conf, dt)


def test_unknown_backend_lists_the_available_ones():
    robot_task = wbik.PositionTask("tool0")
    with pytest.raises(wbik.SolverNotFoundError) as info:
        wbik.Solver(wbik.Stack(levels=[[robot_task]]), qp="gurobi-ish")
    message = str(info.value)
    assert "gurobi-ish" in message
    for name in wbik.available_backends():
        assert name in message
    assert isinstance(info.value, ValueError)
