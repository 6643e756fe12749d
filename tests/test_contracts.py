"""Direct tests of two pieces that only had indirect ones: each task's placement-only error
(the refinement's fast path) and the writers of the default joint box.

References, independent of the code under test:

* ``placement_error``: the frame placement from Pinocchio on fresh data
  (``pin.forwardKinematics`` then ``pin.updateFramePlacements``), the error as the task docs
  define it (``pin.log6`` of the relative placement, the position difference, ``pin.log3`` of
  the relative rotation), checked also through ``exp`` (the target moved by the error is the
  frame), the posture error through ``pin.integrate`` (a posture reached by ``v`` from the
  target has error ``v``), and central finite differences of the error along
  ``pin.integrate`` directions against the task's Jacobian (the refinement's Gauss-Newton
  step pairs the two).
* ``write_default_pair``: the joint box worked out per coordinate from Pinocchio's model
  limits (``lowerPositionLimit``, ``upperPositionLimit``, ``velocityLimit``) for a step that
  only the position limits bound, one that only the velocity limits bound, and joints outside
  their limits; and the generic path (each limit's ``apply``) equal to it, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.limits import JointLimits, VelocityLimits, write_default_pair
from wbik.violations import Violation, ViolationKind


def _random_configurations(robot, n, seed):
    rng = np.random.default_rng(seed)
    return [robot.random_configuration(rng) for _ in range(n)]


@pytest.mark.parametrize("kind", ["frame", "position", "orientation"])
@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_placement_error_is_the_task_error_from_placements_alone(robot_name, kind):
    """After a placements-only update (no Jacobians), ``placement_error`` equals the full
    ``compute_error`` at the same q, for each frame task kind."""
    robot = wbik.load_robot(robot_name)
    frame = robot.frame("end_effectors")
    make = {"frame": wbik.FrameTask, "position": wbik.PositionTask,
            "orientation": wbik.OrientationTask}[kind]  # fmt: skip
    task = make(frame)
    start = wbik.Configuration(robot)
    target = start.frame_pose(frame) * pin.exp6(pin.Motion(np.full(6, 0.2)))
    task.set_target(target.translation if kind == "position" else target)
    task.bind(robot)
    fast = wbik.Configuration(robot)
    for q in _random_configurations(robot, 5, 1):
        full = wbik.Configuration(robot, q)
        fast.update_placements(q)
        np.testing.assert_allclose(task.placement_error(fast), task.compute_error(full), atol=1e-12)


def test_a_subclass_with_its_own_error_has_no_placement_error():
    """A subclass that redefines the error must not inherit the parent's fast path."""

    class Offset(wbik.PositionTask):
        def compute_error_and_jacobian(self, configuration):
            e, J = super().compute_error_and_jacobian(configuration)
            return e + 1.0, J

    robot = wbik.load_robot("ur5")
    task = Offset("tool0")
    task.set_target(np.zeros(3))
    task.bind(robot)
    assert task.placement_error(wbik.Configuration(robot)) is None


@pytest.mark.parametrize("robot_name", ["panda", "tiago", "talos"])
def test_default_box_writers_agree_with_the_formula(robot_name):
    """``write_default_pair`` (one pass), the two limits applied one after the other, and the
    compiled box of a solver step all give the documented box

        max(q_min - q, -v_max dt) <= dq <= min(q_max - q, v_max dt), clipped to admit 0,

    also from starts outside the limits."""
    robot = wbik.load_robot(robot_name)
    rng = np.random.default_rng(7)
    pair = (JointLimits(margin=0.01), VelocityLimits(scale=0.5))
    dt = 0.05
    for trial in range(6):
        q = robot.random_configuration(rng)
        if trial % 2 and robot.limited_q.size:  # one joint 0.1 rad past its upper limit
            i = int(rng.integers(robot.limited_q.size))
            q[robot.limited_q[i]] = robot.upper[i] + 0.1
        conf = wbik.Configuration(robot, q)
        # the formula, written out here
        vmax = robot.velocity_limit * 0.5 * dt
        lo_ref, hi_ref = -vmax.copy(), vmax.copy()
        qs = q[robot.limited_q]
        lo_pos = np.minimum(robot.lower + 0.01 - qs, 0.0)
        hi_pos = np.maximum(robot.upper - 0.01 - qs, 0.0)
        lo_ref[robot.limited_v] = np.maximum(lo_ref[robot.limited_v], lo_pos)
        hi_ref[robot.limited_v] = np.minimum(hi_ref[robot.limited_v], hi_pos)
        one_pass = (np.empty(robot.nv), np.empty(robot.nv))
        write_default_pair(conf, dt, pair, *one_pass, [])
        apart = (np.full(robot.nv, -np.inf), np.full(robot.nv, np.inf))
        for limit in pair:
            limit.apply(conf, dt, *apart, None, [])
        for lb, ub in (one_pass, apart):
            np.testing.assert_allclose(lb, lo_ref, rtol=0, atol=1e-15)
            np.testing.assert_allclose(ub, hi_ref, rtol=0, atol=1e-15)
        # the compiled path writes the same box: its step (a posture far away, so that the
        # box binds) stays inside it and reaches it
        posture = wbik.PostureTask()
        posture.set_target(robot.random_configuration(rng))
        stack = wbik.Stack(levels=[[posture]], limits=list(pair))
        for jit in (True, False):
            res = wbik.Solver(stack, jit=jit).step(conf, dt)
            assert np.all(res.dq >= lo_ref - 1e-15) and np.all(res.dq <= hi_ref + 1e-15), jit
        jitted = wbik.Solver(stack, jit=True).step(conf, dt)
        plain = wbik.Solver(stack, jit=False).step(conf, dt)
        np.testing.assert_allclose(jitted.dq, plain.dq, atol=1e-12)


def test_a_subclass_with_its_own_error_gets_the_generic_rows():
    """The rows a solver writes for a subclass that redefines the error are that error's rows
    (the parent's in-place fast path is not inherited), and equal ``compute_rows``."""

    class Offset(wbik.PositionTask):
        def compute_error_and_jacobian(self, configuration):
            e, J = super().compute_error_and_jacobian(configuration)
            return e + np.array([0.1, 0.0, 0.0]), J

    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    plain, offset = wbik.PositionTask("tool0", name="plain"), Offset("tool0", name="offset")
    for task in (plain, offset):
        task.set_target(conf.frame_pose("tool0").translation)
        task.bind(robot)
    assert Offset.fill_rows is wbik.Task.fill_rows
    assert wbik.PositionTask.fill_rows is not wbik.Task.fill_rows
    J, lo = np.empty((3, robot.nv)), np.empty(3)
    offset.fill_rows(conf, 0.01, J, lo, lo)
    J_ref, lo_ref, _, _ = offset.compute_rows(conf, 0.01)
    np.testing.assert_array_equal(J, J_ref)
    np.testing.assert_array_equal(lo, lo_ref)
    np.testing.assert_allclose(lo, [-0.1, 0.0, 0.0], atol=1e-15)  # -gain * (0 + offset)
    # and a solver steps on the offset error: the tool moves -0.1 m along x
    res = wbik.Solver(wbik.Stack(levels=[[offset]], limits=[])).step(conf, 0.01)
    J_pos = offset.compute_jacobian(conf)
    np.testing.assert_allclose(J_pos @ res.dq, [-0.1, 0.0, 0.0], atol=1e-9)


# ------------------------------------------------------------------ placement_error, referenced


def _fresh_placement(robot, q, frame):
    """``oMf`` of ``frame`` at ``q`` by Pinocchio on fresh data."""
    model = robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return pin.SE3(data.oMf[model.getFrameId(frame)])


def _frame_tasks(robot, frame, rng):
    """A frame, a position and an orientation task on ``frame``, with one target pose ~0.3 m
    and ~0.6 rad away from the frame's reference pose, bound to ``robot``."""
    start = _fresh_placement(robot, robot.q_ref, frame)
    target = start * pin.exp6(pin.Motion(rng.uniform(-0.3, 0.3, 6)))
    tasks = wbik.FrameTask(frame), wbik.PositionTask(frame), wbik.OrientationTask(frame)
    for task in tasks:
        task.set_target(target)
        task.bind(robot)
    return target, tasks


@pytest.mark.parametrize("robot_name", ["ur5", "panda", "talos"])
def test_frame_placement_errors_are_pinocchios_logs_of_the_relative_placement(robot_name):
    """FrameTask: ``log6(T_target^-1 T_frame)``; PositionTask: ``p_frame - p_target``;
    OrientationTask: ``log3(R_target^T R_frame)``; each from the placements alone (a
    placements-only update) and equal to the reference from fresh forward kinematics, and
    the target moved by ``exp`` of the error is the frame."""
    robot = wbik.load_robot(robot_name)
    frame = robot.frame("end_effectors")
    rng = np.random.default_rng(3)
    target, (frame_task, position, orientation) = _frame_tasks(robot, frame, rng)
    conf = wbik.Configuration(robot)
    for q in _random_configurations(robot, 6, 4):
        conf.update_placements(q)
        T = _fresh_placement(robot, q, frame)
        e6 = frame_task.placement_error(conf)
        np.testing.assert_allclose(e6, pin.log6(target.actInv(T)).vector, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            (target * pin.exp6(pin.Motion(e6))).homogeneous, T.homogeneous, rtol=0, atol=1e-9
        )
        e3 = position.placement_error(conf)
        np.testing.assert_allclose(e3, T.translation - target.translation, rtol=0, atol=1e-12)
        r3 = orientation.placement_error(conf)
        np.testing.assert_allclose(r3, pin.log3(target.rotation.T @ T.rotation), rtol=0, atol=1e-12)
        np.testing.assert_allclose(target.rotation @ pin.exp3(r3), T.rotation, rtol=0, atol=1e-9)
        # the orientation task's error is the frame task's angular part (same relative pose)
        np.testing.assert_allclose(r3, e6[3:], rtol=0, atol=1e-9)


@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_placement_errors_change_as_the_task_jacobians_say(robot_name):
    """Central finite differences of ``placement_error`` along ``pin.integrate`` directions
    (each perturbed q a placements-only update) equal ``J @ direction`` with the task's own
    Jacobian at q, for each frame task kind and the posture task: the error the refinement
    reads is the one whose rows the step solved."""
    robot = wbik.load_robot(robot_name)
    frame = robot.frame("end_effectors")
    rng = np.random.default_rng(5)
    _, tasks = _frame_tasks(robot, frame, rng)
    posture = wbik.PostureTask()
    posture.set_target(robot.random_configuration(rng))
    posture.bind(robot)
    h = 1e-6
    moved = wbik.Configuration(robot)
    for q in _random_configurations(robot, 3, 6):
        full = wbik.Configuration(robot, q)
        for task in (*tasks, posture):
            J = task.compute_jacobian(full)
            for _ in range(3):
                d = rng.normal(size=robot.nv)
                d /= np.linalg.norm(d)
                moved.update_placements(pin.integrate(robot.model, q, h * d))
                e_plus = task.placement_error(moved)
                moved.update_placements(pin.integrate(robot.model, q, -h * d))
                e_minus = task.placement_error(moved)
                fd = (e_plus - e_minus) / (2 * h)
                np.testing.assert_allclose(fd, J @ d, rtol=0, atol=1e-6, err_msg=task.name)


@pytest.mark.parametrize("robot_name", ["panda", "talos", "tiago"])
def test_posture_placement_error_of_a_posture_reached_from_the_target_is_that_motion(robot_name):
    """A posture reached from the target by ``v`` (``pin.integrate``) has error ``v`` on the
    task's coordinates (every non-base joint, or the named ones), from ``q`` alone; ``None``
    until a target is set."""
    robot = wbik.load_robot(robot_name)
    rng = np.random.default_rng(8)
    joints = robot.joint_names[1:] if robot.base != "fixed" else robot.joint_names
    some = joints[::2]
    for names in (None, some):
        task = wbik.PostureTask(joints=names)
        task.bind(robot)
        assert task.placement_error(wbik.Configuration(robot)) is None
        target = robot.random_configuration(rng)
        task.set_target(target)
        # the task's tangent coordinates, from the model
        cols = []
        for name in names or joints:
            j = robot.model.joints[robot.model.getJointId(name)]
            cols += range(j.idx_v, j.idx_v + j.nv)
        conf = wbik.Configuration(robot)
        for _ in range(4):
            v = rng.uniform(-0.4, 0.4, robot.nv)
            conf.update_placements(pin.integrate(robot.model, target, v))
            np.testing.assert_allclose(task.placement_error(conf), v[cols], rtol=0, atol=1e-12)


def test_a_task_without_a_fast_path_has_no_placement_error():
    """``Task.placement_error`` is ``None`` (ask for the full kinematics) unless the class
    writes one: a task defining only its error and Jacobian has none."""

    class Height(wbik.Task):
        dim = 1

        def compute_error_and_jacobian(self, configuration):
            return np.zeros(1), np.zeros((1, configuration.model.nv))

    robot = wbik.load_robot("ur5")
    task = Height()
    task.bind(robot)
    assert task.placement_error(wbik.Configuration(robot)) is None
    assert Height.placement_error is wbik.Task.placement_error


# ------------------------------------------------------------------ the default joint box


def _model_limits(robot):
    """From the Pinocchio model: ``(rows, vmax)``, ``rows`` the (idx_q, idx_v, lower, upper,
    joint name) of each non-base 1-DoF joint with finite position limits, ``vmax`` (nv,) the
    velocity limits (``inf`` where the model has none)."""
    model = robot.model
    rows = []
    first = 1 if robot.base == "fixed" else 2
    for jid in range(first, model.njoints):
        j = model.joints[jid]
        lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
        if j.nq == 1 and j.nv == 1 and abs(lo) < 1e10 and abs(hi) < 1e10 and lo < hi:
            rows.append((j.idx_q, j.idx_v, lo, hi, model.names[jid]))
    vmax = np.array(model.velocityLimit, dtype=float)
    vmax[~np.isfinite(vmax) | (vmax <= 0) | (vmax >= 1e10)] = np.inf
    return rows, vmax


def _both_writers(conf, dt, pair):
    """``(lb, ub, report)`` of ``write_default_pair``, and of the generic path (the two
    limits applied in each order from an unbounded box)."""
    nv = conf.robot.nv
    one = (np.empty(nv), np.empty(nv), [])
    write_default_pair(conf, dt, pair, *one)
    out = [one]
    for order in (pair, pair[::-1]):
        lb, ub, notes = np.full(nv, -np.inf), np.full(nv, np.inf), []
        for limit in order:
            limit.apply(conf, dt, lb, ub, None, notes)
        out.append((lb, ub, notes))
    return out


@pytest.mark.parametrize("robot_name", ["panda", "talos", "tiago"])
def test_default_box_where_only_the_position_limits_bind(robot_name):
    """Every limited joint a quarter of its range above its lower limit and a 100 s step: the
    box is the position limits over the step, ``-range/4 + margin <= dq <= 3 range/4 -
    margin``; the other coordinates get their velocity bound over dt (infinite where the
    model has none)."""
    robot = wbik.load_robot(robot_name)
    rows, vmax = _model_limits(robot)
    margin, scale, dt = 0.01, 0.5, 100.0
    q = robot.q_ref.copy()
    for iq, _, lo, hi, _ in rows:
        q[iq] = lo + 0.25 * (hi - lo)
    conf = wbik.Configuration(robot, q)
    lb_ref, ub_ref = -scale * vmax * dt, scale * vmax * dt
    for _, iv, lo, hi, _ in rows:
        assert scale * vmax[iv] * dt > hi - lo  # the velocity bound is slack here
        lb_ref[iv] = -0.25 * (hi - lo) + margin
        ub_ref[iv] = 0.75 * (hi - lo) - margin
    for lb, ub, notes in _both_writers(conf, dt, (JointLimits(margin), VelocityLimits(scale))):
        np.testing.assert_allclose(lb, lb_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ub, ub_ref, rtol=1e-12, atol=1e-12)
        assert notes == []


@pytest.mark.parametrize("robot_name", ["panda", "talos", "tiago"])
def test_default_box_where_only_the_velocity_limits_bind(robot_name):
    """Every limited joint mid-range and a 1 ms step: the box is ``|dq| <= scale v_max dt``
    on every coordinate (infinite where the model has no velocity limit)."""
    robot = wbik.load_robot(robot_name)
    rows, vmax = _model_limits(robot)
    scale, dt = 0.5, 1e-3
    q = robot.q_ref.copy()
    for iq, iv, lo, hi, _ in rows:
        q[iq] = 0.5 * (lo + hi)
        assert scale * vmax[iv] * dt < 0.5 * (hi - lo)  # the position bound is slack here
    conf = wbik.Configuration(robot, q)
    for lb, ub, notes in _both_writers(conf, dt, (JointLimits(), VelocityLimits(scale))):
        np.testing.assert_array_equal(ub, scale * vmax * dt)
        np.testing.assert_array_equal(lb, -scale * vmax * dt)
        assert notes == []


@pytest.mark.parametrize("robot_name", ["panda", "talos"])
def test_default_box_of_joints_outside_their_limits_only_moves_them_back(robot_name):
    """One joint 0.1 rad above its upper limit and one 0.1 rad below its lower: the first may
    only move down (``ub = 0``, ``lb = -v_max dt``), the second only up (``lb = 0``, ``ub =
    v_max dt``), every other joint keeps its box; both are reported by name as starting
    outside, in joint order."""
    robot = wbik.load_robot(robot_name)
    rows, vmax = _model_limits(robot)
    dt = 0.01
    q = robot.q_ref.copy()
    for iq, _, lo, hi, _ in rows:
        q[iq] = 0.5 * (lo + hi)
    (iq_a, iv_a, _, hi_a, name_a), (iq_b, iv_b, lo_b, _, name_b) = rows[1], rows[3]
    q[iq_a] = hi_a + 0.1
    q[iq_b] = lo_b - 0.1
    conf = wbik.Configuration(robot, q)
    lb_ref, ub_ref = -vmax * dt, vmax * dt
    for iq, iv, lo, hi, _ in rows:
        lb_ref[iv] = max(lb_ref[iv], min(lo - q[iq], 0.0))
        ub_ref[iv] = min(ub_ref[iv], max(hi - q[iq], 0.0))
    assert ub_ref[iv_a] == 0.0 and lb_ref[iv_a] == -vmax[iv_a] * dt
    assert lb_ref[iv_b] == 0.0 and ub_ref[iv_b] == vmax[iv_b] * dt
    expected = [
        Violation(ViolationKind.START_OUTSIDE, f"joint limit {name}")
        for name in sorted((name_a, name_b), key=robot.model.getJointId)
    ]
    for lb, ub, notes in _both_writers(conf, dt, (JointLimits(), VelocityLimits())):
        np.testing.assert_allclose(lb, lb_ref, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ub, ub_ref, rtol=0, atol=1e-15)
        assert notes == expected


@pytest.mark.parametrize("robot_name", ["panda", "talos", "tiago"])
def test_write_default_pair_is_the_generic_path_bit_for_bit(robot_name):
    """``write_default_pair`` writes exactly what the two limits' ``apply`` give from an
    unbounded box, in either order, reports included: random starts, some outside."""
    robot = wbik.load_robot(robot_name)
    rng = np.random.default_rng(9)
    pair = (JointLimits(margin=0.02), VelocityLimits(scale=0.7))
    for trial in range(8):
        q = robot.random_configuration(rng)
        if trial % 2:  # two joints past a limit
            for i in rng.choice(robot.limited_q.size, 2, replace=False):
                q[robot.limited_q[i]] = (
                    robot.upper[i] + 0.05 if trial % 4 == 1 else robot.lower[i] - 0.05
                )
        conf = wbik.Configuration(robot, q)
        dt = float(rng.choice([1e-3, 0.01, 0.1, 1.0]))
        (lb1, ub1, notes1), *generic = _both_writers(conf, dt, pair)
        for lb, ub, notes in generic:
            np.testing.assert_array_equal(lb1, lb)
            np.testing.assert_array_equal(ub1, ub)
            assert notes1 == notes
