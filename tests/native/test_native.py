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
def test_native_kinematics_match_pinocchio(name):
    """The model goes over as Pinocchio's binary archive (free-flyer infinite limits included):
    every frame's placement at random configurations equals Python Pinocchio's."""
    robot = cached_robot(name)
    model = robot.model
    kin = native.Kinematics(native.serialize_model(model))
    assert (kin.nq, kin.nv) == (model.nq, model.nv)
    data = model.createData()
    rng = np.random.default_rng(0)
    lo = np.clip(model.lowerPositionLimit, -np.pi, np.pi)  # free joints: huge or no limits
    hi = np.clip(model.upperPositionLimit, -np.pi, np.pi)
    for _ in range(5):
        q = pin.normalize(model, rng.uniform(lo, hi))
        kin.update(q)
        pin.framesForwardKinematics(model, data, q)
        for i in range(model.nframes):
            np.testing.assert_allclose(kin.frame_placement(i), data.oMf[i].homogeneous, atol=1e-12)


def test_native_inputs_are_checked():
    robot = cached_robot("ur5")
    kin = native.Kinematics(native.serialize_model(robot.model))
    with pytest.raises(ValueError, match="q has the wrong size"):
        kin.update(np.zeros(robot.model.nq + 1))
    with pytest.raises(ValueError, match="no such frame"):
        kin.frame_placement(robot.model.nframes)
    with pytest.raises(ValueError, match="meta"):
        native.ClosedForm(
            [2, 0, 0], 6, np.zeros((2, 0)), np.zeros((2, 0), np.int64), 1e-9, 1e-9, 1e-9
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
