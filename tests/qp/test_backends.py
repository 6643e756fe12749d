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

Every installed backend, exact or compared, also solves small QPs built from their KKT
conditions (the optimum is known exactly), and the backend table (:mod:`wbik.qp.registry`)
is checked: names, order, missing reasons and the suggestion for a bare solver name.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from _wbik_helpers import N_STACKS, box_bounds, build_case, reference_cascade, run_forked

import wbik
from wbik.exceptions import SolverNotFoundError
from wbik.qp import registry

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
TOL = 1e-5
#: Seconds one stack may take in a backend before the backend is declared hung.
STACK_TIMEOUT = 5.0


def _solve_case(backend: str, seed: int):
    robot, stack, conf, dt = build_case(seed)
    # contact_refinement (a Gauss-Newton touch-up of hard contacts after the cascade) is off:
    # what is compared is the cascade the backend solved.
    # The exact cascade (each saturated level's box QP), which the reference solves too.
    solver = wbik.Solver(
        stack, qp=backend, shortcut=False, contact_refinement=False, smoothing=False
    )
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


def kkt_qp(seed: int, n: int = 6):
    """A QP with every kind of constraint and its exact optimum, built from the KKT conditions:
    pick ``x``, make an equality row, two inequality rows (one at its upper side, one at its
    lower side) and two box sides active with multipliers of the right sign, leave the rest
    slack, and solve stationarity for ``g``. ``H`` is positive definite: the optimum is unique.
    """
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(n, n))
    H = L @ L.T + np.eye(n)
    x = rng.uniform(-0.2, 0.2, size=n)
    A = rng.normal(size=(1, n))
    b = A @ x
    C = rng.normal(size=(3, n))
    c = C @ x
    lo = np.array([-np.inf, c[1], c[2] - 0.5])  # row 0 at its upper side, row 1 at its lower
    hi = np.array([c[0], c[1] + 0.3, c[2] + 0.5])  # row 2 slack
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    lb[0], ub[0] = x[0] - 1.0, x[0]  # x0 at its upper bound
    lb[1], ub[1] = x[1], x[1] + 1.0  # x1 at its lower bound
    lb[2:4] = x[2:4] - 1.0  # slack, one-sided or two-sided
    ub[3] = x[3] + 0.5
    y = rng.normal(size=1)
    z = np.array([0.7, -0.4, 0.0])  # > 0 at an upper side, < 0 at a lower side, 0 when slack
    zb = np.zeros(n)
    zb[0], zb[1] = 0.5, -0.6
    g = -(H @ x + A.T @ y + C.T @ z + zb)
    return (H, g, A, b, C, lo, hi, lb, ub), x


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_solves_a_qp_with_known_optimum(backend):
    """Every installed backend (the compared ones too) finds the exact optimum of small,
    well-conditioned QPs with equality rows, two-sided rows and a half-infinite box."""
    for seed in range(5):
        qp, x = kkt_qp(seed)
        sol = registry.make_backend(backend).solve(*qp)
        assert sol.ok, (seed, sol.status)
        err = float(np.abs(sol.x - x).max())
        assert err < 1e-6, f"seed {seed}: |x - x*| = {err:.3g} ({sol.status})"


def test_table_names_order_and_classes():
    """The available names come from the table, in its order (proxqp, osqp, daqp, then the
    qpsolvers and casadi families), and each makes a backend of that name."""
    order = [e.name for e in registry.BACKENDS]
    assert order[:3] == ["proxqp", "osqp", "daqp"] and order[3:] == ["qpsolvers", "casadi"]
    ranks = [order.index(n.partition(":")[0]) for n in BACKENDS]
    assert ranks == sorted(ranks)
    assert len(set(BACKENDS)) == len(BACKENDS)
    for name in BACKENDS:
        backend = registry.make_backend(name)
        assert isinstance(backend, wbik.qp.QPBackend) and backend.name == name
        assert registry.missing_reason(name) == ""


def test_bare_solver_name_suggests_the_family_member():
    members = [n for n in BACKENDS if ":" in n]
    assert members
    family, _, bare = members[0].partition(":")
    if bare in BACKENDS:  # a bare name that is a backend of its own needs no suggestion
        bare = next(n.partition(":")[2] for n in members if n.partition(":")[2] not in BACKENDS)
    with pytest.raises(SolverNotFoundError) as info:
        wbik.qp.make_backend(bare)
    message = str(info.value)
    assert "did you mean" in message
    for name in (n for n in BACKENDS if n.partition(":")[2] == bare):
        assert repr(name) in message.split("available:")[0]
    assert message.split("available: ")[1] == ", ".join(BACKENDS)
    # a name far from every backend gets no suggestion, only the list
    with pytest.raises(SolverNotFoundError, match=r"'gurobi-ish'; available: "):
        wbik.qp.make_backend("gurobi-ish")


def test_missing_reasons_come_from_the_table(monkeypatch):
    """A backend whose package does not import is missing with its entry's reason; a new
    entry is all a backend needs to be listed, made and reported."""
    assert registry.missing_reason("nosuchqp") is None
    assert registry.missing_reason("qpsolvers:") is None
    assert "pip install nosuch" in registry.missing_reason("qpsolvers:nosuch")
    assert "no conic plugin 'nosuch'" in registry.missing_reason("casadi:nosuch")
    gone = registry.BackendEntry(
        "gone", "wbik.qp.daqp_backend:DAQPBackend", requires="wbik_no_such_module", missing="m"
    )
    extra = registry.BackendEntry(
        "extra", "wbik.qp.daqp_backend:DAQPBackend", requires="daqp", missing="unused"
    )
    monkeypatch.setattr(registry, "BACKENDS", (*registry.BACKENDS, gone, extra))
    registry.available_backends.cache_clear()
    try:
        assert registry.available_backends() == (*BACKENDS, "extra")
        assert registry.missing_reason("gone") == "m"
        assert registry.missing_reason("extra") == ""
        assert type(registry.make_backend("extra")).__name__ == "DAQPBackend"
        from wbik.bench.backends import resolve_backends

        assert resolve_backends(["extra", "gone"]) == (["extra"], {"gone": "m"})
    finally:
        monkeypatch.undo()
        registry.available_backends.cache_clear()
    assert registry.available_backends() == BACKENDS


def test_daqp_takes_the_pinned_rows_a_lower_level_inherits():
    """A direction the levels above pinned reaches a lower level as bands of width ~1e-12 on
    parallel rows of very different norms (1e-5 and 0.27: a held foot seen through a level's
    free space): DAQP's own setup refuses that set ("overdetermined initial active set"); the
    backend hands it one independent equality instead and returns the optimum, with duals
    for every row it was given."""
    import daqp

    n = 3
    H, g = np.eye(n), -np.ones(n)  # unconstrained optimum x = (1, 1, 1)
    v = np.array([0.6, 0.8, 0.0])
    C = np.array([1e-5 * v, 0.27 * v, [0.0, 0.0, 1.0]])
    lo = np.array([-1e-12, -1e-12, -np.inf])
    hi = np.array([1e-12, 1e-12, 0.5])
    raw = daqp.Model()
    raw.settings = {"primal_tol": 1e-10, "eta_prox": 1e-10}
    assert raw.setup(H, g, C, hi, lo, np.zeros(3, dtype=np.int32))[0] == -6  # the refusal
    none = np.zeros((0, n))
    sol = registry.make_backend("daqp").solve(
        H, g, none, np.zeros(0), C, lo, hi, np.full(n, -np.inf), np.full(n, np.inf)
    )
    assert sol.x is not None, sol.status
    # Closed form: (1, 1) projected off v, and x2 on its bound.
    np.testing.assert_allclose(sol.x, [0.16, -0.12, 0.5], atol=1e-9)
    y_A, y_C, z = sol.duals
    assert y_C.shape == (3,) and y_A.shape == (0,)
    np.testing.assert_allclose(H @ sol.x + g + C.T @ y_C + z, 0.0, atol=1e-8)
