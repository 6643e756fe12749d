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
