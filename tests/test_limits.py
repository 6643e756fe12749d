"""Joint limits hold over long runs; a start outside the limits only moves back in.

The limits are checked against the Pinocchio model's ``lowerPositionLimit`` /
``upperPositionLimit`` and ``velocityLimit`` directly after ``pin.integrate``, not through
wbik's own limit code.

Step counts (RUNS below): panda 3000 (osqp) + 2000 (proxqp), talos 1800 (proxqp) + 200 (osqp):
7000 steps, 5000 on panda and 2000 on talos. OSQP takes 20 to 80 ms per talos step here (many
level QPs run to its 20000-iteration cap), hence the shorter osqp run on talos. Every other
segment of 50 steps runs with ``shortcut=False`` so that the backend's solution is what gets
clipped; towards reachable (forward kinematics of a random configuration) and
unreachable (2 m away) targets, with postures pulling joints beyond their limits.
"""

from __future__ import annotations

import zlib

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import limited_joints, random_se3_near

import wbik

#: (robot, backend, steps)
RUNS = [
    ("panda", "osqp", 3000),
    ("panda", "proxqp", 2000),
    ("talos", "proxqp", 1800),
    ("talos", "osqp", 200),
]
SEGMENT = 50  # steps per target
LIMIT_TOL = 1e-9


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, keys)).encode()))


def _limits(robot):
    joints = limited_joints(robot)
    iq = np.array([j[0] for j in joints])
    iv = np.array([j[1] for j in joints])
    lo = np.array([j[2] for j in joints])
    hi = np.array([j[3] for j in joints])
    return iq, iv, lo, hi


def _beyond_posture(robot, rng, lo, hi, iq):
    """A posture target with a third of the joints 0.3 rad beyond one of their limits."""
    q = robot.random_configuration(rng)
    pick = rng.random(iq.size) < 1 / 3
    up = rng.random(iq.size) < 0.5
    q[iq[pick & up]] = hi[pick & up] + 0.3
    q[iq[pick & ~up]] = lo[pick & ~up] - 0.3
    return q


def test_step_budget():
    steps = {}
    for name, _, n in RUNS:
        steps[name] = steps.get(name, 0) + n
    assert all(n >= 2000 for n in steps.values()), steps


@pytest.mark.parametrize("name,backend,steps", RUNS)
def test_long_runs_never_leave_the_joint_limits(name, backend, steps):
    robot = wbik.load_robot(name)
    model = robot.model
    rng = _rng("limits", name, backend)
    iq, iv, lo, hi = _limits(robot)
    vmax = np.array(model.velocityLimit, dtype=float)
    conf = wbik.Configuration(robot)
    hands = [wbik.FrameTask(f, orientation_cost=0.2) for f in robot.frames["end_effectors"]]
    posture = wbik.PostureTask(cost=0.05)
    hard = []
    if name == "talos":
        hard = [wbik.FrameTask(f) for f in robot.frames["feet"]]
        for foot in hard:
            foot.set_target_from_configuration(conf)
    stack = wbik.Stack(hard=hard, levels=[hands, [posture]])
    solvers = {
        False: wbik.Solver(stack, qp=backend, shortcut=False),
        True: wbik.Solver(stack, qp=backend, shortcut=True),
    }
    worst, near, qp_steps, statuses = 0.0, 0, 0, {}
    for k in range(steps):
        if k % SEGMENT == 0:
            for hand in hands:
                if rng.random() < 0.5:  # reachable: a pose the hand has at a random q
                    data = model.createData()
                    pin.framesForwardKinematics(model, data, robot.random_configuration(rng))
                    hand.set_target(data.oMf[robot.frame_id(hand.frame)])
                else:  # unreachable
                    hand.set_target(random_se3_near(conf.frame_pose(hand.frame), rng, 2.0, 1.0))
            posture.set_target(_beyond_posture(robot, rng, lo, hi, iq))
            dt = float(rng.choice([0.01, 0.05, 0.2]))
            shortcut = bool((k // SEGMENT) % 2)
        q = conf.q.copy()
        res = solvers[shortcut].step(conf, dt)
        statuses[res.status] = statuses.get(res.status, 0) + 1
        qp_steps += any(lev.method == "qp" for lev in res.levels)
        assert np.isfinite(res.velocity).all()
        v_excess = np.abs(res.velocity[iv]) - vmax[iv]
        assert v_excess.max() <= 1e-9 * vmax[iv].max(), f"step {k}: velocity limit exceeded"
        q_next = pin.integrate(model, q, res.velocity * dt)
        conf.integrate_inplace(res.velocity, dt)
        np.testing.assert_array_equal(conf.q, q_next)
        out = np.maximum(lo - q_next[iq], q_next[iq] - hi).max()
        worst = max(worst, out)
        assert out <= LIMIT_TOL, f"step {k} ({res.status}, shortcut={shortcut}): {out:.3g} outside"
        near += bool(np.min(np.minimum(q_next[iq] - lo, hi - q_next[iq])) < 1e-6)
    # the runs do press joints against their limits, and the backend does solve steps
    assert near >= steps // 4, f"only {near} steps ended on a limit"
    assert qp_steps >= steps // 4, f"only {qp_steps} steps solved by {backend}"


def _outside_start(robot, joint: str, side: str):
    q = robot.q_ref.copy()
    j = robot.model.joints[robot.joint_id(joint)]
    lo = robot.model.lowerPositionLimit[j.idx_q]
    hi = robot.model.upperPositionLimit[j.idx_q]
    q[j.idx_q] = hi + 0.1 if side == "upper" else lo - 0.1
    return q, j.idx_q, lo, hi


OUTSIDE = [("panda", "panda_joint4"), ("talos", "arm_left_4_joint")]


@pytest.mark.parametrize("shortcut", [False, True], ids=["qp", "shortcut"])
@pytest.mark.parametrize("backend", ["osqp", "proxqp"])
@pytest.mark.parametrize("side", ["upper", "lower"])
@pytest.mark.parametrize("name,joint", OUTSIDE)
def test_start_outside_moves_back_monotonically(name, joint, side, backend, shortcut):
    robot = wbik.load_robot(name)
    q0, idx, lo, hi = _outside_start(robot, joint, side)
    conf = wbik.Configuration(robot, q0)
    hand = wbik.PositionTask(robot.frame("end_effectors"))
    hand.set_target_from_configuration(conf)
    posture = wbik.PostureTask()
    posture.set_target(robot.q_ref)  # inside: pulls the joint back
    solver = wbik.Solver(wbik.Stack(levels=[[posture], [hand]]), qp=backend, shortcut=shortcut)
    dt = 0.01
    vmax = robot.model.velocityLimit[robot.model.joints[robot.joint_id(joint)].idx_v]

    def outside(q):
        return max(q[idx] - hi, lo - q[idx], 0.0)

    dist = [outside(conf.q)]
    first = solver.step(conf, dt)
    assert any(joint in note for note in first.violated), first.violated
    for _ in range(40):
        res = solver.step(conf, dt)
        conf.integrate_inplace(res.velocity, dt)
        dist.append(outside(conf.q))
    dist = np.array(dist)
    assert dist[0] == pytest.approx(0.1)
    assert np.all(np.diff(dist) <= 1e-12), f"moved further out: {dist}"
    assert dist[-1] == 0.0, f"still {dist[-1]:.3g} outside after 40 steps"
    # at most v_max dt per step: the return takes ceil(0.1 / (v_max dt)) steps at least
    assert np.all(-np.diff(dist) <= vmax * dt + 1e-12)
    # and once inside, it stays inside
    inside = np.flatnonzero(dist == 0.0)[0]
    assert np.all(dist[inside:] == 0.0)


@pytest.mark.parametrize("shortcut", [False, True], ids=["qp", "shortcut"])
@pytest.mark.parametrize("backend", ["osqp", "proxqp"])
@pytest.mark.parametrize("name,joint", OUTSIDE)
def test_start_outside_never_goes_further_out(name, joint, backend, shortcut):
    """A task pulling the joint further out cannot: the joint stays where it is."""
    robot = wbik.load_robot(name)
    q0, idx, lo, hi = _outside_start(robot, joint, "upper")
    conf = wbik.Configuration(robot, q0)
    pull = wbik.JointTask({joint: hi + 0.5})
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    solver = wbik.Solver(wbik.Stack(levels=[[pull], [posture]]), qp=backend, shortcut=shortcut)
    for _ in range(30):
        res = solver.step(conf, 0.01)
        conf.integrate_inplace(res.velocity, 0.01)
        assert conf.q[idx] - hi <= 0.1 + 1e-12
    assert conf.q[idx] - hi == pytest.approx(0.1, abs=1e-9)
    # every other joint stays inside its limits
    iq, _, lo_all, hi_all = _limits(robot)
    others = iq != idx
    assert np.all(conf.q[iq][others] >= lo_all[others] - LIMIT_TOL)
    assert np.all(conf.q[iq][others] <= hi_all[others] + LIMIT_TOL)


def test_a_joint_resting_on_its_limit_is_reported_active():
    """A joint on its lower limit that the posture pulls further down stays there (dq = 0)
    step after step, and every step names its lower bound in ``active`` (not only the step
    that brought it there)."""
    robot = wbik.load_robot("ur5")
    q = robot.q_ref.copy()
    j = robot.joint_id("elbow_joint")
    i = robot.model.joints[j].idx_q
    q[i] = robot.model.lowerPositionLimit[i]
    conf = wbik.Configuration(robot, q)
    posture = wbik.PostureTask()
    target = robot.q_ref.copy()
    target[i] = robot.model.lowerPositionLimit[i] - 1.0  # beyond the limit
    posture.set_target(target)
    solver = wbik.Solver(wbik.Stack(levels=[[posture]]))
    for _ in range(5):
        result = solver.step(conf, 0.01)
        assert abs(result.velocity[robot.model.joints[j].idx_v]) <= 1e-12
        assert "elbow_joint lower bound" in result.active
        assert "elbow_joint upper bound" not in result.active
        conf.integrate_inplace(result.velocity, 0.01)
    assert conf.q[i] == pytest.approx(robot.model.lowerPositionLimit[i], abs=1e-12)
