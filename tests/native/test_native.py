"""The native core (wbik._core through wbik.native): built against the Pinocchio in use, its
model the one Python's Pinocchio holds, its inputs checked."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik import native


def test_core_is_built_against_the_installed_pinocchio():
    assert native.PINOCCHIO_VERSION == pin.__version__


@pytest.mark.parametrize("name", ["ur5", "panda", "talos", "g1", "tiago"])
def test_the_native_model_is_pythons(name):
    """The model goes over as Pinocchio's binary archive (free-flyer infinite limits, planar
    bases included): a frame task with the identity as its goal, on every fifth frame, gets the
    rows Python's Pinocchio gives at random configurations, J = Jlog6(T) J_local, lo = -log6(T)."""
    robot = cached_robot(name)
    model = robot.model
    rows = native.TaskRows(native.serialize_model(model))
    frames = list(range(1, model.nframes, 5))
    for i, fid in enumerate(frames):
        rows.set(rows.add(0, fid, 6 * i, []), 1.0, np.eye(4).ravel())
    J, lo = np.zeros((6 * len(frames), model.nv)), np.zeros(6 * len(frames))
    data = model.createData()
    rng = np.random.default_rng(0)
    low = np.clip(model.lowerPositionLimit, -np.pi, np.pi)  # free joints: huge or no limits
    high = np.clip(model.upperPositionLimit, -np.pi, np.pi)
    for _ in range(5):
        q = pin.normalize(model, rng.uniform(low, high))
        rows.fill(q, J, lo, lo)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for i, fid in enumerate(frames):
            T = data.oMf[fid]
            J_ref = pin.Jlog6(T) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
            np.testing.assert_allclose(J[6 * i : 6 * i + 6], J_ref, atol=1e-12)
            np.testing.assert_allclose(lo[6 * i : 6 * i + 6], -pin.log6(T).vector, atol=1e-12)


def test_native_inputs_are_checked():
    robot = cached_robot("ur5")
    rows = native.TaskRows(native.serialize_model(robot.model))
    with pytest.raises(ValueError, match="no such frame"):
        rows.add(0, robot.model.nframes, 0, [])
    rows.add(0, 1, 0, [])
    J, lo = np.zeros((6, robot.nv)), np.zeros(6)
    with pytest.raises(ValueError, match="q needs nq entries"):
        rows.fill(np.zeros(robot.model.nq + 1), J, lo, lo)
    with pytest.raises(ValueError, match="rows end past J"):
        rows.fill(robot.q_ref, J[:3], lo[:3], lo[:3])
    with pytest.raises(ValueError, match="meta"):
        native.ClosedForm(
            [2, 0, 0], 6, np.zeros((2, 0)), np.zeros((2, 0), np.int64), 1e-9, 1e-9, 1e-9, [0]
        )
    above = np.ones((2, 2), np.int64)
    with pytest.raises(ValueError, match="active column is out of range"):
        native.Manipulability(6, [0, 6], [0, 1], above, False, 0, 6, 1e-5)
    with pytest.raises(ValueError, match="keep must be increasing"):
        native.Manipulability(6, [0, 1], [1, 0], above, False, 0, 6, 1e-5)
    with pytest.raises(ValueError, match="rows r0"):
        native.Manipulability(6, [0, 1], [0, 1], above, False, 3, 6, 1e-5)
    manip = native.Manipulability(6, [0, 1], [0, 1], above, False, 0, 6, 1e-5)
    with pytest.raises(ValueError, match="J must be 6 x nv"):
        manip.gradient(np.zeros((6, 5)), np.zeros(2))
    with pytest.raises(ValueError, match="grad needs one entry"):
        manip.gradient(np.zeros((6, 6)), np.zeros(3))


def test_the_solver_uses_the_native_closed_form():
    """A one-level UR5 posture step is the native path's (its level, after the empty hard
    level, reported closed_form) and equals the NumPy cascade's step."""
    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    task = wbik.PostureTask()
    task.set_target(robot.q_ref + 1e-3)  # reachable within the velocity limits: no QP
    native_step = wbik.Solver(wbik.Stack([[task]])).step(conf, 0.01)
    numpy_step = wbik.Solver(wbik.Stack([[task]]), jit=False).step(conf, 0.01)
    assert [i.method for i in native_step.levels] == ["empty", "closed_form"]
    np.testing.assert_allclose(native_step.velocity, numpy_step.velocity, atol=1e-10)


def test_a_task_subclass_keeps_its_python_rows():
    """A user's subclass of a built-in task (here a frame task whose error carries a 1 mm
    offset along x) is not taken by the native rows: its own error reaches the solver, as in
    the NumPy reference, and the step differs from the plain task's by that offset."""
    from wbik.cascade.native_rows import takes_native_rows

    offset = np.array([1e-3, 0.0, 0.0, 0.0, 0.0, 0.0])

    class OffsetFrameTask(wbik.FrameTask):
        def compute_error_and_jacobian(self, configuration):
            e, J = super().compute_error_and_jacobian(configuration)
            return e + offset, J

    robot = cached_robot("ur5")
    conf = wbik.Configuration(robot)
    frame = robot.frames["end_effectors"][0]
    plain, shifted = wbik.FrameTask(frame), OffsetFrameTask(frame)
    target = conf.frame_pose(frame)
    target.translation = target.translation + np.array([0.002, 0.0, 0.001])
    for task in (plain, shifted):
        task.set_target(target)
        task.bind(robot)
    assert takes_native_rows(plain) and not takes_native_rows(shifted)
    fast = wbik.Solver(wbik.Stack([[shifted]])).step(conf, 0.01)
    ref = wbik.Solver(wbik.Stack([[shifted]]), jit=False).step(conf, 0.01)
    other = wbik.Solver(wbik.Stack([[plain]])).step(conf, 0.01)
    np.testing.assert_allclose(fast.velocity, ref.velocity, atol=1e-10)
    assert np.abs(fast.velocity - other.velocity).max() > 1e-3


def test_pose_check_agrees_with_the_python_reference():
    """The native target check (wbik.native.pose_check, which as_se3 runs every step) accepts
    and refuses the poses that wbik._checks.check_rotation_rows does: rotations perturbed
    around the 1e-6 threshold, reflections, non-finite entries."""
    from wbik._checks import ROTATION_TOL, check_rotation_rows
    from wbik.exceptions import InvalidInputError

    rng = np.random.default_rng(7)
    agree = refused = 0
    for i in range(400):
        M = pin.SE3.Random().homogeneous
        M[:3, :3] += rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-9, -5)
        if i % 50 == 0:
            M[:3, 0] *= -1.0  # a reflection
        if i % 77 == 0:
            M[1, 3] = np.nan
        code = native.pose_check(np.ascontiguousarray(M), ROTATION_TOL)
        v = M.ravel().tolist()
        try:
            if not np.isfinite(M).all():
                raise InvalidInputError("non-finite")
            check_rotation_rows(v[0:3], v[4:7], v[8:11], "M")
            ok = True
        except InvalidInputError:
            ok = False
        agree += (code == 0) == ok
        refused += not ok
    assert agree == 400 and 50 < refused < 350, (agree, refused)
