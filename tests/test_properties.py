"""Property-based tests (hypothesis): random robots, random stacks, every installed backend.

Profiles (registered in ``tests/conftest.py``): ``ci`` (the default, under a minute) and
``long`` (10,000 examples a test): ``python -m pytest tests/test_properties.py
--hypothesis-profile=long`` or ``WBIK_HYPOTHESIS_PROFILE=long``.

Properties of one step from a random state:
- the velocity is finite and only documented exceptions (:class:`wbik.WbikError`) are raised;
- from inside the limits, the integrated configuration stays inside them (1e-9);
- level k's optimum (equalities and inequality bands) equals what the levels 1..k alone give (strict priorities: the levels
  below never degrade it), checked against each task's own Jacobian and error;
- every backend reaches the exact active-set solver's (DAQP) level optima;
- the same inputs give the same output (every level's optimum; the velocity itself with the
  backends that are deterministic), and the inputs are not mutated.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import wbik

ROBOTS = ("ur5", "panda", "z1", "tiago", "talos", "g1")
BACKENDS = wbik.available_backends()
#: Backends whose answer to a given QP is the same every run (ProxQP's iterates vary by about
#: 1e-11 between two solves of the same QP in one process, with the memory alignment of its
#: buffers; along directions no level weighs, the cascade's answer may then differ too).
DETERMINISTIC = ("daqp", "qpsolvers:quadprog", "qpsolvers:daqp", "casadi:qpoases")
#: Level optima agree to this (squared task units, relative to 1 + the optimum).
OPT_TOL = 1e-6


@functools.cache
def _robot(name: str) -> wbik.Robot:
    return wbik.load_robot(name)


def _frames(robot) -> list[str]:
    """Frames that move with a joint (the tip of each role and a few bodies along the way)."""
    names = [f for role in robot.frames.values() for f in role]
    bodies = [f.name for f in robot.model.frames if f.type == pin.FrameType.BODY and f.parentJoint]
    return sorted(set(names) | set(bodies[:: max(1, len(bodies) // 6)]))


@st.composite
def problems(draw):
    """(robot, q, task recipes per level, hard recipes, dt, backend)."""
    name = draw(st.sampled_from(ROBOTS))
    robot = _robot(name)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    q = robot.random_configuration(rng)
    outside = draw(st.booleans()) and robot.limited_q.size > 0
    if outside:  # one joint past a limit by up to 0.3 rad
        i = int(rng.integers(robot.limited_q.size))
        over = float(rng.uniform(0.01, 0.3))
        q[robot.limited_q[i]] = (
            robot.upper[i] + over if rng.random() < 0.5 else robot.lower[i] - over
        )
    frames = _frames(robot)
    kind = st.sampled_from(
        ["frame", "position", "orientation", "com", "posture", "position_band", "com_band"]
    )
    levels = draw(
        st.lists(
            st.lists(
                st.tuples(kind, st.sampled_from(frames), st.floats(0.0, 2.0)),
                min_size=1,
                max_size=3,
            ),
            min_size=1,
            max_size=4,
        )
    )
    hard = []
    if "feet" in robot.frames and draw(st.booleans()):
        hard = [("hold", f, 0.0) for f in robot.frames["feet"]]
    if draw(st.booleans()):  # a hard inequality: the CoM kept in a box around a target
        hard.append(("com_band", frames[0], draw(st.floats(0.0, 0.3))))
    dt = 10 ** draw(st.floats(-4.0, np.log10(0.5)))
    backend = draw(st.sampled_from(BACKENDS))
    return name, q, levels, hard, dt, backend, seed


def _build(robot, conf, recipe, rng, name):
    """One task from its recipe; names are unique in a stack (a stack refuses duplicates)."""
    kind, frame, reach = recipe
    gain = float(rng.uniform(0.1, 1.0))
    if kind == "posture":
        task = wbik.PostureTask(cost=float(rng.uniform(0.01, 1.0)), gain=gain, name=name)
        task.set_target(robot.random_configuration(rng))
        return task
    if kind == "com":
        task = wbik.CoMTask(gain=gain, name=name)
        task.set_target(conf.com + reach * rng.normal(size=3) / np.sqrt(3))
        return task
    if kind == "com_band":  # an inequality: |c - c*| <= b per axis, c* up to 0.3 m away
        b = float(rng.uniform(0.01, 0.2))
        task = wbik.CoMTask(gain=gain, lower=-b, upper=b, name=name)
        task.set_target(conf.com + reach * rng.normal(size=3) / np.sqrt(3))
        return task
    if kind == "hold":
        task = wbik.FrameTask(frame, name=name)
        task.set_target_from_configuration(conf)
        return task
    pose = conf.frame_pose(frame)
    # reach 0..2 m/rad: near targets and targets far out of reach
    move = pin.exp6(pin.Motion(reach * rng.normal(size=6) / np.sqrt(6)))
    target = pose * move
    if kind == "frame":
        task = wbik.FrameTask(
            frame, gain=gain, orientation_cost=float(rng.uniform(0.1, 1.0)), name=name
        )
        task.set_target(target)
    elif kind == "position":
        task = wbik.PositionTask(frame, gain=gain, name=name)
        task.set_target(target.translation)
    elif kind == "position_band":  # an inequality band of half-width b around the target
        b = float(rng.uniform(0.01, 0.2))
        task = wbik.PositionTask(frame, gain=gain, lower=-b, upper=b, name=name)
        task.set_target(target.translation)
    else:
        task = wbik.OrientationTask(frame, gain=gain, name=name)
        task.set_target(target)
    return task


def _stack(robot, conf, levels, hard, seed, upto=None):
    rng = np.random.default_rng(seed)
    built = [
        [_build(robot, conf, r, rng, f"L{k}.{i}") for i, r in enumerate(level)]
        for k, level in enumerate(levels)
    ]
    hard_tasks = [_build(robot, conf, r, rng, f"hard.{i}") for i, r in enumerate(hard)]
    return wbik.Stack(hard=hard_tasks, levels=built[:upto] if upto else built), built, hard_tasks


def _objective(tasks, conf, dq, dt=0.01) -> float:
    """Level objective from each task's own rows ``lo <= J dq <= hi``: sum of |cost * excess|^2
    (for an equality ``lo == hi == -gain e``, the excess is ``|J dq + gain e|``; for a band,
    the slack the level pays)."""
    total = 0.0
    for t in tasks:
        J, lo, hi, cost = t.compute_rows(conf, dt)
        c = J @ dq
        r = cost * (np.maximum(lo - c, 0.0) + np.maximum(c - hi, 0.0))
        total += float(r @ r)
    return total


def _step(problem, qp=None, upto=None):
    name, q, levels, hard, dt, backend, seed = problem
    robot = _robot(name)
    conf = wbik.Configuration(robot, q)
    stack, built, hard_tasks = _stack(robot, conf, levels, hard, seed, upto)
    solver = wbik.Solver(stack, qp=qp or backend, contact_refinement=False)
    res = solver.step(conf, dt)
    return robot, conf, res, built, hard_tasks


PROFILE = settings(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@PROFILE
@given(problems())
def test_a_step_is_finite_within_limits_and_repeatable(problem):
    name, q, levels, hard, dt, backend, seed = problem
    q_before = q.copy()
    try:
        robot, conf, res, built, _ = _step(problem)
    except wbik.WbikError as exc:
        event(f"raised {type(exc).__name__}")
        return  # documented, named errors only; anything else fails the test
    event(f"status {res.status}")  # counts in --hypothesis-show-statistics
    assert np.isfinite(res.velocity).all()
    assert np.array_equal(q, q_before)  # the input is not mutated
    assert np.array_equal(conf.q, q_before)
    q_next = conf.integrate(res.velocity, dt)
    if robot.within_limits(q_before):
        assert robot.within_limits(q_next, 1e-9), (name, backend)
    again = _step(problem)[2]
    assert again.status == res.status
    for tasks in built:  # every level's optimum, to rounding
        a, b = _objective(tasks, conf, res.dq), _objective(tasks, conf, again.dq)
        assert abs(a - b) <= 1e-9 * (1 + a), (backend, a, b)
    if backend in DETERMINISTIC:
        assert np.array_equal(again.velocity, res.velocity), backend


@PROFILE
@given(problems())
def test_lower_levels_never_degrade_a_level_and_backends_agree(problem):
    name, q, levels, hard, dt, backend, seed = problem
    robot, conf, res, built, _ = _step(problem)
    event(f"{backend}: {res.status}")
    assume(res.status in ("ok", "recovering"))
    exact = _step(problem, qp="daqp")[2]
    n_levels = len(built)
    for k in range(n_levels):
        mine = _objective(built[k], conf, res.dq)
        # A level the smoothing damped has an optimum that depends on which optimum the levels
        # above chose (their residual sets the damping), and so do the levels below it:
        # backends may pick different ones where those are not unique (zero-cost rows), so
        # only levels with no damped level at or above them are compared across backends.
        # Strictness (below) is checked for every level.
        undamped = all(info.damping == 0.0 for run in (res, exact) for info in run.levels[: k + 2])
        if exact.status in ("ok", "recovering") and undamped:
            ref = _objective(built[k], conf, exact.dq)
            assert abs(mine - ref) <= OPT_TOL * (1 + ref), (k, backend, mine, ref, res.levels)
        if k + 1 < n_levels:
            _, _, alone, built_k, _ = _step(problem, upto=k + 1)
            if alone.status in ("ok", "recovering"):
                ref = _objective(built_k[k], conf, alone.dq)
                assert abs(mine - ref) <= OPT_TOL * (1 + ref), (k, backend, mine, ref)
