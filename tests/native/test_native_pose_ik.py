"""Global IK's native loop (src/native/pose_ik.cpp) against its Python reference
(PosePlan.solve_reference), and its batch entry against single solves."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot
from hypothesis import given, settings
from hypothesis import strategies as st

import wbik
from wbik import pose_ik

SETTINGS = dict(tolerance=1e-6, max_iterations=100, time_budget=None, restarts=0, damping=1e-12)


def _goals(robot, frame, n, seed):
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        out.append(pin.SE3(data.oMf[fid]))
    return out


@pytest.mark.parametrize("name", ["ur5", "panda", "z1"])
def test_native_loop_follows_the_reference_iterates(name):
    """From the same start and no restarts, both loops take the same steps: the same
    iteration count, success flag and answer (to rounding), on 30 reachable frame targets."""
    robot = cached_robot(name)
    frame = robot.frames["end_effectors"][0]
    task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[task]])
    plan = pose_ik.plan(robot, stack, [task])
    assert plan is not None
    same_path = 0
    for goal in _goals(robot, frame, 30, seed=1):
        task.set_target(goal)
        a = plan.solve(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        b = plan.solve_reference(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        assert a[1] == b[1]  # success
        if a[3] == b[3]:  # iterations: rounding may end a near-tie stall test a step apart
            same_path += 1
            np.testing.assert_allclose(a[0], b[0], atol=1e-7)
            np.testing.assert_allclose(a[6], b[6], rtol=1e-6, atol=1e-12)  # history
        if a[1]:
            assert a[2][task.name] <= 1e-6
    assert same_path >= 27, same_path


@pytest.mark.parametrize("name", ["kinova", "tiago"])
def test_native_loop_on_the_configuration_manifold_follows_the_reference(name):
    """Continuous joints (kinova, nq 9 > nv 6) and a planar base (tiago): the loop steps by
    pinocchio.integrate instead of a plain clip, and still takes the reference's steps."""
    robot = cached_robot(name)
    frame = robot.frames["end_effectors"][0]
    task = wbik.FrameTask(frame)
    plan = pose_ik.plan(robot, wbik.Stack(levels=[[task]]), [task])
    assert plan is not None
    same_path = solved = 0
    for goal in _goals(robot, frame, 10, seed=2):
        task.set_target(goal)
        a = plan.solve(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        b = plan.solve_reference(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        assert a[1] == b[1]
        solved += a[1]
        if a[3] == b[3]:
            same_path += 1
            np.testing.assert_allclose(a[0], b[0], atol=1e-9)
    assert same_path >= 9, same_path
    assert solved >= 5, solved


def test_native_loop_masks_and_mixed_targets_match_the_reference():
    """A position and an orientation target on two frames, and a masked frame target."""
    robot = cached_robot("panda")
    hand = robot.frames["end_effectors"][0]
    data = robot.model.createData()
    q_goal = robot.random_configuration(np.random.default_rng(3))
    pin.framesForwardKinematics(robot.model, data, q_goal)
    pos = wbik.PositionTask(hand)
    pos.set_target(data.oMf[robot.frame_id(hand)].translation.copy())
    rot = wbik.OrientationTask("panda_link5")
    rot.set_target(data.oMf[robot.frame_id("panda_link5")].rotation.copy())
    masked = wbik.FrameTask(hand, mask=[1, 1, 1, 0, 0, 1])
    masked.set_target(pin.SE3(data.oMf[robot.frame_id(hand)]))
    for targets in ([pos, rot], [masked]):
        stack = wbik.Stack(levels=[targets])
        plan = pose_ik.plan(robot, stack, targets)
        assert plan is not None
        a = plan.solve(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        b = plan.solve_reference(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        assert (a[1], a[3]) == (b[1], b[3])
        np.testing.assert_allclose(a[0], b[0], atol=1e-7)
        assert a[2].keys() == b[2].keys()
        for k in a[2]:
            assert abs(a[2][k] - b[2][k]) <= 1e-9


def test_batch_equals_single_solves_and_reaches_the_goals():
    """The batch entry gives, problem by problem, what one solve gives (no restarts), and
    its answers put the frame on its goal (Pinocchio's forward kinematics) within the limits."""
    robot = cached_robot("panda")
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[task]])
    plan = pose_ik.plan(robot, stack, [task])
    assert plan is not None
    goals = _goals(robot, frame, 40, seed=7)
    q0s = np.tile(robot.q_ref, (len(goals), 1))
    G = np.stack([g.homogeneous for g in goals])[:, None]
    seeds = np.zeros(len(goals), dtype=np.uint64)
    Q, success, iterations, times, errors = plan.solve_batch(
        q0s, G, seeds, tolerance=1e-6, max_iterations=100
    )
    data = robot.model.createData()
    for i, goal in enumerate(goals):
        task.set_target(goal)
        q, ok, _, its, _, _, _ = plan.solve(robot.q_ref, rng=np.random.default_rng(0), **SETTINGS)
        assert (bool(success[i]), int(iterations[i])) == (ok, its)
        np.testing.assert_allclose(Q[i], q, atol=1e-12)
        if ok:
            pin.framesForwardKinematics(robot.model, data, Q[i])
            err = pin.log6(goal.actInv(data.oMf[fid])).vector
            assert np.abs(err).max() <= 1e-6
            # The reported error is the largest axis error (Pinocchio's log6 here).
            assert errors[i, 0] == pytest.approx(np.abs(err).max(), rel=1e-6, abs=1e-12)
            assert (Q[i] >= robot.lower - 1e-12).all() and (Q[i] <= robot.upper + 1e-12).all()
    assert success.mean() >= 0.8
    with pytest.raises(ValueError, match="goals must be"):
        plan.solve_batch(q0s, G[:, :, :3], seeds)


def test_solve_ik_batch_equals_solve_ik_and_checks_its_input():
    """wbik.solve_ik_batch: each answer is solve_ik's on the same problem (no restarts), the
    goals are reached (Pinocchio's forward kinematics), progress is reported per chunk, and
    bad stacks, goals and starts are refused naming them."""
    robot = cached_robot("ur5")
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[task]])
    goals = _goals(robot, frame, 25, seed=11)
    seen = []
    res = wbik.solve_ik_batch(
        robot, stack, goals, tolerance=1e-6, max_iterations=100,
        progress=lambda done, total: seen.append((done, total)),
    )  # fmt: skip
    assert seen[-1] == (25, 25)
    data = robot.model.createData()
    for i, goal in enumerate(goals):
        task.set_target(goal)
        one = wbik.solve_ik(robot, stack, tolerance=1e-6, max_iterations=100)
        assert bool(res.success[i]) == one.success
        np.testing.assert_allclose(res.q[i], one.q, atol=1e-12)
        if res.success[i]:
            pin.framesForwardKinematics(robot.model, data, res.q[i])
            assert np.abs(pin.log6(goal.actInv(data.oMf[fid])).vector).max() <= 1e-6
    assert res.success.mean() >= 0.5  # from q_ref, no restarts
    again = wbik.solve_ik_batch(robot, stack, goals, tolerance=1e-6, restarts=50)
    assert again.success.all()
    for q, goal in zip(again.q, goals):
        pin.framesForwardKinematics(robot.model, data, q)
        assert np.abs(pin.log6(goal.actInv(data.oMf[fid])).vector).max() <= 1e-6
        assert (q >= robot.lower - 1e-12).all() and (q <= robot.upper + 1e-12).all()
    # Points for one position task.
    pos = wbik.PositionTask(frame)
    points = np.array([g.translation for g in goals[:5]])
    out = wbik.solve_ik_batch(robot, wbik.Stack(levels=[[pos]]), points, tolerance=1e-6)
    # A position target reads the translation only: whatever the rotation part holds.
    junk = np.zeros((5, 4, 4))
    junk[:, :3, 3] = points
    junk[:, :3, :3] = np.nan
    again = wbik.solve_ik_batch(robot, wbik.Stack(levels=[[pos]]), junk, tolerance=1e-6)
    assert not again.invalid
    np.testing.assert_array_equal(again.q, out.q)
    for q, p in zip(out.q[out.success], points[out.success]):
        pin.framesForwardKinematics(robot.model, data, q)
        assert np.abs(data.oMf[fid].translation - p).max() <= 1e-6
    with pytest.raises(wbik.InvalidInputError, match="goals must have shape"):
        wbik.solve_ik_batch(robot, stack, np.zeros((3, 3, 3)))
    # A bad item is reported by index; the others are solved as they would be alone.
    bad = np.stack([g.homogeneous for g in goals[:4]])
    bad[1, 0, 3] = np.nan
    bad[2, :3, :3] *= 2.0  # not a rotation
    items = list(goals[:4])
    items[3] = np.zeros(5)  # no reading of a (5,) item
    q0s = np.tile(robot.q_ref, (4, 1))
    q0s[0, 2] = np.inf
    for batch in (bad, items):
        part = wbik.solve_ik_batch(robot, stack, batch, q0s, tolerance=1e-6, max_iterations=100)
        expected = {1: "goals[1] has non-finite", 2: "goals[2]: the rotation part is not"}
        if batch is items:
            expected = {3: "goals[3]: shape (5,), expected (1, 4, 4)"}
        expected[0] = "q0[0] has non-finite"
        assert sorted(part.invalid) == sorted(expected)
        for i, text in expected.items():
            assert part.invalid[i].startswith(text)
            assert not part.success[i] and np.isinf(part.errors[i]).all()
            assert np.isfinite(part.q[i]).all()
        for i in sorted(set(range(4)) - set(expected)):
            assert bool(part.success[i]) == bool(res.success[i])
            np.testing.assert_array_equal(part.q[i], res.q[i])
    with pytest.raises(wbik.InvalidInputError, match="q0 must be"):
        wbik.solve_ik_batch(robot, stack, goals[:3], np.zeros((2, robot.nq)))
    com = wbik.CoMTask()
    with pytest.raises(wbik.InvalidInputError, match="the stack must hold"):
        wbik.solve_ik_batch(robot, wbik.Stack(levels=[[task, com]]), goals[:3])


@settings(max_examples=40, deadline=None)
@given(chunk=st.integers(1, 45), seed=st.integers(0, 2**31 - 1))
def test_batch_answers_do_not_depend_on_chunks_and_stay_in_limits(chunk, seed):
    """Any chunking gives the same answers bit for bit; starts up to 1 rad outside the limits
    give answers inside them, and ``success`` and ``errors`` are what Pinocchio measures."""
    robot = cached_robot("ur5")
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    stack = wbik.Stack(levels=[[wbik.FrameTask(frame)]])
    goals = np.stack([g.homogeneous for g in _goals(robot, frame, 30, seed=seed % 1000)])
    rng = np.random.default_rng(seed)
    q0s = rng.uniform(robot.lower - 1.0, robot.upper + 1.0, (30, robot.nq))
    kw = dict(tolerance=1e-6, max_iterations=60, restarts=2)
    whole = wbik.solve_ik_batch(robot, stack, goals, q0s, rng=np.random.default_rng(seed), **kw)
    parts = wbik.solve_ik_batch(
        robot, stack, goals, q0s, rng=np.random.default_rng(seed), chunk_size=chunk, **kw
    )
    np.testing.assert_array_equal(parts.q, whole.q)
    np.testing.assert_array_equal(parts.errors, whole.errors)
    data = robot.model.createData()
    for q, goal, ok, err in zip(whole.q, goals, whole.success, whole.errors[:, 0]):
        assert (q >= robot.lower - 1e-12).all() and (q <= robot.upper + 1e-12).all()
        pin.framesForwardKinematics(robot.model, data, q)
        measured = np.abs(pin.log6(pin.SE3(goal).actInv(data.oMf[fid])).vector).max()
        assert err == pytest.approx(measured, rel=1e-6, abs=1e-12)
        assert bool(ok) == (measured <= 1e-6)
