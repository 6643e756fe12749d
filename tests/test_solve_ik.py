"""``solve_ik`` on ur5: 50 reachable targets (forward kinematics of random configurations inside
the limits) from ``q_ref`` with restarts allowed, checked on all six axes against Pinocchio's
forward kinematics of the returned configuration (a fresh Data), with TRAC-IK's criterion
(``diffRelative``: both errors in the target's axes): position error ``R_t^T (p - p_t)`` per axis
in metres and rotation error ``log3(R_t^T R)`` per axis in radians, each <= 1e-5.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

import wbik

N_TARGETS = 50
TOL = 1e-5
FRAME = "tool0"


def _pose(robot, q) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.frame_id(FRAME)])


def _six_axis_error(robot, q, target: pin.SE3) -> np.ndarray:
    T = _pose(robot, q)
    return np.concatenate(
        [
            target.rotation.T @ (T.translation - target.translation),
            pin.log3(target.rotation.T @ T.rotation),
        ]
    )


@functools.cache
def solve_all():
    robot = wbik.load_robot("ur5")
    rng = np.random.default_rng(20240607)
    out = []
    for _ in range(N_TARGETS):
        target = _pose(robot, robot.random_configuration(rng))
        task = wbik.FrameTask(FRAME)
        task.set_target(target)
        res = wbik.solve_ik(
            robot, wbik.Stack(levels=[[task]]), robot.q_ref, tolerance=TOL, restarts=20,
            rng=rng, time_budget=2.0,
        )  # fmt: skip
        out.append((target, res))
    return robot, out


def test_success_rate_on_reachable_targets():
    robot, results = solve_all()
    ok = [np.abs(_six_axis_error(robot, r.q, t)).max() <= TOL for t, r in results]
    rate = sum(ok) / len(ok)
    print(f"solve_ik ur5: {sum(ok)}/{len(ok)} targets to {TOL:g} on six axes ({rate:.0%})")
    assert rate >= 0.95, f"success rate {rate:.0%}"


def test_reported_success_matches_independent_check():
    robot, results = solve_all()
    for target, res in results:
        err = np.abs(_six_axis_error(robot, res.q, target)).max()
        assert res.success == (err <= TOL), (res.success, err)
        # the reported error is the same quantity (log6 and diffRelative agree to second order)
        assert abs(max(res.errors.values()) - err) <= 1e-3 * max(err, TOL)


def test_solutions_inside_the_joint_limits():
    robot, results = solve_all()
    lo = robot.model.lowerPositionLimit
    hi = robot.model.upperPositionLimit
    for _, res in results:
        assert np.all(res.q >= lo - 1e-9) and np.all(res.q <= hi + 1e-9)
        assert np.isfinite(res.q).all()
