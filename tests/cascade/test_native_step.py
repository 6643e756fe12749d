"""The common step in one native call (wbik.cascade.native_step, src/native/step.cpp) against the
NumPy reference (``Solver(jit=False)``), stepped from the same configuration each step.

The native step writes the rows, the box and the closed form, tests rule 3's trigger and solves
again when it fires, and checks the status; Python goes on from its work where a step needs
more. Each test drives one of those branches and asserts that the branch was taken (the
kernel's codes and flags are recorded) and that the step and its report are the reference's.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import N_STACKS, build_case

import wbik
from wbik import native
from wbik.cascade import compiled
from wbik.cascade.native_step import NOT_PLAIN, StepFlag

DT = 0.01
#: Closed-form steps agree to rounding (the native closed form works in the QR basis).
TOL = 1e-10

_NATIVE_STEP = native.StepKernel


class _Recording:
    """A native StepKernel recording each step's (code, flags)."""

    def __init__(self, calls, *args, **kwargs):
        self._real = _NATIVE_STEP(*args, **kwargs)
        self._calls = calls
        self.out_size = self._real.out_size
        self.keep_box_in = self._real.keep_box_in
        self.set_smoothing = self._real.set_smoothing
        self.set_level_qp = self._real.set_level_qp

    def step(self, *args):
        code, flags = self._real.step(*args)
        self._calls.append((int(code), StepFlag(flags)))
        return code, flags


@pytest.fixture
def calls(monkeypatch):
    recorded: list[tuple[int, StepFlag]] = []
    monkeypatch.setattr(
        compiled.native, "StepKernel", lambda *a, **k: _Recording(recorded, *a, **k)
    )
    return recorded


def _circle(p0: np.ndarray, t: float) -> np.ndarray:
    """The hand's target at time ``t``: a 5 cm circle in the y-z plane through ``p0``."""
    return p0 + 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0])


def _plain(calls) -> int:
    return sum(code == native.DONE and not flags & NOT_PLAIN for code, flags in calls)


def _same(a: wbik.StepResult, b: wbik.StepResult, tag: str, tol: float = TOL) -> None:
    """The native step's result ``a`` is the reference's ``b``: velocity, status, violations,
    levels, task reports, active bounds."""
    scale = max(1.0, float(np.abs(b.velocity).max()))
    np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=tol * scale, err_msg=tag)
    np.testing.assert_allclose(a.dq, b.dq, rtol=0, atol=tol * scale * DT, err_msg=tag)
    assert a.status == b.status, (tag, a.violated, b.violated)
    assert a.violated == b.violated, tag
    for x, y in zip(a.levels, b.levels):
        assert (x.method, x.rank, x.trust_region) == (y.method, y.rank, y.trust_region), tag
        assert (x.sigma_min is None) == (y.sigma_min is None), tag
        if x.sigma_min is not None:
            assert abs(x.sigma_min - y.sigma_min) <= 1e-8 * max(1.0, y.sigma_min), tag
        assert abs(x.damping - y.damping) <= 1e-8 * max(1.0, y.damping), tag
    assert len(a.levels) == len(b.levels), tag
    assert a.tasks.keys() == b.tasks.keys(), tag
    for name, rep in b.tasks.items():
        got = a.tasks[name]
        assert abs(got.error - rep.error) <= 1e-9 * max(1.0, rep.error), (tag, name)
        assert abs(got.residual - rep.residual) <= max(1e-9, tol), (tag, name)
        assert got.held == rep.held, (tag, name)
    assert a.active == b.active, tag


def _weighted_cost(result: wbik.StepResult, tasks) -> float:
    """The level's squared weighted residual (each task's cost is uniform over its axes)."""
    return sum((float(np.max(t.cost)) * result.tasks[t.name].residual) ** 2 for t in tasks)


def _pair(stack, **options):
    return wbik.Solver(stack, "daqp", **options), wbik.Solver(stack, "daqp", jit=False, **options)


class _PythonPosition(wbik.PositionTask):
    """A task whose rows Python fills (a subclass: the native rows take exact classes only)."""


@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_plain_steps_are_the_reference_steps(robot_name, calls):
    """A hand on a circle over a posture (TALOS: feet and CoM in the level too, and the hand's
    rows filled in Python beside the native ones): every step is the native step's plain
    case, and its result, read after the next step, is the reference's."""
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    humanoid = robot.family == "humanoid"
    hand = (_PythonPosition if humanoid else wbik.FrameTask)(robot.frame("end_effectors"))
    hand.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    tasks = [hand, posture]
    if humanoid:
        feet = [wbik.FrameTask(f, position_cost=10.0) for f in robot.frames["feet"]]
        com = wbik.CoMTask()
        for task in (*feet, com):
            task.set_target_from_configuration(conf)
        tasks += [*feet, com]
    native_solver, reference = _pair(wbik.Stack([tasks]))
    start = conf.frame_pose(hand.frame)
    kept = None
    for i in range(60):
        t = i * DT
        offset = 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0])
        if humanoid:
            hand.set_target(start.translation + offset)
        else:
            hand.set_target(pin.SE3(start.rotation, start.translation + offset))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        if kept is not None:  # the previous step's result, read only now
            _same(*kept, f"{robot_name} step {i - 1}")
        kept = (a, b)
        conf.integrate_inplace(b.velocity, DT)
    _same(*kept, f"{robot_name} last step")
    assert _plain(calls) == len(calls) == 60


def test_a_reversal_is_solved_again_natively(calls):
    """UR5's hand sent 0.5 m away for one step (the QP puts a joint on its velocity limit),
    then 2 mm back for 39: the first step back reverses that joint, in closed form, so the
    native call solves it again with rule 3 on; every step is the reference's."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    native_solver, reference = _pair(wbik.Stack([[hand, posture]]))
    for cycle in range(3):
        for i in range(40):
            p = conf.frame_pose(hand.frame).translation
            hand.set_target(p + ([0.0, 0.5, 0.0] if i == 0 else [0.0, -0.002, 0.0]))
            a = native_solver.step(conf, DT)
            b = reference.step(conf, DT)
            closed = all(info.method in ("closed_form", "empty") for info in b.levels)
            _same(a, b, f"cycle {cycle} step {i}", TOL if closed else 1e-7)
            conf.integrate_inplace(b.velocity, DT)
    resolved = [code for code, flags in calls if flags & StepFlag.RESOLVED]
    assert native.DONE in resolved, "no reversal was solved again in the native step"
    assert _plain(calls) >= 100


def test_a_joint_outside_its_limits_is_named(calls):
    """A start beyond a joint's upper limit: the native step finds it, Python names it, the
    step moves back (``"recovering"``), as the reference."""
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    j = robot.model.joints[robot.model.getJointId("elbow_joint")]
    q[j.idx_q] = robot.upper[list(robot.limited_q).index(j.idx_q)] + 0.05
    conf = wbik.Configuration(robot, q)
    hand = wbik.FrameTask(robot.frame("end_effectors"))
    hand.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    native_solver, reference = _pair(wbik.Stack([[hand, posture]]))
    a = native_solver.step(conf, DT)
    b = reference.step(conf, DT)
    _same(a, b, "outside")
    assert a.status == "recovering"
    assert any("elbow_joint" in v for v in a.violated), a.violated
    assert calls[0][1] & StepFlag.OUTSIDE


def _feet_hard(robot_name: str):
    """Feet hard; a hand and a posture below: (configuration, feet, hand, stack)."""
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    for task in (*feet, hand):
        task.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return conf, feet, hand, wbik.Stack(hard=feet, levels=[[hand, posture]])


def test_hard_tasks_without_refinement_stay_native(calls):
    """Feet hard with the contact refinement off: the native step checks that the hard rows
    hold and gives the step; the reference agrees, status and reports included."""
    conf, feet, hand, stack = _feet_hard("g1")
    native_solver, reference = _pair(stack, contact_refinement=False)
    p0 = hand.target.copy()
    for i in range(30):
        hand.set_target(p0 + [0.0, 0.002 * i, 0.0])
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        _same(a, b, f"step {i}")
        conf.integrate_inplace(b.velocity, DT)
    assert _plain(calls) == 30


@pytest.mark.parametrize("robot_name", ["talos", "g1"])
def test_hard_tasks_are_refined_in_the_native_step(robot_name, calls):
    """Feet hard, the contact refinement on (the default): the native step refines the feet
    itself and gives the step; the reference (Python's refinement of the NumPy cascade's
    step) agrees, the feet's measured residuals included."""
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    com = wbik.CoMTask()
    for task in (*feet, hand, com):
        task.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    native_solver, reference = _pair(wbik.Stack(hard=feet, levels=[[com, hand, posture]]))
    p0 = hand.target.copy()
    for i in range(40):
        t = i * DT
        hand.set_target(_circle(p0, t))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        # the two refinements agree to rounding of their Gauss-Newton systems
        _same(a, b, f"step {i}", 1e-9)
        for foot in feet:
            assert a.tasks[foot.name].held, (i, foot.name)
        conf.integrate_inplace(b.velocity, DT)
    refined = [flags & StepFlag.REFINED for code, flags in calls]
    assert _plain(calls) == len(calls) == 40 and all(refined)


def test_hard_equalities_that_cannot_hold_are_reported(calls):
    """A hard joint task under a heavy proximal damping (``damping=1``, so its closed form
    stops short of the target) with the refinement off: the native step flags the hard rows
    as not held, Python names the task, the status is ``"infeasible"`` as the reference's."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    elbow = wbik.JointTask({"elbow_joint": float(robot.q_ref[2]) + 0.05}, name="elbow")
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    native_solver, reference = _pair(
        wbik.Stack(hard=[elbow], levels=[[posture]]), contact_refinement=False, damping=1.0
    )
    a = native_solver.step(conf, DT)
    b = reference.step(conf, DT)
    _same(a, b, "a damped hard task")
    assert a.status == "infeasible"
    assert [v.name for v in a.violations] == ["elbow"]
    assert calls == [(native.DONE, StepFlag.NOT_HELD)], calls


def _far_case(case: str):
    """A stack whose last level the box stops most steps (its QP), and the hand's target."""
    if case == "panda-shelf":
        robot = wbik.load_robot("panda")
        conf = wbik.Configuration(robot)
        hand = wbik.PositionTask("panda_hand_tcp")
        shelf = wbik.Obstacle.box([0.4, 0.4, 0.02], pin.SE3(np.eye(3), np.array([0.31, 0, 0.3])))
        avoid = wbik.CollisionAvoidanceTask(
            obstacles=[shelf], security_distance=0.02, influence_distance=0.10
        )
        posture = wbik.PostureTask(cost=0.1)
        posture.set_target(robot.q_ref)
        stack = wbik.Stack(hard=[avoid], levels=[[hand, posture]])
        start = conf.frame_pose(hand.frame).translation + [0.0, 0.0, -0.35]
        return robot, conf, stack, hand, start, {"smoothing": False}
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    cost = 10.0 if case == "talos-one-level" else 1.0
    feet = [
        wbik.FrameTask(f, position_cost=cost, orientation_cost=cost) for f in robot.frames["feet"]
    ]
    com = wbik.CoMTask()
    for task in (*feet, com):
        task.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    if case == "talos-one-level":
        stack, options = wbik.Stack([[*feet, com, hand, posture]]), {"smoothing": False}
    else:
        stack, options = wbik.Stack(hard=feet, levels=[[com, hand, posture]]), {"smoothing": False}
    start = conf.frame_pose(hand.frame).translation + [0.3, 0.2, -0.3]
    return robot, conf, stack, hand, start, options


@pytest.mark.parametrize("case", ["talos-one-level", "talos-feet-hard", "panda-shelf"])
def test_a_last_level_stopped_by_the_box_is_solved_natively(case):
    """A target out of reach, chased at the velocity limits: the last level's closed form
    leaves the box, and the native core solves its QP (ProxQP, polished, certified), in the
    whole space (TALOS one level), in the free space below hard feet, and with a hard collision
    task's rows above (the Panda under a shelf). Each step is the exact reference's (the NumPy
    cascade with DAQP, an exact active-set solver), status included. (Python's ProxQP, polished,
    certifies points within its KKT tolerance of the optimum: 1e-5 rad/s from it on the shelf.)"""
    robot, conf, stack, hand, start, options = _far_case(case)
    native_solver = wbik.Solver(stack, "proxqp", **options)
    reference = wbik.Solver(stack, "daqp", jit=False, **options)
    natively = 0
    for i in range(60):
        t = i * DT
        hand.set_target(_circle(start, t))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        # Two exact optima of QPs whose rows agree to rounding (see test_compiled.QP_TOL). Under
        # the shelf, near a degenerate vertex, two points certified to KKT_RTOL lie up to 1e-5
        # rad/s apart (Python's polished ProxQP is as far from DAQP there).
        _same(a, b, f"{case} step {i}", 1e-4 if case == "panda-shelf" else 1e-7)
        # ... and both optimal: the last level's weighted cost is the same to 1e-9
        cost_a, cost_b = (_weighted_cost(r, stack.levels[-1]) for r in (a, b))
        assert abs(cost_a - cost_b) <= 1e-9 * max(cost_b, 1e-12), (case, i, cost_a, cost_b)
        natively += a.levels[-1].qp_status == compiled.NATIVE_QP_STATUS
        conf.integrate_inplace(b.velocity, DT)
    assert natively >= 20, natively


def test_other_backends_keep_their_own_qp():
    """``qp="daqp"`` (or an instrumented backend) is what solves the QP levels: the native
    level QP serves the default ProxQP only."""
    robot, conf, stack, hand, start, options = _far_case("talos-one-level")
    hand.set_target(start)
    result = wbik.Solver(stack, "daqp", **options).step(conf, DT)
    assert result.levels[-1].method == "qp"
    assert result.levels[-1].qp_status != compiled.NATIVE_QP_STATUS
    # ... and its step is the reference's with the same backend (exact: to rounding)
    _same(result, wbik.Solver(stack, "daqp", jit=False, **options).step(conf, DT), "daqp", 1e-7)


def _ur5_stack():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    hand = wbik.FrameTask(robot.frame("end_effectors"))
    hand.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return robot, conf, hand, wbik.Stack([[hand, posture]])


def test_settings_changed_between_steps_are_the_reference_ones(calls):
    """The damping changed while a step took the general path (an acceleration limit added
    to the stack's limits for that step), then changed back; ``polish`` turned off: each step
    is the reference's, and the native level QP serves only polished ProxQP."""
    robot, conf, hand, stack = _ur5_stack()
    native_solver, reference = (
        wbik.Solver(stack, "proxqp"), wbik.Solver(stack, "proxqp", jit=False)
    )  # fmt: skip
    p0 = hand.target.translation.copy()
    plan = [(1e-12, False), (1e-2, True), (1e-12, False), (1e-2, False), (1e-12, False)]
    for i, (damping, accel) in enumerate(plan):
        hand.set_target(pin.SE3(hand.target.rotation, p0 + [0.0, 0.01 * (i + 1), 0.0]))
        for solver in (native_solver, reference):
            solver.damping = damping
        if accel:
            stack.limits.append(wbik.AccelerationLimits(1e3))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        if accel:
            stack.limits.pop()
        _same(a, b, f"step {i} (damping {damping})")
        conf.integrate_inplace(b.velocity, DT)
    for solver in (native_solver, reference):
        solver.polish = False
    hand.set_target(pin.SE3(hand.target.rotation, p0 + [0.5, 0.3, 0.0]))  # out of reach: QP
    a = native_solver.step(conf, DT)
    assert a.levels[-1].method == "qp"
    assert a.levels[-1].qp_status != compiled.NATIVE_QP_STATUS


def test_a_report_read_later_keeps_its_step(calls):
    """A refined step's report read after a hard task's gain changed and after further steps:
    the same residuals (the feet's measured at q + dq) as read at once."""
    conf, feet, hand, stack = _feet_hard("talos")
    solver = wbik.Solver(stack)
    hand.set_target(hand.target + [0.0, 0.02, 0.0])
    first = solver.step(conf, DT)
    at_once = wbik.Solver(stack).step(conf, DT).tasks  # the same step, read at once
    feet[0].gain = 0.0
    for _ in range(3):
        conf.integrate_inplace(solver.step(conf, DT).velocity, DT)
    assert calls[0][1] & StepFlag.REFINED
    assert first.tasks.keys() == at_once.keys()
    for name, rep in at_once.items():
        assert (first.tasks[name].residual, first.tasks[name].held) == (rep.residual, rep.held)


@pytest.mark.parametrize("smoothing", [True, False])
def test_a_large_step_is_the_reference_one(smoothing, calls):
    """dt = 0.5 s with the hand sent 0.5 m away and back: the velocity limits bind (with the
    default smoothing rule 3 keeps the step in closed form; without it the native QP takes the
    level); the step is the exact reference's (NumPy cascade, DAQP), its weighted cost to
    1e-9."""
    robot, conf, hand, stack = _ur5_stack()
    native_solver = wbik.Solver(stack, smoothing=smoothing)
    reference = wbik.Solver(stack, "daqp", jit=False, smoothing=smoothing)
    p0 = hand.target.translation.copy()
    dt = 0.5
    natively = 0
    for i in range(6):
        offset = [0.5, 0.3, -0.2] if i % 2 == 0 else [-0.3, -0.4, 0.1]
        hand.set_target(pin.SE3(hand.target.rotation, p0 + offset))
        a = native_solver.step(conf, dt)
        b = reference.step(conf, dt)
        _same(a, b, f"step {i}", 1e-7)
        cost_a, cost_b = (_weighted_cost(r, stack.levels[-1]) for r in (a, b))
        assert abs(cost_a - cost_b) <= 1e-9 * max(cost_b, 1e-12), (i, cost_a, cost_b)
        natively += a.levels[-1].qp_status == compiled.NATIVE_QP_STATUS
        conf.integrate_inplace(b.velocity, dt)
    assert natively >= (0 if smoothing else 3), natively


class _BrokenPosition(wbik.PositionTask):
    """A task whose Python rows come out NaN (its target is set past the checks)."""


def test_a_python_task_with_non_finite_rows_is_named(calls):
    """A Python task's NaN rows beside native ones: the native path and the reference both
    refuse the step, naming the task, rather than return NaN or a step whose level QP failed
    on them."""
    robot, conf, hand, _ = _ur5_stack()
    broken = _BrokenPosition(robot.frame("end_effectors"), name="broken")
    broken.target = np.full(3, np.nan)  # as a buggy user task would leave it
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack([[hand, broken, posture]])
    for jit in (True, False):
        with pytest.raises(wbik.InvalidInputError, match="'broken' produced non-finite rows"):
            wbik.Solver(stack, jit=jit).step(conf, DT)
    assert calls, "the native step did not run"


def _upper_level_case(case: str):
    """A stack whose level above the last needs its QP most steps, and the hand's target."""
    if case == "ur5-hand-above-posture":
        robot = wbik.load_robot("ur5")
        conf = wbik.Configuration(robot)
        hand = wbik.PositionTask(robot.frame("end_effectors"))
        posture = wbik.PostureTask(cost=0.1)
        posture.set_target(robot.q_ref)
        stack = wbik.Stack([[hand], [posture]])
        start = conf.frame_pose(hand.frame).translation + [0.3, 0.3, -0.4]
        return conf, stack, hand, start
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    polygon = wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    torso = wbik.OrientationTask(robot.frame("torso"))
    torso.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=feet, levels=[[polygon, hand], [torso], [posture]])
    # far forward and low: the CoM follows the hand to the polygon's front edge
    start = conf.frame_pose(hand.frame).translation + [0.6, 0.0, -0.5]
    return conf, stack, hand, start


@pytest.mark.parametrize("smoothing", [False, True])
def test_a_level_above_the_last_is_solved_natively(smoothing):
    """The level QP of any level runs natively: a hand level above a posture level, stopped by
    the box (UR5). Each step is the exact reference's (the NumPy cascade with DAQP), the hand
    level's cost too. With smoothing, rule 3 mostly damps the hand level into the box instead:
    the QPs that remain are the posture's (native too)."""
    conf, stack, hand, start = _upper_level_case("ur5-hand-above-posture")
    native_solver = wbik.Solver(stack, "proxqp", smoothing=smoothing)
    reference = wbik.Solver(stack, "daqp", jit=False, smoothing=smoothing)
    upper, anywhere = 0, 0
    for i in range(60):
        t = i * DT
        hand.set_target(_circle(start, t))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        _same(a, b, f"step {i}", 1e-7)
        cost_a, cost_b = (_weighted_cost(r, [hand]) for r in (a, b))
        assert abs(cost_a - cost_b) <= 1e-9 * max(cost_b, 1e-12), (i, cost_a, cost_b)
        native_levels = [info.qp_status == compiled.NATIVE_QP_STATUS for info in a.levels]
        upper += native_levels[1]  # the hand's level (level 0: the hard one, empty)
        anywhere += any(native_levels)
        conf.integrate_inplace(b.velocity, DT)
    # measured: 41 and 52 steps of 60 without smoothing, 2 and 60 with it
    assert (anywhere if smoothing else upper) >= 20, (upper, anywhere)


def test_a_level_with_its_own_inequalities_is_solved_natively():
    """TALOS's 4 levels, the hand pulling the CoM onto its support polygon's edge: the hand's
    level QP runs natively with the polygon's rows (the level's own inequalities) relaxed by
    slacks, and its answer is as optimal as the exact reference's (the NumPy cascade with
    DAQP): every level's weighted residual (the hand's level: the hand's and the polygon's
    slacks) agrees to 1e-6, the status too (the hard feet hold).

    The hand level holds 3 rows in 26 free directions: its QP is flat along the other 23 but
    for the 1e-12 damping floor, so two certified optima lie apart there (by up to 2.6e-4
    rad/s over this motion: exactly as far as Python's polished ProxQP is from DAQP, measured),
    and the joints at their limits below may differ: the velocities are compared to 1e-3."""
    conf, stack, hand, start = _upper_level_case("talos-4-levels")
    # (each solver its own tasks: a support polygon caches its half-planes, and the two paths
    # must each keep theirs from their own steps)
    _conf, ref_stack, ref_hand, _start = _upper_level_case("talos-4-levels")
    native_solver = wbik.Solver(stack, "proxqp", smoothing=False)
    reference = wbik.Solver(ref_stack, "daqp", jit=False, smoothing=False)
    polygon = stack.levels[1][0]
    upper, edge = 0, 0
    for i in range(60):
        t = i * DT
        for task in (hand, ref_hand):
            task.set_target(_circle(start, t))
        a = native_solver.step(conf, DT)
        b = reference.step(conf, DT)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-3, err_msg=str(i))
        assert a.status == b.status == "ok", (i, a.violated, b.violated)
        # every level's weighted residual (the polygon's: its excess over the band, what its
        # slacks take), to 1e-6 (measured worst: 3.8e-7, the posture's below the flat levels)
        costs = zip(_level_costs(stack, conf, a.dq), _level_costs(ref_stack, conf, b.dq))
        for k, (ca, cb) in enumerate(costs):
            assert abs(ca - cb) <= 1e-6 * cb + 1e-11, (i, k, ca, cb)
        J, _lo, hi, _cost = polygon.compute_rows(conf, DT)
        edge += bool(np.any(J @ a.dq >= hi - 1e-9))  # the CoM on the polygon's edge (or out)
        upper += a.levels[1].qp_status == compiled.NATIVE_QP_STATUS
        conf.integrate_inplace(b.velocity, DT)
    assert upper >= 20, upper
    assert edge >= 10, edge


def _level_costs(stack: wbik.Stack, conf: wbik.Configuration, dq: np.ndarray) -> list[float]:
    """Each level's weighted residual at ``dq``, from the tasks' own rows: ``|cost (J dq -
    target)|^2`` for an equality, the cost-weighted excess over its band for an inequality."""
    costs = []
    for level in stack.levels:
        total = 0.0
        for task in level:
            J, lo, hi, cost = task.compute_rows(conf, DT)
            c = J @ dq
            miss = np.maximum(lo - c, 0.0) + np.maximum(c - hi, 0.0)
            total += float(np.sum((cost * miss) ** 2))
        costs.append(total)
    return costs


@pytest.mark.parametrize("smoothing", [False, True])
def test_random_stacks_native_level_qps_are_lexicographic_optima(smoothing):
    """On the random stacks (most need QPs at some level), the native step with ProxQP reaches
    the same lexicographic optimum as the reference: every level's weighted residual agrees,
    whatever point of a flat optimum each picked (measured worst: 2.9e-7 of the level's), and
    the status too; 45 of the 50 stacks take a native QP. Without smoothing the reference is
    exact (the NumPy cascade with DAQP). Smoothing's damping depends on the residual a level
    starts from, so where a level above has a flat optimum it differs between two optimal
    points: with it the reference is the NumPy cascade with the same ProxQP."""
    native_qps = 0
    for seed in range(N_STACKS):
        robot, stack, conf, dt = build_case(seed)
        a = wbik.Solver(stack, "proxqp", smoothing=smoothing).step(conf, dt)
        backend = "proxqp" if smoothing else "daqp"
        b = wbik.Solver(stack, backend, jit=False, smoothing=smoothing).step(conf, dt)
        assert a.status == b.status, (seed, a.violated, b.violated)
        costs = zip(_level_costs(stack, conf, a.dq), _level_costs(stack, conf, b.dq))
        for k, (ca, cb) in enumerate(costs):
            assert abs(ca - cb) <= 1e-6 * cb + 1e-12, (seed, k, ca, cb)
        native_qps += any(info.qp_status == compiled.NATIVE_QP_STATUS for info in a.levels)
    assert native_qps >= 40, native_qps


@pytest.mark.parametrize("dt", [DT, 0.5])
def test_native_level_qps_from_a_start_outside_the_limits(dt):
    """A joint 0.05 rad beyond its upper limit at the start, the hand level above the posture
    stopped by the box (and a large dt): the native level QPs reach the exact reference's
    optimum (every level's weighted residual to 1e-9), with its status at every step, and never
    a non-finite velocity."""
    conf, stack, hand, start = _upper_level_case("ur5-hand-above-posture")
    _conf, ref_stack, ref_hand, _start = _upper_level_case("ur5-hand-above-posture")
    robot = conf.robot
    q = conf.q.copy()
    q[robot.limited_q[1]] = robot.upper[1] + 0.05
    conf.update(q)
    native_solver = wbik.Solver(stack, "proxqp")
    reference = wbik.Solver(ref_stack, "daqp", jit=False)
    natively = 0
    for i in range(30):
        for task in (hand, ref_hand):
            task.set_target(_circle(start, i * DT))
        a, b = native_solver.step(conf, dt), reference.step(conf, dt)
        assert np.isfinite(a.velocity).all(), i
        assert (a.status, a.violated) == (b.status, b.violated), i
        costs = zip(_level_costs(stack, conf, a.dq), _level_costs(ref_stack, conf, b.dq))
        for k, (ca, cb) in enumerate(costs):
            assert abs(ca - cb) <= 1e-9 * cb + 1e-12, (i, k, ca, cb)
        natively += any(info.qp_status == compiled.NATIVE_QP_STATUS for info in a.levels)
        conf.integrate_inplace(b.velocity, dt)
    if dt == DT:  # measured: 30 of 30 steps (at 0.5 s none: the closed forms hold)
        assert natively >= 20, natively
