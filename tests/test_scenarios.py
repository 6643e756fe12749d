"""Scenarios (tasks/*.toml): their success criteria with proxqp and osqp, TOML against Python,
file errors, target motions, and the examples.

Each shipped scenario is run for its full duration with both default backends and must meet
the criteria its file states. The main claims are then re-checked here independently of the
runner's own bookkeeping (feet positions, CoM height, base travel, relative hand pose are
recomputed from the recorded configurations with plain Pinocchio).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.scenario import (
    Circle,
    Fixed,
    Line,
    ScenarioError,
    Waypoints,
    load_stack,
    resolve_scenario,
)

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = wbik.scenario_names()
BACKENDS = ("proxqp", "osqp", "daqp")


# ---------------------------------------------------------------------- independent checks
def _frame_positions(robot, qs, frame):
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    out = []
    for q in qs:
        pin.framesForwardKinematics(robot.model, data, q)
        out.append(data.oMf[fid].translation.copy())
    return np.array(out)


def _com(robot, q):
    return pin.centerOfMass(robot.model, robot.model.createData(), q).copy()


def _within_limits(robot, qs, tol=1e-9):
    model = robot.model
    for jid in range(1 if robot.base == "fixed" else 2, model.njoints):
        j = model.joints[jid]
        if j.nq == 1 and j.nv == 1:
            lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
            if abs(lo) < 1e10 and abs(hi) < 1e10:
                x = qs[:, j.idx_q]
                assert x.min() >= lo - tol and x.max() <= hi + tol, model.names[jid]


def _independent_checks(name, sc, result):
    robot, qs = sc.robot, result.q
    _within_limits(robot, qs)
    if name in ("talos_reach", "g1_reach", "talos_squat"):
        for foot in robot.frames["feet"]:
            p = _frame_positions(robot, qs, foot)
            assert np.abs(p - p[0]).max() < 1e-6, foot
    if name == "talos_squat":
        dz = _com(robot, qs[-1])[2] - _com(robot, qs[0])[2]
        assert dz == pytest.approx(-0.15, abs=1e-4)
    if name in ("tiago_reach_far", "pr2_reach_far"):
        base = _frame_positions(robot, qs, "base_link")
        assert np.linalg.norm(base[-1, :2] - base[0, :2]) > 1.0  # the base drove
        task = next(iter(sc.criteria.final_error))
        frame = sc.tasks[task].frame
        hand = _frame_positions(robot, qs, frame)
        assert np.linalg.norm(hand[-1] - hand[0]) > 1.5  # beyond the arm's reach
    if name == "b1_z1_reach":
        for foot in robot.frames["feet"]:
            p = _frame_positions(robot, qs, foot)
            assert np.abs(p - p[0]).max() < 1e-6, foot
    if name == "tiago_dual_bimanual":
        data = robot.model.createData()
        left, right = (robot.frame_id(f) for f in robot.frames["end_effectors"])
        rel = []
        for q in qs:
            pin.framesForwardKinematics(robot.model, data, q)
            rel.append(data.oMf[left].actInv(data.oMf[right]))
        for T in rel:
            assert np.linalg.norm(pin.log6(rel[0].actInv(T)).vector) < 1e-6
        carry = _frame_positions(robot, qs, robot.frames["end_effectors"][0])
        assert np.linalg.norm(carry[-1] - carry[0]) > 0.2  # the pair did move
    if name == "panda_obstacle":
        from wbik.scenario import clearance

        assert clearance(result).min() >= 0.019
        # Without the avoidance level the same targets drive the hand into the box.
        blind = wbik.Stack(levels=[[sc.tasks["hand"]], [sc.tasks["posture"]]])
        solver, conf = wbik.Solver(blind, "proxqp"), sc.configuration()
        avoid, depth = sc.tasks["avoid"], np.inf
        for k in range(sc.steps):
            sc.set_targets((k + 1) * sc.dt)
            conf.integrate_inplace(solver.step(conf, sc.dt).velocity, sc.dt)
            depth = min(depth, avoid.distances(conf).min())
        assert depth < 0.0, depth


# ---------------------------------------------------------------------- the shipped set
def test_shipped_scenarios_cover_the_issue():
    assert len(SCENARIOS) >= 10, SCENARIOS
    robots = {load_stack(n).robot.name for n in SCENARIOS}
    assert {"ur5", "panda", "xarm7", "talos", "g1", "tiago", "pr2", "b1_z1"} <= robots
    assert any(load_stack(n).obstacles for n in SCENARIOS)  # the arm avoiding a box
    assert robots & {"tiago_dual", "pr2"}
    for name in SCENARIOS:
        sc = load_stack(name)
        crit = sc.criteria
        assert crit.final_error or crit.max_error, f"{name} states no error criterion"
        assert crit.within_limits, name
        assert sc.description, name
    # The humanoid standing scenarios: feet and balance in level 0, posture last.
    for name in ("talos_reach", "g1_reach"):
        sc = load_stack(name)
        hard = sc.stack.hard
        assert sum(isinstance(t, wbik.FrameTask) for t in hard) == 2
        assert any(isinstance(t, wbik.CoMPolygonTask) for t in hard)
        assert all(isinstance(t, wbik.PostureTask) for t in sc.stack.levels[-1])
        assert any(tg.moving for tg in sc.targets)
    bimanual = load_stack("tiago_dual_bimanual")
    assert any(isinstance(t, wbik.RelativeFrameTask) for t in bimanual.stack.tasks)


@pytest.mark.parametrize("qp", BACKENDS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_meets_its_criteria(name, qp):
    sc = load_stack(name)
    result = sc.run(qp)
    assert result.steps == sc.steps
    assert result.passed, f"{name} with {qp}: {result.failure_reason()}\n{result.summary()}"
    assert np.isfinite(result.q).all()
    _independent_checks(name, sc, result)


def test_run_is_repeatable_and_to_dict():
    sc = load_stack("ur5_reach")
    a, b = sc.run(), sc.run()
    np.testing.assert_array_equal(a.q, b.q)
    d = a.to_dict()
    assert d["passed"] and d["tasks"]["tool"]["level"] == 1
    assert len(d["series"]["time"]) == sc.steps + 1


# ---------------------------------------------------------------------- TOML == Python
def test_toml_and_python_talos_stacks_step_identically():
    """talos_reach.toml against the same stack written by hand: bit-identical velocities."""
    sc = load_stack("talos_reach")
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)

    left = wbik.FrameTask("left_sole_link", name="left_foot")
    right = wbik.FrameTask("right_sole_link", name="right_foot")
    for foot in (left, right):
        foot.set_target_from_configuration(conf)
    balance = wbik.CoMPolygonTask(
        ["left_sole_link", "right_sole_link"], foot_size=(0.20, 0.10), margin=0.02, name="balance"
    )
    hand = wbik.PositionTask("gripper_left_joint", name="hand")
    p0 = conf.frame_pose("gripper_left_joint").translation
    offsets = [[0.25, -0.05, 0.25], [0.20, -0.10, 0.05], [0.15, 0.05, 0.40]]
    path = Waypoints([0.0, 1.5, 3.0, 4.5], [p0, *(p0 + np.array(offsets))], "smooth")
    torso = wbik.OrientationTask("torso_2_link", cost=0.5, name="torso")
    torso.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1, name="posture")
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(
        hard=[left, right, balance], levels=[[hand], [torso], [posture]]
    )  # joint position and velocity limits by default
    solver = wbik.Solver(stack, qp="proxqp")

    toml_solver = sc.make_solver()
    toml_conf = sc.configuration()
    np.testing.assert_array_equal(toml_conf.q, conf.q)
    dt = 0.01
    assert sc.dt == dt and sc.steps == 500
    for k in range(120):
        t = (k + 1) * dt
        hand.set_target(path(t))
        sc.set_targets(t)
        mine = solver.step(conf, dt)
        theirs = toml_solver.step(toml_conf, dt)
        np.testing.assert_array_equal(mine.velocity, theirs.velocity, err_msg=f"step {k}")
        assert mine.status == theirs.status
        conf.integrate_inplace(mine.velocity, dt)
        toml_conf.integrate_inplace(theirs.velocity, dt)
    # and the runner itself steps the same way
    run = sc.run(steps=120)
    np.testing.assert_array_equal(run.q[-1], conf.q)


def test_toml_and_python_arm_stacks_step_identically():
    sc = load_stack("panda_circle")
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    hand = wbik.FrameTask("panda_hand_tcp", name="hand")
    hand.set_target_from_configuration(conf)
    start = hand.target.copy()
    posture = wbik.PostureTask(cost=0.1, name="posture")
    posture.set_target(robot.q_ref)
    solver = wbik.Solver(wbik.Stack(levels=[[hand], [posture]]), qp="osqp")
    toml_solver, toml_conf = sc.make_solver("osqp"), sc.configuration()
    dt = 0.01
    for k in range(100):
        t = (k + 1) * dt
        phi = 2 * np.pi * t / 2.0  # the circle, written out
        p = start.translation + 0.10 * np.array([0.0, (np.cos(phi) - 1.0), np.sin(phi)])
        hand.set_target(pin.SE3(start.rotation, p))
        sc.set_targets(t)
        np.testing.assert_allclose(sc.tasks["hand"].target.translation, p, atol=1e-15)
        a, b = solver.step(conf, dt), toml_solver.step(toml_conf, dt)
        np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-12, err_msg=f"step {k}")
        conf.integrate_inplace(a.velocity, dt)
        toml_conf.integrate_inplace(b.velocity, dt)


# ---------------------------------------------------------------------- motions
def test_motions():
    p0 = np.array([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(Fixed(p0)(5.0), p0)
    line = Line(p0, p0 + [1, 0, 0], 1.0, 3.0, "smooth")
    np.testing.assert_array_equal(line(0.5), p0)
    np.testing.assert_allclose(line(2.0), p0 + [0.5, 0, 0])
    np.testing.assert_allclose(line(4.0), p0 + [1, 0, 0])
    h = 1e-6  # smooth: zero speed at both ends
    assert np.linalg.norm(line(1.0 + h) - line(1.0)) < 1e-9
    assert np.linalg.norm(line(3.0) - line(3.0 - h)) < 1e-9
    lin = Line(p0, p0 + [0, 2, 0], 0.0, 2.0, "linear")
    np.testing.assert_allclose(lin(0.5), p0 + [0, 0.5, 0])
    circle = Circle(p0, 0.1, 2.0, "yz")
    np.testing.assert_allclose(circle(0.0), p0, atol=1e-15)
    np.testing.assert_allclose(circle(2.0), p0, atol=1e-12)
    np.testing.assert_allclose(circle(1.0), p0 + [0, -0.2, 0], atol=1e-12)  # opposite point
    centre = p0 - [0, 0.1, 0]
    for t in np.linspace(0, 2, 7):
        assert np.linalg.norm(circle(t) - centre) == pytest.approx(0.1)
        assert circle(t)[0] == pytest.approx(p0[0])
    pts = np.array([p0, p0 + [0.1, 0, 0], p0 + [0.1, 0.1, 0]])
    for interp in ("linear", "smooth", "cubic"):
        wp = Waypoints([0.0, 1.0, 2.0], pts, interp)
        for t, p in zip([0.0, 1.0, 2.0], pts):
            np.testing.assert_allclose(wp(t), p, atol=1e-12)
        np.testing.assert_allclose(wp(5.0), pts[-1])
    with pytest.raises(wbik.InvalidInputError):
        Waypoints([0.0, 0.0], pts[:2])


# ---------------------------------------------------------------------- file errors
GOOD = """\
robot = "ur5"
duration = 0.5
dt = 0.01
levels = [["tool"], ["posture"]]

[tasks.tool]
type = "frame"
frame = "tool0"
target = { motion = "line", offset = [0.05, 0.0, 0.0] }

[tasks.posture]
type = "posture"
cost = 0.01
"""


def _write(tmp_path, text, name="case.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _error(tmp_path, text) -> ScenarioError:
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_stack(path)
    message = str(info.value)
    assert message.startswith(str(path)), message  # names the file
    assert isinstance(info.value, wbik.InvalidInputError)
    return info.value


def test_good_file_loads(tmp_path):
    sc = load_stack(_write(tmp_path, GOOD))
    assert sc.run().passed


def test_unknown_robot(tmp_path):
    err = _error(tmp_path, GOOD.replace('robot = "ur5"', 'robot = "ur55"'))
    assert err.line == 1 and err.key == "robot"
    assert "unknown robot 'ur55'" in str(err) and "did you mean 'ur5'" in str(err)
    assert "expected one of" in str(err)


def test_unknown_frame(tmp_path):
    err = _error(tmp_path, GOOD.replace('frame = "tool0"', 'frame = "tool1"'))
    assert err.key == "tasks.tool.frame" and err.line == 8
    assert "unknown frame 'tool1' on robot 'ur5'" in str(err) and "tool0" in str(err)
    assert ", line 8: tasks.tool.frame:" in str(err)


def test_missing_key(tmp_path):
    err = _error(tmp_path, GOOD.replace("duration = 0.5\n", ""))
    assert "missing key 'duration'" in str(err)
    err = _error(tmp_path, GOOD.replace('type = "posture"\n', ""))
    assert err.key == "tasks.posture" and err.line == 11
    assert "missing key 'type'" in str(err)
    with_arm = GOOD.replace('["posture"]]', '["posture", "arm"]]')
    err = _error(tmp_path, with_arm + '\n[tasks.arm]\ntype = "relative_frame"\nframe = "tool0"\n')
    assert "missing key 'root'" in str(err) and err.key == "tasks.arm"


def test_wrong_type(tmp_path):
    err = _error(tmp_path, GOOD.replace("dt = 0.01", 'dt = "fast"'))
    assert err.key == "dt" and err.line == 3
    assert "expected a number > 0 (s), got string 'fast'" in str(err)
    err = _error(tmp_path, GOOD.replace("cost = 0.01", "cost = true"))
    assert err.key == "tasks.posture.cost" and err.line == 13
    assert "expected a number or an array of numbers, got boolean true" in str(err)
    err = _error(tmp_path, GOOD.replace("[0.05, 0.0, 0.0]", "[0.05, 0.0]"))
    assert err.key == "tasks.tool.target.offset" and err.line == 9
    assert "expected an array of 3 numbers (m)" in str(err)
    err = _error(tmp_path, GOOD.replace('levels = [["tool"], ["posture"]]', 'levels = "tool"'))
    assert err.key == "levels" and "expected an array of levels" in str(err)


def test_other_errors(tmp_path):
    err = _error(tmp_path, GOOD.replace('type = "frame"', 'type = "frame"\nfram = "x"'))
    assert "unknown key 'fram'" in str(err) and "did you mean 'frame'" in str(err)
    assert err.line == 8
    err = _error(tmp_path, GOOD.replace('[["tool"], ["posture"]]', '[["tol"], ["posture"]]'))
    assert err.key == "levels[0][0]" and "no task named 'tol'" in str(err)
    err = _error(tmp_path, GOOD.replace('[["tool"], ["posture"]]', '[["tool"]]'))
    assert "task 'posture' is in no level" in str(err) and err.line == 11
    err = _error(tmp_path, GOOD.replace('type = "frame"', 'type = "frame_task"'))
    assert "expected one of 'frame'," in str(err) and err.key == "tasks.tool.type"
    err = _error(tmp_path, GOOD.replace('motion = "line"', 'motion = "spiral"'))
    assert err.key == "tasks.tool.target.motion"
    err = _error(tmp_path, GOOD + "\n[success]\nfinal_error = { tol = 1e-3 }\n")
    assert err.key == "success.final_error.tol" and "no task named 'tol'" in str(err)
    err = _error(tmp_path, GOOD + "\n[initial]\njoints = { elbow_joint = 9.0 }\n")
    assert "expected a value inside the joint limits" in str(err)
    assert err.key == "initial.joints.elbow_joint"
    err = _error(tmp_path, GOOD + "\n[initial]\njoints = { elbow = 1.0 }\n")
    assert "unknown joint 'elbow'" in str(err) and "elbow_joint" in str(err)
    err = _error(tmp_path, GOOD.replace("dt = 0.01", "dt = 0.01\nqp = 'nosuchqp'"))
    assert err.key == "qp" and "nosuchqp" in str(err)
    err = _error(tmp_path, GOOD.replace("levels = [", "levels = [[")[:-1])
    assert "invalid TOML" in str(err) and err.line is not None


def test_unknown_scenario_name():
    with pytest.raises(wbik.InvalidInputError, match="shipped scenarios: .*talos_reach"):
        load_stack("talos_rech")


# ---------------------------------------------------------------------- examples
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def test_examples_present():
    names = {p.stem for p in EXAMPLES}
    assert {"arm_circle", "humanoid_reach", "mobile_manipulator", "compare_solvers"} <= names


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_example_runs_headless(example, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    proc = subprocess.run(
        [sys.executable, str(example)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip()


def test_collision_row_caps_from_toml(tmp_path):
    """``max_rows``/``max_tilt`` reach the task: its rows number max_rows + 3 max_tilt."""
    text = resolve_scenario("panda_obstacle").read_text()
    capped = text.replace("xi = 0.5 ", "max_rows = 3\nmax_tilt = 1\nxi = 0.5 ")
    sc = load_stack(_write(tmp_path, capped))
    avoid = sc.stack["avoid"]
    avoid.bind(wbik.load_robot("panda"))
    assert (avoid.max_rows, avoid.max_tilt, avoid.dim) == (3, 1, 3 + 3 * 1)
    err = _error(tmp_path, text.replace("xi = 0.5 ", "max_rows = -1\nxi = 0.5 "))
    assert err.key == "tasks.avoid.max_rows" and "expected an integer >= 0" in str(err)


MANIPULABILITY = """
name = "panda_dexterity"
robot = "panda"
duration = 0.2
dt = 0.01
hard = ["floor_w"]
levels = [["hand"], ["dexterity"], ["posture"]]

[tasks.hand]
type = "position"
frame = "panda_hand_tcp"

[tasks.floor_w]
type = "manipulability_constraint"
frame = "panda_hand_tcp"
w_min = 0.01
rows = "translation"

[tasks.dexterity]
type = "manipulability"
frame = "panda_hand_tcp"
rows = "all"
alpha = 0.02
max_step = 0.03
joints = ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4"]

[tasks.posture]
type = "posture"
cost = 0.01
"""


def test_manipulability_tasks_from_toml(tmp_path):
    """The two manipulability types build the tasks the Python API builds: same rows at the
    same configuration; bad values are named by their key."""
    sc = load_stack(_write(tmp_path, MANIPULABILITY))
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot, robot.q_ref)
    joints = ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4"]
    refs = {
        "dexterity": wbik.ManipulabilityTask(
            "panda_hand_tcp", "all", alpha=0.02, max_step=0.03, joints=joints
        ),
        "floor_w": wbik.ManipulabilityConstraint("panda_hand_tcp", 0.01, "translation"),
    }
    for name, ref in refs.items():
        task = sc.stack[name]
        assert type(task) is type(ref)
        ref.bind(robot)
        task.bind(robot)
        for got, want in zip(task.compute_rows(conf, 0.01), ref.compute_rows(conf, 0.01)):
            assert np.array_equal(np.asarray(got), np.asarray(want))
    res = sc.run()
    first, last = (wbik.Configuration(robot, res.q[i]) for i in (0, -1))
    w = refs["dexterity"]._kernel.value
    assert w(last.data) > 1.01 * w(first.data)  # the dexterity level raised the index
    assert (
        np.abs(res.errors["hand"]).max() < 1e-5
    )  # under the hand: it holds its point (to 2nd order)
    err = _error(tmp_path, MANIPULABILITY.replace('rows = "all"', 'rows = "full"'))
    assert err.key == "tasks.dexterity.rows" and "translation" in str(err)
    err = _error(tmp_path, MANIPULABILITY.replace("w_min = 0.01\n", ""))
    assert err.key == "tasks.floor_w" and "w_min" in str(err)
    err = _error(tmp_path, MANIPULABILITY.replace("max_step = 0.03", "max_step = 0"))
    assert err.key == "tasks.dexterity.max_step"
    err = _error(tmp_path, MANIPULABILITY.replace('"panda_joint4"]', '"panda_joint9"]'))
    assert err.key == "tasks.dexterity.joints[3]" and "unknown joint" in str(err)
