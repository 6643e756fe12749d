"""The reach protocol's Robotics Toolbox peer: its kinematics equal Pinocchio's on the URDFs
wbik loads, and a short run's bookkeeping adds up. Skipped without roboticstoolbox-python
(an optional peer, in the ``compare`` extra, not in ``test``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("roboticstoolbox")

from wbik import load_robot  # noqa: E402
from wbik.bench.peers import rtb as rtb_peer  # noqa: E402
from wbik.bench.reach import run_reach  # noqa: E402

ROBOTS = ("ur5", "panda", "xarm7", "kinova", "z1")


@pytest.mark.parametrize("name", ROBOTS)
def test_rtb_forward_kinematics_equal_pinocchio(name):
    robot = load_robot(name)
    arm = rtb_peer.RtbArm(robot, robot.frames["end_effectors"][0])
    assert arm.n == robot.nv  # every wbik joint, the locked ones fixed
    assert arm.check_fk(samples=100, seed=3) <= rtb_peer.FK_TOLERANCE
    # the maps between the coordinates are inverse to each other
    q = robot.random_configuration(np.random.default_rng(1))
    np.testing.assert_allclose(arm.to_pin(arm.from_pin(q)), q, atol=1e-12)
    # the toolbox's limits are wbik's
    limited = [k for k, c in enumerate(arm.continuous) if not c]
    idx = [arm.idx_q[k] for k in limited]
    np.testing.assert_array_equal(arm.qlim[0, limited], robot.model.lowerPositionLimit[idx])
    np.testing.assert_array_equal(arm.qlim[1, limited], robot.model.upperPositionLimit[idx])


def test_locked_and_continuous_joints():
    z1 = load_robot("z1")
    assert rtb_peer.RtbArm(z1, "gripperMover").locked == {"jointGripper": 0.0}
    kinova = load_robot("kinova")
    arm = rtb_peer.RtbArm(kinova, "j2s6s200_end_effector")
    assert arm.continuous == [True, False, False, True, False, True]
    np.testing.assert_array_equal(arm.qlim[:, arm._cont], [[-2 * np.pi] * 3, [2 * np.pi] * 3])
    # a continuous joint's angle in the toolbox is its (cos, sin) pair in Pinocchio
    q = arm.to_pin(np.full(6, 2.5))
    i = arm.idx_q[0]
    np.testing.assert_allclose(q[i : i + 2], [np.cos(2.5), np.sin(2.5)])


def test_a_kinematics_mismatch_fails_loudly(monkeypatch):
    robot = load_robot("panda")
    arm = rtb_peer.RtbArm(robot, "panda_hand_tcp")
    fk = arm.fk
    monkeypatch.setattr(arm, "fk", lambda qr: fk(qr) + 1e-7)
    with pytest.raises(rtb_peer.KinematicsMismatch, match="differs from Pinocchio"):
        arm.check_fk(samples=5)


def test_reach_with_rtb_20_targets_bookkeeping():
    budget_ms = 100.0  # CPU: no machine speed makes a solvable target fail on time here
    result = run_reach(
        ["panda", "kinova"], targets=20, seed=4, budget_ms=budget_ms, rtb=True, batch="panda"
    )
    peer = result["peers"]["rtb"]
    assert peer["status"] == "ran" and peer["version"]
    assert peer["tol"] == pytest.approx(0.5 * 1e-10) and peer["joint_limits"] is True
    rows = result["results"]
    assert [(r["robot"], r["start"]) for r in rows] == [
        ("panda", "mid"), ("panda", "random"), ("kinova", "mid"), ("kinova", "random")
    ]  # fmt: skip
    for row in rows:
        rtb = row["peers"]["rtb"]
        for side in (row, rtb):
            assert side["targets"] == 20
            assert 0 <= side["solved"] <= 20
            assert side["solve_rate"] == pytest.approx(100.0 * side["solved"] / 20)
            assert 0 < side["mean_ms"] <= budget_ms
            assert side["p50_ms"] <= side["p95_ms"] <= budget_ms
            assert side["limit_violations"] == 0  # both keep the joint limits
            assert side["success_flag_mismatches"] == 0  # flags agree with the check
            assert side["over_budget"] == 0
        assert row["solved"] >= 19 and rtb["solved"] >= 19
        assert rtb["ratio_mean"] == pytest.approx(rtb["mean_ms"] / row["mean_ms"])
        assert rtb["ratio_p50"] == pytest.approx(rtb["p50_ms"] / row["p50_ms"])
        assert rtb["fk_max_abs_error"] <= rtb_peer.FK_TOLERANCE
        assert rtb["searches_mean"] >= 1
    batch = result["batch"]
    assert batch["robot"] == "panda" and batch["problems"] == 20
    assert batch["converged_in_budget"] <= batch["converged"] <= 20
    assert batch["converged"] >= 19 and batch["success_flag_mismatches"] == 0
    assert batch["solves_per_cpu_s"] == pytest.approx(batch["converged"] / batch["cpu_s"])
