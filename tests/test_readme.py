"""The README's Python tour runs as written and does what it says."""

import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_humanoid_tour_reaches_target_and_keeps_feet():
    code = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)[0]
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    robot, configuration = scope["robot"], scope["configuration"]
    # Independent check through Pinocchio's forward kinematics at the final q.
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, configuration.q)
    hand = data.oMf[robot.model.getFrameId("gripper_left_joint")].translation
    np.testing.assert_allclose(hand, scope["hand"].target, atol=1e-6)
    data0 = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data0, robot.q_ref)
    for foot in robot.frames["feet"]:
        fid = robot.model.getFrameId(foot)
        assert np.linalg.norm(pin.log6(data0.oMf[fid].actInv(data.oMf[fid])).vector) < 1e-6
    assert scope["result"].status == "ok"
    assert robot.within_limits(configuration.q, tol=1e-9)


def test_readme_scenario_file_runs_to_its_criteria(tmp_path):
    """The scenario file shown in the README loads and meets its own success criteria, and the
    hand really follows the stated circle (checked through Pinocchio at the final q)."""
    import wbik

    text = re.findall(r"```toml\n(.*?)```", README.read_text(), re.S)[0]
    assert 'robot = "talos"' in text
    path = tmp_path / "readme_scenario.toml"
    path.write_text(text)
    scenario = wbik.load_stack(path)
    result = scenario.run(qp="proxqp")
    assert result.passed, result.summary()
    robot = scenario.robot
    q = result.q[-1]
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    hand = data.oMf[robot.model.getFrameId("gripper_left_joint")].translation
    np.testing.assert_allclose(hand, result.targets["hand"][-1], atol=1e-3)
    # the target did move on a 10 cm circle (not a fixed point)
    travel = np.linalg.norm(result.targets["hand"] - result.targets["hand"][0], axis=1)
    assert 0.15 < travel.max() <= 0.2 + 1e-9


def test_readme_collision_example_keeps_the_hand_above_the_shelf():
    """The README's collision example runs and does what its last comment says, checked with
    coal directly (not with wbik's own distance code)."""
    import coal

    code = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)[1]
    assert "CollisionAvoidanceTask" in code
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    robot, configuration = scope["robot"], scope["configuration"]
    assert scope["result"].status == "ok"
    # the target is below the shelf: the hand stopped above it, 20 cm short of its target
    target = scope["hand"].target
    tcp = configuration.frame_pose("panda_hand_tcp").translation
    assert target[2] < 0.29 < 0.31 < tcp[2]
    assert np.linalg.norm(tcp - target) > 0.15
    # independent clearance: every collision geometry of the arm against the box, through coal
    geom = robot.collision_model
    gdata = geom.createData()
    pin.updateGeometryPlacements(
        robot.model, robot.model.createData(), geom, gdata, configuration.q
    )
    box = coal.Box(0.4, 0.4, 0.02)
    tf_box = coal.Transform3s(np.eye(3), np.array([0.31, 0.0, 0.3]))
    worst = np.inf
    for k, obj in enumerate(geom.geometryObjects):
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        M = gdata.oMg[k]
        d = coal.distance(
            obj.geometry, coal.Transform3s(M.rotation, M.translation), box, tf_box, req, res
        )
        worst = min(worst, d)
    assert worst >= 0.02 - 1e-3, worst


def test_docs_trust_example_reports_the_measured_foot_error():
    """docs/trust.md's example runs as written, and its report's foot residual is the error
    Pinocchio measures at the returned step."""
    doc = Path(__file__).resolve().parents[1] / "docs" / "trust.md"
    code = re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)[0]
    scope: dict = {}
    exec(compile(code, "docs/trust.md", "exec"), scope)
    reported = scope["result"].tasks[scope["left"].name].residual
    assert abs(reported - scope["measured"]) < 1e-12
    assert scope["result"].status == "ok"


def test_docs_smoothing_example_damps_the_stretched_arm():
    """docs/smoothing.md's example runs as written: the UR5 stretched towards a target out of
    reach reports the smallest singular value of its tool-position Jacobian (SVD here), below
    the threshold, and the damping of rule 1 for it."""
    doc = Path(__file__).resolve().parents[1] / "docs" / "smoothing.md"
    code = re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)[0]
    scope: dict = {}
    exec(compile(code, "docs/smoothing.md", "exec"), scope)
    hand, configuration, level = scope["hand"], scope["configuration"], scope["level"]
    # the level's rows at the start of the last step are those of the configuration before it
    before = scope["wbik"].Configuration(
        configuration.robot, configuration.integrate(-scope["result"].velocity, 0.01)
    )
    J = hand.compute_error_and_jacobian(before)[1]
    sigma = np.linalg.svd(J, compute_uv=False).min()
    assert level.sigma_min == pytest.approx(sigma, rel=1e-6) and sigma < 0.05
    assert level.damping > 0.0


def test_docs_retargeting_example_runs_and_holds_its_guarantees(tmp_path, monkeypatch):
    """docs/retargeting.md's example runs as written on the shipped real excerpt: limits,
    ground and boxes, self-collision and foot holds all held, and every file written."""
    doc = Path(__file__).resolve().parents[1] / "docs" / "retargeting.md"
    code = re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)[0]
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "docs/retargeting.md", "exec"), scope)
    m = scope["metrics"]
    assert m.frames == 480 and m.penetration_frames == 0.0 and m.self_collision_frames == 0.0
    assert m.position_limit_violations == 0 and m.velocity_limit_violations == 0
    assert m.sliding_mean <= 0.002
    stem = scope["clip"].stem
    for suffix in (".npz", ".csv", "_metrics.json", "_metrics.txt", ".png", ".html"):
        assert (tmp_path / "retargeted" / f"{stem}{suffix}").is_file(), suffix
