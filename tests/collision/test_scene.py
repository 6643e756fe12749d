"""Collision avoidance: distance rows, the velocity damper, pair selection, closed-loop safety.

References are independent of the rows under test: distances come from ``coal.distance`` on
geometries placed from ``pinocchio.forwardKinematics`` (``oMi[parent] * placement``) with a
tight GJK tolerance, finite differences run along ``pin.integrate`` directions, and the damper
bound is written from DESIGN.md's formula.
"""

from __future__ import annotations

import warnings

import coal
import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import D_I, D_S, XI, Reference, panda_wall, wall_stack

import wbik
from wbik import native
from wbik.collision import (
    CollisionPairWarning,
    CollisionScene,
    Obstacle,
    PairGroup,
    convex_collision_model,
    velocity_damper_bound,
)

TALOS_ARM = ["arm_left_*", "wrist_left_*", "gripper_left_*"]
TALOS_BODY = ["torso_*", "base_link"]


QP_TALOS = "proxqp"


# ---------------------------------------------------------------------- independent references
def fd_distance_jacobian(ref: Reference, q: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Central differences (pairs, nv) of the reference distances along tangent directions."""
    model = ref.robot.model
    cols = []
    for j in range(model.nv):
        e = np.zeros(model.nv)
        e[j] = h
        cols.append((ref(pin.integrate(model, q, e)) - ref(pin.integrate(model, q, -e))) / (2 * h))
    return np.column_stack(cols)


def damper_reference(d, d_s, d_i, xi, dt):
    """DESIGN.md's damper in displacement form, written out case by case [m].

    Between d_s and d_i: ``d_dot >= -xi (d - d_s)/(d_i - d_s)`` times dt, never closing more
    than ``d - d_s``; beyond d_i: free travel down to d_i, then the damper; within 10 um inside
    d_s: hold; deeper: move out at the rate the damper would close.
    """
    rate = min(1.0, xi * dt / (d_i - d_s))
    if d >= d_i:
        return -(d - d_i) - min(xi * dt, d_i - d_s)
    if d >= d_s:
        return max(-xi * dt * (d - d_s) / (d_i - d_s), -(d - d_s))
    if d > d_s - 1e-5:
        return 0.0
    return rate * (d_s - d)


# ---------------------------------------------------------------------- the damper bound
def test_damper_bound_matches_design_formula_and_never_tunnels():
    rng = np.random.default_rng(3)
    for _ in range(400):
        d_s = rng.uniform(0.0, 0.05)
        d_i = d_s + rng.uniform(0.01, 0.2)
        xi, dt = rng.uniform(0.05, 2.0), 10 ** rng.uniform(-3, 0)
        d = rng.uniform(-0.05, 0.5)
        lo = float(velocity_damper_bound(d, d_s, d_i, xi, dt))
        assert lo == pytest.approx(damper_reference(d, d_s, d_i, xi, dt), abs=1e-12)
        if d > d_s:  # displacement form: one step never closes more than d - d_s
            assert -lo <= d - d_s + 1e-15
    # Dimensionally a displacement: inside the band and below the cap it scales with dt (m/s
    # times s); a velocity bound used as a displacement (1/dt too loose) would not.
    d, d_s, d_i, xi = 0.05, 0.02, 0.1, 0.2
    assert velocity_damper_bound(d, d_s, d_i, xi, 0.02) == pytest.approx(
        2 * velocity_damper_bound(d, d_s, d_i, xi, 0.01)
    )
    assert velocity_damper_bound(d, d_s, d_i, xi, 0.5) == pytest.approx(-(d - d_s))


# ---------------------------------------------------------------------- distance Jacobian rows
def _obstacles_near(p: np.ndarray) -> list[Obstacle]:
    rot = pin.rpy.rpyToMatrix
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, (20, 3))
    return [
        Obstacle.sphere(0.05, p + [0.12, 0.0, 0.0]),
        Obstacle.box((0.1, 0.2, 0.1), pin.SE3(rot(0.3, 0.2, 0.1), p + [0.0, 0.18, 0.0])),
        Obstacle.capsule(0.04, 0.2, pin.SE3(rot(1.0, 0.2, 0.1), p + [0.0, -0.18, 0.0])),
        Obstacle.cylinder(0.04, 0.2, pin.SE3(rot(0.0, 1.2, 0.1), p + [-0.12, 0.0, 0.12])),
        Obstacle.floor(p[2] - 0.3),
        Obstacle.wall(p + [0.0, 0.0, 0.3], [0.0, 0.0, -1.0], name="ceiling"),
        Obstacle.convex(pts, p + [0.0, 0.0, 0.18]),
    ]


@pytest.mark.filterwarnings("ignore::wbik.collision.CollisionPairWarning")  # TALOS: 1 near pair
@pytest.mark.parametrize("robot_name", ["ur5", "panda", "talos"])
def test_distance_rows_match_finite_differences(robot_name):
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    ee = robot.frames["end_effectors"][0]
    obstacles = _obstacles_near(conf.frame_pose(ee).translation)
    links = TALOS_ARM + TALOS_BODY if robot_name == "talos" else "all"
    task = wbik.CollisionAvoidanceTask(self_collision=False, obstacles=obstacles, links=links)
    if robot_name == "talos":
        task.add_self_collision(TALOS_ARM, TALOS_BODY)  # moved by the free-flyer on both sides
    else:
        task.add_self_collision()
    task.bind(robot)
    scene = task.scene
    ref = Reference(robot, scene.pairs, obstacles)
    rng = np.random.default_rng(1)
    for _ in range(50):  # a configuration with every pair apart (penetration: next test)
        q = pin.integrate(robot.model, robot.q_ref, rng.uniform(-0.3, 0.3, robot.nv))
        if ref(q).min() > 0.005:
            break
    conf.update(q)
    idx, d, J, _ = scene.exact_rows(conf)
    assert (idx == np.arange(len(scene.pairs))).all()
    assert np.abs(d - ref(q)).max() < 1e-8  # the scene's distances
    fd = fd_distance_jacobian(ref, q)
    kinds = {o.name: type(o.geometry).__name__ for o in obstacles}
    for row, k in enumerate(idx):
        pair = scene.pairs[k]
        # GJK on a cylinder converges slowly (flat caps, curved side): its witness is coarser.
        cylinder = any(isinstance(ref._place(g)[0], coal.Cylinder) for g in ref.pairs[k])
        tol = 1e-4 if cylinder else 1e-5
        err = np.abs(J[row] - fd[row]).max()
        assert err < tol, f"{pair.first} / {pair.second} (d = {d[row]:.4f} m): {err:.2e}"
    if robot_name == "talos":  # self pairs: the base columns cancel exactly
        self_rows = [r for r, k in enumerate(idx) if scene.pairs[k].second not in kinds]
        assert np.abs(J[self_rows][:, :6]).max() < 1e-12
    # Half-spaces and penetrating pairs are among those checked.
    assert any(scene.pairs[k].second == "floor" for k in idx)


def test_penetrating_pair_rows_follow_the_signed_distance():
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("panda_hand").translation
    ball = Obstacle.sphere(0.05, p + [0.0, 0.0, 0.03])  # 2-3 cm into the hand
    task = wbik.CollisionAvoidanceTask(self_collision=False, obstacles=[ball], links="panda_hand")
    task.bind(robot)
    idx, d, J, lo = task.scene.exact_rows(conf, dt=0.01)
    assert d[0] < -0.005
    ref = Reference(robot, task.pairs, [ball])
    assert d[0] == pytest.approx(ref(robot.q_ref)[0], abs=1e-8)
    assert np.abs(J[0] - fd_distance_jacobian(ref, robot.q_ref)[0]).max() < 1e-5
    assert lo[0] > 0.0  # inside d_s the row asks to move out


@pytest.mark.filterwarnings("ignore::wbik.collision.CollisionPairWarning")
def test_one_witness_serves_both_bodies():
    """The rows read one witness point per pair: they rely on coal's second witness being
    ``p1 + d n`` (so ``p x n`` is the same on both bodies), apart or penetrating, for every
    obstacle kind and for hull pairs. Checked against coal's own second witness."""
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    obstacles = _obstacles_near(conf.frame_pose("panda_hand").translation)
    task = wbik.CollisionAvoidanceTask(obstacles=obstacles, links="all")
    task.bind(robot)
    scene = task.scene
    rng = np.random.default_rng(3)
    worst, penetrating = 0.0, 0
    for _ in range(20):
        q = pin.integrate(robot.model, robot.q_ref, rng.uniform(-0.6, 0.6, robot.nv))
        conf.update(q)
        for k in range(len(scene.pairs)):
            d, p1, p2, n = scene.witness(conf, k)
            worst = max(worst, float(np.abs(p2 - (p1 + d * n)).max()))
            penetrating += d < 0.0
    assert penetrating > 0
    assert worst < 1e-12


# ---------------------------------------------------------------------- pairs
def test_far_pairs_add_no_rows_and_near_ones_do():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    ball = Obstacle.sphere(0.05, p + [3.0, 0.0, 0.0])
    task = wbik.CollisionAvoidanceTask(self_collision=False, obstacles=[ball], max_rows=4)
    J, lo, hi, _ = task.compute_rows(conf, 0.01)
    assert J.shape == (4 + 3 * 4, robot.nv) and not J.any() and (lo == -1.0).all()
    assert np.isinf(hi).all() and task.scene.queries == len(task.pairs)
    J, lo, _, _ = task.compute_rows(conf, 0.01)
    assert task.scene.queries == 0  # proven far by the broad phase: not even queried
    ball.set_pose(p + [0.0, 0.0, 0.09])  # 4 cm above the tool's hull: inside d_i
    J, lo, _, _ = task.compute_rows(conf, 0.01)
    near = {pair.first: d for pair, d in task.active_pairs}
    dist = Reference(robot, task.pairs, [ball])(robot.q_ref)
    in_reach = np.flatnonzero(dist < task.scene.row_builder.threshold(0.01))
    assert len(in_reach) > 4 and task.cut == len(in_reach) - 4
    nearest = in_reach[np.argsort(dist[in_reach])[:4]]  # max_rows keeps the nearest
    assert set(near) == {task.pairs[k].first for k in nearest}
    for k in nearest:
        assert near[task.pairs[k].first] == pytest.approx(dist[k], abs=1e-9)
    assert (lo > -1.0).sum() >= 4


def test_motion_broad_phase_gives_the_exhaustive_rows():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    ball = Obstacle.sphere(0.06, p + [0.0, 0.25, 0.0], velocity=[0.0, -0.1, 0.0])
    tasks = {
        bp: wbik.CollisionAvoidanceTask(obstacles=[ball], broad_phase=bp, max_tilt=0)
        for bp in ("motion", "spheres", "none")
    }
    rng = np.random.default_rng(5)
    q, v, queries = robot.q_ref.copy(), np.zeros(robot.nv), []
    for i in range(300):
        v = 0.95 * v + 0.05 * rng.standard_normal(robot.nv) * robot.velocity_limit
        q = np.clip(pin.integrate(robot.model, q, v * 0.01), robot.lower, robot.upper)
        ball.set_pose(p + [0.0, 0.25 - 0.001 * i, 0.0])
        conf.update(q)
        rows = {bp: t.compute_rows(conf, 0.01) for bp, t in tasks.items()}
        queries.append(tasks["motion"].scene.queries)
        for bp in ("motion", "spheres"):  # same pairs, same rows (up to GJK round-off)
            np.testing.assert_allclose(rows[bp][1], rows["none"][1], rtol=0, atol=1e-9)
            np.testing.assert_allclose(rows[bp][0], rows["none"][0], rtol=0, atol=1e-9)
    n = len(tasks["none"].pairs)
    assert np.mean(queries) < 0.5 * n  # far pairs cost no query


def test_pairs_in_contact_at_the_reference_are_reported():
    robot = wbik.load_robot("talos")
    with pytest.warns(CollisionPairWarning, match="not watched") as record:
        task = wbik.CollisionAvoidanceTask(security_distance=D_S)
        task.bind(robot)
    reported = {(a, b) for a, b, _ in task.in_contact_at_reference}
    assert reported and all(f"{a}/{b}" in str(record[0].message) for a, b in reported)
    # Independently: every SRDF-enabled, non-adjacent candidate nearer than d_s at q_ref.
    scene = CollisionScene(robot)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CollisionPairWarning)
        scene.add_self_collision(PairGroup("all", D_S, D_I, XI), check_reference=False)
    ref = Reference(robot, scene.pairs)(robot.q_ref)
    close = {(p.first, p.second) for p, d in zip(scene.pairs, ref) if d < D_S}
    assert reported == close
    watched = {(p.first, p.second) for p in task.pairs}
    assert not watched & reported
    assert len(watched) + len(reported) == len(scene.pairs)
    assert task.scene.excluded["srdf"] > 0 and task.scene.excluded["adjacent"] > 0


# ---------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("qp", ["proxqp", "osqp"])
def test_arm_driven_behind_a_box_stops_at_the_security_distance(qp):
    robot, conf, p0, wall = panda_wall(0.15)
    face = p0[0] + 0.15
    stack, task = wall_stack(wall, p0 + [0.35, 0.0, 0.0], avoid=True)
    solver = wbik.Solver(stack, qp)
    task.bind(robot)
    ref = Reference(robot, task.pairs, [wall])
    dmin, xmax, statuses = np.inf, -np.inf, set()
    for _ in range(250):
        res = solver.step(conf, 0.01)
        conf.integrate_inplace(res.velocity, 0.01)
        statuses.add(res.status)
        dmin = min(dmin, ref(conf.q).min())
        xmax = max(xmax, conf.frame_pose("panda_hand_tcp").translation[0])
    assert statuses == {"ok"}  # no infeasibility at first contact
    assert dmin >= D_S - 1e-4
    assert ref(conf.q).min() == pytest.approx(D_S, abs=1e-3)  # it did reach the box
    assert xmax < face and xmax - p0[0] > 0.08  # it moved, and never through


@pytest.mark.parametrize("qp", ["proxqp", "osqp"])
def test_one_large_step_does_not_tunnel(qp):
    for gap in (0.06, 0.12, 0.3):
        robot, conf, p0, wall = panda_wall(gap)
        target = p0 + [gap + 0.25, 0.0, 0.0]  # behind the wall
        face = p0[0] + gap
        # The same step without the rows goes through (the check can fail).
        blind, _ = wall_stack(wall, target, avoid=False)
        q_blind = conf.integrate(wbik.Solver(blind, qp).step(conf, 0.5).velocity, 0.5)
        hand = wbik.Configuration(robot, q_blind).frame_pose("panda_hand_tcp").translation
        assert hand[0] > face + 0.04
        stack, task = wall_stack(wall, target, avoid=True)
        task.bind(robot)
        d0 = Reference(robot, task.pairs, [wall])(conf.q).min()
        solver = wbik.Solver(stack, qp)
        res = solver.step(conf, 0.5)
        assert not any(info.method == "qp_failed" for info in res.levels)
        conf.integrate_inplace(res.velocity, 0.5)
        ref = Reference(robot, task.pairs, [wall])
        floor = min(D_S, d0)  # a start inside d_s only forbids getting closer
        d1 = ref(conf.q).min()
        # One 0.5 s step moves joints by up to a radian: the linearised rows leave a
        # second-order error (here < 1 mm), never a pass through the wall.
        assert d1 > floor - 1e-3, (gap, d0, d1)
        assert conf.frame_pose("panda_hand_tcp").translation[0] < face
        for _ in range(150):  # then at control rate the arm settles, d_s kept
            conf.integrate_inplace(solver.step(conf, 0.01).velocity, 0.01)
            assert conf.frame_pose("panda_hand_tcp").translation[0] < face
        assert ref(conf.q).min() >= floor - 1e-4, gap


def test_start_inside_the_security_distance_only_forbids_getting_closer():
    robot, conf, p0, wall = panda_wall(0.06)  # the fingers 1.6 cm from the wall: d < d_s
    stack, task = wall_stack(wall, p0 + [0.3, 0.0, 0.2], avoid=True)
    solver = wbik.Solver(stack, "proxqp")
    task.bind(robot)
    ref = Reference(robot, task.pairs, [wall])
    d0 = ref(conf.q)
    assert 0.0 < d0.min() < D_S
    z0 = conf.frame_pose("panda_hand_tcp").translation[2]
    for _ in range(100):
        res = solver.step(conf, 0.01)
        assert not any(info.method == "qp_failed" for info in res.levels)
        before = ref(conf.q)
        conf.integrate_inplace(res.velocity, 0.01)
        after = ref(conf.q)
        inside = before < D_S
        assert (after[inside] >= before[inside] - 1e-6).all()  # never closer
    # The lower-priority hand task still moved the hand (up, where the wall allows).
    assert conf.frame_pose("panda_hand_tcp").translation[2] - z0 > 0.05


def test_moving_sphere_sweeping_the_workspace_never_penetrates():
    robot = wbik.load_robot("panda")
    ee = "panda_hand_tcp"
    p0 = wbik.Configuration(robot).frame_pose(ee).translation.copy()
    dt, speed, amp = 0.01, 0.3, 0.6

    def run(avoid: bool):
        conf = wbik.Configuration(robot)
        ball = Obstacle.sphere(0.06, p0 + [-0.05, -amp, 0.0], name="ball")
        task = wbik.CollisionAvoidanceTask(
            self_collision=False, obstacles=[ball], security_distance=D_S,
            influence_distance=0.1, xi=XI,
        )  # fmt: skip
        posture = wbik.PostureTask(cost=1.0)
        posture.set_target(robot.q_ref)
        stack = wbik.Stack(levels=[[task], [posture]] if avoid else [[posture]])
        solver = wbik.Solver(stack, "proxqp")
        task.bind(robot)
        ref = Reference(robot, task.pairs, [ball])
        dmin = np.inf
        period = 4 * amp / speed
        for i in range(2000):
            t = i * dt
            ph = (t % period) / period
            y = -amp + 4 * amp * ph if ph < 0.5 else 3 * amp - 4 * amp * ph
            z = p0[2] + 0.15 * np.sin(0.7 * t)
            vel = [0.0, speed if ph < 0.5 else -speed, 0.105 * np.cos(0.7 * t)]
            ball.set_pose(np.array([p0[0] - 0.05, y, z]), velocity=vel)
            conf.integrate_inplace(solver.step(conf, dt).velocity, dt)
            dmin = min(dmin, ref(conf.q).min())
        return dmin

    assert run(avoid=False) < -0.02  # the sweep does hit the arm standing still
    assert run(avoid=True) > 0.0


def _talos_reach(avoid: bool, steps: int = 260):
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [
        wbik.FrameTask(f, position_cost=1.0, orientation_cost=1.0) for f in robot.frames["feet"]
    ]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand_frame = "gripper_left_joint"
    start = conf.frame_pose(hand_frame).translation.copy()
    right = conf.frame_pose("gripper_right_joint").translation
    target = np.array([0.0, right[1] - 0.05, conf.frame_pose("torso_2_link").translation[2] + 0.05])
    hand = wbik.PositionTask(hand_frame)
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(robot.q_ref)
    task = wbik.CollisionAvoidanceTask(
        self_collision=False, security_distance=D_S, influence_distance=D_I
    )
    task.add_self_collision(TALOS_ARM, TALOS_BODY + ["arm_right_*", "gripper_right_*"])
    stack = wbik.Stack(hard=feet + ([task] if avoid else []), levels=[[com, hand], [posture]])
    solver = wbik.Solver(stack, QP_TALOS)
    task.bind(robot)
    ref = Reference(robot, task.pairs)
    dists, statuses = [], set()
    for i in range(steps):
        hand.set_target(start + (target - start) * min(1.0, (i + 1) / 200))
        res = solver.step(conf, 0.01)
        conf.integrate_inplace(res.velocity, 0.01)
        statuses.add(res.status)
        dists.append(ref(conf.q))
    return np.array(dists), statuses, task


@pytest.mark.filterwarnings("ignore::wbik.collision.CollisionPairWarning")  # TALOS: 1 near pair
def test_talos_reaching_across_its_body_keeps_its_pairs_apart():
    dists, _, task = _talos_reach(avoid=False)
    assert dists.min() < 0.0  # without rows the arm goes through the body
    dists, statuses, task = _talos_reach(avoid=True)
    assert dists.min() >= D_S - 1e-4, task.pairs[int(np.argmin(dists.min(axis=0)))]
    assert statuses == {"ok"}
    assert (dists.min(axis=0) < D_I).sum() >= 3  # several pairs were active on the way


def test_tilt_rows_bound_a_face_contact_where_one_witness_row_does_not():
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    camera = next(g for g in convex_collision_model(robot) if g.name == "rgbd_link_0")
    M = conf.data.oMi[camera.parentJoint] * camera.placement  # a 4 x 18.5 x 3 cm box
    half = np.asarray(camera.geometry.halfSide)
    # A wall parallel to the camera's front face, 2.5 cm away (d_s = 2 cm).
    wall_pose = pin.SE3(M.rotation, M.act(np.array([half[0] + 0.025 + 0.05, 0.0, 0.0])))
    wall = Obstacle.box((0.1, 0.6, 0.6), wall_pose, name="wall")
    task = wbik.CollisionAvoidanceTask(
        self_collision=False, obstacles=[wall], links="rgbd_link", security_distance=D_S
    )
    J, lo, _, _ = task.compute_rows(conf, 0.01)
    rows = lo > -1.0
    assert rows.sum() == 4  # the face contact got its four tilt rows
    J, lo = J[rows], lo[rows]
    witness = J.mean(axis=0)  # the single witness row is their mean
    ref = Reference(robot, task.pairs, [wall])
    d0 = ref(robot.q_ref)[0]
    assert d0 == pytest.approx(0.025, abs=1e-9)
    rng = np.random.default_rng(0)
    worst_tilt, worst_witness = np.inf, np.inf
    for _ in range(200):
        dq = rng.standard_normal(robot.nv)
        dq[:6] = 0.0
        dq *= 2e-3 / np.linalg.norm(dq)
        change = ref(pin.integrate(robot.model, robot.q_ref, dq))[0] - d0
        worst_tilt = min(worst_tilt, change - (J @ dq).min())
        worst_witness = min(worst_witness, change - witness @ dq)
    assert worst_tilt > -2e-6  # the tilt rows bound the true change (second order left)
    assert worst_witness < -5e-5  # one witness row misses a first-order drop


def test_tilt_rows_read_the_placements_in_place_as_pinocchio_writes_them():
    """The tilt rows read the tracked bodies' poses from a view of GeometryData.oMg's storage:
    it must follow every placement update (against Pinocchio's own SE3 copies), and rows built
    from a plain copy of the placements (the fallback) must be the same rows."""
    from wbik.collision.coal_views import placement_rows

    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    camera = next(g for g in convex_collision_model(robot) if g.name == "rgbd_link_0")
    M = conf.data.oMi[camera.parentJoint] * camera.placement
    half = np.asarray(camera.geometry.halfSide)
    wall_pose = pin.SE3(M.rotation, M.act(np.array([half[0] + 0.075, 0.0, 0.0])))
    wall = Obstacle.box((0.1, 0.6, 0.6), wall_pose, name="wall")
    task = wbik.CollisionAvoidanceTask(obstacles=[wall], links="all", security_distance=D_S)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CollisionPairWarning)
        task.bind(robot)
    scene = task.scene
    assert scene.row_builder.placements is not None  # the view is available with this Pinocchio
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = pin.integrate(robot.model, robot.q_ref, rng.uniform(-0.5, 0.5, robot.nv))
        conf.update(q)
        pin.updateGeometryPlacements(robot.model, conf.data, scene.geom_model, scene.geom_data)
        copies = np.array(
            [
                np.concatenate((g.rotation.ravel(order="F"), g.translation))
                for g in scene.geom_data.oMg
            ]
        )
        assert np.array_equal(scene.row_builder.placements, copies)
        assert np.array_equal(placement_rows(scene.geom_data.oMg), copies)
    # A twin scene reading a copy (the fallback) asks coal the same queries in the same order,
    # so the same witnesses come back: the rows must be the same, tilt rows included.
    twin = wbik.CollisionAvoidanceTask(obstacles=[wall], links="all", security_distance=D_S)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CollisionPairWarning)
        twin.bind(robot)
    twin.scene.row_builder.placements = None
    task.scene._reset_broad_phase()
    tilted = 0
    for i in range(5):
        conf.update(pin.integrate(robot.model, robot.q_ref, np.full(robot.nv, 1e-3 * i)))
        J_view, lo_view, _, _ = task.compute_rows(conf, 0.01)
        J_copy, lo_copy, _, _ = twin.compute_rows(conf, 0.01)
        assert np.array_equal(J_view, J_copy) and np.array_equal(lo_view, lo_copy)
        tilted += len(task.active_pairs) < (lo_view > -1.0).sum()
    assert tilted == 5  # every step had tilt rows (the camera's face contact)


@pytest.mark.filterwarnings("ignore::wbik.collision.CollisionPairWarning")  # TALOS: 1 near pair
def test_queries_in_one_call_give_the_rows_of_one_query_per_pair():
    """The scene queries its candidate pairs in one pinocchio.computeDistances (the active
    pairs) and reads coal's results in place. A twin scene asking one pair at a time through
    coal's accessors must get the same rows, step after step, while the candidate set (the
    active pairs) changes both ways."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)

    def scene_task():
        task = wbik.CollisionAvoidanceTask(self_collision=False, security_distance=D_S)
        task.add_self_collision(TALOS_ARM, TALOS_BODY)
        task.bind(robot)
        return task

    batch, each = scene_task(), scene_task()
    assert batch.scene.narrow.views is not None  # the in-place views are available here
    each.scene.narrow.views = None
    rng = np.random.default_rng(4)
    arm = [
        robot.model.joints[robot.model.getJointId(f"arm_left_{i}_joint")].idx_v for i in (1, 2, 4)
    ]
    v = np.zeros(robot.nv)
    v[arm] = [0.5, 1.0, -1.0]
    switched_on = switched_off = 0
    for i in range(80):
        dq = v * 0.012 * (i if i < 40 else 80 - i) + rng.normal(0.0, 1e-3, robot.nv) * (i % 3 == 0)
        conf.update(pin.integrate(robot.model, robot.q_ref, dq))
        before = batch.scene.narrow.active.copy()
        J_b, lo_b, _, _ = batch.compute_rows(conf, 0.01)
        J_e, lo_e, _, _ = each.compute_rows(conf, 0.01)
        assert np.array_equal(J_b, J_e) and np.array_equal(lo_b, lo_e), i
        assert batch.scene.queries == each.scene.queries
        switched_on += int((batch.scene.narrow.active & ~before).sum())
        switched_off += int((before & ~batch.scene.narrow.active).sum())
    assert switched_on > 3 and switched_off > 3
    # A result coal could not compute sends the step back to one query per pair.
    Dv = np.array([0.1, -np.finfo(float).max, 0.2])
    NP = np.zeros((3, 3))
    on, off = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
    out, PN = np.zeros(3), np.zeros((6, 3))
    reader = native.ResultReader(Dv, NP, NP, np.zeros(3, dtype=bool), on, off, out, PN)
    cand = np.arange(3)
    thr = np.full(3, 0.15)
    assert reader.read(cand, thr, 1e6) == -1
    Dv[1] = 0.3
    assert reader.read(cand, thr, 1e6) == 1


def test_correction_rows_bring_a_pair_back_to_the_security_distance():
    robot, conf, p0, wall = panda_wall(0.12)
    stack, task = wall_stack(wall, p0 + [0.4, 0.0, 0.0], avoid=True)
    J, lo, _, _ = task.compute_rows(conf, 0.01)
    ref = Reference(robot, task.pairs, [wall])
    # Move the arm straight at the wall, 1 cm past the security distance.
    row = int(np.argmax(lo))  # the nearest pair's row
    k = int(task._last[0][row])
    d0 = ref(conf.q)[k]
    dq = -J[row] / (J[row] @ J[row]) * (d0 - D_S + 0.01)
    q1 = pin.integrate(robot.model, conf.q, dq)
    moved = wbik.Configuration(robot, q1)
    Jc, r = task.correction_rows(moved, 0.01)
    d1 = ref(q1)
    short = d1 < D_S - 1e-5
    assert short.any() and len(r) == short.sum()
    np.testing.assert_allclose(np.sort(r), np.sort(D_S - d1[short]), atol=1e-8)
    delta = Jc.T @ np.linalg.solve(Jc @ Jc.T, r)  # least-norm Gauss-Newton step
    assert ref(pin.integrate(robot.model, q1, delta))[short].min() > D_S - 1e-4
    Jc, r = task.correction_rows(conf, 0.01)
    assert r.size == 0  # nothing inside d_s at the start


def test_an_obstacle_velocity_widens_the_reach_of_its_pairs():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    ball = Obstacle.sphere(0.05, p + [0.0, 0.0, 0.5])
    task = wbik.CollisionAvoidanceTask(self_collision=False, obstacles=[ball], max_tilt=0)
    _, lo, _, _ = task.compute_rows(conf, 0.01)
    assert (lo == -1.0).all()  # 40+ cm away, still: no rows
    # Falling at 30 m/s it could cover that distance within the step: it needs rows now.
    ball.set_pose(p + [0.0, 0.0, 0.5], velocity=[0.0, 0.0, -30.0])
    _, lo_moving, _, _ = task.compute_rows(conf, 0.01)
    assert (lo_moving > -1.0).any()
    ball.set_pose(p + [0.0, 0.0, 0.5], velocity=[0.0, 0.0, 0.0])
    _, lo, _, _ = task.compute_rows(conf, 0.01)
    assert (lo == -1.0).all()


def test_fill_rows_writes_the_rows_of_compute_rows():
    """The solver's in-place fill gives compute_rows' padded rows, over a stale block (two
    identical tasks, as the distance queries warm-start from the previous call)."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    p = conf.frame_pose("tool0").translation
    ball = Obstacle.sphere(0.05, p + [0.0, 0.0, 0.09])
    tasks = [
        wbik.CollisionAvoidanceTask(self_collision=False, obstacles=[ball], max_rows=4)
        for _ in range(2)
    ]
    J, lo, hi, _ = tasks[0].compute_rows(conf, 0.01)
    assert (lo > -1.0).sum() >= 4  # rows to compare, and padding after them
    J_out, lo_out, hi_out = (np.full(a.shape, 7.0) for a in (J, lo, hi))
    tasks[1].fill_rows(conf, 0.01, J_out, lo_out, hi_out)
    np.testing.assert_array_equal(J_out, J)
    np.testing.assert_array_equal(lo_out, lo)
    np.testing.assert_array_equal(hi_out, hi)
    # A block in Fortran order gets the same rows (through a C-ordered copy); a short block is
    # refused before the compiled rows write into it.
    J_f = np.asfortranarray(np.full(J.shape, 7.0))
    tasks[1].scene._reset_broad_phase()
    tasks[0].scene._reset_broad_phase()
    J, lo, hi, _ = tasks[0].compute_rows(conf, 0.01)
    tasks[1].fill_rows(conf, 0.01, J_f, lo_out, hi_out)
    np.testing.assert_array_equal(J_f, J)
    with pytest.raises(wbik.InvalidInputError, match=r"J must be \(\d+ or more, 6\)"):
        tasks[1].scene.rows_into(conf, 0.01, J_out[:2], lo_out[:2], max_rows=4, max_tilt=1)
    with pytest.raises(wbik.InvalidInputError, match="float64"):  # the native rows' type
        tasks[1].scene.rows_into(conf, 0.01, J_out.astype(np.float32), lo_out, 4, 1)


def _shelf_press(limits=None, steps: int = 150, smoothing=True):
    """The README's example: the Panda hand driven to a target 35 cm below, through a shelf."""
    robot = wbik.load_robot("panda")
    conf = wbik.Configuration(robot)
    hand = wbik.PositionTask("panda_hand_tcp")
    hand.set_target(conf.frame_pose("panda_hand_tcp").translation + [0.0, 0.0, -0.35])
    shelf = Obstacle.box([0.4, 0.4, 0.02], pin.SE3(np.eye(3), np.array([0.31, 0.0, 0.3])))
    avoid = wbik.CollisionAvoidanceTask(
        obstacles=[shelf], security_distance=D_S, influence_distance=0.10
    )
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=[avoid], levels=[[hand], [posture]], limits=limits)
    solver = wbik.Solver(stack, smoothing=smoothing)
    avoid.bind(robot)
    ref = Reference(robot, avoid.pairs, [shelf])
    v, d = [], []
    for _ in range(steps):
        res = solver.step(conf, 0.01)
        conf.integrate_inplace(res.velocity, 0.01)
        v.append(res.velocity.copy())
        d.append(ref(conf.q).min())
    return np.array(v), np.array(d)


def reversals(v: np.ndarray, swing: float = 0.5) -> int:
    """Joint velocity swings of more than ``swing`` rad/s that reverse at the next step."""
    a = np.diff(v, axis=0)
    return int(((a[1:] * a[:-1] < 0) & (np.abs(a[1:]) > swing) & (np.abs(a[:-1]) > swing)).sum())


def test_a_hand_pressed_on_an_obstacle_comes_to_rest_smoothly_with_acceleration_limits():
    """A target beyond an obstacle asks every step for far more than the box allows, so each
    step's answer is a vertex of the box and the distance rows: without an acceleration limit
    the Panda's wrist swings between opposite velocity limits while its fingers take turns on
    the shelf (about a hundred reversals here, for a quarter of a second). The limit that the
    README's example adds keeps the approach smooth; the default smoothing (its trust region
    from the step that would reverse) removes them; the hand stays at d_s every time."""
    v, d = _shelf_press(smoothing=False)
    undamped = reversals(v)
    assert undamped > 20  # what the limit is for (and proof that `reversals` sees it)
    assert d.min() >= D_S - 1e-4 and np.abs(v[-1]).max() < 1e-2
    v, d = _shelf_press()
    assert reversals(v) == 0, (reversals(v), undamped)
    # It creeps along the shelf at a small fraction of the approach speed (the damped steps
    # are small, not zero; when rule 3 releases, the exact box QP's step moves it again at
    # about 1 cm/s, and when that happens is sensitive to the last digits of the damping).
    speed = np.abs(v).max(axis=1)
    assert d.min() >= D_S - 1e-4 and speed[-1] < 0.05 and speed[-1] < speed[:10].max() / 100
    limits = [wbik.JointLimits(), wbik.VelocityLimits(), wbik.AccelerationLimits(50.0)]
    v, d = _shelf_press(limits)
    assert reversals(v) == 0
    assert np.abs(np.diff(v, axis=0)).max() <= 50.0 * 0.01 + 1e-9  # rad/s per step
    assert d.min() >= D_S - 1e-4 and np.abs(v[-1]).max() < 1e-2
