"""LevelInfo.rank is the rank of each level's equality rows on the free space the levels above
leave it, the last level included: against NumPy's SVD rank of the rows projected on the
null space of the rows above (scipy.linalg.null_space), on the native and the NumPy path."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space

import wbik


def _expected_ranks(stack: wbik.Stack, conf: wbik.Configuration, dt: float) -> list[int]:
    above = np.zeros((0, conf.robot.nv))
    out = []
    for level in stack.levels:
        rows = [t.compute_rows(conf, dt)[0] for t in level if not t.is_inequality]
        A = np.vstack(rows) if rows else np.zeros((0, conf.robot.nv))
        N = null_space(above) if above.shape[0] else np.eye(conf.robot.nv)
        out.append(int(np.linalg.matrix_rank(A @ N, tol=1e-9)) if A.shape[0] and N.shape[1] else 0)
        above = np.vstack([above, A])
    return out


def _talos(last: str):
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f, name=f) for f in ("left_sole_link", "right_sole_link")]
    hand = wbik.FrameTask("gripper_left_joint", name="hand")
    torso = wbik.OrientationTask("torso_2_link", name="torso")
    if last == "posture":  # full rank on the free space: the native closed form
        bottom = [wbik.PostureTask(cost=0.1, name="posture")]
    elif last == "two joints":  # fewer rows than free directions: NumPy's row basis
        bottom = [wbik.JointTask({"arm_right_4_joint": -0.5, "arm_right_2_joint": -0.3}, name="j")]
    else:  # a task whose rows the levels above already pin down: rank 0
        bottom = [wbik.OrientationTask("torso_2_link", cost=0.5, name="torso again")]
    for t in [*feet, hand, torso, *bottom]:
        if hasattr(t, "set_target_from_configuration") and t.target is None:
            t.set_target_from_configuration(conf)
    if last == "posture":
        bottom[0].set_target(robot.q_ref)
    goal = conf.frame_pose("gripper_left_joint")
    goal.translation += np.array([0.05, 0.0, 0.05])
    hand.set_target(goal)
    return conf, wbik.Stack(hard=feet, levels=[[hand], [torso], bottom])


@pytest.mark.parametrize("last", ["posture", "two joints", "pinned"])
@pytest.mark.parametrize("jit", [True, False])
def test_every_level_reports_its_rank_on_its_free_space(last, jit):
    conf, stack = _talos(last)
    result = wbik.Solver(stack, "daqp", jit=jit).step(conf, 0.01)
    got = [info.rank for info in result.levels]
    expected = _expected_ranks(stack, conf, 0.01)
    assert got == expected, (got, expected)
    if last == "posture":
        assert got[-1] == conf.robot.nv - 12 - 6 - 3 > 0  # all of what the levels above leave
    if last == "two joints":
        assert got[-1] == 2


def test_a_redundant_level_reports_its_rank_not_its_rows():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    pose = wbik.FrameTask("tool0", name="pose")
    point = wbik.PositionTask("tool0", name="point")  # three rows the pose already has
    posture = wbik.PostureTask(cost=0.1, name="posture")
    for t in (pose, point):
        t.set_target_from_configuration(conf)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack([[pose, point], [posture]])
    for jit in (True, False):
        result = wbik.Solver(stack, "daqp", jit=jit).step(conf, 0.01)
        assert [i.rank for i in result.levels] == [0, 6, 0] == _expected_ranks(stack, conf, 0.01)


def test_a_damped_last_level_reports_its_rank_not_the_damped_one():
    """Smoothing damps the last level near a singularity; the rank it reports is still that
    of its own rows (the damping makes any level look well conditioned): random UR5
    configurations, a last level whose rows repeat three of the level above's."""
    robot = wbik.load_robot("ur5")
    rng = np.random.default_rng(7)
    seen_damped = 0
    for _ in range(60):
        conf = wbik.Configuration(robot, robot.random_configuration(rng))
        first = wbik.PositionTask("tool0", name="first")
        again = wbik.PositionTask("tool0", name="again")
        joint = wbik.JointTask({"wrist_3_joint": 0.3}, name="wrist")
        for t in (first, again):
            # a few mm: the closed form holds (no velocity limit binds), natively with jit
            t.set_target(conf.frame_pose("tool0").translation + rng.normal(scale=0.003, size=3))
        stack = wbik.Stack([[first], [again, joint]])
        expected = _expected_ranks(stack, conf, 0.01)
        for jit in (True, False):
            result = wbik.Solver(stack, "daqp", jit=jit).step(conf, 0.01)
            assert [i.rank for i in result.levels] == expected, (jit, expected)
            seen_damped += jit and result.levels[-1].damping > 0.0
    assert seen_damped >= 3  # the damped case happened on the native path
