"""A task class that declares ``toml_kind`` and ``toml_keys`` is usable from a scenario file
with no other change: the loader finds it in the registry, checks its keys and builds it."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.scenario import ScenarioError, load_stack
from wbik.tasks.base import task_kinds
from wbik.tasks.keys import COMMON_KEYS, Key


class FrameHeightTask(wbik.Task):
    """Keep ``frame`` at ``height`` (m) above the world's z = 0: e = z - height (1,)."""

    toml_kind = "test_frame_height"
    toml_keys = {
        **COMMON_KEYS,
        "frame": Key.frame(required=True),
        "height": Key.number(required=True, unit="m"),
    }
    dim = 1

    def __init__(self, frame: str, height: float, **kwargs):
        self.frame, self.height = frame, float(height)
        super().__init__(**kwargs)

    def bind(self, robot) -> None:
        super().bind(robot)
        self._fid = robot.frame_id(self.frame)

    def compute_error_and_jacobian(self, configuration):
        z = configuration.data.oMf[self._fid].translation[2]
        J = pin.getFrameJacobian(
            configuration.model, configuration.data, self._fid, pin.LOCAL_WORLD_ALIGNED
        )
        return np.array([z - self.height]), J[2:3].copy()


def _tool_height() -> float:
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot, robot.q_ref)
    return float(conf.frame_pose("tool0").translation[2])


def _scenario(height: float, extra: str = "") -> str:
    return f"""
robot = "ur5"
duration = 0.5
dt = 0.01
levels = [["lift"], ["posture"]]

[tasks.lift]
type = "test_frame_height"
frame = "tool0"
height = {height!r}
gain = 0.5
{extra}
[tasks.posture]
type = "posture"
cost = 0.01

[success]
final_error = {{ lift = 1e-6 }}
"""


def _load(tmp_path, text):
    path = tmp_path / "lift.toml"
    path.write_text(text)
    return load_stack(path)


def _error(tmp_path, text) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        _load(tmp_path, text)
    return info.value


def test_registered():
    assert task_kinds()["test_frame_height"] is FrameHeightTask
    assert task_kinds()["frame"] is wbik.FrameTask
    assert wbik.Task.toml_kind is None  # the base class names no kind


def test_new_kind_runs_from_a_file(tmp_path):
    goal = _tool_height() + 0.05
    sc = _load(tmp_path, _scenario(goal))
    task = sc.tasks["lift"]
    assert type(task) is FrameHeightTask and task.name == "lift"
    assert (task.frame, task.height, task.gain) == ("tool0", goal, 0.5)
    result = sc.run()
    assert result.passed, result.summary()
    assert result.errors["lift"][0] == pytest.approx(0.05)


def test_new_kind_errors_are_located(tmp_path):
    goal = _tool_height()
    err = _error(tmp_path, _scenario(goal, "heigth = 1.0\n"))
    assert err.key == "tasks.lift.heigth" and err.line == 12
    assert "unknown key 'heigth' in a 'test_frame_height' task" in str(err)
    assert "did you mean 'height'" in str(err)
    assert (
        "expected one of: type, cost, gain, mask, lower, upper, lm_damping, frame, height"
        in str(err)
    )
    err = _error(tmp_path, _scenario(goal).replace(f"height = {goal!r}\n", ""))
    assert err.key == "tasks.lift" and "missing key 'height' in tasks.lift" in str(err)
    err = _error(tmp_path, _scenario(goal).replace(f"height = {goal!r}", 'height = "up"'))
    assert err.key == "tasks.lift.height" and err.line == 10
    assert "expected a number (m), got string 'up'" in str(err)
    err = _error(tmp_path, _scenario(goal).replace('frame = "tool0"', 'frame = "tool"'))
    assert err.key == "tasks.lift.frame" and "unknown frame 'tool' on robot 'ur5'" in str(err)
    err = _error(tmp_path, _scenario(goal).replace('"test_frame_height"', '"test_frame_hieght"'))
    assert err.key == "tasks.lift.type" and "did you mean 'test_frame_height'" in str(err)


def test_a_kind_is_taken_once():
    with pytest.raises(TypeError, match="toml_kind 'frame' is already the kind of"):

        class Other(wbik.Task):
            toml_kind = "frame"

    assert task_kinds()["frame"] is wbik.FrameTask

    class Plain(wbik.FrameTask):  # a subclass without its own toml_kind is not registered
        pass

    assert Plain not in task_kinds().values()
