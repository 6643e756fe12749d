"""Every installed QP backend returns the same cascade step.

50 random stacks (robot among ur5, panda, talos, tiago; random targets near and far; 1 to 3
soft levels, hard feet on talos; some configurations a hair from a joint limit and some short
``dt`` so that position and velocity bounds bind), solved with ``shortcut=False`` so that the
backend solves every level. The reference for each stack is an elimination cascade written in the
test helpers (quadprog on the null-space parameterised levels, no equality constraints), which
itself must agree with the median of the backends; the cases where bounds were active are
counted so that the QP path with active constraints is known to be exercised.

Each backend runs in a forked child with a per-stack timeout, so a backend that hangs fails its
own test instead of the suite.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import box_bounds, random_se3_near, reference_cascade, run_forked

import wbik

BACKENDS = wbik.available_backends()
#: Backends whose answers wbik relies on: ProxQP, OSQP and DAQP (driven natively; the first
#: two polished) and the exact active-set or interior-point solvers through qpsolvers. They
#: must agree with the reference on every stack.
EXACT = [
    b
    for b in BACKENDS
    if b in ("proxqp", "osqp", "daqp")
    or b.split(":")[-1] in ("quadprog", "daqp", "clarabel", "piqp")
    and b.startswith("qpsolvers:")
]
#: The rest (first-order solvers behind a wrapper with its own stopping rules, CasADi plugins)
#: are there to be compared (``wbik bench``): they may fail a level, but a failure must be
#: reported as such and the step must still respect the bounds.
COMPARED = [b for b in BACKENDS if b not in EXACT]
ROBOTS = ("ur5", "panda", "talos", "tiago")
N_STACKS = 50
TOL = 1e-5
#: Seconds one stack may take in a backend before the backend is declared hung.
STACK_TIMEOUT = 5.0


def _ee_task(robot, conf, rng, frame=None):
    frame = frame or robot.frame("end_effectors")
    kind = rng.choice(["frame", "position", "orientation"])
    target = random_se3_near(
        conf.frame_pose(frame), rng, rng.choice([0.02, 0.2, 1.0]), rng.choice([0.1, 1.0])
    )
    gain = float(rng.uniform(0.3, 1.0))
    if kind == "frame":
        task = wbik.FrameTask(
            frame,
            position_cost=float(rng.uniform(0.5, 5)),
            orientation_cost=float(rng.uniform(0.1, 1)),
            gain=gain,
        )
        task.set_target(target)
    elif kind == "position":
        task = wbik.PositionTask(frame, cost=float(rng.uniform(0.5, 5)), gain=gain)
        task.set_target(target.translation)
    else:
        task = wbik.OrientationTask(frame, cost=float(rng.uniform(0.1, 1)), gain=gain)
        task.set_target(target.rotation)
    return task


def build_case(seed: int):
    """(robot, stack, configuration, dt) of random stack ``seed``: deterministic."""
    rng = np.random.default_rng(7919 + seed)
    name = ROBOTS[seed % len(ROBOTS)]
    robot = wbik.load_robot(name)
    q = robot.random_configuration(rng)
    if seed % 3 == 0:  # three joints a hair inside a limit: position bounds bind
        k = rng.choice(robot.limited_q.size, size=3, replace=False)
        up = rng.integers(2, size=3).astype(bool)
        q[robot.limited_q[k]] = np.where(up, robot.upper[k] - 1e-3, robot.lower[k] + 1e-3)
    conf = wbik.Configuration(robot, q)
    dt = float(rng.choice([0.002, 0.01, 0.05]))
    n_levels = int(rng.integers(1, 4))

    pool = [_ee_task(robot, conf, rng)]
    hard = []
    if name == "talos":
        for foot in robot.frames["feet"]:
            task = wbik.FrameTask(foot, name=f"hard {foot}")
            task.set_target(random_se3_near(conf.frame_pose(foot), rng, 1e-3, 1e-3))
            hard.append(task)
        pool.append(_ee_task(robot, conf, rng, robot.frame("end_effectors", 1)))
        com = wbik.CoMTask(cost=float(rng.uniform(1, 10)), mask=[True, True, False])
        com.set_target(conf.com + np.r_[rng.normal(scale=0.1, size=2), 0.0])
        pool.append(com)
        pool.append(wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02))
        rel = wbik.RelativeFrameTask(*robot.frames["end_effectors"], gain=0.5)
        rel.set_target(pin.SE3(np.eye(3), np.array([0.0, 0.3, 0.0])))
        pool.append(rel)
    elif name == "tiago":
        pool.append(_ee_task(robot, conf, rng, robot.frame("head")))
        rel = wbik.RelativeFrameTask(robot.frame("end_effectors"), "base_link")
        rel.set_target(
            random_se3_near(pin.SE3(np.eye(3), np.array([0.6, 0.0, 0.8])), rng, 0.1, 0.5)
        )
        pool.append(rel)
    else:
        joint = str(rng.choice(robot.joint_names))
        jid = robot.joint_id(joint)
        lo = robot.model.lowerPositionLimit[robot.model.joints[jid].idx_q]
        hi = robot.model.upperPositionLimit[robot.model.joints[jid].idx_q]
        pool.append(wbik.JointTask({joint: float(rng.uniform(lo, hi))}, cost=0.5))
    chosen = rng.choice(len(pool), size=int(rng.integers(1, min(3, len(pool)) + 1)), replace=False)
    levels = [[] for _ in range(n_levels)]
    for i in chosen:
        levels[int(rng.integers(n_levels))].append(pool[i])
    posture = wbik.PostureTask(cost=float(rng.uniform(0.01, 1.0)))
    posture.set_target(robot.random_configuration(rng))
    levels[-1].append(posture)
    if name == "tiago":  # nothing else fixes the planar base in the last level
        levels[-1].append(wbik.DampingTask(cost=0.1))
    return robot, wbik.Stack(hard=hard, levels=levels), conf, dt


def _solve_case(backend: str, seed: int):
    robot, stack, conf, dt = build_case(seed)
    # contact_refinement (a Gauss-Newton touch-up of hard contacts after the cascade) is off:
    # what is compared is the cascade the backend solved.
    solver = wbik.Solver(stack, qp=backend, shortcut=False, contact_refinement=False)
    res = solver.step(conf, dt)
    lb, ub = box_bounds(robot, conf.q, dt)
    on_bound = int(np.count_nonzero((res.dq <= lb + 1e-9) | (res.dq >= ub - 1e-9)))
    return {
        "dq": res.dq.copy(),
        "status": res.status,
        "methods": [lev.method for lev in res.levels],
        "on_bound": on_bound,
        "in_bounds": bool(np.all(res.dq >= lb - 1e-12) and np.all(res.dq <= ub + 1e-12)),
    }


@functools.cache
def all_results() -> dict:
    """{backend: [result per stack]} (each ``("ok", dict)``, ``("error", text)``, ...)."""
    return {
        b: run_forked(functools.partial(_solve_case, b), range(N_STACKS), STACK_TIMEOUT)
        for b in BACKENDS
    }


@functools.cache
def reference_steps() -> list:
    """Per stack: the step of the elimination cascade of ``reference_cascade`` (quadprog)."""
    refs = []
    for seed in range(N_STACKS):
        robot, stack, conf, dt = build_case(seed)
        for task in stack.tasks:
            task.bind(robot)
        lb, ub = box_bounds(robot, conf.q, dt)
        refs.append(reference_cascade(stack, conf, dt, lb, ub))
    return refs


@functools.cache
def median_steps() -> list:
    """Per stack: the element-wise median of the steps of every backend that returned one."""
    refs = []
    for i in range(N_STACKS):
        steps = [r[i][1]["dq"] for r in all_results().values() if r[i][0] == "ok"]
        refs.append(np.median(np.vstack(steps), axis=0) if len(steps) >= 3 else None)
    return refs


def test_backends_available():
    # the list: ProxQP and OSQP directly, the qpsolvers ones, CasADi plugins
    for name in (
        "proxqp",
        "osqp",
        "daqp",
        "qpsolvers:daqp",
        "qpsolvers:quadprog",
        "qpsolvers:proxqp",
    ):
        assert name in BACKENDS


def test_reference_cascade_agrees_with_backend_median():
    """The test's own reference is not an outlier: on each stack it equals the median of the
    installed backends' steps (most backends are right on most stacks)."""
    refs, meds = reference_steps(), median_steps()
    off = {
        seed: float(np.abs(r - m).max())
        for seed, (r, m) in enumerate(zip(refs, meds))
        if m is not None and np.abs(r - m).max() > TOL
    }
    assert len(off) <= N_STACKS // 10, off


def test_random_stacks_exercise_active_bounds_and_qp():
    refs = reference_steps()
    lbub = []
    for seed in range(N_STACKS):
        robot, _, conf, dt = build_case(seed)
        lbub.append(box_bounds(robot, conf.q, dt))
    active = [
        int(np.count_nonzero((ref <= lb + 1e-9) | (ref >= ub - 1e-9)))
        for ref, (lb, ub) in zip(refs, lbub)
    ]
    # at least a third of the stacks have bounds active at the solution
    assert sum(a > 0 for a in active) >= N_STACKS // 3, active
    for ref, (lb, ub) in zip(refs, lbub):
        assert np.all(ref >= lb - 1e-9) and np.all(ref <= ub + 1e-9)


@pytest.mark.parametrize("backend", EXACT)
def test_backend_agrees_on_random_stacks(backend):
    results = all_results()[backend]
    refs = reference_steps()
    problems = []
    for seed, ((kind, out), ref) in enumerate(zip(results, refs)):
        if kind != "ok":
            problems.append(f"stack {seed}: {kind} {str(out)[:300]}")
            continue
        if not all(m == "qp" or m == "empty" for m in out["methods"]):
            problems.append(f"stack {seed}: levels {out['methods']} (status {out['status']})")
        err = float(np.abs(out["dq"] - ref).max())
        if err > TOL:
            problems.append(f"stack {seed}: |dq - reference| = {err:.3g} (status {out['status']})")
        if not out["in_bounds"]:
            problems.append(f"stack {seed}: dq outside the box bounds")
    assert not problems, f"{backend}: {len(problems)}/{N_STACKS} stacks\n" + "\n".join(problems)


@pytest.mark.parametrize("backend", COMPARED)
def test_compared_backend_fails_safely(backend):
    """A compared backend agrees with the reference wherever it reports success on every level,
    and its step stays within the bounds; a failed level is reported in the status."""
    results = all_results()[backend]
    refs = reference_steps()
    problems, agreed = [], 0
    for seed, ((kind, out), ref) in enumerate(zip(results, refs)):
        if kind == "error":
            problems.append(f"stack {seed}: raised {str(out)[:300]}")
            continue
        if kind != "ok":  # timeout: a hung solver, reported by the bench
            continue
        if not out["in_bounds"]:
            problems.append(f"stack {seed}: dq outside the box bounds")
        failed = "qp_failed" in out["methods"]
        if failed and out["status"] == "ok":
            problems.append(f"stack {seed}: a failed level reported as ok")
        if not failed and out["status"] == "ok" and float(np.abs(out["dq"] - ref).max()) <= TOL:
            agreed += 1
    assert not problems, f"{backend}:\n" + "\n".join(problems)
    # Most stacks are solved right, so the comparison is meaningful.
    assert agreed >= N_STACKS // 2, f"{backend}: only {agreed}/{N_STACKS} stacks agree"


@pytest.mark.parametrize("backend", EXACT)
def test_backend_interface_with_equalities_rows_and_bounds(backend):
    """The full backend interface (equality rows, two-sided rows, a box with infinite sides),
    which the cascade itself never fills all at once, against the optimum that scipy's SLSQP
    finds on the same small QP."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(11)
    n = 6
    L = rng.normal(size=(n, n))
    H = L @ L.T + 0.5 * np.eye(n)
    g = rng.normal(size=n)
    A = rng.normal(size=(2, n))
    b = rng.normal(size=2) * 0.1
    C = rng.normal(size=(3, n))
    lo, hi = np.array([-0.2, -np.inf, -0.1]), np.array([0.2, 0.05, np.inf])
    lb = np.array([-0.3, -np.inf, -0.3, -0.3, -np.inf, -0.3])
    ub = np.array([0.3, 0.3, np.inf, 0.3, 0.3, 0.3])
    sol = wbik.qp.make_backend(backend).solve(H, g, A, b, C, lo, hi, lb, ub)
    assert sol.x is not None, sol.status

    def rows(x):
        c = C @ x
        return np.concatenate([(hi - c)[np.isfinite(hi)], (c - lo)[np.isfinite(lo)]])

    ref = minimize(
        lambda x: 0.5 * x @ H @ x + g @ x,
        np.zeros(n),
        jac=lambda x: H @ x + g,
        method="SLSQP",
        bounds=[
            (lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
            for lo, hi in zip(lb, ub)
        ],
        constraints=[{"type": "eq", "fun": lambda x: A @ x - b}, {"type": "ineq", "fun": rows}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert ref.success
    np.testing.assert_allclose(sol.x, ref.x, atol=2e-6)
    assert np.abs(A @ sol.x - b).max() < 1e-8
