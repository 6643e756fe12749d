"""Talos on both feet: hard contacts, a hand on a circle, the CoM in its support polygon.

Stack: both sole frames as hard FrameTasks (level 0), a hand PositionTask tracking a 5 cm circle
and a CoMPolygonTask at level 1, the posture at level 2; 1000 steps of 10 ms. References,
computed apart from wbik: foot poses and the hand from a fresh Pinocchio Data, the centre of
mass from ``pin.centerOfMass``, and the support polygon as scipy's convex hull of the sole
rectangles (foot size about each sole frame, in its x-y axes).
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import ConvexHull

import wbik

DT = 0.01
STEPS = 1000
RADIUS = 0.05
PERIOD = 2.0  # s: five turns in 1000 steps
FOOT_SIZE = (0.20, 0.10)
MARGIN = 0.01


def _kinematics(robot, q):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    com = pin.centerOfMass(robot.model, robot.model.createData(), q)
    return data, com


def support_halfplanes(robot, data):
    """(A, b) with ``A p + b <= 0`` inside the hull of the sole rectangles (unit normals)."""
    hl, hw = FOOT_SIZE[0] / 2, FOOT_SIZE[1] / 2
    corners = []
    for foot in robot.frames["feet"]:
        T = data.oMf[robot.frame_id(foot)]
        for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            corners.append(T.act(np.array([sx * hl, sy * hw, 0.0]))[:2])
    hull = ConvexHull(np.array(corners))
    return hull.equations[:, :2], hull.equations[:, 2]


def _circle(center, t):
    w = 2 * np.pi / PERIOD
    return center + RADIUS * np.array([0.0, np.cos(w * t) - 1.0, np.sin(w * t)])


@functools.cache
def run(scenario: str, backend: str):
    """Per-step records of a 1000-step run (cached: several tests read one run)."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f, name=f"foot {f}") for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frame("end_effectors"), name="hand")
    center = conf.frame_pose(hand.frame).translation.copy()
    polygon = wbik.CoMPolygonTask(robot.frames["feet"], foot_size=FOOT_SIZE, margin=MARGIN)
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(robot.q_ref)
    level2 = [posture]
    if scenario == "push":  # a CoM target 30 cm to the left, slowly: the polygon must stop it
        com = wbik.CoMTask(cost=10.0, gain=0.02, mask=[True, True, False])
        com.set_target(conf.com + np.array([0.0, 0.30, 0.0]))
        level2.append(com)
    solver = wbik.Solver(wbik.Stack(hard=feet, levels=[[hand, polygon], level2]), qp=backend)

    data0, _ = _kinematics(robot, conf.q)
    feet0 = [pin.SE3(data0.oMf[robot.frame_id(f)]) for f in robot.frames["feet"]]
    A, b = support_halfplanes(robot, data0)
    rec = {"foot_dp": [], "foot_dr": [], "com_out": [], "hand_err": [], "status": [], "poly": []}
    for k in range(STEPS):
        target = _circle(center, (k + 1) * DT)
        hand.set_target(target)
        res = solver.step(conf, DT)
        assert np.isfinite(res.velocity).all()
        conf.integrate_inplace(res.velocity, DT)
        data, c = _kinematics(robot, conf.q)
        dp = dr = 0.0
        for foot, T0 in zip(robot.frames["feet"], feet0):
            T = data.oMf[robot.frame_id(foot)]
            dp = max(dp, float(np.linalg.norm(T.translation - T0.translation)))
            dr = max(dr, float(np.linalg.norm(pin.log3(T0.rotation.T @ T.rotation))))
        A, b = support_halfplanes(robot, data)
        rec["foot_dp"].append(dp)
        rec["foot_dr"].append(dr)
        rec["com_out"].append(float(np.max(A @ c[:2] + b)))  # > 0: outside the polygon
        hand_p = data.oMf[robot.frame_id(hand.frame)].translation
        rec["hand_err"].append(float(np.linalg.norm(hand_p - target)))
        rec["status"].append(res.status)
        rec["poly"].append(len(A))
    return {k: np.array(v) for k, v in rec.items()}


BACKENDS = ["proxqp", "qpsolvers:quadprog"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scenario", ["circle", "push"])
def test_feet_do_not_drift(scenario, backend):
    rec = run(scenario, backend)
    assert rec["foot_dp"].max() < 1e-6, f"foot drift {rec['foot_dp'].max():.3g} m"
    assert rec["foot_dr"].max() < 1e-6, f"foot rotation drift {rec['foot_dr'].max():.3g} rad"
    assert not np.any(rec["status"] == "infeasible")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scenario", ["circle", "push"])
def test_com_stays_in_support_polygon(scenario, backend):
    rec = run(scenario, backend)
    assert np.all(rec["poly"] >= 4)
    # inside the polygon shrunk by the task's margin, up to the linearisation error of a step
    assert rec["com_out"].max() <= -MARGIN + 1e-5, f"CoM {rec['com_out'].max() + MARGIN:.3g} m out"
    if scenario == "push":
        # pushed against the (shrunk) edge: the inequality is active, the CoM sits on it
        assert rec["com_out"][-100:].min() >= -MARGIN - 1e-4


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scenario", ["circle", "push"])
def test_hand_tracks_the_circle(scenario, backend):
    rec = run(scenario, backend)
    err = rec["hand_err"]
    # the target moves 1.6 mm per step; the step reaches it up to second-order terms, which
    # grow while the push moves the whole body (up to ~6 mm per step at first)
    assert np.median(err) < 2e-5, f"median hand error {np.median(err):.3g} m"
    assert err.max() < (2e-5 if scenario == "circle" else 5e-4), f"hand error {err.max():.3g} m"
    # no level failed on the way (a failed level drops the lower tasks for that step)
    statuses, counts = np.unique(rec["status"], return_counts=True)
    assert set(statuses) == {"ok"}, dict(zip(statuses.tolist(), counts.tolist()))
