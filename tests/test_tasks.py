"""Task Jacobians against central finite differences of the task errors.

For every task type, ``task.compute_jacobian(conf)`` must equal d e(q (+) t d)/dt at t = 0 for each
tangent direction d (``pin.integrate``), estimated by central differences with a fresh
Configuration per perturbed q, at random configurations and random targets on ur5, panda, talos
and tiago.
"""

from __future__ import annotations

import zlib

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import fd_jacobian, limited_joints, random_se3_near

import wbik

ROBOTS = ("ur5", "panda", "talos", "tiago")
#: A second frame for RelativeFrameTask, on a different branch or further up the chain.
ROOT_FRAME = {
    "ur5": "forearm_link",
    "panda": "panda_link3",
    "talos": "gripper_right_joint",
    "tiago": "arm_3_link",
}
TASK_TYPES = (
    "FrameTask",
    "PositionTask",
    "OrientationTask",
    "RelativeFrameTask",
    "CoMTask",
    "PostureTask",
    "JointTask",
    "CoMPolygonTask",
)
N_CONFIGURATIONS = 3
TOL = 1e-6


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, keys)).encode()))


def _contacts(robot) -> list[str]:
    return list(robot.frames.get("feet", [robot.frame("base")]))


def make_task(kind: str, robot, conf, rng):
    """A task of ``kind`` with a random target (random cost, gain and, for bands, margin)."""
    ee = robot.frame("end_effectors")
    pose = conf.frame_pose(ee)
    far = random_se3_near(pose, rng, rng.uniform(0.0, 0.5), rng.uniform(0.0, 2.5))
    if kind == "FrameTask":
        task = wbik.FrameTask(ee, position_cost=rng.uniform(0.1, 2), orientation_cost=0.5)
        task.set_target(far)
    elif kind == "PositionTask":
        task = wbik.PositionTask(ee)
        task.set_target(far.translation)
    elif kind == "OrientationTask":
        task = wbik.OrientationTask(ee)
        task.set_target(far.rotation)
    elif kind == "RelativeFrameTask":
        root = ROOT_FRAME[robot.name]
        task = wbik.RelativeFrameTask(ee, root)
        T_rf = conf.frame_pose(root).actInv(pose)
        task.set_target(random_se3_near(T_rf, rng, rng.uniform(0.0, 0.3), rng.uniform(0.0, 2.0)))
    elif kind == "CoMTask":
        task = wbik.CoMTask()
        task.set_target(conf.com + rng.normal(scale=0.2, size=3))
    elif kind == "PostureTask":
        task = wbik.PostureTask()
        task.set_target(robot.random_configuration(rng))
    elif kind == "JointTask":
        joints = limited_joints(robot)
        pick = rng.choice(len(joints), size=min(3, len(joints)), replace=False)
        names = [wbik_joint_name(robot, joints[i][0]) for i in pick]
        task = wbik.JointTask({n: rng.uniform(-2.0, 2.0) for n in names})
    elif kind == "CoMPolygonTask":
        task = wbik.CoMPolygonTask(
            _contacts(robot),
            foot_size=(rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.15)),
            margin=rng.uniform(0.0, 0.02),
            # recompute the polygon at every q: e(q) is then the function the docstring states
            recompute_tolerance=0.0,
        )
    else:  # pragma: no cover
        raise KeyError(kind)
    task.bind(robot)
    return task


def wbik_joint_name(robot, idx_q: int) -> str:
    model = robot.model
    return next(model.names[j] for j in range(1, model.njoints) if model.joints[j].idx_q == idx_q)


@pytest.mark.parametrize("kind", TASK_TYPES)
@pytest.mark.parametrize("name", ROBOTS)
def test_jacobian_matches_finite_differences(name, kind):
    robot = wbik.load_robot(name)
    rng = _rng(name, kind)
    worst = 0.0
    for _ in range(N_CONFIGURATIONS):
        q = robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        task = make_task(kind, robot, conf, rng)
        J = task.compute_jacobian(conf)
        assert J.shape == (task.dim, robot.nv)
        if kind == "CoMPolygonTask":
            # Its rows treat the support polygon as fixed (the contacts are held by hard tasks;
            # the held case is checked below): differentiate with the polygon frozen at q.
            task.recompute_tolerance = np.inf
        J_fd = fd_jacobian(task, robot, q)
        err = np.abs(J - J_fd).max()
        worst = max(worst, err)
        assert err < TOL * max(1.0, np.abs(J_fd).max()), (
            f"{name} {task.name}: |J - J_fd| = {err:.3g} (|J_fd| = {np.abs(J_fd).max():.3g}); "
            f"worst column {int(np.argmax(np.abs(J - J_fd).max(axis=0)))}"
        )
    # the Jacobian is a derivative of compute_error, not of something else of the same shape
    assert worst < TOL


@pytest.mark.parametrize("name", ["talos", "tiago"])
def test_com_polygon_jacobian_with_contacts_held(name):
    """Along the motions that keep the contact frames still (first order), the support polygon
    does not move, and the CoMPolygonTask's rows n_i^T J_com,xy are the derivative."""
    robot = wbik.load_robot(name)
    rng = _rng("polygon-held", name)
    for _ in range(N_CONFIGURATIONS):
        q = robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        task = make_task("CoMPolygonTask", robot, conf, rng)
        Jc = np.vstack([conf.frame_jacobian(f, pin.LOCAL) for f in task.contacts])
        _, S, Vt = np.linalg.svd(Jc)
        N = Vt[np.count_nonzero(S > 1e-9 * S[0]) :].T  # motions keeping every contact still
        assert N.shape[1] >= 3
        J = task.compute_jacobian(conf) @ N
        h = 1e-6
        cols = []
        for k in range(N.shape[1]):
            ep = task.compute_error(
                wbik.Configuration(robot, pin.integrate(robot.model, q, h * N[:, k]))
            )
            em = task.compute_error(
                wbik.Configuration(robot, pin.integrate(robot.model, q, -h * N[:, k]))
            )
            cols.append((ep - em) / (2 * h))
        np.testing.assert_allclose(J, np.column_stack(cols), atol=TOL)


@pytest.mark.parametrize("name", ROBOTS)
def test_rows_are_minus_gain_error_masked(name):
    """compute_rows: J dq = -gain e on the kept axes, with the task's cost (the QP contract)."""
    robot = wbik.load_robot(name)
    rng = _rng("rows", name)
    conf = wbik.Configuration(robot, robot.random_configuration(rng))
    ee = robot.frame("end_effectors")
    mask = np.array([True, False, True, True, True, False])
    task = wbik.FrameTask(
        ee, position_cost=[1.0, 2.0, 3.0], orientation_cost=0.5, gain=0.3, mask=mask
    )
    target = random_se3_near(conf.frame_pose(ee), rng, 0.1, 0.3)
    task.set_target(target)
    J, lo, hi, cost = task.compute_rows(conf, 0.01)
    # independent error: log6 of target^-1 * frame pose, from a fresh Pinocchio data
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, conf.q)
    e = pin.log6(target.actInv(data.oMf[robot.frame_id(ee)])).vector
    np.testing.assert_allclose(lo, -0.3 * e[mask], atol=1e-12)
    np.testing.assert_allclose(hi, lo, atol=0)
    np.testing.assert_allclose(cost, np.array([1.0, 2.0, 3.0, 0.5, 0.5, 0.5])[mask])
    np.testing.assert_allclose(J, fd_jacobian(task, robot, conf.q)[mask], atol=TOL)


@pytest.mark.parametrize("kind", TASK_TYPES)
@pytest.mark.parametrize("name", ROBOTS)
def test_fill_rows_writes_what_compute_rows_returns(name, kind):
    """The in-place fill a Solver calls (fast paths for frame, position, orientation, CoM and
    posture tasks) writes the very rows of compute_rows, whose maths the tests above check."""
    robot = wbik.load_robot(name)
    rng = _rng("fill", name, kind)
    conf = wbik.Configuration(robot, robot.random_configuration(rng))
    task = make_task(kind, robot, conf, rng)
    task.gain = float(rng.uniform(0.1, 1.0))
    J, lo, hi, _ = task.compute_rows(conf, 0.01)
    J_out, lo_out = np.full(J.shape, np.nan), np.full(lo.shape, np.nan)
    hi_out = lo_out if not task.is_inequality else np.full(hi.shape, np.nan)
    task.fill_rows(conf, 0.01, J_out, lo_out, hi_out)
    np.testing.assert_allclose(J_out, J, atol=1e-15, rtol=0)
    np.testing.assert_allclose(lo_out, lo, atol=1e-15, rtol=0)
    np.testing.assert_allclose(hi_out, hi, atol=1e-15, rtol=0)
