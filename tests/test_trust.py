"""Every answer true: regression tests of issue 12's "wrong answers reported as right".

Each test compares wbik's step with an independent reference: SciPy's bounded least squares
(BVLS) for a level's optimum, Pinocchio's own kinematics for what a step does to a contact,
coal's distances for a collision pair, the closed form where there is one.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import D_S, Reference, box_bounds, panda_wall, wall_stack
from scipy.optimize import lsq_linear

import wbik
from wbik.qp import available_backends, make_backend
from wbik.qp.certify import certify

DT = 0.01


def _level_optimum(task, conf, lb, ub) -> float:
    """min |cost (J dq + gain e)| over the box lb <= dq <= ub, by BVLS (independent of wbik)."""
    W = task.cost[task.mask]
    J = W[:, None] * task.compute_jacobian(conf)[task.mask]
    r = -W * task.gain * task.compute_error(conf)[task.mask]
    x = lsq_linear(J, r, bounds=(lb, ub), method="bvls", tol=1e-15).x
    return float(np.linalg.norm(J @ x - r))


def _weighted_residual(task, conf, dq) -> float:
    W = task.cost[task.mask]
    J = task.compute_jacobian(conf)[task.mask]
    e = task.compute_error(conf)[task.mask]
    return float(np.linalg.norm(W * (J @ dq + task.gain * e)))


def _out_of_reach(robot_name: str):
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    tool = wbik.FrameTask(robot.frame("end_effectors"))
    target = conf.frame_pose(tool.frame).copy()
    target.translation = target.translation + np.array([2.0, 1.0, 0.5])  # metres beyond reach
    tool.set_target(target)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return robot, conf, tool, wbik.Stack(levels=[[tool], [posture]])


@pytest.mark.parametrize("robot_name", ["ur5", "panda"])
def test_default_backend_is_exact_when_velocity_limits_saturate(robot_name):
    """Item 1: ProxQP (the default, warm-started) under saturated limits gives each step's
    level-1 optimum (BVLS) and the exact active-set solver's velocity; two runs agree."""
    robot, conf, tool, stack = _out_of_reach(robot_name)
    # The exact cascade: each saturated level's box QP (the default smoothing damps them).
    default, exact, again = (
        wbik.Solver(stack, qp=qp, smoothing=False) for qp in ("proxqp", "daqp", "proxqp")
    )
    worst_obj, worst_v, worst_rerun, qp_steps = 0.0, 0.0, 0.0, 0
    for _ in range(150):
        res = default.step(conf, DT)
        ref = exact.step(conf, DT)
        rerun = again.step(conf, DT)
        lb, ub = box_bounds(robot, conf.q, DT)
        optimum = _level_optimum(tool, conf, lb, ub)
        worst_obj = max(worst_obj, abs(_weighted_residual(tool, conf, res.dq) - optimum))
        worst_v = max(worst_v, float(np.abs(res.velocity - ref.velocity).max()))
        worst_rerun = max(worst_rerun, float(np.abs(res.velocity - rerun.velocity).max()))
        qp_steps += res.levels[1].method == "qp"
        assert res.status == "ok"
        conf.integrate_inplace(ref.velocity, DT)
    assert qp_steps > 100  # the limits do saturate: the backend solved most steps
    assert worst_obj < 1e-9
    assert worst_v < 1e-6  # rad/s
    assert worst_rerun < 1e-9


def test_rank_deficient_level_is_solved_not_dropped():
    """Item 2: one orientation task on the UR5 shoulder (rank 1: only the pan joint turns it)
    moves the pan joint at its velocity limit, shortcut or not; with a posture below too."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    task = wbik.OrientationTask("shoulder_link")
    task.set_target(conf.frame_pose("shoulder_link").rotation @ pin.utils.rpyToMatrix(0, 0, 0.3))
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    v_max = robot.velocity_limit[0]
    for levels in ([[task]], [[task], [posture]]):
        for shortcut in (True, False):
            res = wbik.Solver(wbik.Stack(levels=levels), shortcut=shortcut).step(conf, DT)
            # The closed form: the z rotation asked for is 0.3 rad, the limit allows v_max dt.
            assert res.velocity[0] == pytest.approx(v_max, rel=1e-9), (levels, shortcut)
            assert np.abs(res.velocity[1:]).max() < 1e-9


def _talos_feet_and_polygon():
    """TALOS at q_ref, both feet held where they are, the CoM polygon task, a hand task and a
    posture to q_ref (the README's humanoid stack, torso aside)."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    com = wbik.CoMPolygonTask(robot.frames["feet"], foot_size=(0.2, 0.1), margin=0.02)
    hand = wbik.PositionTask("gripper_left_joint")
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return robot, conf, feet, com, hand, posture


def _talos_fast_reach(refine: bool, steps: int = 200):
    robot, conf, feet, com, hand, posture = _talos_feet_and_polygon()
    p0 = conf.frame_pose("gripper_left_joint").translation.copy()
    solver = wbik.Solver(
        wbik.Stack(hard=[*feet, com], levels=[[hand], [posture]]), contact_refinement=refine
    )
    targets = [conf.frame_pose(f.frame).copy() for f in feet]
    fids = [robot.model.getFrameId(f.frame) for f in feet]
    drift, lies = [], 0
    for i in range(steps):
        hand.set_target(p0 + 0.3 * np.array([np.cos(0.04 * i), np.sin(0.04 * i), 0.2]))
        res = solver.step(conf, 0.02)
        conf.integrate_inplace(res.velocity, 0.02)
        # Pinocchio directly: where the feet are after the step
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, conf.q)
        errs = [
            float(np.linalg.norm(pin.log6(T.actInv(data.oMf[fid])).vector))
            for T, fid in zip(targets, fids)
        ]
        drift.append(max(errs))
        if refine:
            for foot, err in zip(feet, errs):
                reported = res.tasks[foot.name].residual
                # the report is the measured error at the returned step (the targets do not
                # move, so the one-step target of a gain-1 foot is its target)
                lies += abs(reported - err) > 1e-9
                if res.status == "ok":
                    lies += err > solver.tolerance
            for t in feet:
                t.set_target(targets[feet.index(t)])
    return np.array(drift), lies


def test_contact_refinement_never_breaks_the_feet_and_reports_what_it_did():
    """Item 3: with refinement the feet drift less than without it, at every step reported
    with their measured error, and an "ok" step holds them to the solver's tolerance."""
    refined, lies = _talos_fast_reach(True)
    plain, _ = _talos_fast_reach(False)
    assert lies == 0
    assert refined.max() <= plain.max()
    assert np.median(refined) < 1e-2 * np.median(plain)


@pytest.mark.parametrize("dt", [0.1, 0.2, 0.5, 1.0])
def test_hard_collision_rows_hold_at_large_steps_or_say_so(dt):
    """Item 4: a hard collision task at large steps: every step reported "ok" keeps the pair
    at the security distance (coal's distance), or the report says it did not."""
    for gap in (0.076, 0.1, 0.15, 0.2):
        robot, conf, p0, wall = panda_wall(gap)
        stack, task = wall_stack(wall, p0 + [gap + 0.3, 0.05, -0.05], avoid=True)
        task.bind(robot)
        ref = Reference(robot, task.pairs, [wall])
        solver = wbik.Solver(stack)
        d_s = D_S
        for _ in range(4):
            res = solver.step(conf, dt)
            conf.integrate_inplace(res.velocity, dt)
            d = float(ref(conf.q).min())
            if res.status == "ok":
                # d_s holds up to the documented hold band (10 um: GJK round-off and the
                # second-order error of a step, wbik.collision)
                assert d >= d_s - 1e-5, (gap, dt, d)
            else:
                assert any(task.name in v for v in res.violated), res.violated


def _ur10_outside_limits():
    robot = wbik.load_robot("ur10")
    q = robot.q_ref.copy()
    i = int(robot.limited_q[2])
    q[i] = robot.upper[2] + 0.2  # the elbow 0.2 rad past its limit
    conf = wbik.Configuration(robot, q)
    tool = wbik.FrameTask(robot.frame("end_effectors"))
    tool.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return robot, conf, wbik.Stack(hard=[tool], levels=[[posture]])


CASADI = [b for b in available_backends() if b.startswith("casadi:")]


@pytest.mark.parametrize("qp", CASADI)
def test_casadi_answers_are_checked_before_use(qp):
    """Item 5: a UR10 started outside its limits with its tool pose hard: the only motion that
    holds the tool and moves only back in is dq = 0; every backend's step is that one (an
    answer that is not optimal or feasible goes to the fallback)."""
    _, conf, stack = _ur10_outside_limits()
    res = wbik.Solver(stack, qp=qp, shortcut=False).step(conf, DT)
    assert np.abs(res.velocity).max() < 1e-6, (qp, res.levels)
    assert res.status in ("recovering", "ok")


def test_certificate_rejects_what_it_should():
    """The KKT certificate accepts the optimum of a small box QP (closed form) and rejects a
    feasible non-optimal point, an infeasible point and wrong multipliers."""
    H = np.diag([2.0, 1.0])
    g = np.array([-4.0, 1.0])
    lb, ub = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    none = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    qp = (H, g, *none, lb, ub)
    x = np.array([1.0, -1.0])  # unconstrained optimum (2, -1) clipped: both bounds active
    assert certify(qp, x).ok
    assert certify(qp, x, (np.zeros(0), np.zeros(0), np.array([2.0, 0.0]))).ok
    assert not certify(qp, np.array([0.5, -1.0])).ok
    assert not certify(qp, np.array([1.0 + 1e-6, -1.0])).ok
    assert not certify(qp, x, (np.zeros(0), np.zeros(0), np.array([-2.0, 0.0]))).ok
    # and every backend's own answer to it passes
    for name in ("proxqp", "osqp", "daqp"):
        sol = make_backend(name).solve(*qp)
        assert sol.x is not None and np.allclose(sol.x, x, atol=1e-6), name


def test_solve_ik_success_means_inside_the_limits():
    """Item 6: a Panda start 0.2 rad past a limit, already at its target: success only once q
    is back inside its limits; no targets is an error, not a success."""
    robot = wbik.load_robot("panda")
    q0 = robot.q_ref.copy()
    q0[robot.limited_q[3]] = robot.upper[3] + 0.2
    conf = wbik.Configuration(robot, q0)
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    stack = wbik.Stack(levels=[[com]])
    out = wbik.solve_ik(robot, stack, q0, max_iterations=100)
    assert robot.within_limits(out.q, 1e-9) or not out.success
    if not out.success:
        assert out.errors["joint limits"] > 0
    assert out.success  # the CoM task leaves room to move the joint back in
    with pytest.raises(wbik.InvalidInputError, match="no targets"):
        wbik.solve_ik(robot, stack, q0, targets=[])


@pytest.mark.parametrize("qp", [b for b in CASADI if b != "casadi:qpoases"])
def test_casadi_answers_never_slide_the_feet(qp):
    """Item 5: the README's TALOS stack (feet hard, CoM polygon, hand, torso, posture) through
    CasADi plugins whose answers can violate the frozen rows: the feet do not move (Pinocchio's
    placements against the targets), because such answers are caught and re-solved."""
    robot, conf, feet, com, hand, posture = _talos_feet_and_polygon()
    hand.set_target(conf.frame_pose("gripper_left_joint").translation + [0.1, 0.0, 0.1])
    torso = wbik.OrientationTask("torso_2_link")
    torso.set_target_from_configuration(conf)
    stack = wbik.Stack(hard=feet, levels=[[com, hand], [torso], [posture]])
    # The undamped cascade: every level a CasADi QP, as measured when the test was written.
    solver = wbik.Solver(stack, qp=qp, shortcut=False, smoothing=False)
    targets = [conf.frame_pose(f.frame).copy() for f in feet]
    for _ in range(15):
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
        assert res.status == "ok", res.violated
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, conf.q)
    for foot, T in zip(feet, targets):
        fid = robot.model.getFrameId(foot.frame)
        assert np.linalg.norm(pin.log6(T.actInv(data.oMf[fid])).vector) < 1e-9


def test_a_level_without_authority_freezes_nothing():
    """Found by the property suite: a level on a fixed frame (zero Jacobian) has rank 0; it
    froze the whole free space (its damped pivots passed for full rank), so the hand level
    below it could not move. The hand's optimum must be the one without that level."""
    robot = wbik.load_robot("panda")
    q = np.array(
        [0.79363819, -0.81163996, -2.65987482, -3.02218404, 1.81527573, 3.42358853, 0.61791167]
    )
    conf = wbik.Configuration(robot, q)

    def frame_task(frame, reach):
        task = wbik.FrameTask(frame)
        pose = conf.frame_pose(frame)
        task.set_target(pose * pin.exp6(pin.Motion(np.full(6, reach))))
        return task

    def hand_objective(with_fixed_level):
        link1, hand = frame_task("panda_link1", 0.3), frame_task("panda_hand", 0.05)
        levels = (
            [[link1], [frame_task("panda_link0", 0.1)], [hand]]
            if with_fixed_level
            else [[link1], [hand]]
        )
        res = wbik.Solver(wbik.Stack(levels=levels), qp="daqp").step(conf, 0.1)
        return _weighted_residual(hand, conf, res.dq), res

    with_fixed, res = hand_objective(True)
    without, _ = hand_objective(False)
    assert res.levels[2].rank == 0
    assert with_fixed == pytest.approx(without, rel=1e-9, abs=1e-12)


def test_violations_are_typed_records():
    """A start outside a joint limit and two conflicting hard tasks: the report's records say
    which kind each entry is (no message parsing), and ``violated`` gives their messages."""
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    q[robot.limited_q[1]] = robot.upper[1] + 0.1
    conf = wbik.Configuration(robot, q)
    here = conf.frame_pose("tool0").translation
    a, b = wbik.PositionTask("tool0", name="here"), wbik.PositionTask("tool0", name="there")
    a.set_target(here)
    b.set_target(here + [0.05, 0.0, 0.0])
    res = wbik.Solver(wbik.Stack(hard=[a, b], levels=[])).step(conf, DT)
    kinds = {v.name: v.kind for v in res.violations}
    joint = robot.model.names[int(np.flatnonzero(robot.model.idx_qs == robot.limited_q[1])[0])]
    assert kinds[f"joint limit {joint}"] is wbik.ViolationKind.START_OUTSIDE
    assert kinds[f"joint limit {joint}"].about_start
    assert {kinds["here"], kinds["there"]} == {wbik.ViolationKind.NOT_HELD}
    assert res.status == "infeasible"
    assert res.violated == [str(v) for v in res.violations]
    assert f"joint limit {joint} (start outside, moving back)" in res.violated
