"""CCD and FABRIK on Pinocchio chains: position targets on 7-DoF arms to 1e-4 m.

References: Pinocchio's forward kinematics of the returned configurations (a fresh Data), the
joint limits read from the model, and Rodrigues' formula against ``pin.exp3``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot as robot

import wbik
from wbik.classic import CCDIK, FABRIKIK
from wbik.classic.ccd import cross, rotate
from wbik.exceptions import InvalidInputError

TOL = 1e-4


def position(r, q, frame) -> np.ndarray:
    data = r.model.createData()
    pin.framesForwardKinematics(r.model, data, q)
    return data.oMf[r.frame_id(frame)].translation.copy()


def inside_limits(r, q) -> bool:
    lo, hi = r.model.lowerPositionLimit, r.model.upperPositionLimit
    idx = r.limited_q
    return bool(np.all(q[idx] >= lo[idx] - 1e-12) and np.all(q[idx] <= hi[idx] + 1e-12))


def test_rotate_and_cross_match_references():
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        u = rng.normal(size=(4, 3))
        angle = rng.uniform(-3, 3)
        np.testing.assert_allclose(rotate(a, angle, u), u @ pin.exp3(a * angle).T, atol=1e-14)
        np.testing.assert_allclose(cross(a, u), np.cross(a, u), atol=1e-15)


@pytest.mark.parametrize("cls", [CCDIK, FABRIKIK])
@pytest.mark.parametrize("name", ["panda", "xarm7"])
def test_reaches_position_targets_on_a_7dof_arm(cls, name):
    r = robot(name)
    frame = r.frame("end_effectors")
    method = cls(r, frame, tolerance=1e-5)
    assert method.chain.n == 7
    rng = np.random.default_rng(21)
    solved = 0
    n = 8
    for _ in range(n):
        target = position(r, r.random_configuration(rng), frame)
        res = method.solve(target)
        err = np.linalg.norm(position(r, res.q, frame) - target)
        assert abs(err - res.position_error) < 1e-12  # reported = independent FK
        assert res.mode == "position" and np.all(np.isfinite(res.q))
        assert inside_limits(r, res.q)  # every update is clipped into the limits
        solved += err <= TOL
    print(f"{cls.name} on {name}: {solved}/{n} targets to {TOL:g} m")
    assert solved >= n - 1


def test_pose_target_uses_its_position_and_continuous_joints_work():
    r = robot("kinova")  # continuous joints stored as (cos, sin)
    frame = r.frame("end_effectors")
    rng = np.random.default_rng(2)
    q_true = r.random_configuration(rng)
    data = r.model.createData()
    pin.framesForwardKinematics(r.model, data, q_true)
    T = pin.SE3(data.oMf[r.frame_id(frame)])
    for cls in (CCDIK, FABRIKIK):
        res = cls(r, frame, tolerance=1e-5).solve(T)
        assert res.mode == "position"
        assert np.linalg.norm(position(r, res.q, frame) - T.translation) <= TOL
        for j in range(1, r.model.njoints):  # unit (cos, sin) pairs
            jm = r.model.joints[j]
            if jm.nq == 2:
                assert abs(np.linalg.norm(res.q[jm.idx_q : jm.idx_q + 2]) - 1) < 1e-12


def test_ccd_moves_prismatic_joints_and_fabrik_refuses_them():
    table = [
        {
            "a": 0.0,
            "alpha": 0.0,
            "d": 0.2,
            "theta": 0.0,
            "type": "prismatic",
            "lower": -0.5,
            "upper": 0.5,
        },
        (0.5, 0.0, 0.0, 0.0),
        (0.4, np.pi / 2, 0.0, 0.0),
        (0.3, 0.0, 0.0, 0.0),
    ]
    r = wbik.Robot.from_dh(table)
    rng = np.random.default_rng(3)
    ccd = CCDIK(r, "tool", tolerance=1e-6)
    for _ in range(5):
        target = position(r, r.random_configuration(rng), "tool")
        res = ccd.solve(target)
        assert res.success and np.linalg.norm(position(r, res.q, "tool") - target) <= 1e-6
        assert -0.5 <= res.q[0] <= 0.5
    with pytest.raises(InvalidInputError, match="FABRIK handles revolute"):
        FABRIKIK(r, "tool")


def test_unreachable_position_stops_without_nan():
    r = robot("panda")
    frame = r.frame("end_effectors")
    far = np.array([3.0, 0.0, 0.5])
    for cls in (CCDIK, FABRIKIK):
        res = cls(r, frame, max_iterations=60).solve(far)
        assert not res.success and res.status in ("stagnated", "max_iterations")
        assert np.all(np.isfinite(res.q)) and inside_limits(r, res.q)
        # the arm points at the target: the error is the distance beyond its reach
        assert res.position_error < np.linalg.norm(far - position(r, r.q_ref, frame))
