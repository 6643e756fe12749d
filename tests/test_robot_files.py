"""Your own robot everywhere: load_robot, scenario files and `wbik robots` take robot files
(URDF, MJCF, robot TOML), and the CLI's conventions (--version, --robots, run --quiet/--dt,
[solver] polish/fallback/jit)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik._resources import example_robot_data_dir, robots_dir, tasks_dir
from wbik.cli import build_parser, main

UR5_URDF = "ur_description/urdf/ur5_robot.urdf"
UR5_SRDF = "ur_description/srdf/ur5.srdf"


def _tool(model: pin.Model, q: np.ndarray, frame: str = "tool0") -> pin.SE3:
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)]


@pytest.fixture
def own_ur5(tmp_path) -> Path:
    """A robot TOML of one's own, beside its own copy of the URDF and SRDF."""
    erd = example_robot_data_dir()
    for rel in (UR5_URDF, UR5_SRDF):
        (tmp_path / Path(rel).name).write_bytes((erd / rel).read_bytes())
    text = (robots_dir() / "ur5.toml").read_text()
    text = text.replace(f'"{UR5_URDF}"', '"ur5_robot.urdf"').replace(f'"{UR5_SRDF}"', '"ur5.srdf"')
    text = text.replace('name = "ur5"', 'name = "my_ur5"')
    path = tmp_path / "my_ur5.toml"
    path.write_text(text)
    return path


def test_a_urdf_path_loads_the_urdf():
    path = example_robot_data_dir() / UR5_URDF
    robot = wbik.load_robot(str(path))
    reference = pin.buildModelFromUrdf(str(path))  # Pinocchio alone
    q = robot.random_configuration(np.random.default_rng(0))
    assert robot.base == "fixed" and robot.nq == reference.nq == 6
    assert _tool(robot.model, q).isApprox(_tool(reference, q), 1e-12)
    assert wbik.load_robot(path) is robot  # a Path too, loaded once


def test_a_robot_toml_of_ones_own_equals_the_registry_entry(own_ur5):
    mine, registry = wbik.load_robot(own_ur5), wbik.load_robot("ur5")
    assert mine.name == "my_ur5" and mine.frames == registry.frames
    np.testing.assert_array_equal(mine.q_ref, registry.q_ref)
    np.testing.assert_array_equal(mine.lower, registry.lower)
    np.testing.assert_array_equal(mine.upper, registry.upper)
    q = registry.random_configuration(np.random.default_rng(1))
    assert _tool(mine.model, q).isApprox(_tool(registry.model, q), 1e-12)
    back = pickle.loads(pickle.dumps(mine))  # travels as its file
    assert back is mine


def test_a_scenario_may_name_a_robot_file(own_ur5, capsys):
    text = (tasks_dir() / "ur5_reach.toml").read_text()
    assert 'robot = "ur5"' in text
    mine = own_ur5.parent / "mine.toml"
    mine.write_text(text.replace('robot = "ur5"', 'robot = "my_ur5.toml"'))
    shipped = wbik.load_stack("ur5_reach").run(steps=20)
    own = wbik.load_stack(mine).run(steps=20)
    np.testing.assert_array_equal(own.q, shipped.q)
    bad = own_ur5.parent / "bad.toml"
    bad.write_text(text.replace('robot = "ur5"', 'robot = "nowhere/robot.urdf"'))
    with pytest.raises(wbik.ScenarioError, match=r"bad\.toml, line \d+: robot: no such robot file"):
        wbik.load_stack(bad)
    assert main(["robots", str(own_ur5)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("my_ur5:") and "tool0" in out


def test_bad_robot_inputs_name_what_is_wrong(tmp_path):
    with pytest.raises(wbik.InvalidInputError, match="no such robot file"):
        wbik.load_robot(tmp_path / "missing.urdf")
    broken = tmp_path / "broken.toml"
    broken.write_text('name = "x"\nfamily = "arm"\nbase = "fixed"\nurdf = "none.urdf"\n')
    with pytest.raises(wbik.InvalidInputError, match=r"broken\.toml: urdf: no such file"):
        wbik.load_robot(broken)
    with pytest.raises(
        wbik.InvalidInputError, match=r"wbik\.Configuration\(wbik\.Robot\(model\)\)"
    ):
        wbik.Configuration(wbik.load_robot("ur5").model)


def test_cli_conventions(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"wbik {wbik.__version__}"
    for robots in (["ur5", "panda"], ["ur5,panda"]):  # the README's style, and commas
        assert main(["bench", "reach", "--robots", *robots, "--targets", "3"]) == 0
        out = capsys.readouterr().out
        assert "ur5" in out and "panda" in out
    assert main(["run", "ur5_reach", "--quiet", "--dt", "0.02", "--duration", "0.2"]) in (0, 1)
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("ur5_reach (proxqp): ")
    text = (tasks_dir() / "ur5_reach.toml").read_text()
    scenario = tmp_path / "s.toml"
    scenario.write_text(text + '\n[solver]\npolish = false\nfallback = "none"\njit = false\n')
    solver = wbik.load_stack(scenario).make_solver()
    assert (solver.polish, solver.fallback, solver.jit) == (False, None, False)
    scenario.write_text(text + '\n[solver]\nfallback = "quadprog"\n')
    with pytest.raises(wbik.ScenarioError, match=r"solver\.fallback.*qpsolvers:quadprog"):
        wbik.load_stack(scenario)
