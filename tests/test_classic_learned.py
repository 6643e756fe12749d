"""Learned IK: the numpy MLP, its held-out error, and its use as a warm start of the QP IK.

References: central finite differences of the MLP loss (for backpropagation), Pinocchio's
forward kinematics of the predicted configurations on held-out targets (never seen in
training), and the cold-started QP IK on the same targets.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.classic import Chain, LearnedIK, LearnedWarmStartIK, QPStackIK, parse_target
from wbik.classic.learned import MLP
from wbik.exceptions import InvalidInputError


def test_mlp_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    net = MLP([4, 7, 5, 3], seed=1)
    X, Y = rng.normal(size=(11, 4)), rng.normal(size=(11, 3))
    _, grads = net.loss_and_gradient(X, Y)
    h = 1e-6
    for p, g in zip(net.params, grads):
        fd = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + h
            lp = net.loss_and_gradient(X, Y)[0]
            p[idx] = old - h
            lm = net.loss_and_gradient(X, Y)[0]
            p[idx] = old
            fd[idx] = (lp - lm) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


def test_mlp_fits_a_smooth_function():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(800, 2))
    Y = np.stack([np.sin(2 * X[:, 0]) * X[:, 1], np.cos(X[:, 1])], axis=1)
    net = MLP([2, 32, 32, 2], seed=0)
    losses = net.fit(X, Y, epochs=60, seed=0)
    assert losses[-1] < 0.05 * losses[0]
    Xt = rng.uniform(-1, 1, size=(200, 2))
    Yt = np.stack([np.sin(2 * Xt[:, 0]) * Xt[:, 1], np.cos(Xt[:, 1])], axis=1)
    assert np.mean((net.predict(Xt) - Yt) ** 2) < 5e-3


@functools.cache
def trained(mode: str = "pose"):
    robot = wbik.load_robot("ur5")
    # tiny on purpose (about a second): the test checks the plumbing and the warm start
    return LearnedIK(robot, "tool0", mode=mode, samples=3000, epochs=12, hidden=(32, 32), seed=0)


def held_out(n: int, seed: int = 99):
    robot = wbik.load_robot("ur5")
    chain = Chain(robot, "tool0")
    rng = np.random.default_rng(seed)
    return [chain.pose(robot.random_configuration(rng)) for _ in range(n)]


def test_held_out_error_is_reported_and_better_than_a_constant_guess():
    learned = trained()
    robot = learned.robot
    targets = held_out(100)
    chain = Chain(robot, "tool0")
    ep, er, base = [], [], []
    for T in targets:
        res = learned.solve(T)
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, res.q)
        M = data.oMf[robot.frame_id("tool0")]
        ep.append(np.linalg.norm(M.translation - T.translation))
        er.append(np.linalg.norm(pin.log3(T.rotation.T @ M.rotation)))
        assert res.position_error == pytest.approx(ep[-1], abs=1e-12)
        assert res.within_limits and np.all(np.isfinite(res.q)) and res.iterations == 0
        base.append(chain.errors(robot.q_ref, parse_target(T))[0])
    p = np.percentile(ep, [10, 50, 90])
    print(
        f"learned IK on 100 held-out ur5 poses: position error p10/p50/p90 {p.round(3)} m, "
        f"rotation p50 {np.median(er):.2f} rad (trained {learned.training_time:.1f} s)"
    )
    # learned something: nearer the targets than the reference posture is
    assert np.median(ep) < np.median(base)


def test_warm_started_qp_is_not_worse_than_the_cold_one():
    learned = trained()
    robot = learned.robot
    cold = QPStackIK(robot, "tool0")
    warm = LearnedWarmStartIK(learned)
    targets = held_out(40, seed=7)
    rc = [cold.solve(T) for T in targets]
    rw = [warm.solve(T) for T in targets]
    solved_cold = {i for i, r in enumerate(rc) if r.success}
    solved_warm = {i for i, r in enumerate(rw) if r.success}
    alone = sum(r.info["warm"] for r in rw)
    tc, tw = np.mean([r.time for r in rc]), np.mean([r.time for r in rw])
    print(
        f"QP IK on 40 ur5 poses: cold {len(solved_cold)}, warm {len(solved_warm)} "
        f"(warm start alone {alone}); mean time {1e3 * tc:.2f} -> {1e3 * tw:.2f} ms"
    )
    assert solved_cold <= solved_warm  # the fallback keeps every cold solution
    for r in rw:
        if r.success:
            assert max(r.errors) <= warm.tolerance


def test_position_mode_save_load_and_errors(tmp_path):
    learned = trained("position")
    T = held_out(1)[0]
    res = learned.solve(T)
    assert res.mode == "position"
    path = tmp_path / "net.npz"
    learned.save(path)
    other = LearnedIK(learned.robot, "tool0", mode="position", hidden=(32, 32), train=False)
    with pytest.raises(InvalidInputError, match="not trained"):
        other.solve(T)
    other.load(path)
    np.testing.assert_array_equal(other.solve(T).q, res.q)
    with pytest.raises(InvalidInputError, match="mode"):
        LearnedIK(learned.robot, "tool0", mode="pose", train=False).load(path)
    with pytest.raises(InvalidInputError, match="mode"):
        LearnedIK(learned.robot, "tool0", mode="both", train=False)
