"""Closed-form IK: the UR family's 8 branches and the planar 2-link arm's two elbows.

References: Pinocchio's forward kinematics of the URDF models (every branch must reproduce the
target pose to 1e-9 on 1,000 random reachable targets per arm), the law of cosines written out
for the planar arm, and Pinocchio's FK of a two-row DH model.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.classic import Planar2LinkIK, URAnalyticIK, planar_2link
from wbik.classic.ur_analytic import UR_DH, ur_forward, ur_inverse
from wbik.exceptions import InvalidInputError

N_TARGETS = 1000


@functools.cache
def ur(name: str):
    robot = wbik.load_robot(name)
    return robot, URAnalyticIK(robot, "tool0")


def fk(robot, q, frame="tool0") -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.model.getFrameId(frame)])


def wrapped(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("name", ["ur5", "ur10"])
def test_every_branch_reproduces_the_target(name):
    robot, ik = ur(name)
    rng = np.random.default_rng(11)
    data = robot.model.createData()
    fid = robot.model.getFrameId("tool0")
    counts = np.zeros(9, dtype=int)
    worst = 0.0
    for _ in range(N_TARGETS):
        q_true = robot.random_configuration(rng)
        pin.framesForwardKinematics(robot.model, data, q_true)
        target = pin.SE3(data.oMf[fid])
        branches, _ = ik.solutions(target, q_true)
        counts[len(branches)] += 1
        labels = {b.label for b in branches}
        assert len(labels) == len(branches)  # distinct branches
        for b in branches:
            assert np.all(np.isfinite(b.q))
            pin.framesForwardKinematics(robot.model, data, b.q)
            err = np.abs(data.oMf[fid].homogeneous - target.homogeneous).max()
            worst = max(worst, err)
            assert err <= 1e-9, (b.label, err)
        # the configuration that produced the target is one of the branches (mod 2 pi)
        assert min(np.abs(wrapped(b.q - q_true)).max() for b in branches) < 1e-6
    print(f"{name}: branches per target {dict(enumerate(counts))}, worst FK error {worst:.1e}")
    assert counts[8] > 0.6 * N_TARGETS  # generic poses have all 8


@pytest.mark.parametrize("name", ["ur5", "ur10"])
def test_nearest_branch_is_selected(name):
    robot, ik = ur(name)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q_true = robot.random_configuration(rng)
        target = fk(robot, q_true)
        res = ik.solve(target, q_true)
        assert res.success and res.status == "converged"
        np.testing.assert_allclose(res.q, q_true, atol=1e-6)  # nearest to q0 = itself
        assert res.within_limits
        # an explicitly requested branch is returned and reproduces the target
        branches, _ = ik.solutions(target, q_true)
        other = branches[-1]
        forced = URAnalyticIK(robot, "tool0", branch=other.label).solve(target, q_true)
        assert forced.info["branch"] == other.label and forced.success


def test_dh_numpy_forward_matches_the_urdf():
    """The (d1..d6) table behind the closed form is the URDF's arm: B T06(q) C = T_urdf(q)."""
    robot, ik = ur("ur5")
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = ik._B * pin.SE3(ur_forward(UR_DH["ur5"], q)) * ik._C
        np.testing.assert_allclose(T.homogeneous, fk(robot, q).homogeneous, atol=1e-12)


def test_wrist_singularity_is_reported_with_a_valid_solution():
    robot, ik = ur("ur5")
    q = np.array([0.3, -1.0, 1.2, -0.5, 0.0, 0.7])  # theta5 = 0: axes 4 and 6 aligned
    target = fk(robot, q)
    res = ik.solve(target, q)
    assert res.status == "singular" and "wrist" in res.info["singular"]
    assert res.success and np.all(np.isfinite(res.q))
    np.testing.assert_allclose(fk(robot, res.q).homogeneous, target.homogeneous, atol=1e-9)
    # the free angle comes from q0: theta6 = q0[5], and theta4 + theta6 is what the pose fixes
    assert abs(res.q[5] - q[5]) < 1e-9


def test_stretched_arm_is_elbow_singular():
    robot, ik = ur("ur5")
    q = np.array([0.2, -0.7, 0.0, 0.4, 0.9, 0.1])  # elbow straight
    target = fk(robot, q)
    branches, _ = ik.solutions(target, q)
    stretched = [b for b in branches if "elbow" in b.singular]
    assert stretched, [b.singular for b in branches]
    for b in branches:
        np.testing.assert_allclose(fk(robot, b.q).homogeneous, target.homogeneous, atol=1e-9)


def test_out_of_reach_is_reported_not_nan():
    robot, ik = ur("ur5")
    far = fk(robot, robot.q_ref)
    far = pin.SE3(far.rotation, np.array([2.0, 0.0, 0.5]))  # beyond the 0.85 m reach
    res = ik.solve(far)
    assert res.status == "unreachable" and not res.success
    assert np.all(np.isfinite(res.q)) and np.isfinite(res.position_error)
    branches, notes = ur_inverse(
        UR_DH["ur5"], np.eye(4) @ np.diag([1, 1, 1, 1.0]) + _translation(5, 0, 0)
    )
    assert branches == [] and notes
    # the wrist centre on the first axis nearer than d4: out of reach at the shoulder
    branches, notes = ur_inverse(UR_DH["ur5"], _translation(0.0, 0.0, 0.3) + np.eye(4))
    assert branches == [] and "shoulder" in notes[0]


def _translation(x, y, z) -> np.ndarray:
    T = np.zeros((4, 4))
    T[:3, 3] = x, y, z
    return T


def test_rejects_a_robot_that_is_not_a_ur_arm():
    with pytest.raises(InvalidInputError, match="6 revolute joints"):
        URAnalyticIK(wbik.load_robot("panda"))
    robot, _ = ur("ur5")
    with pytest.raises(InvalidInputError, match="does not match a UR DH table"):
        URAnalyticIK(robot, params="ur10")
    with pytest.raises(InvalidInputError, match="unknown UR arm"):
        URAnalyticIK(robot, params="ur7")


# ---------------------------------------------------------------------- planar 2-link arm
L1, L2 = 0.7, 0.4


def test_planar_branches_are_the_two_elbows():
    rng = np.random.default_rng(5)
    for _ in range(N_TARGETS):
        r = rng.uniform(abs(L1 - L2) + 1e-3, L1 + L2 - 1e-3)
        phi = rng.uniform(-np.pi, np.pi)
        x, y = r * np.cos(phi), r * np.sin(phi)
        sols = planar_2link(L1, L2, x, y)
        assert [s.elbow for s in sols] == ["up", "down"]
        # law of cosines: the elbow angle is +-(pi - interior angle at the elbow)
        interior = np.arccos((L1**2 + L2**2 - r**2) / (2 * L1 * L2))
        np.testing.assert_allclose(
            [s.theta2 for s in sols], [np.pi - interior, interior - np.pi], atol=1e-9
        )
        for s in sols:
            px = L1 * np.cos(s.theta1) + L2 * np.cos(s.theta1 + s.theta2)
            py = L1 * np.sin(s.theta1) + L2 * np.sin(s.theta1 + s.theta2)
            assert np.hypot(px - x, py - y) <= 1e-9


def test_planar_unreachable_and_singular():
    assert planar_2link(L1, L2, L1 + L2 + 1e-6, 0.0) == []  # cosine law > 1
    assert planar_2link(L1, L2, 0.1, 0.0) == []  # nearer than |l1 - l2| = 0.3: < -1
    edge = planar_2link(L1, L2, 0.0, L1 + L2)
    assert len(edge) == 2 and all(s.singular for s in edge)
    np.testing.assert_allclose([edge[0].theta1, edge[0].theta2], [np.pi / 2, 0.0], atol=1e-12)
    with pytest.raises(InvalidInputError):
        planar_2link(L1, -1.0, 0.5, 0.0)
    with pytest.raises(InvalidInputError):
        planar_2link(L1, L2, np.nan, 0.0)


@functools.cache
def planar_robot():
    # two parallel revolute joints, a tool offset turned 0.3 rad: the model's zero differs from
    # the textbook arm's, which the method must absorb
    tool = pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.3), np.zeros(3))
    return wbik.Robot.from_dh(
        [(L1, 0.0, 0.0, 0.2), (L2, 0.0, 0.0, -0.5)],
        base_transform=pin.SE3(np.eye(3), np.array([0.1, -0.2, 0.3])),
        tool_transform=tool,
    )


def test_planar_ik_on_a_pinocchio_model():
    robot = planar_robot()
    ik = Planar2LinkIK(robot, "tool")
    assert (ik.l1, ik.l2) == pytest.approx((L1, L2), abs=1e-12)
    rng = np.random.default_rng(9)
    for _ in range(200):
        q_true = rng.uniform(-np.pi, np.pi, 2)
        p = fk(robot, q_true, "tool").translation
        branches = ik.branches(p)
        assert len(branches) == 2
        for q, _sol in branches:
            assert np.linalg.norm(fk(robot, q, "tool").translation - p) <= 1e-9
        # the two elbows are mirror configurations: joint 2 values of opposite bend
        assert min(np.abs(wrapped(q[1] - q_true[1])) for q, _ in branches) < 1e-6
        res = ik.solve(p, q_true)
        assert res.success and np.abs(wrapped(res.q - q_true)).max() < 1e-6
    far = ik.solve(np.array([5.0, 0.0, 0.3]))
    assert far.status == "unreachable" and not far.success and np.isfinite(far.q).all()
    off_plane = ik.solve(fk(robot, np.zeros(2), "tool").translation + [0, 0, 0.1])
    assert off_plane.status == "unreachable"
    with pytest.raises(InvalidInputError, match="two revolute joints"):
        Planar2LinkIK(wbik.load_robot("ur5"))
