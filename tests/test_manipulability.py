"""Manipulability: the analytic gradient, the singularity measures, the task and the constraint.

References are independent of wbik's kernel: Yoshikawa's index is the product of the singular
values (``numpy.linalg.svd``) of the frame Jacobian that ``pin.computeFrameJacobian`` returns
on a fresh ``Data``, and derivatives are central differences along ``pin.integrate``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.tasks.manipulability_task import (
    frame_jacobian_derivative,
    manipulability_and_gradient,
)

ROWS = {"all": slice(0, 6), "translation": slice(0, 3), "rotation": slice(3, 6)}
ARMS = [n for n in wbik.robot_names() if wbik.load_robot(n).family == "arm"]


def ref_jacobian(robot, q, frame, reference=pin.LOCAL_WORLD_ALIGNED) -> np.ndarray:
    data = robot.model.createData()
    return pin.computeFrameJacobian(robot.model, data, q, robot.frame_id(frame), reference)


def ref_w(robot, q, frame, rows) -> float:
    """prod(sigma_i) of the selected rows, base columns left out (sqrt(det(J J^T)))."""
    J = ref_jacobian(robot, q, frame)[ROWS[rows], robot.base_nv :]
    return float(np.prod(np.linalg.svd(J, compute_uv=False)))


def tangent_indices(model, joints) -> list[int]:
    out = []
    for name in joints:
        j = model.joints[model.getJointId(name)]
        out += range(j.idx_v, j.idx_v + j.nv)
    return out


def fd_gradient(f, robot, q, h=1e-6) -> np.ndarray:
    g = np.zeros(robot.nv)
    for j in range(robot.nv):
        e = np.zeros(robot.nv)
        e[j] = h
        g[j] = (f(pin.integrate(robot.model, q, e)) - f(pin.integrate(robot.model, q, -e))) / (
            2 * h
        )
    return g


# ---------------------------------------------------------------------- gradient
def test_the_registry_has_the_arms():
    assert {"ur5", "ur10", "panda", "xarm7", "kinova", "z1", "so100"} <= set(ARMS)


@pytest.mark.parametrize("name", ARMS)
def test_gradient_matches_finite_differences_on_every_arm(name):
    robot = wbik.load_robot(name)
    ee = robot.frames["end_effectors"][0]
    rng = np.random.default_rng(7)
    for rows in ROWS:
        for _ in range(3):
            q = robot.random_configuration(rng)
            conf = wbik.Configuration(robot, q)
            w, grad = manipulability_and_gradient(conf, ee, rows)
            assert w == pytest.approx(ref_w(robot, q, ee, rows), rel=1e-10)
            fd = fd_gradient(lambda x, rows=rows: ref_w(robot, x, ee, rows), robot, q)
            assert np.abs(grad - fd).max() < 1e-6 * max(1.0, np.abs(fd).max()), (rows, q)
            # The constraint's row is that gradient; the task asks a step along grad log w.
            floor = wbik.ManipulabilityConstraint(ee, 0.0, rows)
            np.testing.assert_allclose(floor.compute_jacobian(conf)[0], grad, atol=1e-12)
            task = wbik.ManipulabilityTask(ee, rows, alpha=1e-3, max_step=1e9)
            np.testing.assert_allclose(task.compute_error(conf), -1e-3 * fd / w, atol=1e-8)


def test_gradient_on_a_floating_base_ignores_the_base():
    robot = wbik.load_robot("talos")
    ee = robot.frames["end_effectors"][0]
    q = pin.integrate(
        robot.model, robot.q_ref, np.random.default_rng(2).uniform(-0.3, 0.3, robot.nv)
    )
    w, grad = manipulability_and_gradient(wbik.Configuration(robot, q), ee, "all")
    fd = fd_gradient(lambda x: ref_w(robot, x, ee, "all"), robot, q)
    assert np.abs(grad - fd).max() < 1e-6
    assert np.abs(grad[:6]).max() < 1e-9  # w does not change when the whole robot moves


def test_gradient_near_a_singularity_takes_the_svd_path():
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    q[4] = 2e-6  # wrist_2 almost 0: wrist_1 and wrist_3 axes aligned
    conf = wbik.Configuration(robot, q)
    s = conf.jacobian_singular_values("tool0")
    assert s[-1] / s[0] < 1e-5
    w, grad = manipulability_and_gradient(conf, "tool0", "all")
    fd = fd_gradient(lambda x: ref_w(robot, x, "tool0", "all"), robot, q, h=1e-8)
    assert w == pytest.approx(ref_w(robot, q, "tool0", "all"), rel=1e-6)
    assert np.abs(grad - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
    assert np.abs(grad).max() > 1e-3  # w grows away from the singularity


JOINT_SUBSETS = {
    # a joint left out inside the chain can still bend the kept columns: its coordinate has
    # a gradient although its column is not in the index
    "ur5": ["shoulder_pan_joint", "shoulder_lift_joint", "wrist_1_joint", "wrist_3_joint"],
    "panda": ["panda_joint1", "panda_joint2", "panda_joint4", "panda_joint5", "panda_joint6"],
    "talos": [f"arm_left_{i}_joint" for i in range(1, 8)],  # torso and base left out
}


@pytest.mark.parametrize("reference", [pin.LOCAL_WORLD_ALIGNED, pin.WORLD])
@pytest.mark.parametrize("name", sorted(JOINT_SUBSETS))
def test_native_gradient_on_joint_subsets_matches_finite_differences(name, reference):
    """The native kernel (src/native/manipulability.cpp) on its other inputs: a subset of the
    chain's joints (the index on their columns, the gradient over every coordinate) and the
    WORLD Jacobian, against central differences of prod(sigma_i) of Pinocchio's Jacobian."""
    robot = wbik.load_robot(name)
    model = robot.model
    ee = robot.frames["end_effectors"][0]
    joints = JOINT_SUBSETS[name]
    cols = tangent_indices(model, joints)
    chain = [model.names[j] for j in model.supports[model.frames[robot.frame_id(ee)].parentJoint]]
    left_out = np.setdiff1d(tangent_indices(model, chain[1:]), cols)  # inside the chain

    def w_ref(q, rows):
        J = ref_jacobian(robot, q, ee, reference)[ROWS[rows]][:, cols]
        return float(np.prod(np.linalg.svd(J, compute_uv=False)))

    rng = np.random.default_rng(11)
    for rows in ROWS:
        for _ in range(2):
            q = robot.random_configuration(rng)
            conf = wbik.Configuration(robot, q)
            w, grad = manipulability_and_gradient(
                conf, ee, rows, reference=reference, joints=joints
            )
            assert w == pytest.approx(w_ref(q, rows), rel=1e-10)
            fd = fd_gradient(lambda x, rows=rows: w_ref(x, rows), robot, q)
            assert np.abs(grad - fd).max() < 1e-6 * max(1.0, np.abs(fd).max()), (rows, q)
            if name != "talos":  # a joint left out between kept ones bends them
                assert np.abs(fd[left_out]).max() > 1e-4, rows
            elif reference == pin.LOCAL_WORLD_ALIGNED or rows != "translation":
                # torso and base, above the whole arm, move it rigidly: w stays (WORLD's six
                # rows are LOCAL_WORLD_ALIGNED's times a shift of determinant 1)
                assert np.abs(grad[left_out]).max() < 1e-9
            off_chain = np.setdiff1d(np.arange(robot.nv), tangent_indices(model, chain[1:]))
            assert not grad[off_chain].any()


def test_native_gradient_of_a_non_finite_jacobian_is_nan():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    task = wbik.ManipulabilityTask("tool0")
    task.bind(robot)
    conf.data.J[:, 2] = np.nan  # what getFrameJacobian reads
    w, grad = task._kernel.gradient(conf.data)
    assert np.isnan(w) and np.isnan(grad).all()


@pytest.mark.parametrize("reference", [pin.LOCAL_WORLD_ALIGNED, pin.WORLD])
def test_frame_jacobian_derivative_matches_finite_differences(reference):
    robot = wbik.load_robot("panda")
    q = robot.random_configuration(np.random.default_rng(4))
    H = frame_jacobian_derivative(wbik.Configuration(robot, q), "panda_hand_tcp", reference)
    h = 1e-6
    for j in range(robot.nv):
        e = np.zeros(robot.nv)
        e[j] = h
        fd = (
            ref_jacobian(robot, pin.integrate(robot.model, q, e), "panda_hand_tcp", reference)
            - ref_jacobian(robot, pin.integrate(robot.model, q, -e), "panda_hand_tcp", reference)
        ) / (2 * h)
        assert np.abs(H[j] - fd).max() < 1e-7, j


def test_configuration_exposes_the_singularity_measures():
    robot = wbik.load_robot("xarm7")
    q = robot.random_configuration(np.random.default_rng(9))
    conf = wbik.Configuration(robot, q)
    ee = robot.frames["end_effectors"][0]
    for rows in ROWS:
        s = np.linalg.svd(ref_jacobian(robot, q, ee)[ROWS[rows]], compute_uv=False)
        assert conf.manipulability(ee, rows) == pytest.approx(np.prod(s), rel=1e-12)
        assert conf.jacobian_singular_values(ee, rows)[-1] == pytest.approx(s[-1], rel=1e-12)
        assert conf.condition_number(ee, rows) == pytest.approx(s[0] / s[-1], rel=1e-12)
        assert wbik.ManipulabilityTask(ee, rows).manipulability(conf) == pytest.approx(np.prod(s))


# ---------------------------------------------------------------------- closed loop
PANDA_EE = "panda_hand_tcp"
STEPS = 300


def _singular_path(robot):
    """Joint path from the ready pose through a near-singular elbow (w ~ 1e-4) and back, and
    the hand positions along it: following both exactly crosses the singularity."""
    qs = []
    for i in range(1, STEPS + 1):
        s = np.sin(np.pi * i / STEPS) ** 2
        q = robot.q_ref.copy()
        q[3] += (-0.445 - q[3]) * s  # elbow joint towards its straight position
        qs.append(q)
    data = robot.model.createData()
    fid = robot.frame_id(PANDA_EE)
    hand = []
    for q in qs:
        pin.framesForwardKinematics(robot.model, data, q)
        hand.append(data.oMf[fid].translation.copy())
    return qs, hand


def _run_path(robot, lower_levels, posture):
    conf = wbik.Configuration(robot)
    hand = wbik.PositionTask(PANDA_EE)
    stack = wbik.Stack(levels=[[hand], *lower_levels])
    solver = wbik.Solver(stack, "proxqp")
    qs, targets = _singular_path(robot)
    ws, errors, residuals = [], [], []
    for q_t, p_t in zip(qs, targets):
        posture.set_target(q_t)
        hand.set_target(p_t)
        res = solver.step(conf, 0.01)
        residuals.append(res.tasks[hand.name].residual)
        conf.integrate_inplace(res.velocity, 0.01)
        ws.append(ref_w(robot, conf.q, PANDA_EE, "all"))
        errors.append(np.linalg.norm(conf.frame_pose(PANDA_EE).translation - p_t))
    return np.array(ws), np.array(errors), np.array(residuals)


def test_manipulability_task_keeps_the_arm_away_from_a_singularity():
    robot = wbik.load_robot("panda")
    posture = wbik.PostureTask(cost=1.0)
    w0, err0, res0 = _run_path(robot, [[posture]], posture)
    manip = wbik.ManipulabilityTask(PANDA_EE, "all", alpha=0.02)
    w1, err1, res1 = _run_path(robot, [[manip], [posture]], posture)
    threshold = 0.05
    assert w0.min() < 0.1 * threshold  # the posture path crosses the singularity
    assert w1.min() > threshold  # the lower-level task keeps w up
    # Strict priority: the hand level is solved exactly in both runs; what is left after the
    # step is the same second-order tracking error.
    assert res0.max() < 1e-9 and res1.max() < 1e-9
    assert err1.max() < 1.2 * err0.max() + 1e-6 and err0.max() < 2e-4


def test_manipulability_constraint_keeps_its_floor():
    robot = wbik.load_robot("panda")
    w_min = 0.03
    for level in (0, 1):
        posture = wbik.PostureTask(cost=1.0)
        floor = wbik.ManipulabilityConstraint(PANDA_EE, w_min, "all", gain=0.5)
        conf = wbik.Configuration(robot)
        hand = wbik.PositionTask(PANDA_EE)
        if level == 0:
            stack = wbik.Stack(hard=[floor], levels=[[hand], [posture]])
        else:
            stack = wbik.Stack(levels=[[floor], [hand], [posture]])
        solver = wbik.Solver(stack, "proxqp")
        ws, statuses = [], set()
        for q_t, p_t in zip(*_singular_path(robot)):
            posture.set_target(q_t)
            hand.set_target(p_t)
            res = solver.step(conf, 0.01)
            statuses.add(res.status)
            conf.integrate_inplace(res.velocity, 0.01)
            ws.append(ref_w(robot, conf.q, PANDA_EE, "all"))
        assert min(ws) >= w_min - 1e-5, level
        assert statuses == {"ok"}


def test_configuration_measures_leave_the_floating_base_out():
    """On a humanoid the base columns would make every hand Jacobian full rank: by default the
    measures use the limb columns, as ManipulabilityTask does; include_base=True keeps them."""
    robot = wbik.load_robot("talos")
    q = robot.random_configuration(np.random.default_rng(4))
    conf = wbik.Configuration(robot, q)
    ee = robot.frames["end_effectors"][0]
    J = ref_jacobian(robot, q, ee)
    limbs = np.linalg.svd(J[:, robot.base_nv :], compute_uv=False)
    full = np.linalg.svd(J, compute_uv=False)
    assert conf.manipulability(ee) == pytest.approx(np.prod(limbs), rel=1e-12)
    assert conf.manipulability(ee, include_base=True) == pytest.approx(np.prod(full), rel=1e-12)
    assert wbik.ManipulabilityTask(ee).manipulability(conf) == pytest.approx(np.prod(limbs))
    with pytest.raises(wbik.InvalidInputError, match="rows must be one of"):
        conf.manipulability(ee, "linear")
