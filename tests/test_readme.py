"""The README's Python tour runs as written and does what it says."""

import re
from pathlib import Path

import numpy as np
import pinocchio as pin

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
