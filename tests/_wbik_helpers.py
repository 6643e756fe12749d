"""Shared references for the task-priority tests: independent of wbik's own code paths.

* ``fd_jacobian``: central finite differences of ``task.compute_error`` along ``pin.integrate``
  directions, one fresh ``wbik.Configuration`` per perturbed q.
* ``box_bounds``: the joint-limit bounds on dq written from the Pinocchio model directly (DESIGN.md
  "Joint limits as bounds"), not through ``wbik.limits``.
* ``run_forked``: run a function over items in a forked child with a per-item timeout, so a QP
  backend that hangs in C code fails its test instead of hanging the suite.
* ``cached_robot``, ``fk``: one loaded robot per name, and a frame pose by Pinocchio's own
  forward kinematics on fresh data (the reference of the classical-IK tests).
* ``build_case``: random stack ``seed`` of the backend-agreement tests (qp/test_backends, and
  cascade/test_compiled's compiled-against-NumPy comparison).
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import traceback

import coal
import numpy as np
import pinocchio as pin

import wbik
from wbik.collision import Obstacle, convex_collision_model

FD_STEP = 1e-6


@functools.cache
def cached_robot(name: str):
    return wbik.load_robot(name)


def fk(robot, q, frame) -> pin.SE3:
    """Pose of ``frame`` at ``q`` from ``framesForwardKinematics`` on fresh data (a copy)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return pin.SE3(data.oMf[robot.model.getFrameId(frame)])


def fd_jacobian(task, robot, q, h: float = FD_STEP) -> np.ndarray:
    """Central differences of ``task.compute_error`` at q along each tangent direction."""
    nv = robot.nv
    cols = []
    for i in range(nv):
        d = np.zeros(nv)
        d[i] = h
        ep = task.compute_error(wbik.Configuration(robot, pin.integrate(robot.model, q, d)))
        em = task.compute_error(wbik.Configuration(robot, pin.integrate(robot.model, q, -d)))
        cols.append((ep - em) / (2 * h))
    return np.column_stack(cols)


def limited_joints(robot):
    """(idx_q, idx_v, lower, upper) of the non-base 1-DoF joints with finite limits, from the
    Pinocchio model."""
    model = robot.model
    first = 1 if robot.base == "fixed" else 2
    out = []
    for jid in range(first, model.njoints):
        j = model.joints[jid]
        if j.nq != 1 or j.nv != 1:
            continue
        lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
        if np.isfinite(lo) and np.isfinite(hi) and abs(lo) < 1e10 and abs(hi) < 1e10 and lo < hi:
            out.append((j.idx_q, j.idx_v, lo, hi))
    return out


def box_bounds(robot, q, dt, position=True, velocity=True):
    """``max(q_min - q, -v_max dt) <= dq <= min(q_max - q, v_max dt)``, with ``lb <= 0 <= ub``."""
    nv = robot.nv
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    if velocity:
        vmax = np.array(robot.model.velocityLimit, dtype=float)
        vmax[~np.isfinite(vmax) | (vmax <= 0) | (vmax > 1e10)] = np.inf
        lb, ub = -vmax * dt, vmax * dt
    if position:
        for iq, iv, lo, hi in limited_joints(robot):
            lb[iv] = max(lb[iv], min(lo - q[iq], 0.0))
            ub[iv] = min(ub[iv], max(hi - q[iq], 0.0))
    return lb, ub


def joint_name_of_v(robot, iv: int) -> str:
    model = robot.model
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        if j.idx_v <= iv < j.idx_v + j.nv:
            return model.names[jid]
    raise KeyError(iv)


def _child(conn, fn, items, start):
    for i in range(start, len(items)):
        try:
            out = ("ok", fn(items[i]))
        except BaseException as exc:  # report, never hang the parent
            out = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        conn.send((i, out))
    conn.close()


def run_forked(fn, items, timeout: float = 10.0, max_timeouts: int = 2):
    """``[fn(item) for item in items]`` in a forked child, each result ``("ok", value)`` or
    ``("error", text)``. An item that takes more than ``timeout`` seconds is reported as
    ``("timeout", seconds)``; the child is killed and a new one goes on with the next item.
    After ``max_timeouts`` timeouts the remaining items are ``("skipped", None)``."""
    items = list(items)
    ctx = mp.get_context("fork")
    results: list = []
    timeouts = 0
    while len(results) < len(items) and timeouts < max_timeouts:
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(child, fn, items, len(results)), daemon=True)
        proc.start()
        child.close()
        try:
            while len(results) < len(items):
                if not parent.poll(timeout):
                    results.append(("timeout", timeout))
                    timeouts += 1
                    break
                try:
                    _, out = parent.recv()
                except EOFError:
                    results.append(("error", "child died"))
                    break
                results.append(out)
        finally:
            if proc.is_alive():
                proc.kill()
            proc.join()
            parent.close()
    results += [("skipped", None)] * (len(items) - len(results))
    return results


def random_se3_near(T: pin.SE3, rng, dist: float, angle: float) -> pin.SE3:
    """``T`` moved by ``dist`` m in a random world direction and rotated by ``angle`` rad."""
    d = rng.normal(size=3)
    w = rng.normal(size=3)
    R = pin.exp3(w / np.linalg.norm(w) * angle) @ T.rotation
    return pin.SE3(R, T.translation + dist * d / np.linalg.norm(d))


# ---------------------------------------------------------------------- reference cascade
def _qp_quadprog(H, g, G, h):
    """min 1/2 z^T H z + g^T z  s.t.  G z <= h  (quadprog, Goldfarb-Idnani, called directly)."""
    import quadprog

    keep = np.isfinite(h)
    G, h = G[keep], h[keep]
    H = 0.5 * (H + H.T)
    if G.shape[0] == 0:
        return np.linalg.solve(H, -g)
    return quadprog.solve_qp(H, -g, -G.T, -h, 0)[0]


def reference_cascade(stack, conf, dt, lb, ub, damping: float = 1e-12) -> np.ndarray:
    """The strict-priority step by explicit elimination, written apart from wbik.cascade.

    Level k minimises ``|W (A x - b)|^2 + |w_s s|^2 + damping |x - x_{k-1}|^2`` over the optimal
    set of the levels above, parameterised as ``x = x_{k-1} + N z`` (N: orthonormal basis of the
    directions the levels above leave free, so no equality constraint is ever handed to a
    solver), subject to the box ``lb <= x <= ub``, the hard inequality rows (opened to admit the
    current point) and the bands of the inequality rows above at their optimal slack. Each QP
    goes to quadprog directly. Rows come from ``task.compute_rows`` (checked against finite
    differences in test_tasks.py).
    """
    n = conf.model.nv
    x = np.zeros(n)
    N = np.eye(n)
    G = np.vstack([np.eye(n), -np.eye(n)])
    h = np.concatenate([ub, -lb])
    levels = [[t.compute_rows(conf, dt) + (t,) for t in level] for level in stack.levels]
    hard_in = [r for r in levels[0] if r[4].is_inequality]
    for J, lo, hi, _c, _t in hard_in:
        G = np.vstack([G, J, -J])
        h = np.concatenate([h, np.maximum(hi, 0.0), -np.minimum(lo, 0.0)])
    non_empty = [k for k, lev in enumerate(levels) if lev]
    for k in non_empty:
        eq = [r for r in levels[k] if not r[4].is_inequality]
        ineq = [] if k == 0 else [r for r in levels[k] if r[4].is_inequality]
        mu = sum(
            t.lm_damping * float((c * lo) @ (c * lo)) for J, lo, hi, c, t in eq if t.lm_damping
        )
        d = N.shape[1]
        if d == 0:
            break
        if eq:
            WA = np.vstack([c[:, None] * J for J, lo, hi, c, t in eq])
            wb = np.concatenate([c * lo for J, lo, hi, c, t in eq])
        else:
            WA, wb = np.zeros((0, n)), np.zeros(0)
        mi = sum(r[0].shape[0] for r in ineq)
        reg = max(damping + mu, 1e-12)
        # variables (z, s): x = x + N z; slack rows lo <= C x - s <= hi
        M = WA @ N
        H = np.zeros((d + mi, d + mi))
        g = np.zeros(d + mi)
        H[:d, :d] = M.T @ M + reg * np.eye(d)
        g[:d] = -M.T @ (wb - WA @ x)
        Gz = np.hstack([G @ N, np.zeros((G.shape[0], mi))])
        # x is feasible by construction: clip round-off so that z = 0 stays feasible
        hz = np.maximum(h - G @ x, 0.0)
        if mi:
            C = np.vstack([r[0] for r in ineq])
            lo = np.concatenate([r[1] for r in ineq])
            hi = np.concatenate([r[2] for r in ineq])
            wc = np.concatenate([r[3] for r in ineq])
            H[d:, d:] = np.diag(np.maximum(wc**2, 1e-12))
            CN = C @ N
            Gz = np.vstack([Gz, np.hstack([CN, -np.eye(mi)]), np.hstack([-CN, np.eye(mi)])])
            hz = np.concatenate([hz, hi - C @ x, -(lo - C @ x)])
        sol = _qp_quadprog(H, g, Gz, hz)
        x = x + N @ sol[:d]
        if mi:
            c = C @ x
            G = np.vstack([G, C, -C])
            h = np.concatenate([h, np.maximum(hi, c), -np.minimum(lo, c)])
        if eq and k != non_empty[-1]:
            U, S, Vt = np.linalg.svd(M, full_matrices=True)
            rank = int(np.count_nonzero(S > 1e-9 * S[0])) if S.size and S[0] > 0 else 0
            N = N @ Vt[rank:].T
    return np.clip(x, lb, ub)


#: CasADi plugins whose answers on wbik's QPs are known to be off (seen in these tests and in
#: ``wbik bench qps``): the accuracy tests leave them out; ``qp/test_backends`` checks that they
#: still report failures and keep the bounds.
UNRELIABLE_BACKENDS = {
    "casadi:daqp": "CasADi's daqp plugin returns suboptimal points on degenerate level QPs",
    "casadi:highs": "HiGHS's QP solver stops at about 1e-6 accuracy on these QPs",
}


def backend_params(backends):
    """The backends whose answers the accuracy tests hold to their tolerances."""
    return [b for b in backends if b not in UNRELIABLE_BACKENDS]


#: The robots and the number of the random stacks of :func:`build_case`.
ROBOTS = ("ur5", "panda", "talos", "tiago")
N_STACKS = 50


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


# ---------------------------------------------------------------------- collision references
#: Security and influence distances [m] and damper speed [m/s] of the collision tests.
D_S, D_I, XI = 0.02, 0.08, 0.5


class Reference:
    """Exact distances of a task's pairs by ``coal.distance``, placed from forward kinematics."""

    def __init__(self, robot, pairs, obstacles=(), tol: float = 1e-12):
        self.robot, self.data = robot, robot.model.createData()
        robot_geoms = {g.name: g for g in convex_collision_model(robot)}
        self.obstacles = {o.name: o for o in obstacles}
        self.pairs = [(robot_geoms[p.first], robot_geoms.get(p.second, p.second)) for p in pairs]
        self.req = coal.DistanceRequest()
        self.req.gjk_tolerance = self.req.epa_tolerance = tol
        self.req.gjk_max_iterations = 2000

    def _place(self, g):
        if isinstance(g, str):  # an obstacle, by name
            o = self.obstacles[g]
            return o.geometry, o.pose
        return g.geometry, self.data.oMi[g.parentJoint] * g.placement

    def __call__(self, q) -> np.ndarray:
        pin.forwardKinematics(self.robot.model, self.data, q)
        out = np.empty(len(self.pairs))
        for k, (a, b) in enumerate(self.pairs):
            (ga, Ma), (gb, Mb) = self._place(a), self._place(b)
            res = coal.DistanceResult()
            coal.distance(
                ga,
                coal.Transform3s(Ma.rotation, Ma.translation),
                gb,
                coal.Transform3s(Mb.rotation, Mb.translation),
                self.req,
                res,
            )
            out[k] = res.min_distance
        return out


def panda_wall(gap: float):
    """A Panda at q_ref and a 4 cm wall ``gap`` metres ahead of its hand."""
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    p0 = conf.frame_pose("panda_hand_tcp").translation.copy()
    wall = Obstacle.box((0.04, 1.0, 1.0), (p0[0] + gap + 0.02, 0.0, 0.6), name="wall")
    return robot, conf, p0, wall


def wall_stack(wall, target, avoid: bool):
    """The hand to ``target`` over a posture, with (``avoid``) a hard collision task on the wall."""
    hand = wbik.PositionTask("panda_hand_tcp")
    hand.set_target(target)
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(wbik.load_robot("panda").q_ref)
    task = wbik.CollisionAvoidanceTask(
        self_collision=False, obstacles=[wall], security_distance=D_S,
        influence_distance=D_I, xi=XI,
    )  # fmt: skip
    return wbik.Stack(hard=[task] if avoid else [], levels=[[hand, posture]]), task
