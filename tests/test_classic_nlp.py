"""The CasADi forward kinematics and the IPOPT nonlinear program.

References: Pinocchio's ``framesForwardKinematics`` (every frame of every registry arm, of a
free-flyer humanoid and of a planar-base mobile manipulator, to 1e-10), ``pin.log3``, and
Pinocchio's forward kinematics of the NLP's answers.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot as robot
from _wbik_helpers import fk

from wbik.classic.casadi_fk import SymbolicKinematics, log3
from wbik.classic.nlp import NLPIK
from wbik.exceptions import InvalidInputError

ARMS = ["ur5", "ur10", "panda", "xarm7", "kinova", "z1", "so100"]


@pytest.mark.parametrize("name", [*ARMS, "talos", "tiago"])
def test_casadi_fk_matches_pinocchio(name):
    r = robot(name)
    model = r.model
    f = SymbolicKinematics(model).function()
    data = model.createData()
    rng = np.random.default_rng(0)
    kinds = {model.joints[j].shortname() for j in range(1, model.njoints)}
    for _ in range(5):
        q = r.random_configuration(rng)
        pin.framesForwardKinematics(model, data, q)
        out = np.array(f(q))
        for k, M in enumerate(data.oMf):
            np.testing.assert_allclose(out[:3, k], M.translation, atol=1e-10, rtol=0)
            np.testing.assert_allclose(
                out[3:, k].reshape(3, 3, order="F"), M.rotation, atol=1e-10, rtol=0
            )
    print(name, sorted(kinds))


def test_casadi_fk_of_every_joint_type():
    """Unaligned, unbounded, spherical, ZYX, translation and free-flyer joints in one tree."""
    model = pin.Model()
    joints = [
        pin.JointModelFreeFlyer(),
        pin.JointModelRevoluteUnaligned(0.3, -0.5, 0.8),
        pin.JointModelRUBY(),
        pin.JointModelPrismaticUnaligned(0.6, 0.0, 0.8),
        pin.JointModelSpherical(),
        pin.JointModelSphericalZYX(),
        pin.JointModelTranslation(),
        pin.JointModelPlanar(),
        pin.JointModelPX(),
    ]
    rng = np.random.default_rng(1)
    parent = 0
    for i, joint in enumerate(joints):
        M = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.2)
        parent = model.addJoint(parent, joint, M, f"j{i}")
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        model.addBodyFrame(
            f"b{i}", parent, pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3)), 0
        )
    f = SymbolicKinematics(model).function()
    data = model.createData()
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        pin.framesForwardKinematics(model, data, q)
        out = np.array(f(q))
        for k, M in enumerate(data.oMf):
            np.testing.assert_allclose(out[:3, k], M.translation, atol=1e-10)
            np.testing.assert_allclose(out[3:, k].reshape(3, 3, order="F"), M.rotation, atol=1e-10)


def test_symbolic_log3_matches_pinocchio_and_is_smooth_at_identity():
    Rs = ca.SX.sym("R", 3, 3)
    f = ca.Function("log3", [Rs], [log3(Rs), ca.jacobian(log3(Rs), ca.vec(Rs))])
    rng = np.random.default_rng(2)
    for angle in (0.0, 1e-9, 1e-5, 1e-3, 0.3, 2.0, 3.0):
        w = rng.normal(size=3)
        w *= angle / np.linalg.norm(w)
        R = pin.exp3(w)
        val, jac = f(R)
        np.testing.assert_allclose(np.array(val).ravel(), pin.log3(R), atol=1e-12)
        assert np.all(np.isfinite(np.array(jac)))


@pytest.mark.parametrize("name", ["ur5", "panda", "kinova"])
@pytest.mark.parametrize("formulation", ["least_squares", "constrained"])
def test_nlp_solves_reachable_targets_to_1e_8(name, formulation):
    r = robot(name)
    frame = r.frame("end_effectors")
    nlp = NLPIK(r, frame, tolerance=1e-8, formulation=formulation)
    rng = np.random.default_rng(3)
    for _ in range(6):
        q_true = r.random_configuration(rng)
        target = fk(r, q_true, frame)
        # a start in the basin of the solution: the true one moved by ~0.2 rad per joint
        q0 = pin.integrate(r.model, q_true, 0.2 * rng.normal(size=r.nv))
        q0 = np.clip(q0, r.model.lowerPositionLimit, r.model.upperPositionLimit)
        res = nlp.solve(target, q0)
        T = fk(r, res.q, frame)
        ep = np.linalg.norm(T.translation - target.translation)
        er = np.linalg.norm(pin.log3(target.rotation.T @ T.rotation))
        assert res.success and max(ep, er) <= 1e-8, (res, ep, er)
        assert res.within_limits and res.iterations > 0
        assert np.isclose(res.position_error, ep, atol=1e-15)


def test_constrained_posture_picks_the_nearest_solution_of_a_redundant_arm():
    """min |q - q0|^2 s.t. e(q) = 0: the projection of q0 on the self-motion manifold."""
    r = robot("panda")
    frame = r.frame("end_effectors")
    ls = NLPIK(r, frame, tolerance=1e-8)
    rng = np.random.default_rng(4)
    closer = 0
    for _ in range(4):
        q_true = r.random_configuration(rng)
        target = fk(r, q_true, frame)
        q0 = np.clip(
            q_true + 0.2 * rng.normal(size=7),
            r.model.lowerPositionLimit,
            r.model.upperPositionLimit,
        )
        con = NLPIK(
            r, frame, tolerance=1e-8, formulation="constrained", posture_weight=1.0, posture=q0
        )
        a, b = ls.solve(target, q0), con.solve(target, q0)
        assert a.success and b.success, (a, b)
        # both lie on the solution set; the constrained one is nearest the posture
        assert np.linalg.norm(b.q - q0) <= np.linalg.norm(a.q - q0) + 1e-9
        closer += np.linalg.norm(b.q - q0) < np.linalg.norm(a.q - q0) - 1e-6
    assert closer >= 1


def test_nlp_position_target_free_flyer_base_and_unreachable():
    r = robot("talos")
    frame = "gripper_left_joint"
    nlp = NLPIK(r, frame, include_base=True, tolerance=1e-8)
    assert nlp.chain.joints[0].name == "root_joint"
    target = fk(r, r.q_ref, frame).translation + np.array([0.3, -0.2, 0.1])
    res = nlp.solve(target)
    assert res.mode == "position" and res.success
    assert abs(np.linalg.norm(res.q[3:7]) - 1.0) < 1e-12  # the base quaternion stays unit
    assert np.linalg.norm(fk(r, res.q, frame).translation - target) <= 1e-8
    arm = NLPIK(robot("ur5"), "tool0")
    far = arm.solve(np.array([3.0, 0.0, 0.0]))
    assert not far.success and np.all(np.isfinite(far.q))
    assert far.position_error == pytest.approx(3.0 - 0.95, abs=0.1)  # the arm points at it
    infeasible = NLPIK(robot("ur5"), "tool0", formulation="constrained").solve(
        np.array([3.0, 0.0, 0.0])
    )
    assert not infeasible.success and infeasible.status in (
        "infeasible",
        "failed",
        "max_iterations",
    )
    with pytest.raises(InvalidInputError, match="formulation"):
        NLPIK(robot("ur5"), "tool0", formulation="magic")
