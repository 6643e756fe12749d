"""Bad input is refused up front with a clear :class:`wbik.InvalidInputError` (issue 12, items
7 to 12): non-finite numbers, non-unit quaternions and (cos, sin) pairs, non-rotation
targets, malformed stacks, out-of-range frame ids, time steps of the wrong kind, backends that
raise or run unbounded, and scenario files whose values would end in tracebacks.

Each test reproduces the issue's case on a real robot and asserts the error type and that the
message names the bad argument (and, for scenario files, the ``file, line N: key:``
location and the exit code 2 of ``wbik run``).
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik import InvalidInputError, WbikError
from wbik.cli import main
from wbik.collision import Obstacle
from wbik.qp import available_backends, make_backend
from wbik.scenario import MAX_STEPS, ScenarioError, load_stack

NAN, INF = float("nan"), float("inf")


def _posture(robot):
    task = wbik.PostureTask(cost=0.01)
    task.set_target(robot.q_ref)
    return task


def _raises(call, *fragments, error=InvalidInputError):
    """``call()`` raises ``error`` whose message holds every fragment; returns the message."""
    with pytest.raises(error) as info:
        call()
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


# ====================================================================== 10: dt
GOOD_DT = [np.float32(0.01), np.float64(0.01), np.int64(1), 1, 0.01]
BAD_DT = [True, False, np.True_, NAN, INF, -INF, 0, 0.0, -0.01, "0.01", None, np.array([0.01])]


@pytest.mark.parametrize("dt", GOOD_DT, ids=repr)
def test_step_and_integrate_accept_any_real_dt(dt):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    reach = wbik.PositionTask("tool0")
    reach.set_target(conf.frame_pose("tool0").translation + [0.01, 0.0, 0.0])
    solver = wbik.Solver(wbik.Stack([[reach], [_posture(robot)]]))
    res = solver.step(conf, dt)
    ref = wbik.Solver(wbik.Stack([[reach], [_posture(robot)]])).step(conf, float(dt))
    assert res.status == "ok"
    np.testing.assert_allclose(res.velocity, ref.velocity, rtol=1e-6, atol=1e-12)
    q_new = conf.integrate(res.velocity, dt)
    conf.integrate_inplace(res.velocity, dt)
    np.testing.assert_allclose(conf.q, q_new)
    assert np.linalg.norm(res.velocity) > 0  # the step did move


@pytest.mark.parametrize("dt", BAD_DT, ids=repr)
def test_step_and_integrate_reject_bool_nan_inf_and_non_positive_dt(dt):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    solver = wbik.Solver(wbik.Stack([[_posture(robot)]]))
    v = np.zeros(robot.nv)
    for call, what in (
        (lambda: solver.step(conf, dt), "step: dt"),
        (lambda: conf.integrate(v, dt), "integrate: dt"),
        (lambda: conf.integrate_inplace(v, dt), "integrate_inplace: dt"),
    ):
        _raises(call, what, repr(dt))
    np.testing.assert_array_equal(conf.q, robot.q_ref)  # nothing was integrated


def test_solve_ik_takes_numpy_dt_and_refuses_a_bool():
    robot = cached_robot("ur5")
    joint = wbik.JointTask({"elbow_joint": 1.0})
    stack = wbik.Stack([[joint]])  # not a pose stack: solve_ik iterates Solver.step
    res = wbik.solve_ik(robot, stack, dt=np.float32(1.0))
    assert res.success
    _raises(lambda: wbik.solve_ik(robot, stack, dt=True), "dt", "True")


# ====================================================================== 7: non-finite input
@pytest.mark.parametrize("bad", [NAN, INF])
def test_integrate_rejects_non_finite_v(bad):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    v = np.zeros(robot.nv)
    v[2] = bad
    _raises(lambda: conf.integrate_inplace(v, 0.01), "v has non-finite entries at indices [2]")
    _raises(lambda: conf.integrate(v, 0.01), "v has non-finite entries")
    np.testing.assert_array_equal(conf.q, robot.q_ref)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"margin": NAN}, "margin"),
        ({"margin": INF}, "margin"),
        ({"foot_size": (NAN, 0.1)}, "foot_size"),
        ({"foot_size": (0.2, INF)}, "foot_size"),
        ({"foot_size": (0.2, -0.1)}, "foot_size"),
        ({"foot_size": (0.2,)}, "foot_size"),
        ({"recompute_tolerance": NAN}, "recompute_tolerance"),
        ({"gain": NAN}, "gain"),
        ({"cost": NAN}, "cost"),
    ],
)
def test_com_polygon_rejects_non_finite_parameters(kwargs, fragment):
    feet = cached_robot("talos").frames["feet"]
    _raises(lambda: wbik.CoMPolygonTask(feet, **kwargs), "CoMPolygonTask", fragment)


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda: wbik.PositionTask("tool0", gain=NAN), "gain"),
        (lambda: wbik.PositionTask("tool0", gain=1.5), "gain"),
        (lambda: wbik.PositionTask("tool0", gain="1"), "gain"),
        (lambda: wbik.PositionTask("tool0", lm_damping=-1.0), "lm_damping"),
        (lambda: wbik.PositionTask("tool0", cost=[1.0, NAN, 1.0]), "cost"),
        (lambda: wbik.FrameTask("tool0", position_cost=INF), "position_cost"),
        (lambda: wbik.FrameTask("tool0", orientation_cost=-1.0), "orientation_cost"),
        (lambda: wbik.PositionTask("tool0", lower=[0.0, NAN, 0.0]), "lower bound has NaN"),
        (lambda: wbik.PositionTask("tool0", lower=INF), "lower = inf"),
        (lambda: wbik.PositionTask("tool0", upper=-INF), "upper = -inf"),
        (lambda: wbik.PositionTask("tool0", lower=1.0, upper=0.0), "lower > upper"),
        (lambda: wbik.LinearTask(np.eye(6), [0.0] * 5 + [NAN]), "b has non-finite"),
        (lambda: wbik.LinearTask(np.eye(6), np.zeros(5)), "b must have shape (6,)"),
        (lambda: wbik.JointTask({"elbow_joint": NAN}), "elbow_joint"),
        (lambda: wbik.ManipulabilityTask("tool0", alpha=NAN), "alpha"),
        (lambda: wbik.ManipulabilityConstraint("tool0", NAN), "w_min"),
        (lambda: wbik.JointLimits(NAN), "margin"),
        (lambda: wbik.VelocityLimits(INF), "scale"),
    ],
)
def test_task_and_limit_constructors_reject_non_finite_values(make, fragment):
    _raises(make, fragment)


def test_set_target_rejects_nan():
    joint = wbik.JointTask({"elbow_joint": 1.0})
    joint.bind(cached_robot("ur5"))
    _raises(lambda: joint.set_target({"elbow_joint": NAN}), "elbow_joint", "non-finite")
    assert joint.values == {"elbow_joint": 1.0}  # unchanged
    linear = wbik.LinearTask(np.eye(6), np.zeros(6))
    _raises(lambda: linear.set_target(np.full(6, NAN)), "b has non-finite entries")
    _raises(lambda: linear.set_target(np.zeros(3)), "b must have shape (6,)")
    np.testing.assert_array_equal(linear.b, np.zeros(6))
    for task, target in (
        (wbik.PositionTask("tool0"), [0.0, NAN, 0.0]),
        (wbik.CoMTask(), [INF, 0.0, 0.0]),
        (wbik.PostureTask(), np.full(6, NAN)),
        (wbik.FrameTask("tool0"), np.diag([1.0, 1.0, 1.0, NAN])),
        (wbik.OrientationTask("tool0"), np.full((3, 3), NAN)),
    ):
        _raises(lambda t=task, v=target: t.set_target(v), task.name, "finite")


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda: Obstacle.halfspace((0.0, 0.0, 1.0), NAN), "halfspace offset"),
        (lambda: Obstacle.halfspace((0.0, 0.0, 1.0), INF), "halfspace offset"),
        (lambda: Obstacle.halfspace((0.0, NAN, 1.0), 0.0), "halfspace normal"),
        (lambda: Obstacle.floor(NAN), "halfspace offset"),
        (lambda: Obstacle.wall((NAN, 0.0, 0.0), (1.0, 0.0, 0.0)), "wall point"),
        (lambda: Obstacle.wall((0.0, 0.0, 0.0), (NAN, 0.0, 1.0)), "wall normal"),
        (lambda: Obstacle.sphere(NAN), "sphere radius"),
    ],
)
def test_obstacles_reject_non_finite_geometry(make, fragment):
    _raises(make, fragment)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"tolerance": NAN}, "Solver: tolerance"),
        ({"tolerance": 0.0}, "Solver: tolerance"),
        ({"eps": NAN}, "Solver: eps"),
        ({"eps": -1}, "Solver: eps"),
        ({"eps": INF}, "Solver: eps"),
        ({"damping": INF}, "Solver: damping"),
        ({"damping": -1.0}, "Solver: damping"),
    ],
)
def test_solver_rejects_bad_tolerances(kwargs, fragment):
    stack = wbik.Stack([[_posture(cached_robot("ur5"))]])
    value = repr(next(iter(kwargs.values())))
    _raises(lambda: wbik.Solver(stack, **kwargs), fragment, value)


@pytest.mark.parametrize("qp", ["proxqp", "osqp", "casadi:qpoases", "daqp"])
def test_gain_zero_keeps_an_infinite_bound_infinite(qp):
    """gain = 0 with an explicit infinite bound made 0 * inf = NaN rows, on which OSQP and
    qpOASES failed (degraded steps) and the others said ok by luck."""
    if qp not in available_backends():
        pytest.skip(f"{qp} not installed")
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    box = wbik.PositionTask.inside_box("tool0", [-INF] * 3, [INF, INF, p[2] + 0.1], gain=0.0)
    _, lo, hi, _ = box.compute_rows(conf, 0.01)
    np.testing.assert_array_equal(lo, [-INF] * 3)
    np.testing.assert_array_equal(hi, [INF, INF, 0.0])  # gain 0: the finite side holds still
    reach = wbik.PositionTask("tool0")
    reach.set_target(p + [0.05, 0.0, 0.05])
    solver = wbik.Solver(
        wbik.Stack([[box], [reach], [_posture(robot)]]), qp, shortcut=False, fallback=None
    )
    res = solver.step(conf, 0.01)
    assert res.status == "ok", res.violated
    assert all(level.method in ("qp", "empty") for level in res.levels)
    assert np.isfinite(res.dq).all()
    dz = conf.frame_jacobian("tool0", pin.LOCAL_WORLD_ALIGNED)[2] @ res.dq
    assert dz <= 1e-9  # the z row (gain 0: no motion up) holds
    assert np.linalg.norm(res.dq) > 1e-4  # and the reach moved in x


# ====================================================================== 8: geometry
def _q_with(robot, joint, values):
    q = robot.q_ref.copy()
    j = robot.model.joints[robot.joint_id(joint)]
    start = j.idx_q + (2 if j.shortname() == "JointModelPlanar" else 0)
    start += 3 if j.shortname() == "JointModelFreeFlyer" else 0
    q[start : start + len(values)] = values
    return q


@pytest.mark.parametrize(
    "robot_name, joint, values, norm",
    [
        ("tiago", "root_joint", [2.0, 0.0], "2"),  # planar base (cos, sin): det R = 4
        ("tiago", "root_joint", [3.0, 4.0], "5"),  # det R = 25
        ("kinova", "j2s6s200_joint_1", [3.0, 4.0], "5"),  # a continuous joint
        ("pr2", "l_wrist_roll_joint", [0.0, 0.5], "0.5"),
        ("talos", "root_joint", [0.0, 0.0, 0.0, 2.0], "2"),  # free-flyer quaternion
        ("talos", "root_joint", [0.0, 0.0, 0.0, 0.0], "0"),
    ],
)
def test_configuration_rejects_non_unit_quaternions_and_cos_sin(robot_name, joint, values, norm):
    robot = cached_robot(robot_name)
    q = _q_with(robot, joint, values)
    fragments = (repr(joint), f"norm {norm}", "unit norm")
    _raises(lambda: wbik.Configuration(robot, q), *fragments)
    conf = wbik.Configuration(robot)
    _raises(lambda: conf.update(q), *fragments)
    np.testing.assert_array_equal(conf.q, robot.q_ref)  # unchanged
    _raises(lambda: conf.difference(robot.q_ref, q), *fragments)
    posture = wbik.PostureTask()
    posture.bind(robot)
    _raises(lambda: posture.set_target(q), *fragments)


@pytest.mark.parametrize("robot_name", ["tiago", "kinova", "pr2", "talos"])
def test_configurations_on_the_manifold_are_accepted(robot_name):
    robot = cached_robot(robot_name)
    rng = np.random.default_rng(3)
    conf = wbik.Configuration(robot)
    for _ in range(5):
        conf.update(robot.random_configuration(rng))
    v = rng.normal(size=robot.nv)
    for _ in range(1000):  # integration keeps the unit pieces unit: no false alarm later
        conf.integrate_inplace(v, 0.01)
    conf.update(conf.q.copy())
    # within 1e-6 (relative) is accepted
    q = robot.q_ref.copy()
    _, _, start, size = wbik.configuration.unit_norm_groups(robot.model)[0]
    q[start : start + size] *= 1.0 + 5e-7
    wbik.Configuration(robot, q)
    q[start : start + size] *= 1.0 + 5e-6
    _raises(lambda: wbik.Configuration(robot, q), "unit norm")


def _reflection():
    return np.diag([1.0, 1.0, -1.0])


def _scaled():
    return 3.0 * pin.rpy.rpyToMatrix(0.1, 0.2, 0.3)


def _shear():
    R = np.eye(3)
    R[0, 1] = 1e-3
    return R


@pytest.mark.parametrize(
    "make_task",
    [
        lambda: wbik.FrameTask("tool0"),
        lambda: wbik.RelativeFrameTask("tool0", "base_link"),
    ],
    ids=["FrameTask", "RelativeFrameTask"],
)
@pytest.mark.parametrize(
    "rotation, fragment",
    [(_reflection, "reflection"), (_scaled, "not a rotation"), (_shear, "not a rotation")],
)
@pytest.mark.parametrize("as_se3", [True, False], ids=["SE3", "4x4"])
def test_pose_targets_must_be_rotations(make_task, rotation, fragment, as_se3):
    task = make_task()
    R, p = rotation(), np.array([0.3, 0.1, 0.4])
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, p
    target = pin.SE3(R, p) if as_se3 else M
    _raises(lambda: task.set_target(target), task.name, fragment)
    assert task.target is None
    good = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), p)
    task.set_target(good if as_se3 else good.homogeneous)
    np.testing.assert_allclose(task.target.homogeneous, good.homogeneous)


@pytest.mark.parametrize(
    "rotation, fragment",
    [(_reflection, "reflection"), (_scaled, "not a rotation"), (_shear, "not a rotation")],
)
def test_orientation_targets_must_be_rotations(rotation, fragment):
    task = wbik.OrientationTask("tool0")
    _raises(lambda: task.set_target(rotation()), task.name, fragment, "det")
    _raises(lambda: task.set_target(pin.SE3(rotation(), np.zeros(3))), fragment)
    assert task.target is None


def test_obstacle_poses_must_be_rotations():
    _raises(lambda: Obstacle.box((0.1, 0.1, 0.1), np.diag([1.0, 1.0, -1.0, 1.0])), "reflection")
    ball = Obstacle.sphere(0.1, pin.SE3.Identity())
    _raises(lambda: ball.set_pose(pin.SE3(_scaled(), np.zeros(3))), "not a rotation")
    ball.set_pose(pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.zeros(3)))


def test_a_reflected_target_is_not_reported_as_reached():
    """The issue's case: the reflection of the current orientation was accepted and a step
    toward it said ``ok``; it is now refused before any step."""
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    task = wbik.FrameTask("tool0")
    T = conf.frame_pose("tool0")
    mirrored = pin.SE3(T.rotation @ _reflection(), T.translation)
    _raises(lambda: task.set_target(mirrored), "reflection", "det R = -1")


# ====================================================================== 9: crashes
def test_a_task_without_rows_is_refused_before_any_step():
    """A hard task with an all-False mask next to a hard inequality crashed the contact
    refinement (_flapack.error); it is refused when made, naming the task."""
    _raises(lambda: wbik.PositionTask("tool0", mask=[False] * 3), "PositionTask(tool0)", "no axis")
    _raises(lambda: wbik.FrameTask("tool0", mask=[False] * 6, name="foot"), "foot", "no rows")
    _raises(lambda: wbik.LinearTask(np.zeros((0, 6)), np.zeros(0)), "at least one row")
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    empty = wbik.PostureTask(joints=[], name="no joints")
    solver = wbik.Solver(wbik.Stack([[empty]]))
    _raises(lambda: solver.step(conf, 0.01), "no joints", "no rows")
    # a task whose mask was emptied afterwards is refused by the stack, by name
    task = wbik.PositionTask("tool0", name="emptied")
    task.mask = np.zeros(3, dtype=bool)
    _raises(lambda: wbik.Stack(hard=[task]), "Stack.add", "'emptied'", "no rows")


def test_hard_inequality_next_to_a_masked_task_now_steps():
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    foot = wbik.PositionTask("tool0", mask=[True, False, False], name="x only")
    foot.set_target_from_configuration(conf)
    box = wbik.PositionTask.inside_box("tool0", [-5.0] * 3, [5.0] * 3)
    res = wbik.Solver(wbik.Stack([[_posture(robot)]], hard=[foot, box])).step(conf, 0.01)
    assert res.status == "ok"


def _nonconvex_qp(n=3):
    H = -np.eye(n)
    return (
        H, np.ones(n), np.zeros((0, n)), np.zeros(0), np.ones((1, n)), np.array([-1.0]),
        np.array([1.0]), -np.ones(n), np.ones(n),
    )  # fmt: skip


@pytest.mark.parametrize("name", available_backends())
def test_backends_never_raise_on_a_nonconvex_qp(name):
    """osqp raised OSQPException out of Solver.step on a non-convex level; every backend now
    returns a QPSolution (a failed one names the exception) and stays usable."""
    backend = make_backend(name)
    sol = backend.solve(*_nonconvex_qp())
    assert isinstance(sol, wbik.qp.QPSolution)
    if sol.x is None:
        assert sol.status
    if name in ("osqp", "qpsolvers:osqp"):
        assert sol.x is None and "OSQPException" in sol.status, sol.status
    # the next, convex, QP is solved
    H, g, A, b, C, l, u, lb, ub = _nonconvex_qp()  # noqa: E741
    good = backend.solve(-H, g, A, b, C, l, u, lb, ub, warm=False)
    if name not in ("casadi:highs",):  # HiGHS's QP solver may give up within its time limit
        assert good.ok, (name, good.status)
        np.testing.assert_allclose(good.x, -np.ones(3) / 3, atol=1e-5)


def test_limits_are_checked_by_the_stack():
    task = _posture(cached_robot("ur5"))
    _raises(lambda: wbik.Stack([[task]], limits=["foo"]), "limits[0]", "'foo'", "apply")
    _raises(
        lambda: wbik.Stack([[task]], limits=wbik.JointLimits()),
        "limits must be a list",
        "did you mean limits=[limit]?",
    )
    assert wbik.Stack([[task]], limits=[wbik.JointLimits()]).limits[0].margin == 0.0


def test_levels_and_hard_shapes_are_explained():
    task = wbik.PositionTask("tool0")
    message = _raises(lambda: wbik.Stack(levels=[task]))
    assert message == (
        "levels must be a list of lists of tasks; got a PositionTask at levels[0]; "
        "did you mean levels=[[task]]?"
    )
    _raises(lambda: wbik.Stack(levels=task), "got a PositionTask;", "levels=[[task]]")
    _raises(lambda: wbik.Stack(hard=task), "hard must be a list of tasks", "hard=[task]")
    _raises(lambda: wbik.Stack(levels=[[task, "posture"]]), "a str at levels[0][1]")
    _raises(lambda: wbik.Stack(hard=[task, 3]), "an int at hard[1]")


@pytest.mark.parametrize("frame", [10**6, 22, -1, -22, 1.0, True, None])
def test_integer_frame_ids_must_be_in_range(frame):
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    assert robot.model.nframes == 22
    _raises(lambda: conf.frame_pose(frame), "frame", repr(frame) if frame is None else "")
    _raises(lambda: conf.frame_jacobian(frame), "frame")
    if isinstance(frame, int) and not isinstance(frame, bool):
        _raises(lambda: conf.frame_pose(frame), f"frame id {frame}", "22 frames")


def test_integer_frame_ids_in_range_work():
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    fid = robot.frame_id("tool0")
    for ident in (fid, np.int64(fid)):
        np.testing.assert_array_equal(
            conf.frame_pose(ident).homogeneous, conf.frame_pose("tool0").homogeneous
        )
        np.testing.assert_array_equal(conf.frame_jacobian(ident), conf.frame_jacobian("tool0"))


def test_task_names_do_not_change_when_another_stack_is_built():
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    first = wbik.PositionTask("tool0")
    first.set_target_from_configuration(conf)
    wbik.Stack([[first]])
    assert first.name == "PositionTask(tool0)"
    second = wbik.PositionTask("tool0")
    # two equal names in one stack: refused, naming it, and nothing renamed
    _raises(lambda: wbik.Stack([[second], [first]]), "'PositionTask(tool0)'", "name=")
    assert first.name == second.name == "PositionTask(tool0)"
    # one task in two stacks keeps its name, and each stack reports it under that name
    other = wbik.Stack([[first], [_posture(robot)]])
    assert first.name == "PositionTask(tool0)"
    res = wbik.Solver(other).step(conf, 0.01)
    assert "PositionTask(tool0)" in res.tasks and other["PositionTask(tool0)"] is first
    # a box and a target on the same frame have different default names
    box = wbik.PositionTask.inside_box("tool0", [-1.0] * 3, [1.0] * 3)
    assert box.name == "PositionTask.inside_box(tool0)"
    both = wbik.Stack([[first], [box]])
    assert [t.name for t in both.tasks] == ["PositionTask(tool0)", "PositionTask.inside_box(tool0)"]


# ====================================================================== 11: bounded QPs
ITERATIVE = ["proxqp", "osqp", "piqp", "clarabel", "daqp"]


def _box_qp(seed=1, n=12, m=30):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    C = rng.normal(size=(m, n))
    return (
        M @ M.T + 1e-3 * np.eye(n), rng.normal(size=n) * 10, rng.normal(size=(2, n)),
        np.zeros(2), C, -np.abs(rng.normal(size=m)) * 0.1, np.abs(rng.normal(size=m)) * 0.1,
        -np.ones(n), np.ones(n),
    )  # fmt: skip


@pytest.mark.parametrize("solver", ITERATIVE)
def test_qpsolvers_backends_pass_an_iteration_bound(solver):
    """qpsolvers:proxqp ran one QP for over 20 s on ProxQP's defaults (10,000 outer
    iterations); every iterative solver behind qpsolvers now gets its bound, and a bound of 1
    iteration does stop it."""
    name = f"qpsolvers:{solver}"
    if name not in available_backends():
        pytest.skip(f"{name} not installed")
    from wbik.qp.qpsolvers_backend import MAX_ITER, QPSolversBackend, solver_options

    key, default = MAX_ITER[solver]
    assert solver_options(solver, 1e-9)[key] == default
    assert make_backend(name).max_iter == default
    qp = _box_qp()
    solved = QPSolversBackend(solver).solve(*qp, warm=False)
    assert solved.ok, solved.status
    stopped = QPSolversBackend(solver, max_iter=1).solve(*qp, warm=False)
    assert stopped.x is None, f"{name} ignored its iteration bound"
    if solver == "proxqp":
        assert default <= 100  # outer iterations: each may take 1,500 inner ones


def test_casadi_proxqp_is_bounded_too():
    from wbik.qp.casadi_backend import _OPTIONS

    assert _OPTIONS["proxqp"]["proxqp"]["max_iter"] <= 100


# ====================================================================== 12: scenario files
ARM = """\
robot = "ur5"
duration = 0.05
dt = 0.01
hard = []
levels = [["tool"], ["posture"]]

[tasks.tool]
type = "position"
frame = "tool0"

[tasks.posture]
type = "posture"
cost = 0.01
"""

BASE = """\
robot = "ROBOT"
duration = 0.05
dt = 0.01
hard = []
levels = [["posture"]]

[initial]
joints = { root_joint = VALUES }

[tasks.posture]
type = "posture"
"""

COLLISION = """\
robot = "panda"
duration = 0.05
dt = 0.01
hard = ["avoid"]
levels = [["posture"]]

[[obstacles]]
name = "box"
size = [0.3, 0.1, 0.3]
position = [0.31, 0.225, 0.2]

[tasks.avoid]
type = "collision"
obstacles = ["box"]
self_collision = false
max_rows = 1000000000

[tasks.posture]
type = "posture"
"""

SCENARIO_CASES = {
    "duration inf": (ARM.replace("duration = 0.05", "duration = inf"), 2, "duration", "inf"),
    "duration 1e12": (
        ARM.replace("duration = 0.05", "duration = 1e12"), 2, "duration", "1e+14 steps"
    ),
    "dt 1e-300": (ARM.replace("dt = 0.01", "dt = 1e-300"), 3, "dt", f"{MAX_STEPS:,} steps"),
    "dt nan": (ARM.replace("dt = 0.01", "dt = nan"), 3, "dt", "finite"),
    "circle radius inf": (
        ARM.replace(
            'frame = "tool0"\n',
            'frame = "tool0"\ntarget = { motion = "circle", radius = inf, period = 1.0 }\n',
        ),
        10, "tasks.tool.target.radius", "finite",
    ),
    "lower inf": (ARM.replace('frame = "tool0"\n', 'frame = "tool0"\nlower = inf\n'), 10,
                  "tasks.tool.lower", "nothing feasible"),
    "upper -inf": (ARM.replace('frame = "tool0"\n', 'frame = "tool0"\nupper = -inf\n'), 10,
                   "tasks.tool.upper", "nothing feasible"),
    "gain inf": (
        ARM.replace('frame = "tool0"\n', 'frame = "tool0"\ngain = inf\n'), 10,
        "tasks.tool.gain", "finite",
    ),
    "zero quaternion": (
        BASE.replace("ROBOT", "talos").replace("VALUES", "[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]"),
        8, "initial.joints.root_joint", "norm 0",
    ),
    "planar (2, 0)": (
        BASE.replace("ROBOT", "tiago").replace("VALUES", "[0.0, 0.0, 2.0, 0.0]"),
        8, "initial.joints.root_joint", "planar (cos, sin)",
    ),
    "max_rows 1e9": (COLLISION, 16, "tasks.avoid.max_rows", "<= 10,000"),
    "solver eps 0": (ARM + "\n[solver]\neps = 0.0\n", 16, "solver.eps", "> 0"),
}  # fmt: skip


def _write(tmp_path, text, name="case.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("case", list(SCENARIO_CASES))
def test_scenario_errors_are_located(case, tmp_path):
    text, line, key, fragment = SCENARIO_CASES[case]
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_stack(path)
    err = info.value
    assert (err.line, err.key) == (line, key), str(err)
    assert str(err).startswith(f"{path}, line {line}: {key}: "), str(err)
    assert fragment in str(err), str(err)


@pytest.mark.parametrize("case", ["duration inf", "dt 1e-300", "planar (2, 0)", "max_rows 1e9"])
def test_wbik_run_exits_2_on_them(case, tmp_path, capsys):
    text, line, key, _ = SCENARIO_CASES[case]
    path = _write(tmp_path, text)
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"wbik: error: {path}, line {line}: {key}: ")


def test_wbik_run_duration_option_is_checked(tmp_path, capsys):
    path = _write(tmp_path, ARM)
    assert main(["run", str(path), "--duration", "inf"]) == 2
    assert "--duration must be finite" in capsys.readouterr().err
    assert main(["run", str(path), "--duration", "1e9"]) == 2
    assert f"at most {MAX_STEPS:,} steps" in capsys.readouterr().err


def test_scenario_limits_are_documented_and_enforced(tmp_path):
    from wbik.tasks.collision_task import MAX_ROWS

    docs = (Path(__file__).parents[1] / "docs" / "scenarios.md").read_text()
    assert f"{MAX_STEPS:,}" in docs and f"{MAX_ROWS:,}" in docs
    sc = load_stack(_write(tmp_path, ARM))
    with pytest.raises(InvalidInputError, match="steps"):
        sc.run(steps=MAX_STEPS + 1)
    _raises(lambda: wbik.CollisionAvoidanceTask(self_collision=False, max_rows=10**9), "max_rows")


def test_typed_quaternion_is_renormalised_but_far_off_is_not(tmp_path):
    c = math.sqrt(0.5)
    near = BASE.replace("ROBOT", "talos").replace(
        "VALUES", "[0.0, 0.0, 1.0, 0.0, 0.0, 0.7071, 0.7071]"
    )
    sc = load_stack(_write(tmp_path, near))
    np.testing.assert_allclose(sc.q0[3:7], [0.0, 0.0, c, c], atol=1e-12)
    far = near.replace("0.7071, 0.7071", "0.7, 0.7")
    with pytest.raises(ScenarioError, match="unit norm"):
        load_stack(_write(tmp_path, far))


def test_every_error_here_is_a_wbik_error():
    assert issubclass(ScenarioError, WbikError) and issubclass(InvalidInputError, WbikError)
