"""The smoothing rules (:class:`wbik.Smoothing`, ``wbik.cascade.smoothing``): zero away from
singularities and saturation, bounded at a singularity, and rid of the velocity reversals of
the chattering stack of issue #18, against the undamped cascade (``smoothing=False``) run in
the same test and an SVD computed here."""

from __future__ import annotations

import copy

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.cascade.smoothing import Smoothing, reversed_between_bounds

DT = 0.01


def _talos_circle(robot, conf, ahead):
    """Issue #18's stack: feet hard; CoM and left hand on a 5 cm circle at 0.5 Hz, ``ahead``
    metres in front of the reference hand (reached in 0.5 s); torso, right hand, posture."""
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    hand = wbik.PositionTask("gripper_left_joint")
    start = conf.frame_pose("gripper_left_joint").translation.copy()
    torso = wbik.OrientationTask("torso_2_link")
    torso.set_target_from_configuration(conf)
    right = wbik.PositionTask("gripper_right_joint")
    right.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=feet, levels=[[com, hand], [torso, right, posture]])

    def target(t):
        w = 2 * np.pi * 0.5
        ramp = min(t / 0.5, 1.0) * np.array([ahead, 0.0, 0.0])
        return start + ramp + 0.05 * np.array([0.0, np.cos(w * t) - 1.0, np.sin(w * t)])

    return stack, hand, target


def _actuated(robot, V):
    return V[:, np.asarray(robot.limited_v)]


def _reversal_steps(robot, V):
    """Share of steps in which a joint goes from one velocity limit to the opposite one."""
    idx = np.asarray(robot.limited_v)
    V = V[:, idx]
    vmax = robot.velocity_limit[idx] * (1 - 1e-6)
    high, low = V >= vmax, V <= -vmax
    return float(((high[1:] & low[:-1]) | (low[1:] & high[:-1])).any(axis=1).mean())


def _run(robot, ahead, smoothing, steps=200):
    conf = wbik.Configuration(robot)
    stack, hand, target = _talos_circle(robot, conf, ahead)
    solver = wbik.Solver(stack, qp="daqp", smoothing=smoothing)
    V, errors, infos = [], [], []
    for i in range(steps):
        hand.set_target(target(i * DT))
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
        V.append(res.velocity.copy())
        errors.append(float(np.linalg.norm(hand.compute_error(conf))))
        infos.append(res.levels)
    return np.array(V), np.array(errors), infos


@pytest.fixture(scope="module")
def talos():
    return wbik.load_robot("talos")


def test_the_chattering_stack_no_longer_reverses(talos):
    """Issue #18's case: undamped, joints flip between opposite velocity limits on most steps;
    with the default smoothing on fewer than 1 % of them, RMS acceleration 10x lower, and the
    hand tracks at least as well."""
    V0, e0, _ = _run(talos, 0.4, smoothing=False, steps=300)
    V1, e1, _ = _run(talos, 0.4, smoothing=True, steps=300)
    assert _reversal_steps(talos, V0) > 0.3
    assert _reversal_steps(talos, V1) < 0.01
    acc0 = np.sqrt(np.mean(np.diff(_actuated(talos, V0), axis=0) ** 2))
    acc1 = np.sqrt(np.mean(np.diff(_actuated(talos, V1), axis=0) ** 2))
    assert acc1 < acc0 / 10
    assert e1[50:].mean() <= e0[50:].mean()


def _swings(robot, V):
    """Steps whose velocity reverses a joint against the previous one, in the sense of rule 3
    (a sign change by half the width of the box ``+-v_max``, on a bound before or after)."""
    idx = np.asarray(robot.limited_v)
    V = V[:, idx]
    vmax = robot.velocity_limit[idx]
    return sum(
        reversed_between_bounds(b, -vmax, vmax, a, -vmax, vmax) for a, b in zip(V[:-1], V[1:])
    )


def test_a_step_that_would_reverse_is_taken_with_rule_3_at_once():
    """The Panda driven through a shelf (the README's collision example without its
    acceleration limit): undamped, its box QP hops between vertices from the first steps on;
    with the defaults no returned step reverses a joint, because the step that would is solved
    again with rule 3 (the level reports ``trust_region``) before it is returned, and the RMS
    acceleration falls more than tenfold."""
    robot = wbik.load_robot("panda")
    runs = {}
    for smoothing in (False, True):
        conf = wbik.Configuration(robot)
        hand = wbik.PositionTask("panda_hand_tcp")
        hand.set_target(conf.frame_pose(hand.frame).translation + [0.0, 0.0, -0.35])
        shelf = wbik.Obstacle.box([0.4, 0.4, 0.02], pin.SE3(np.eye(3), np.array([0.31, 0, 0.3])))
        avoid = wbik.CollisionAvoidanceTask(
            obstacles=[shelf], security_distance=0.02, influence_distance=0.10
        )
        stack = wbik.Stack(hard=[avoid], levels=[[hand], [wbik.ManipulabilityTask(hand.frame)]])
        solver = wbik.Solver(stack, qp="daqp", smoothing=smoothing)
        V, first_trusted = [], None
        for i in range(150):
            res = solver.step(conf, DT)
            conf.integrate_inplace(res.velocity, DT)
            V.append(res.velocity.copy())
            if first_trusted is None and any(info.trust_region for info in res.levels):
                first_trusted = i
        runs[smoothing] = np.array(V), first_trusted
    (V0, _), (V1, first) = runs[False], runs[True]
    assert _swings(robot, V0) >= 5
    assert _swings(robot, V1) == 0
    # Rule 3 acted on the very step whose undamped answer was the first reversal.
    first_reversal = next(k + 1 for k in range(len(V0) - 1) if _swings(robot, V0[k : k + 2]))
    assert first == first_reversal
    acc0 = np.sqrt(np.mean(np.diff(_actuated(robot, V0), axis=0) ** 2))
    acc1 = np.sqrt(np.mean(np.diff(_actuated(robot, V1), axis=0) ** 2))
    assert acc1 < acc0 / 10


def test_away_from_singularities_and_limits_the_step_is_the_undamped_one():
    """UR5 tracking a 10 cm circle (level 1) with a posture below: no level is near a
    singularity nor saturated, so every step equals the undamped cascade's to 1e-9, and the
    report says no damping was added (the native path, then the NumPy reference)."""
    robot = wbik.load_robot("ur5")
    for jit in (True, False):
        confs = [wbik.Configuration(robot) for _ in range(2)]
        tool = robot.frame("end_effectors")
        tasks = []
        for _ in confs:
            hand = wbik.PositionTask(tool)
            posture = wbik.PostureTask(cost=0.1)
            posture.set_target(robot.q_ref)
            tasks.append((hand, wbik.Stack(levels=[[hand], [posture]])))
        start = confs[0].frame_pose(tool).translation.copy()
        damped = wbik.Solver(tasks[0][1], jit=jit)
        plain = wbik.Solver(tasks[1][1], jit=jit, smoothing=False)
        for i in range(150):
            t = i * DT
            goal = start + 0.1 * np.array([np.cos(np.pi * t) - 1.0, np.sin(np.pi * t), 0.0])
            for hand, _ in tasks:
                hand.set_target(goal)
            a = damped.step(confs[0], DT)
            b = plain.step(confs[1], DT)
            assert all(info.damping == 0.0 for info in a.levels), a.levels
            assert a.levels[1].sigma_min is not None and a.levels[1].sigma_min >= 0.05
            np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-9)
            for conf in confs:
                conf.integrate_inplace(a.velocity, DT)


def test_reported_sigma_min_is_the_projected_singular_value():
    """A one-level position task on UR5: ``sigma_min`` is the smallest singular value of its
    weighted Jacobian over its cost (SVD here), from the native path and the NumPy one."""
    robot = wbik.load_robot("ur5")
    rng = np.random.default_rng(3)
    tool = robot.frame("end_effectors")
    for _ in range(5):
        conf = wbik.Configuration(robot, robot.random_configuration(rng))
        hand = wbik.PositionTask(tool, cost=[2.0, 2.0, 1.0])
        hand.set_target(conf.frame_pose(tool).translation + [0.01, 0.0, 0.0])
        hand.bind(robot)
        J = hand.compute_error_and_jacobian(conf)[1]
        expected = np.linalg.svd(np.diag([2.0, 2.0, 1.0]) @ J, compute_uv=False).min() / 2.0
        for jit in (True, False):
            res = wbik.Solver(wbik.Stack(levels=[[hand]], limits=[]), jit=jit).step(conf, DT)
            assert res.levels[1].sigma_min == pytest.approx(expected, rel=1e-9), jit


#: A UR5 configuration whose tool-position Jacobian is singular (elbow straight, the wrist
#: placing tool0 on the shoulder-elbow line), found by minimising its smallest singular value.
UR5_SINGULAR = np.array([0.0, -1.269756, 0.0, -2.276241, -1.367649, 0.0])


@pytest.mark.parametrize("elbow", [0.0, 1e-3])
def test_at_a_singularity_the_step_is_bounded_and_the_error_decreases(elbow):
    """At (0.0) and near (1e-3 rad) a singularity of the UR5 tool position: the step stays
    bounded, the error decreases, and near it the damping is the documented
    ``w^2 f max(eps^2, |r/w|^2)`` where the undamped least squares' step is many times larger."""
    robot = wbik.load_robot("ur5")
    q = UR5_SINGULAR.copy()
    q[2] = elbow
    conf = wbik.Configuration(robot, q)
    tool = robot.frame("end_effectors")
    hand = wbik.PositionTask(tool)
    hand.set_target(conf.frame_pose(tool).translation + np.array([0.02, 0.03, -0.02]))
    hand.bind(robot)
    stack = wbik.Stack(levels=[[hand]], limits=[])
    e0 = float(np.linalg.norm(hand.compute_error(conf)))
    res = wbik.Solver(stack).step(conf, 1.0)
    plain = wbik.Solver(stack, smoothing=False).step(conf, 1.0)
    after = wbik.Configuration(robot, conf.integrate(res.velocity, 1.0))
    assert float(np.linalg.norm(hand.compute_error(after))) < e0
    assert np.abs(res.dq).max() < 0.5
    if elbow:
        J = hand.compute_error_and_jacobian(conf)[1]
        sigma = np.linalg.svd(J, compute_uv=False).min()
        info = res.levels[1]
        eps = Smoothing().threshold
        assert 1e-6 < sigma < eps and info.sigma_min == pytest.approx(sigma, rel=1e-6)
        f = 1.0 - (sigma / eps) ** 2
        r2 = e0**2  # gain 1, cost 1: the weighted residual is the error
        assert info.damping == pytest.approx(f * max(eps**2, r2), rel=1e-9)
        assert np.abs(plain.dq).max() > 10 * np.abs(res.dq).max()


def test_copies_carry_the_smoothing_state(talos):
    """Deep copies taken while rule 3 is on step exactly as the original (DAQP is stateless).
    Rules 1 and 2 at half the default threshold leave the circle's arm chattering enough for
    rule 3 to act."""
    conf = wbik.Configuration(talos)
    stack, hand, target = _talos_circle(talos, conf, 0.4)
    solver = wbik.Solver(stack, qp="daqp", smoothing=Smoothing(threshold=0.05))
    for i in range(60):
        hand.set_target(target(i * DT))
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
    assert any(info.trust_region for info in res.levels)  # rule 3 acts at the copy
    twin_solver, twin_conf = copy.deepcopy((solver, conf))
    twin_hand = next(t for t in twin_solver.stack.tasks if t.name == hand.name)
    trusted = 0
    for i in range(60, 80):
        hand.set_target(target(i * DT))
        twin_hand.set_target(target(i * DT))
        a, b = solver.step(conf, DT), twin_solver.step(twin_conf, DT)
        trusted += any(info.trust_region for info in a.levels)
        np.testing.assert_array_equal(a.velocity, b.velocity)
        conf.integrate_inplace(a.velocity, DT)
        twin_conf.integrate_inplace(b.velocity, DT)
    assert trusted > 0  # the copies were taken with rule 3 on


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(threshold=-1.0), "threshold"),
        (dict(null_space=float("nan")), "null_space"),
        (dict(trust_region="sometimes"), "trust_region"),
        (dict(release=0), "release"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(wbik.InvalidInputError, match=match):
        Smoothing(**kwargs)


def test_solver_rejects_a_smoothing_that_is_not_one():
    with pytest.raises(wbik.InvalidInputError, match="smoothing"):
        wbik.Solver(wbik.Stack(levels=[[wbik.PostureTask()]]), smoothing="yes")


@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_native_trust_region_is_the_reference_one(robot_name):
    """Rule 3 runs in the native closed form: step by step from the same configuration, its
    velocity is the NumPy reference's (``jit=False``), on an out-of-reach target where the
    trust region acts on most steps (``trust_region="always"``)."""
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    hand.set_target(conf.frame_pose(hand.frame).translation + [1.0, 0.3, 0.2])
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    hard = [wbik.FrameTask(f) for f in robot.frames.get("feet", [])]
    for foot in hard:
        foot.set_target_from_configuration(conf)
    smoothing = Smoothing(trust_region="always")
    stack = wbik.Stack(hard=hard, levels=[[hand], [posture]])
    native = wbik.Solver(stack, qp="daqp", smoothing=smoothing)
    reference = wbik.Solver(stack, qp="daqp", smoothing=smoothing, jit=False)
    natively_trusted = 0
    for _ in range(80):
        a = native.step(conf, DT)
        b = reference.step(conf, DT)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-9)
        natively_trusted += any(
            info.trust_region and info.method == "closed_form" for info in a.levels
        )
        conf.integrate_inplace(a.velocity, DT)
    assert natively_trusted > 20


def test_a_last_level_handed_to_its_qp_keeps_the_native_smoothing():
    """When the native closed form applies every rule to the last level and the box still
    stops it, the NumPy cascade solves that level's damped QP with the native damping (not
    worked out again): step by step from the same configuration its velocity and level report
    are the reference's (``jit=False``), on TALOS chasing a target at its velocity limits."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [
        wbik.FrameTask(f, position_cost=10.0, orientation_cost=10.0) for f in robot.frames["feet"]
    ]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    start = conf.frame_pose(hand.frame).translation + [0.3, 0.2, -0.3]
    stack = wbik.Stack([[*feet, com, hand, posture]])
    smoothing = Smoothing(trust_region="always")
    native = wbik.Solver(stack, qp="daqp", smoothing=smoothing)
    reference = wbik.Solver(stack, qp="daqp", smoothing=smoothing, jit=False)
    handed = 0
    for i in range(80):
        t = i * DT
        hand.set_target(start + 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0]))
        a = native.step(conf, DT)
        b = reference.step(conf, DT)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-8)
        la, lb_ = a.levels[-1], b.levels[-1]
        assert (la.method, la.trust_region, la.rank) == (lb_.method, lb_.trust_region, lb_.rank)
        assert la.damping == pytest.approx(lb_.damping, rel=1e-9, abs=1e-15)
        handed += la.method == "qp" and la.damping > 0.0
        conf.integrate_inplace(a.velocity, DT)
    assert handed > 20  # the case happened: damped QP levels, most steps
