"""``solve_ik``'s pose loop (wbik.pose_ik): which stacks take it, limits, masks, budgets."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik import pose_ik

TOL = 1e-5


def _fk(robot, q, frame):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.frame_id(frame)])


@pytest.fixture(scope="module")
def panda():
    return wbik.load_robot("panda")


def test_split_position_and_orientation_targets(panda):
    """Two tasks on one frame (position in world axes, orientation): both reach 1e-5."""
    frame = "panda_hand_tcp"
    pos, rot = wbik.PositionTask(frame), wbik.OrientationTask(frame)
    posture = wbik.PostureTask(cost=1e-2)  # a regulariser below does not block the loop
    stack = wbik.Stack(levels=[[pos, rot], [posture]])
    posture.set_target(panda.q_ref)
    assert pose_ik.plan(panda, stack, [pos, rot]) is not None
    rng = np.random.default_rng(3)
    solved = 0
    for _ in range(20):
        goal = _fk(panda, panda.random_configuration(rng), frame)
        pos.set_target(goal.translation)
        rot.set_target(goal.rotation)
        res = wbik.solve_ik(panda, stack, panda.q_ref, targets=[pos, rot], restarts=50,
                            time_budget=0.5, rng=rng)  # fmt: skip
        T = _fk(panda, res.q, frame)
        err = max(np.abs(T.translation - goal.translation).max(),
                  np.abs(pin.log3(goal.rotation.T @ T.rotation)).max())  # fmt: skip
        assert res.success == (err <= TOL)
        assert set(res.errors) == {pos.name, rot.name}
        assert panda.within_limits(res.q, 1e-12)
        solved += res.success
    assert solved >= 19


def test_masked_axes_and_limits_respected(panda):
    """A 5-axis target (yaw free): converges on the masked axes only, inside the limits."""
    frame = "panda_hand_tcp"
    task = wbik.FrameTask(frame, mask=[True, True, True, True, True, False])
    stack = wbik.Stack(levels=[[task]])
    rng = np.random.default_rng(7)
    goal = _fk(panda, panda.random_configuration(rng), frame)
    task.set_target(goal)
    res = wbik.solve_ik(panda, stack, panda.q_ref, restarts=20, time_budget=0.5, rng=rng)
    assert res.success
    e = pin.log6(goal.actInv(_fk(panda, res.q, frame))).vector
    assert np.abs(e[:5]).max() <= TOL
    assert panda.within_limits(res.q, 1e-12)
    assert res.history[-1] == pytest.approx(res.errors[task.name])  # largest masked axis


def test_unreachable_target_stops_at_the_budget(panda):
    task = wbik.PositionTask("panda_hand_tcp")
    task.set_target(np.array([3.0, 0.0, 0.5]))  # 3 m away: out of reach
    stack = wbik.Stack(levels=[[task]])
    res = wbik.solve_ik(panda, stack, restarts=10**6, time_budget=0.02,
                        rng=np.random.default_rng(0))  # fmt: skip
    assert not res.success and res.restarts > 0
    assert 0.02 <= res.time < 0.5  # stops at the budget (one restart over it at most), not 10^6
    assert res.errors[task.name] > 1.0  # the best it found is still about 2 m short
    assert panda.within_limits(res.q, 1e-12)


def test_other_stacks_take_the_qp_path(panda):
    """A hard task or an inequality keeps the QP iteration (the pose loop would ignore it)."""
    conf = wbik.Configuration(panda)
    hand = wbik.FrameTask("panda_hand_tcp")
    hand.set_target_from_configuration(conf)
    box = wbik.PositionTask.inside_box("panda_link4", [-1, -1, 0.3], [1, 1, 2])
    assert pose_ik.plan(panda, wbik.Stack(levels=[[hand], [box]]), [hand]) is None
    assert pose_ik.plan(panda, wbik.Stack(hard=[box], levels=[[hand]]), [hand]) is None
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    assert pose_ik.plan(panda, wbik.Stack(levels=[[hand, com]]), [hand, com]) is None


def _hard_targets(robot, frame, n, seed):
    """Targets from random configurations that the loop started at ``q_ref`` without restarts
    misses (its local minima), found here by trying."""
    rng = np.random.default_rng(seed)
    stack_task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[stack_task]])
    missed = []
    while len(missed) < n:
        goal = _fk(robot, robot.random_configuration(rng), frame)
        stack_task.set_target(goal)
        if not wbik.solve_ik(robot, stack, robot.q_ref, restarts=0).success:
            missed.append(goal.homogeneous)
    return np.array(missed)


def test_restarts_fill_a_time_budget_by_default(panda):
    """``restarts=None`` (the default): with a budget, restarts until it is spent or the target
    is reached (the targets that one start misses are then solved); without one, a single
    start (the same answer as restarts=0); a bad count is named."""
    frame = "panda_hand_tcp"
    goals = _hard_targets(panda, frame, 5, seed=11)
    task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[task]])
    for goal in goals:
        task.set_target(goal)
        once = wbik.solve_ik(panda, stack, panda.q_ref)
        budgeted = wbik.solve_ik(panda, stack, panda.q_ref, time_budget=0.05,
                                 rng=np.random.default_rng(0))  # fmt: skip
        assert not once.success and once.restarts == 0
        assert budgeted.success and budgeted.restarts > 0
        e = pin.log6(pin.SE3(goal).actInv(_fk(panda, budgeted.q, frame))).vector
        assert np.abs(e).max() <= TOL
    batch = wbik.solve_ik_batch(panda, stack, goals, q0=panda.q_ref, time_budget=0.05)
    single = wbik.solve_ik_batch(panda, stack, goals, q0=panda.q_ref)
    assert batch.success.all() and not single.success.any()
    for bad in (-1, True, 2.5):
        with pytest.raises(wbik.InvalidInputError, match="restarts"):
            wbik.solve_ik(panda, stack, restarts=bad)
        with pytest.raises(wbik.InvalidInputError, match="restarts"):
            wbik.solve_ik_batch(panda, stack, goals, restarts=bad)
