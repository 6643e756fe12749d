"""The cascade's maths against closed forms and bounded least squares.

* Strictness: a level-2 task never degrades level 1. The level-1 residual of a two-level stack
  equals the optimum of level 1 alone, computed by scipy's bounded least squares (BVLS) with
  the box bounds written from the model, for every installed backend (``shortcut=False`` and
  ``True``), with and without active velocity limits.
* Weighting: two tasks in one level give the weighted least-squares compromise (numpy).
* Damped least squares: one unconstrained task gives ``J^T (J J^T + damping I)^-1 (-gain e)``.
"""

from __future__ import annotations

import functools
import zlib

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import backend_params, box_bounds, random_se3_near, run_forked
from scipy.optimize import lsq_linear

import wbik

BACKENDS = wbik.available_backends()
STRICT_TOL = 1e-8
BACKEND_TIMEOUT = 5.0


def assert_step_close(actual, expected, rel: float = 1e-6, what: str = "dq"):
    """|actual - expected|_inf <= rel * |expected|_inf: relative to the size of the step."""
    err = float(np.abs(actual - expected).max())
    scale = float(np.abs(expected).max())
    assert err <= rel * scale, f"{what}: |diff| = {err:.3g} > {rel:g} * |step| = {rel * scale:.3g}"


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, keys)).encode()))


def _start(robot, rng) -> np.ndarray:
    """q_ref moved a little (0.2 rad at most per joint): well inside the limits."""
    v = np.zeros(robot.nv)
    v[robot.base_nv :] = rng.uniform(-0.2, 0.2, robot.nv - robot.base_nv)
    return pin.integrate(robot.model, robot.q_ref, v)


def _unit(rng) -> np.ndarray:
    d = rng.normal(size=3)
    return d / np.linalg.norm(d)


def _residual(task, conf, dq, weighted: bool = False) -> float:
    """|J dq + gain e| (or |cost * (J dq + gain e)|) from the task's own Jacobian and error."""
    J = task.compute_jacobian(conf)[task.mask]
    e = task.compute_error(conf)[task.mask]
    W = task.cost[task.mask] if weighted else 1.0
    return float(np.linalg.norm(W * (J @ dq + task.gain * e)))


def _bvls(task, conf, lb, ub) -> np.ndarray:
    """argmin |cost * (J dq + gain e)| subject to lb <= dq <= ub (scipy BVLS). J dq, hence
    both the weighted and the plain residual, is unique at the optimum."""
    W = task.cost[task.mask]
    J = W[:, None] * task.compute_jacobian(conf)[task.mask]
    r = -W * task.gain * task.compute_error(conf)[task.mask]
    return lsq_linear(J, r, bounds=(lb, ub), method="bvls", tol=1e-15).x


# ---------------------------------------------------------------------- strictness
#: (robot, task kind, scenario). "free": dt = 0.5 s, no bound binds, level 1 is met exactly;
#: "limited": dt = 4 ms, velocity limits make level 1 unreachable in one step.
STRICT_CASES = [
    (robot, kind, scenario)
    for robot in ("ur5", "panda")
    for kind in ("position", "frame")
    for scenario in ("free", "limited")
    if not (robot == "ur5" and kind == "frame")  # a 6-D task leaves a 6-DoF arm no freedom
]


def _make_hand(kind, robot, frame, target, name):
    if kind == "position":
        task = wbik.PositionTask(frame, gain=0.8, name=name)
        task.set_target(target.translation)
    else:
        task = wbik.FrameTask(frame, position_cost=1.0, orientation_cost=0.3, gain=0.8, name=name)
        task.set_target(target)
    return task


def _strict_case(case, backend: str, shortcut: bool):
    name, kind, scenario = case
    robot = wbik.load_robot(name)
    rng = _rng("strict", *case)
    conf = wbik.Configuration(robot, _start(robot, rng))
    frame = robot.frame("end_effectors")
    pose = conf.frame_pose(frame)
    t1 = random_se3_near(pose, rng, 0.05, 0.2)
    t2 = pin.SE3(t1.rotation, t1.translation + 0.10 * _unit(rng))  # 10 cm from the first
    dt = 0.5 if scenario == "free" else 0.004
    lb, ub = box_bounds(robot, conf.q, dt)

    h1 = _make_hand(kind, robot, frame, t1, "hand@1")
    h2 = _make_hand(kind, robot, frame, t2, "hand@2")
    two = wbik.Solver(wbik.Stack(levels=[[h1], [h2]]), qp=backend, shortcut=shortcut)
    res2 = two.step(conf, dt)
    alone = _make_hand(kind, robot, frame, t1, "hand alone")
    one = wbik.Solver(wbik.Stack(levels=[[alone]]), qp=backend, shortcut=shortcut)
    res1 = one.step(conf, dt)
    x_ref = _bvls(h1, conf, lb, ub)
    return {
        # StepResult's residual is the plain |J dq + gain e|; the level minimises the weighted
        # one: each is compared with the same quantity at the BVLS optimum
        "reported": res2.tasks["hand@1"].residual,
        "reference": _residual(h1, conf, x_ref),
        "recomputed": _residual(h1, conf, res2.dq, weighted=True),
        "alone": _residual(alone, conf, res1.dq, weighted=True),
        "weighted_reference": _residual(h1, conf, x_ref, weighted=True),
        "level2": _residual(h2, conf, res2.dq, weighted=True),
        "level2_alone_dq": _residual(h2, conf, res1.dq, weighted=True),
        "gain_gap": 0.8 * float(np.linalg.norm(t1.translation - t2.translation)),
        "in_bounds": bool(np.all(res2.dq >= lb - 1e-12) and np.all(res2.dq <= ub + 1e-12)),
        "status": res2.status,
        "methods": [lev.method for lev in res2.levels],
    }


@functools.cache
def _strict_results(backend: str, shortcut: bool):
    return run_forked(
        functools.partial(_strict_case, backend=backend, shortcut=shortcut),
        STRICT_CASES,
        BACKEND_TIMEOUT,
    )


@pytest.mark.parametrize("shortcut", [False, True], ids=["qp", "shortcut"])
@pytest.mark.parametrize("backend", backend_params(BACKENDS))
def test_lower_level_never_degrades_level_one(backend, shortcut):
    problems = []
    for case, (kind, out) in zip(STRICT_CASES, _strict_results(backend, shortcut)):
        tag = "/".join(case)
        if kind != "ok":
            problems.append(f"{tag}: {kind} {str(out)[:300]}")
            continue
        ref = out["reference"]
        if case[2] == "limited":
            assert ref > 1e-3, f"{tag}: the velocity limits should make level 1 unreachable"
        else:
            assert ref < 1e-9, tag
        for what, ref_what in (
            ("reported", "reference"),
            ("recomputed", "weighted_reference"),
            ("alone", "weighted_reference"),
        ):
            if abs(out[what] - out[ref_what]) > STRICT_TOL:
                problems.append(
                    f"{tag}: level-1 residual ({what}) {out[what]:.10g} != BVLS optimum "
                    f"{out[ref_what]:.10g} (diff {out[what] - out[ref_what]:.2g}; status "
                    f"{out['status']}, levels {out['methods']})"
                )
        if not out["in_bounds"]:
            problems.append(f"{tag}: step outside the box bounds")
        # level 2 does its best with what level 1 leaves: never worse than ignoring it
        if out["level2"] > out["level2_alone_dq"] + 1e-9:
            problems.append(f"{tag}: level 2 worse than level 1 alone ({out['level2']:.3g})")
        if case[1] == "position" and case[2] == "free":
            # same frame, same Jacobian: J dq is pinned to level 1's, so level 2's residual is
            # gain * |p1 - p2| = 0.8 * 0.1 m exactly
            if abs(out["level2"] - out["gain_gap"]) > STRICT_TOL:
                problems.append(f"{tag}: level-2 residual {out['level2']:.10g} != 0.08")
    assert not problems, f"{backend} shortcut={shortcut}:\n" + "\n".join(problems)


# ---------------------------------------------------------------------- one level, weighted
def _compromise_position(conf, J, e1, e2, c1, c2, g1, g2, lam):
    """argmin c1^2 |J dq + g1 e1|^2 + c2^2 |J dq + g2 e2|^2 + lam |dq|^2 (both tasks share J):
    = argmin (c1^2 + c2^2) |J dq - rbar|^2 + lam |dq|^2, the push-through form of the DLS."""
    w = c1**2 + c2**2
    rbar = (c1**2 * (-g1 * e1) + c2**2 * (-g2 * e2)) / w
    return J.T @ np.linalg.solve(J @ J.T + (lam / w) * np.eye(J.shape[0]), rbar)


COMPROMISE = [(1.0, 1.0, 1.0, 1.0), (3.0, 1.0, 1.0, 0.5), (0.5, 2.0, 0.7, 1.0)]


@pytest.mark.parametrize("damping", [1e-12, 1e-4])
@pytest.mark.parametrize("c1,c2,g1,g2", COMPROMISE)
@pytest.mark.parametrize("limits", ["none", "inactive"])
def test_one_level_weighted_compromise_position(c1, c2, g1, g2, damping, limits):
    robot = wbik.load_robot("ur5")
    rng = _rng("compromise", c1, c2, damping, limits)
    conf = wbik.Configuration(robot, _start(robot, rng))
    frame = robot.frame("end_effectors")
    p1 = conf.frame_pose(frame).translation + 0.05 * _unit(rng)
    p2 = p1 + 0.10 * _unit(rng)
    a = wbik.PositionTask(frame, cost=c1, gain=g1, name="a")
    b = wbik.PositionTask(frame, cost=c2, gain=g2, name="b")
    a.set_target(p1)
    b.set_target(p2)
    dt = 1.0
    stack = wbik.Stack(levels=[[a, b]], limits=[] if limits == "none" else None)
    res = wbik.Solver(stack, damping=damping).step(conf, dt)

    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, conf.q)
    pin.updateFramePlacements(robot.model, data)
    fid = robot.frame_id(frame)
    J = pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    p = data.oMf[fid].translation
    expected = _compromise_position(conf, J, p - p1, p - p2, c1, c2, g1, g2, damping)
    if limits == "inactive":
        lb, ub = box_bounds(robot, conf.q, dt)
        assert np.all(expected > lb + 1e-3) and np.all(expected < ub - 1e-3)
    assert_step_close(res.dq, expected)
    if damping <= 1e-10:
        # the (linearised) hand lands at the cost-weighted mean of the gain-scaled targets
        landing = p + J @ res.dq
        mean = p + (c1**2 * g1 * (p1 - p) + c2**2 * g2 * (p2 - p)) / (c1**2 + c2**2)
        np.testing.assert_allclose(landing, mean, rtol=0, atol=1e-6 * np.linalg.norm(mean - p))


def _compromise_case(item, backend):
    robot = wbik.load_robot(item["robot"])
    rng = _rng("compromise-backend", item["robot"], item["kind"])
    conf = wbik.Configuration(robot, _start(robot, rng))
    frame = robot.frame("end_effectors")
    pose = conf.frame_pose(frame)
    t1 = random_se3_near(pose, rng, 0.05, 0.2)
    t2 = pin.SE3(t1.rotation, t1.translation + 0.10 * _unit(rng))
    tasks, terms = [], []
    for target, cost, gain, nm in ((t1, 2.0, 0.9, "a"), (t2, 0.7, 0.6, "b")):
        if item["kind"] == "frame":
            task = wbik.FrameTask(
                frame, position_cost=cost, orientation_cost=cost, gain=gain, name=nm
            )
            task.set_target(target)
        else:
            task = wbik.PositionTask(frame, cost=cost, gain=gain, name=nm)
            task.set_target(target.translation)
        tasks.append(task)
        task.bind(robot)
        terms.append((cost * task.compute_jacobian(conf), -cost * gain * task.compute_error(conf)))
    lam = item["damping"]
    M = np.vstack([t[0] for t in terms])
    r = np.concatenate([t[1] for t in terms])
    expected = np.linalg.solve(M.T @ M + lam * np.eye(robot.nv), M.T @ r)
    solver = wbik.Solver(
        wbik.Stack(levels=[tasks], limits=[]), qp=backend, damping=lam, shortcut=False
    )
    return float(np.abs(solver.step(conf, 1.0).dq - expected).max()), float(np.abs(expected).max())


#: Full-rank FrameTask pair on ur5 at the default damping; a rank-3 PositionTask pair on panda
#: with a damping that makes the Hessian well conditioned (iterative backends then resolve the
#: redundancy the same way as the closed form).
COMPROMISE_ITEMS = [
    {"robot": "ur5", "kind": "frame", "damping": 1e-12},
    {"robot": "panda", "kind": "position", "damping": 1e-2},
]


@pytest.mark.parametrize("backend", backend_params(BACKENDS))
def test_one_level_weighted_compromise_every_backend(backend):
    results = run_forked(
        functools.partial(_compromise_case, backend=backend), COMPROMISE_ITEMS, BACKEND_TIMEOUT
    )
    problems = []
    for item, (kind, out) in zip(COMPROMISE_ITEMS, results):
        if kind != "ok":
            problems.append(f"{item}: {kind} {str(out)[:300]}")
        elif out[0] > 1e-6 * out[1]:
            problems.append(f"{item}: |dq - closed form| = {out[0]:.3g}")
    assert not problems, f"{backend}:\n" + "\n".join(problems)


# ---------------------------------------------------------------------- damped least squares
def _dls(J, r, lam):
    """J^T (J J^T + lam I)^-1 r through the SVD (accurate for small lam)."""
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    return Vt.T @ ((S / (S**2 + lam)) * (U.T @ r))


def _frame_rows(robot, q, target, frame):
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    fid = robot.frame_id(frame)
    T_tf = target.actInv(data.oMf[fid])
    J = pin.Jlog6(T_tf) @ pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL)
    return J, pin.log6(T_tf).vector


@pytest.mark.parametrize("damping", [1e-12, 1e-6, 1e-2])
@pytest.mark.parametrize("name", ["ur5", "panda", "talos", "tiago"])
def test_single_unconstrained_task_is_damped_least_squares(name, damping):
    robot = wbik.load_robot(name)
    rng = _rng("dls", name, damping)
    frame = robot.frame("end_effectors")
    for _ in range(3):
        q = robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        target = random_se3_near(conf.frame_pose(frame), rng, rng.uniform(0.01, 0.3), 0.5)
        gain = float(rng.uniform(0.2, 1.0))
        task = wbik.FrameTask(frame, gain=gain)
        task.set_target(target)
        res = wbik.Solver(
            wbik.Stack(levels=[[task]], limits=[]), damping=damping, smoothing=False
        ).step(conf, 0.1)
        J, e = _frame_rows(robot, q, target, frame)
        expected = _dls(J, -gain * e, damping)
        assert_step_close(res.dq, expected)
        assert_step_close(res.velocity, expected / 0.1, what="velocity")


@pytest.mark.parametrize("damping", [1e-12, 1e-8, 1e-6])
def test_damped_least_squares_near_a_wrist_singularity(damping):
    """ur5 with wrist 2 at 0.01 rad (0.6 degree from the wrist singularity, smallest singular
    value 2.7e-3): the damping asked for is the damping applied."""
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    q[4] = 0.01
    conf = wbik.Configuration(robot, q)
    frame = robot.frame("end_effectors")
    target = conf.frame_pose(frame) * pin.SE3(np.eye(3), np.array([0.01, 0.02, 0.03]))
    task = wbik.FrameTask(frame)
    task.set_target(target)
    res = wbik.Solver(
        wbik.Stack(levels=[[task]], limits=[]), damping=damping, smoothing=False
    ).step(conf, 1.0)
    J, e = _frame_rows(robot, q, target, frame)
    expected = _dls(J, -e, damping)
    assert np.linalg.svd(J, compute_uv=False).min() < 3e-3
    assert_step_close(res.dq, expected)


@pytest.mark.parametrize("backend", backend_params(BACKENDS))
def test_damped_least_squares_through_every_backend(backend):
    """Same closed form with the backend solving (shortcut=False), panda, damping 1e-2."""

    def case(seed):
        robot = wbik.load_robot("panda")
        rng = _rng("dls-backend", seed)
        q = _start(robot, rng)
        conf = wbik.Configuration(robot, q)
        frame = robot.frame("end_effectors")
        target = random_se3_near(conf.frame_pose(frame), rng, 0.05, 0.3)
        task = wbik.FrameTask(frame, gain=0.7)
        task.set_target(target)
        solver = wbik.Solver(
            wbik.Stack(levels=[[task]], limits=[]), qp=backend, damping=1e-2, shortcut=False
        )
        J, e = _frame_rows(robot, q, target, frame)
        expected = _dls(J, -0.7 * e, 1e-2)
        err = np.abs(solver.step(conf, 1.0).dq - expected).max()
        return float(err / np.abs(expected).max())

    results = run_forked(case, range(3), BACKEND_TIMEOUT)
    bad = [(i, r) for i, r in enumerate(results) if r[0] != "ok" or r[1] > 1e-6]
    assert not bad, f"{backend}: {bad}"
