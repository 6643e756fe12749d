"""wbik.save_stack writes a stack back to a scenario file that wbik.load_stack reads into the
same stack: the steps of the loaded stack equal the original's to the last bit."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import wbik
from wbik.scenario import ScenarioError, scenario_names
from wbik.tasks.base import task_kinds


def _steps(solver: wbik.Solver, conf: wbik.Configuration, dt: float, n: int, scenario=None):
    """n steps of ``solver`` from ``conf`` (moving the scenario's targets): (n, nv)."""
    out = []
    for k in range(n):
        if scenario is not None:
            scenario.set_targets(k * dt)
        result = solver.step(conf, dt)
        out.append(result.velocity.copy())
        conf.integrate_inplace(result.velocity, dt)
    return np.array(out)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_round_trips_to_the_same_steps(name, tmp_path):
    original = wbik.load_stack(name)
    path = wbik.save_stack(original, tmp_path / f"{name}.toml")
    loaded = wbik.load_stack(path)
    # Written again, the file is the same text: nothing drifts from one save to the next.
    again = wbik.save_stack(loaded, tmp_path / "again.toml")
    assert again.read_text() == path.read_text()
    for qp in dict.fromkeys([original.qp, "daqp"]):
        a = _steps(original.make_solver(qp), original.configuration(), original.dt, 25, original)
        b = _steps(loaded.make_solver(qp), loaded.configuration(), loaded.dt, 25, loaded)
        assert _bits(a) == _bits(b), f"{name} ({qp}): max difference {np.abs(a - b).max():.3g}"
    assert loaded.criteria == original.criteria
    assert (loaded.duration, loaded.dt, loaded.qp) == (original.duration, original.dt, original.qp)


def _talos_everything():
    """A TALOS solver whose stack has one task of every built-in kind, with settings off
    their defaults (per-axis costs, masks, bands, gains), and non-default limits and solver."""
    robot = wbik.load_robot("talos")
    q0 = robot.q_ref.copy()
    q0[robot.model.joints[robot.joint_id("arm_left_4_joint")].idx_q] = -0.9
    conf = wbik.Configuration(robot, q0)
    box = wbik.Obstacle.box(
        [0.2, 0.3, 0.4],
        pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0.6, 0.4, 1.0])),
        name="crate",
    )
    feet = ["left_sole_link", "right_sole_link"]
    tasks = {
        "left_foot": wbik.FrameTask(feet[0], name="left_foot"),
        "right_foot": wbik.FrameTask(feet[1], name="right_foot", position_cost=[1.0, 2.0, 3.0]),
        "balance": wbik.CoMPolygonTask(
            feet, foot_size=(0.21, 0.11), margin=0.03, recompute_tolerance=1e-3, name="balance"
        ),
        "box": wbik.PositionTask.inside_box(
            "gripper_right_joint", None, [1.5, 1.5, 2.0], name="box"
        ),
        "avoid": wbik.CollisionAvoidanceTask(
            self_collision=False,
            obstacles=[box],
            links=["arm_left_*"],
            security_distance=0.03,
            xi=0.4,
            max_rows=6,
            name="avoid",
        ),
        "hand": wbik.FrameTask(
            "gripper_left_joint",
            orientation_cost=0.3,
            mask=[True, True, True, False, True, True],
            lm_damping=0.5,
            name="hand",
        ),
        "reach": wbik.PositionTask(
            "gripper_right_joint", cost=[0.5, 1.0, 2.0], gain=0.7, name="reach"
        ),
        "height": wbik.CoMTask(mask=[False, False, True], lower=0.7, upper=np.inf, name="height"),
        "torso": wbik.OrientationTask("torso_2_link", cost=0.5, name="torso"),
        "head": wbik.RelativeFrameTask(
            "rgbd_link", "torso_2_link", orientation_cost=0.2, name="head"
        ),
        "elbow": wbik.JointTask({"arm_right_4_joint": -0.7}, gain=0.5, name="elbow"),
        "wrist": wbik.LinearTask(
            np.eye(robot.nv)[[20, 21]], lower=[-0.1, -np.inf], upper=[0.2, 0.3], name="wrist"
        ),
        "dexterity": wbik.ManipulabilityTask(
            "gripper_left_joint",
            rows="translation",
            alpha=0.02,
            joints=[f"arm_left_{i}_joint" for i in range(1, 8)],
            name="dexterity",
        ),
        "no_singular": wbik.ManipulabilityConstraint(
            "gripper_right_joint", 1e-4, rows="translation", name="no_singular"
        ),
        "posture": wbik.PostureTask(
            cost=0.05,
            joints=[f"leg_left_{i}_joint" for i in range(1, 7)] + ["torso_1_joint"],
            name="posture",
        ),
        "damping": wbik.DampingTask(cost=1e-3, name="damping"),
    }
    for t in tasks.values():
        t.bind(robot)
    for name in ("left_foot", "right_foot", "head", "torso"):
        tasks[name].set_target_from_configuration(conf)
    hand = conf.frame_pose("gripper_left_joint")
    tasks["hand"].set_target(
        pin.SE3(
            pin.rpy.rpyToMatrix(0.3, -0.2, 0.1) @ hand.rotation, hand.translation + [0.1, 0.05, 0.1]
        )
    )
    tasks["reach"].set_target(
        conf.frame_pose("gripper_right_joint").translation + [0.05, -0.05, 0.2]
    )
    tasks["height"].set_target(np.zeros(3))
    posture = robot.q_ref.copy()
    posture[robot.model.joints[robot.joint_id("torso_1_joint")].idx_q] = 0.1
    tasks["posture"].set_target(posture)
    tasks["wrist"].set_target([0.05, 0.0])
    stack = wbik.Stack(
        hard=[tasks[n] for n in ("left_foot", "right_foot", "balance", "avoid")],
        levels=[
            [tasks["hand"], tasks["reach"], tasks["height"], tasks["box"]],
            [tasks["torso"], tasks["head"], tasks["elbow"], tasks["wrist"], tasks["no_singular"]],
            [tasks["dexterity"], tasks["posture"], tasks["damping"]],
        ],
        limits=[wbik.JointLimits(0.01), wbik.VelocityLimits(0.8), wbik.AccelerationLimits(50.0)],
    )
    solver = wbik.Solver(
        stack, "daqp", damping=1e-10, tolerance=1e-7, fallback="osqp",
        smoothing=wbik.Smoothing(threshold=0.04, release=10),
    )  # fmt: skip
    return solver, conf, tasks


def test_a_python_stack_of_every_task_kind_round_trips_to_the_same_steps(tmp_path):
    solver, conf, tasks = _talos_everything()
    builtin = {k for k, cls in task_kinds().items() if cls.__module__.startswith("wbik.")}
    assert {t.toml_kind for t in tasks.values()} == builtin, "a task kind is not round-tripped"
    path = wbik.save_stack(solver, tmp_path / "talos.toml", q0=conf, duration=0.3)
    loaded = wbik.load_stack(path)
    assert loaded.qp == "daqp"
    assert loaded.solver_options["smoothing"] == wbik.Smoothing(threshold=0.04, release=10)
    ours = _steps(solver, conf.copy(), 0.01, 20)
    theirs = _steps(loaded.make_solver(), loaded.configuration(), 0.01, 20, loaded)
    assert _bits(ours) == _bits(theirs), np.abs(ours - theirs).max()
    # The round trip is a fixed point.
    text = path.read_text()
    assert (
        wbik.save_stack(loaded, tmp_path / "again.toml").read_text().split("\n", 3)[3:]
        == text.split("\n", 3)[3:]
    )


_costs = st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_subnormal=True)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    position_cost=st.one_of(_costs, st.lists(_costs, min_size=3, max_size=3)),
    orientation_cost=st.one_of(_costs, st.lists(_costs, min_size=3, max_size=3)),
    gain=st.floats(min_value=0.0, max_value=1.0),
    mask=st.lists(st.booleans(), min_size=6, max_size=6).filter(any),
    lower=st.one_of(st.none(), st.floats(min_value=-10, max_value=0, allow_nan=False)),
    width=st.floats(min_value=0.0, max_value=10.0, allow_nan=False),
    upper_open=st.booleans(),
)
def test_any_task_settings_read_back_to_the_bit(
    tmp_path, position_cost, orientation_cost, gain, mask, lower, width, upper_open
):
    upper = None if lower is None else (np.inf if upper_open else lower + width)
    task = wbik.FrameTask(
        "tool0", position_cost=position_cost, orientation_cost=orientation_cost, gain=gain,
        mask=mask, lower=lower, upper=upper, name="tool",
    )  # fmt: skip
    robot = wbik.load_robot("ur5")
    task.bind(robot)
    task.set_target(pin.SE3(pin.rpy.rpyToMatrix(0.4, -1.1, 2.0), np.array([0.3, -0.2, 0.5])))
    path = wbik.save_stack(wbik.Stack([[task]]), tmp_path / "one.toml")
    back = wbik.load_stack(path).tasks["tool"]
    for attr in ("cost", "mask", "gain", "lower", "upper"):
        a, b = getattr(task, attr), getattr(back, attr)
        assert (a is None) == (b is None), attr
        if a is not None:
            assert _bits(np.asarray(a, dtype=float)) == _bits(np.asarray(b, dtype=float)), attr
    assert _bits(back.target.homogeneous) == _bits(task.target.homogeneous)


def test_what_a_file_cannot_say_is_refused_before_writing(tmp_path):
    robot = wbik.load_robot("ur5")
    out = tmp_path / "x.toml"
    sphere = wbik.CollisionAvoidanceTask(
        self_collision=False, obstacles=[wbik.Obstacle.sphere(0.1, (0.4, 0.0, 0.3), name="ball")]
    )
    with pytest.raises(wbik.InvalidInputError, match="obstacle 'ball' of task .* is a Sphere"):
        wbik.save_stack(wbik.Stack([[sphere]]), out, robot=robot)

    class Lifted(wbik.PositionTask):
        pass

    with pytest.raises(
        wbik.InvalidInputError, match="task 'lift' is a .*Lifted, which has no scenario-file type"
    ):
        wbik.save_stack(wbik.Stack([[Lifted("tool0", name="lift")]]), out, robot=robot)
    bare = wbik.Robot(robot.model.copy(), name="bare")
    with pytest.raises(
        wbik.InvalidInputError, match="robot 'bare' was not loaded by wbik.load_robot"
    ):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]]), out, robot=bare)

    class Mine:
        def apply(self, configuration, dt, lb, ub, v_prev, report):
            pass

    with pytest.raises(wbik.InvalidInputError, match=r"limits\[0\] is a Mine"):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]], limits=[Mine()]), out, robot=robot)
    with pytest.raises(wbik.InvalidInputError, match="pass robot="):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]]), out)
    grouped = wbik.CollisionAvoidanceTask(self_collision=False)
    grouped.add_self_collision(["wrist_*"], ["base_link*"], security_distance=0.05)
    with pytest.raises(wbik.InvalidInputError, match="a scenario file cannot say"):
        wbik.save_stack(wbik.Stack([[grouped]]), out, robot=robot)
    talos = wbik.load_robot("talos")
    feet = ["left_sole_link", "right_sole_link"]
    masked = wbik.CoMPolygonTask(feet, mask=[True] * 7 + [False], name="poly")
    with pytest.raises(wbik.InvalidInputError, match="cannot say its mask"):
        wbik.save_stack(wbik.Stack([[masked]]), out, robot=talos)
    with pytest.raises(wbik.InvalidInputError, match="q0: "):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]]), out, robot=robot, q0=np.full(6, np.nan))
    outside = robot.q_ref.copy()
    outside[1] = robot.model.upperPositionLimit[1] + 0.5
    with pytest.raises(wbik.InvalidInputError, match="outside its limits"):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]]), out, robot=robot, q0=outside)
    with pytest.raises(wbik.InvalidInputError, match="dt"):
        wbik.save_stack(wbik.Stack([[wbik.PostureTask()]]), out, robot=robot, dt=0.0)
    bound = wbik.PostureTask()
    bound.bind(talos)
    with pytest.raises(wbik.InvalidInputError, match="is bound to robot 'talos'"):
        wbik.save_stack(wbik.Stack([[bound]]), out, robot=robot)
    assert not out.exists() and not list(tmp_path.iterdir())


def _scenario_text(extra: str) -> str:
    return f"""
robot = "ur5"
duration = 0.2
levels = [["tool"], ["posture"]]
[tasks.tool]
type = "frame"
frame = "tool0"
{extra}
[tasks.posture]
type = "posture"
"""


def test_a_rotation_matrix_target_is_read_and_checked(tmp_path):
    R = pin.rpy.rpyToMatrix(0.1, 0.2, 0.3)
    rows = ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in R)
    path = tmp_path / "r.toml"
    path.write_text(
        _scenario_text(f"target = {{ position = [0.4, 0.1, 0.3], rotation = [{rows}] }}")
    )
    tool = wbik.load_stack(path).tasks["tool"]
    assert _bits(tool.target.rotation) == _bits(R)
    path.write_text(
        _scenario_text(
            "target = { rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]] }"
        )
    )
    with pytest.raises(
        ScenarioError, match=r"line 8: tasks\.tool\.target\.rotation: expected a rotation matrix"
    ):
        wbik.load_stack(path)
    path.write_text(
        _scenario_text(
            "target = { rpy = [0.0, 0.0, 0.0], rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] }"
        )
    )
    with pytest.raises(ScenarioError, match="either rpy or rotation, not both"):
        wbik.load_stack(path)


def test_solver_smoothing_table_is_checked(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        _scenario_text("") + '[solver]\nsmoothing = { threshold = 0.02, trust_region = "always" }\n'
    )
    assert wbik.load_stack(path).solver_options["smoothing"] == wbik.Smoothing(
        threshold=0.02, trust_region="always"
    )
    path.write_text(
        _scenario_text("") + "[solver]\nsmoothing = { threshold = 0.02, strength = 1 }\n"
    )
    with pytest.raises(ScenarioError, match=r"solver\.smoothing.*strength"):
        wbik.load_stack(path)
