"""Jacobian iterations: pseudo-inverse, damped least squares (fixed and adaptive), null space.

References: central finite differences of the pose error along ``pin.integrate`` (for the
Jacobian the methods use), the damped normal equations solved by ``np.linalg.solve`` (for the
DLS step), the singular-value bound ``|dq| <= |e| / (2 lambda)``, finite differences of the
secondary objectives, and Pinocchio's forward kinematics of the returned configurations.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot as robot
from _wbik_helpers import fk

import wbik
from wbik.classic import Chain, DampedLeastSquaresIK, NullSpaceIK, PseudoInverseIK, parse_target
from wbik.classic.dls import damping_factor
from wbik.exceptions import InvalidInputError


def pose_error(r, q, frame, target: pin.SE3) -> np.ndarray:
    T = fk(r, q, frame)
    return np.concatenate(
        [T.translation - target.translation, pin.log3(target.rotation.T @ T.rotation)]
    )


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_error_jacobian_matches_finite_differences(name):
    r = robot(name)
    frame = r.frame("end_effectors")
    chain = Chain(r, frame)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = r.random_configuration(rng)
        target = fk(r, r.random_configuration(rng), frame)
        e, J = chain.error_and_jacobian(q, parse_target(target))
        np.testing.assert_allclose(e, pose_error(r, q, frame, target), atol=1e-12)
        h = 1e-6
        fd = np.column_stack(
            [
                (
                    pose_error(r, pin.integrate(r.model, q, h * d), frame, target)
                    - pose_error(r, pin.integrate(r.model, q, -h * d), frame, target)
                )
                / (2 * h)
                for d in np.eye(r.nv)
            ]
        )
        np.testing.assert_allclose(J, fd[:, chain.cols], atol=1e-6)


def test_pinv_converges_quadratically_near_a_solution():
    r = robot("ur5")
    rng = np.random.default_rng(2)
    q_true = r.random_configuration(rng)
    target = fk(r, q_true, "tool0")
    res = PseudoInverseIK(r, tolerance=1e-12).solve(target, q_true + 0.05)
    assert res.success and res.iterations <= 6
    err = res.history.max(axis=1)
    # quadratic convergence: e_{k+1} <= C e_k^2 once close (above the rounding floor)
    k = np.flatnonzero(err[:-1] > 1e-7)
    ratios = err[k + 1] / err[k] ** 2
    assert ratios.size >= 2 and np.all(ratios < 500), (err, ratios)
    assert np.abs(pose_error(r, res.q, "tool0", target)).max() <= 1e-12


# ---------------------------------------------------------------------- singular configuration
#: UR5 with the elbow straight (1e-5 rad off): sigma_min of the pose Jacobian is ~1e-6.
Q_STRETCHED = np.array([0.0, -0.5, 1e-5, 0.4, 0.6, 0.0])
Q_TARGET = np.array([0.2, -0.8, 0.6, 0.3, 0.5, 0.1])


def test_dls_step_is_bounded_where_the_pinv_step_blows_up():
    r = robot("ur5")
    chain = Chain(r, "tool0")
    target = parse_target(fk(r, Q_TARGET, "tool0"))
    e, J = chain.error_and_jacobian(Q_STRETCHED, target)
    s = np.linalg.svd(J, compute_uv=False)
    assert s[-1] < 1e-5 * s[0]
    pinv_step = PseudoInverseIK(r).step(J, e, Q_STRETCHED, {})
    assert np.linalg.norm(pinv_step) > 1e3  # |e . u_min| / sigma_min
    for lam in (0.01, 0.05, 0.2):
        dls_step = DampedLeastSquaresIK(r, damping=lam).step(J, e, Q_STRETCHED, {})
        # the damped normal equations (J^T J + lambda^2 I) dq = -J^T e, solved directly
        reference = np.linalg.solve(J.T @ J + lam**2 * np.eye(6), -J.T @ e)
        np.testing.assert_allclose(dls_step, reference, atol=1e-10)
        assert np.linalg.norm(dls_step) <= np.linalg.norm(e) / (2 * lam) + 1e-12


@pytest.mark.parametrize(
    "options",
    [
        {"damping": 0.05},
        {"rule": "singular_value"},
        {"rule": "manipulability", "w0": 1e-2, "damping": 0.1},
    ],
)
def test_dls_converges_from_the_singular_start(options):
    r = robot("ur5")
    target = fk(r, Q_TARGET, "tool0")
    pinv = PseudoInverseIK(r)
    res_pinv = pinv.solve(target, Q_STRETCHED)
    assert max(pinv.last_steps) > 1e3  # the plain step explodes on the first iteration
    dls = DampedLeastSquaresIK(r, **options)
    res = dls.solve(target, Q_STRETCHED)
    assert res.success, res
    lam_max = dls.damping
    assert max(dls.last_steps) <= np.linalg.norm(res.history[0]) / (2 * lam_max) * 10
    assert max(dls.last_steps) < 5.0  # bounded: no blow-up
    assert np.abs(pose_error(r, res.q, "tool0", target)).max() <= 1e-6
    print(
        f"{dls.name}: {res.iterations} it, max step {max(dls.last_steps):.2f} rad; "
        f"pinv: {res_pinv.status}, max step {max(pinv.last_steps):.0f} rad"
    )


def test_adaptive_damping_rules():
    s = np.array([2.0, 1.0, 0.5])
    assert damping_factor(s, "fixed", 0.1, 0.05, 1e-3) == 0.1
    assert damping_factor(s, "singular_value", 0.1, 0.05, 1e-3) == 0.0  # far from singular
    assert damping_factor(np.array([2.0, 0.0]), "singular_value", 0.1, 0.05, 1e-3) == pytest.approx(
        0.1
    )
    # lambda^2 = (1 - (s/eps)^2) lambda_max^2
    assert damping_factor(
        np.array([2.0, 0.03]), "singular_value", 0.1, 0.05, 1e-3
    ) == pytest.approx(0.1 * np.sqrt(1 - 0.36))
    assert damping_factor(s, "manipulability", 0.1, 0.05, 2.0) == pytest.approx(
        0.1 * (1 - 1.0 / 2.0) ** 2
    )
    assert damping_factor(s, "manipulability", 0.1, 0.05, 0.5) == 0.0


def test_no_solution_stops_on_stagnation_or_the_cap():
    r = robot("ur5")
    target = pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.5]))  # 3 m away: out of reach
    for method in (
        PseudoInverseIK(r),
        DampedLeastSquaresIK(r),
        DampedLeastSquaresIK(r, max_iterations=5, patience=100),
    ):
        res = method.solve(target)
        assert not res.success and res.status in ("stagnated", "max_iterations")
        assert np.all(np.isfinite(res.q)) and res.within_limits
        assert res.iterations <= method.max_iterations
    assert res.status == "max_iterations" and res.iterations == 5


# ---------------------------------------------------------------------- null space
def _centering(r, q, chain):
    idx = [j.idx_q for j in chain.joints]
    lo, hi = r.model.lowerPositionLimit[idx], r.model.upperPositionLimit[idx]
    z = (q[idx] - 0.5 * (lo + hi)) / (hi - lo)
    return -0.5 * z @ z


@pytest.mark.parametrize("objective", ["joint_centering", "manipulability"])
def test_null_space_motion_keeps_the_error_and_raises_the_objective(objective):
    r = robot("panda")
    frame = r.frame("end_effectors")
    ns = NullSpaceIK(r, frame, objective=objective)
    chain = ns.chain
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = r.random_configuration(rng)
        target = fk(r, r.random_configuration(rng), frame)
        e, J = chain.error_and_jacobian(q, parse_target(target))
        N = ns.projector(J)
        np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
        np.testing.assert_allclose(N @ N, N, atol=1e-10)  # an orthogonal projector
        h, grad = ns.secondary(q)

        # the gradient against finite differences of an independent evaluation
        def h_of(qq):
            if objective == "joint_centering":
                return _centering(r, qq, chain)
            conf = wbik.Configuration(r, qq)
            return conf.manipulability(frame)

        fd = np.array(
            [
                (
                    h_of(pin.integrate(r.model, q, 1e-6 * d))
                    - h_of(pin.integrate(r.model, q, -1e-6 * d))
                )
                / 2e-6
                for d in np.eye(r.nv)
            ]
        )
        assert h == pytest.approx(h_of(q), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(grad, fd[chain.cols], rtol=1e-5, atol=1e-8)
        z = N @ grad
        for eps in (1e-3, 1e-4):
            q2 = chain.integrate(q, eps * z / np.linalg.norm(z))
            de = np.linalg.norm(pose_error(r, q2, frame, target) - e)
            assert de <= 5.0 * eps**2, (eps, de)  # unchanged to first order
            assert ns.secondary(q2)[0] > h  # improved
        # a pure-primary step would change h differently: the projected term is what raises it
        assert grad @ z >= 0


def test_null_space_solution_reaches_the_target_with_a_better_objective():
    r = robot("panda")
    frame = r.frame("end_effectors")
    rng = np.random.default_rng(8)
    base = DampedLeastSquaresIK(r, frame, rule="singular_value")
    ns = NullSpaceIK(r, frame, gain=0.5, secondary_iterations=40)
    better = 0
    solved = 0
    for _ in range(8):
        q_true = r.random_configuration(rng)
        target = fk(r, q_true, frame)
        q0 = pin.integrate(r.model, q_true, 0.2 * rng.normal(size=r.nv))
        q0 = np.clip(q0, r.model.lowerPositionLimit, r.model.upperPositionLimit)
        a, b = base.solve(target, q0), ns.solve(target, q0)
        if not (a.success and b.success):
            continue
        solved += 1
        assert np.abs(pose_error(r, b.q, frame, target)).max() <= 1e-6
        ha, hb = _centering(r, a.q, ns.chain), _centering(r, b.q, ns.chain)
        assert hb >= ha - 1e-9
        better += hb > ha + 1e-4
    assert solved >= 6 and better >= solved - 1


def test_bad_inputs_raise_clear_errors():
    r = robot("ur5")
    with pytest.raises(InvalidInputError, match="unknown frame"):
        DampedLeastSquaresIK(r, "no_such_frame")
    m = DampedLeastSquaresIK(r)
    with pytest.raises(InvalidInputError, match="shape"):
        m.solve(np.zeros(3), np.zeros(5))
    with pytest.raises(InvalidInputError, match="non-finite"):
        m.solve(np.array([0.1, np.nan, 0.2]))
    with pytest.raises(InvalidInputError, match="non-finite"):
        m.solve(np.zeros(3), np.full(6, np.inf))
    with pytest.raises(InvalidInputError, match="target"):
        m.solve(np.zeros(5))
    with pytest.raises(InvalidInputError, match="rotation"):
        m.solve(np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(InvalidInputError, match="tolerance"):
        DampedLeastSquaresIK(r, tolerance=-1)
    with pytest.raises(InvalidInputError, match="rule"):
        DampedLeastSquaresIK(r, rule="magic")
    with pytest.raises(InvalidInputError, match="robot"):
        PseudoInverseIK("ur5")
