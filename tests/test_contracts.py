"""Direct tests of two pieces that only had indirect ones: each task's placement-only error
(the refinement's fast path) and the writers of the default joint box."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.limits import JointLimits, VelocityLimits, write_default_pair


def _random_configurations(robot, n, seed):
    rng = np.random.default_rng(seed)
    return [robot.random_configuration(rng) for _ in range(n)]


@pytest.mark.parametrize("kind", ["frame", "position", "orientation"])
@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_placement_error_is_the_task_error_from_placements_alone(robot_name, kind):
    """After a placements-only update (no Jacobians), ``placement_error`` equals the full
    ``compute_error`` at the same q, for each frame task kind."""
    robot = wbik.load_robot(robot_name)
    frame = robot.frame("end_effectors")
    make = {"frame": wbik.FrameTask, "position": wbik.PositionTask,
            "orientation": wbik.OrientationTask}[kind]  # fmt: skip
    task = make(frame)
    start = wbik.Configuration(robot)
    target = start.frame_pose(frame) * pin.exp6(pin.Motion(np.full(6, 0.2)))
    task.set_target(target.translation if kind == "position" else target)
    task.bind(robot)
    fast = wbik.Configuration(robot)
    for q in _random_configurations(robot, 5, 1):
        full = wbik.Configuration(robot, q)
        fast.update_placements(q)
        np.testing.assert_allclose(task.placement_error(fast), task.compute_error(full), atol=1e-12)


def test_a_subclass_with_its_own_error_has_no_placement_error():
    """A subclass that redefines the error must not inherit the parent's fast path."""

    class Offset(wbik.PositionTask):
        def compute_error_and_jacobian(self, configuration):
            e, J = super().compute_error_and_jacobian(configuration)
            return e + 1.0, J

    robot = wbik.load_robot("ur5")
    task = Offset("tool0")
    task.set_target(np.zeros(3))
    task.bind(robot)
    assert task.placement_error(wbik.Configuration(robot)) is None


@pytest.mark.parametrize("robot_name", ["panda", "tiago", "talos"])
def test_default_box_writers_agree_with_the_formula(robot_name):
    """``write_default_pair`` (one pass), the two limits applied one after the other, and the
    compiled box of a solver step all give the documented box

        max(q_min - q, -v_max dt) <= dq <= min(q_max - q, v_max dt), clipped to admit 0,

    also from starts outside the limits."""
    robot = wbik.load_robot(robot_name)
    rng = np.random.default_rng(7)
    pair = (JointLimits(margin=0.01), VelocityLimits(scale=0.5))
    dt = 0.05
    for trial in range(6):
        q = robot.random_configuration(rng)
        if trial % 2 and robot.limited_q.size:  # one joint 0.1 rad past its upper limit
            i = int(rng.integers(robot.limited_q.size))
            q[robot.limited_q[i]] = robot.upper[i] + 0.1
        conf = wbik.Configuration(robot, q)
        # the formula, written out here
        vmax = robot.velocity_limit * 0.5 * dt
        lo_ref, hi_ref = -vmax.copy(), vmax.copy()
        qs = q[robot.limited_q]
        lo_pos = np.minimum(robot.lower + 0.01 - qs, 0.0)
        hi_pos = np.maximum(robot.upper - 0.01 - qs, 0.0)
        lo_ref[robot.limited_v] = np.maximum(lo_ref[robot.limited_v], lo_pos)
        hi_ref[robot.limited_v] = np.minimum(hi_ref[robot.limited_v], hi_pos)
        one_pass = (np.empty(robot.nv), np.empty(robot.nv))
        write_default_pair(conf, dt, pair, *one_pass, [])
        apart = (np.full(robot.nv, -np.inf), np.full(robot.nv, np.inf))
        for limit in pair:
            limit.apply(conf, dt, *apart, None, [])
        for lb, ub in (one_pass, apart):
            np.testing.assert_allclose(lb, lo_ref, rtol=0, atol=1e-15)
            np.testing.assert_allclose(ub, hi_ref, rtol=0, atol=1e-15)
        # the compiled path writes the same box: its step (a posture far away, so that the
        # box binds) stays inside it and reaches it
        posture = wbik.PostureTask()
        posture.set_target(robot.random_configuration(rng))
        stack = wbik.Stack(levels=[[posture]], limits=list(pair))
        for jit in (True, False):
            res = wbik.Solver(stack, jit=jit).step(conf, dt)
            assert np.all(res.dq >= lo_ref - 1e-15) and np.all(res.dq <= hi_ref + 1e-15), jit
        jitted = wbik.Solver(stack, jit=True).step(conf, dt)
        plain = wbik.Solver(stack, jit=False).step(conf, dt)
        np.testing.assert_allclose(jitted.dq, plain.dq, atol=1e-12)


def test_a_subclass_with_its_own_error_gets_the_generic_rows():
    """The rows a solver writes for a subclass that redefines the error are that error's rows
    (the parent's in-place fast path is not inherited), and equal ``compute_rows``."""

    class Offset(wbik.PositionTask):
        def compute_error_and_jacobian(self, configuration):
            e, J = super().compute_error_and_jacobian(configuration)
            return e + np.array([0.1, 0.0, 0.0]), J

    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    plain, offset = wbik.PositionTask("tool0", name="plain"), Offset("tool0", name="offset")
    for task in (plain, offset):
        task.set_target(conf.frame_pose("tool0").translation)
        task.bind(robot)
    assert Offset.fill_rows is wbik.Task.fill_rows
    assert wbik.PositionTask.fill_rows is not wbik.Task.fill_rows
    J, lo = np.empty((3, robot.nv)), np.empty(3)
    offset.fill_rows(conf, 0.01, J, lo, lo)
    J_ref, lo_ref, _, _ = offset.compute_rows(conf, 0.01)
    np.testing.assert_array_equal(J, J_ref)
    np.testing.assert_array_equal(lo, lo_ref)
    np.testing.assert_allclose(lo, [-0.1, 0.0, 0.0], atol=1e-15)  # -gain * (0 + offset)
    # and a solver steps on the offset error: the tool moves -0.1 m along x
    res = wbik.Solver(wbik.Stack(levels=[[offset]], limits=[])).step(conf, 0.01)
    J_pos = offset.compute_jacobian(conf)
    np.testing.assert_allclose(J_pos @ res.dq, [-0.1, 0.0, 0.0], atol=1e-9)
