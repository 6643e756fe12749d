"""Cost of collision avoidance and manipulability in wbik, side by side with PlaCo, in one run.

    python benchmarks/collision.py [--steps 1000] [--qp proxqp] [--json out.json]

Figures (median per control step of dt = 10 ms, after a 10 % warm-up; "p95" in brackets):

* ``rows``: :meth:`wbik.CollisionAvoidanceTask.compute_rows` alone (broad phase, distance
  queries, witness rows, bounds) along a closed-loop motion, replayed: UR5 self-collision
  (16 pairs once the SRDF and adjacency filters ran) and TALOS's left arm against its torso and
  base (23 pairs). PlaCo's figure is the difference of its solve time with and without
  ``add_avoid_self_collisions_constraint`` on the same pairs (its distance pass plus its
  constraint rows; UR5, and the TALOS circle with the same feet, CoM, hand and posture tasks),
  on the URDF meshes and on their convex hulls (exported as STL).
* ``step``: a whole wbik step (targets set, rows, cascade, integration) with and without the
  self-collision rows as hard constraints, the two run in alternating blocks of 100 steps (a
  drift of the machine's speed hits both alike); the ratio is with / without (the solver's post-step
  refinement re-queries only the pairs that had rows, through
  :meth:`wbik.CollisionAvoidanceTask.correction_rows`).
* ``manipulability``: :meth:`wbik.ManipulabilityTask.compute_rows` (index, analytic gradient,
  rows) and the constraint's, for 7-DoF arms; PlaCo: solve time with its
  ``ManipulabilityTask`` minus without.

Ratios in the PlaCo column are PlaCo / wbik (above 1: wbik is cheaper).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

import wbik
from wbik.collision import CollisionPairWarning, convex_collision_model

DT = 0.01
TALOS_ARM = ["arm_left_*", "wrist_left_*", "gripper_left_base_link"]
TALOS_BODY = ["torso_*", "base_link"]


def stats(samples) -> dict[str, float]:
    us = np.asarray(samples[len(samples) // 10 :]) * 1e6
    return {"p50": float(np.median(us)), "p95": float(np.percentile(us, 95))}


def circle(p0: np.ndarray, i: int, radius: float = 0.05) -> np.ndarray:
    t = i * DT
    return p0 + radius * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0])


# --------------------------------------------------------------------------- wbik stacks
def ur5_case(collision: bool, qp: str):
    """UR5: the tool follows a 5 cm circle, posture below; self-collision rows hard."""
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    tool = wbik.FrameTask("tool0", position_cost=1.0, orientation_cost=0.5)
    tool.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=1e-1)
    posture.set_target(robot.q_ref)
    avoid = wbik.CollisionAvoidanceTask(security_distance=0.02, influence_distance=0.08)
    stack = wbik.Stack(hard=[avoid] if collision else [], levels=[[tool, posture]])
    target = conf.frame_pose("tool0")
    p0 = target.translation.copy()

    def set_targets(i: int) -> None:
        target.translation = circle(p0, i)
        tool.set_target(target)

    return robot, conf, stack, avoid, set_targets, wbik.Solver(stack, qp)


def talos_case(collision: bool, qp: str, motion: str):
    """TALOS: feet hard; CoM, left hand and posture soft. ``circle``: the hand follows a 5 cm
    circle; ``across``: it reaches across the body to the right side of the chest."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [
        wbik.FrameTask(f, position_cost=1.0, orientation_cost=1.0) for f in robot.frames["feet"]
    ]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask("gripper_left_joint")
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=1e-1)
    posture.set_target(robot.q_ref)
    with warnings.catch_warnings():  # torso_2 / arm_left_2 is 14 mm apart at the reference
        warnings.simplefilter("ignore", CollisionPairWarning)
        avoid = wbik.CollisionAvoidanceTask(self_collision=False, security_distance=0.02)
        avoid.add_self_collision(TALOS_ARM, TALOS_BODY)
        avoid.bind(robot)
    stack = wbik.Stack(hard=feet + ([avoid] if collision else []), levels=[[com, hand, posture]])
    p0 = conf.frame_pose("gripper_left_joint").translation.copy()
    right = conf.frame_pose("gripper_right_joint").translation
    chest = np.array([0.0, right[1] - 0.05, conf.frame_pose("torso_2_link").translation[2] + 0.05])

    def set_targets(i: int) -> None:
        if motion == "circle":
            hand.set_target(circle(p0, i))
        else:
            s = min(1.0, (i + 1) / 200)
            hand.set_target(p0 + (chest - p0) * s)

    return robot, conf, stack, avoid, set_targets, wbik.Solver(stack, qp)


def run_steps(case, steps: int) -> dict:
    """Time whole steps; record the configurations for the rows replay."""
    return run_pair([case], steps)[0]


def run_pair(cases, steps: int, block: int = 100) -> list[dict]:
    """Time whole steps of several cases in alternating blocks of ``block`` steps: a drift of
    the machine's speed (a shared 2-core VM) hits them alike, and each runs warm as in a
    control loop (alternating every step would time cold caches)."""
    outs = [{"times": [], "qs": [], "statuses": {}} for _ in cases]
    for start in range(0, steps, block):
        for case, out in zip(cases, outs):
            robot, conf, stack, avoid, set_targets, solver = case
            for i in range(start, min(start + block, steps)):
                t0 = time.perf_counter()
                set_targets(i)
                res = solver.step(conf, DT)
                conf.integrate_inplace(res.velocity, DT)
                out["times"].append(time.perf_counter() - t0)
                out["qs"].append(conf.q.copy())
                out["statuses"][res.status] = out["statuses"].get(res.status, 0) + 1
    for out in outs:
        out["times"] = stats(out["times"])
    return outs


def time_rows(robot, avoid, qs) -> dict:
    """Replay configurations and time the collision rows alone (kinematics excluded)."""
    avoid.bind(robot)
    avoid.scene._reset_broad_phase()
    confs = [wbik.Configuration(robot, q) for q in qs]
    times, queries, active = [], [], []
    for conf in confs:
        t0 = time.perf_counter()
        avoid.compute_rows(conf, DT)
        times.append(time.perf_counter() - t0)
        queries.append(avoid.scene.queries)
        active.append(len(avoid.active_pairs))
    return {
        "times": stats(times),
        "pairs": len(avoid.pairs),
        "rows": avoid.dim,
        "queries_per_step": float(np.mean(queries)),
        "pairs_with_rows_per_step": float(np.mean(active)),
    }


def manipulability_case(name: str, steps: int) -> dict:
    robot = wbik.load_robot(name)
    ee = robot.frames["end_effectors"][0]
    rng = np.random.default_rng(0)
    confs = [wbik.Configuration(robot, robot.random_configuration(rng)) for _ in range(200)]
    out = {}
    for label, task in (
        ("task", wbik.ManipulabilityTask(ee, "all")),
        ("constraint", wbik.ManipulabilityConstraint(ee, 0.01, "all")),
    ):
        task.bind(robot)
        times = []
        for i in range(steps):
            conf = confs[i % len(confs)]
            t0 = time.perf_counter()
            task.compute_rows(conf, DT)
            times.append(time.perf_counter() - t0)
        out[label] = stats(times)
    return out


# --------------------------------------------------------------------------- PlaCo
def _placo_robot(name: str, hull_dir: Path | None = None):
    import placo

    from wbik._resources import example_robot_data_dir

    robot = wbik.load_robot(name)
    erd = example_robot_data_dir()
    urdf = erd / robot.spec["urdf"]
    text = urdf.read_text().replace("package://", f"{erd.parent.parent}/")
    if hull_dir is not None:
        text = _hull_urdf(robot, text, hull_dir)
    return robot, placo.RobotWrapper(str(urdf), 0, text)


def _hull_urdf(robot, text: str, out: Path) -> str:
    """The URDF with each collision mesh replaced by its convex hull (STL, same frame)."""
    hulls = {g.name: g.geometry for g in convex_collision_model(robot)}
    root = ET.fromstring(text)
    for link in root.iter("link"):
        for i, col in enumerate(link.findall("collision")):
            mesh = col.find("geometry/mesh")
            hull = hulls.get(f"{link.get('name')}_{i}")
            if mesh is None or hull is None:
                continue
            path = out / f"{link.get('name')}_{i}.stl"
            _write_stl(hull, path)
            mesh.set("filename", str(path))
            mesh.attrib.pop("scale", None)  # the hull's points are already scaled
    return ET.tostring(root, encoding="unicode")


def _write_stl(hull, path: Path) -> None:
    pts = np.asarray(hull.points())
    lines = ["solid hull"]
    for k in range(hull.num_polygons):
        tri = hull.polygons(k)
        a, b, c = (pts[tri[j]] for j in range(3))
        n = np.cross(b - a, c - a)
        n = n / (np.linalg.norm(n) or 1.0)
        lines.append(f"facet normal {n[0]} {n[1]} {n[2]}\n outer loop")
        lines += [f"  vertex {v[0]} {v[1]} {v[2]}" for v in (a, b, c)]
        lines.append(" endloop\nendfacet")
    lines.append("endsolid hull")
    path.write_text("\n".join(lines))


def _placo_at_reference(robot, pr) -> None:
    """Put PlaCo's robot at wbik's reference posture (1-DoF joints, and a floating base)."""
    import pinocchio as pin

    model = robot.model
    for name in pr.joint_names():
        if model.existJointName(name):
            j = model.joints[model.getJointId(name)]
            if j.nq == 1:
                pr.set_joint(name, float(robot.q_ref[j.idx_q]))
    if robot.base_nv == 6:
        pr.set_T_world_fbase(pin.XYZQUATToSE3(robot.q_ref[:7]).homogeneous)
    pr.update_kinematics()


def _placo_collision_cost(
    name: str, steps: int, pairs, hull_dir: Path | None, setup, trigger: float,
    time_distances: bool = False,
) -> dict:  # fmt: skip
    """PlaCo's solve time with and without ``add_avoid_self_collisions_constraint`` on the link
    ``pairs`` (margin 2 cm, ``trigger`` [m]); ``setup(robot, pr, solver)`` adds the tasks and
    returns ``move(i)``, which sets step i's targets."""
    import placo

    out = {}
    for with_collision in (False, True):
        robot, pr = _placo_robot(name, hull_dir)
        if with_collision:
            path = Path(tempfile.mkdtemp()) / "pairs.json"
            path.write_text(json.dumps(pairs))
            pr.load_collision_pairs(str(path))
        _placo_at_reference(robot, pr)
        solver = placo.KinematicsSolver(pr)
        solver.dt = DT
        solver.enable_velocity_limits(True)
        move = setup(robot, pr, solver)
        if with_collision:
            avoid = solver.add_avoid_self_collisions_constraint()
            avoid.configure("self", "hard", 1.0)
            avoid.self_collisions_margin = 0.02
            avoid.self_collisions_trigger = trigger
        times, dist_times = [], []
        for i in range(steps):
            t0 = time.perf_counter()
            move(i)
            solver.solve(True)
            pr.update_kinematics()
            times.append(time.perf_counter() - t0)
            if time_distances and with_collision and i % 10 == 0:
                t0 = time.perf_counter()
                pr.distances()
                dist_times.append(time.perf_counter() - t0)
        out["with" if with_collision else "without"] = stats(times)
        if with_collision:
            out["pairs"] = len(pr.distances())
            if time_distances:
                out["distances_only"] = {"p50": float(np.median(dist_times) * 1e6)}
    out["collision_cost"] = out["with"]["p50"] - out["without"]["p50"]
    return out


def placo_ur5(steps: int, pairs, hull_dir: Path | None) -> dict:
    """PlaCo on the UR5 circle: solve time with and without its self-collision constraint."""

    def setup(robot, pr, solver):
        solver.mask_fbase(True)
        T = pr.get_T_world_frame("tool0").copy()
        tool = solver.add_frame_task("tool0", T)
        tool.configure("tool", "soft", 1.0, 0.5)
        joints = solver.add_joints_task()
        joints.set_joints({n: pr.get_joint(n) for n in pr.joint_names()})
        joints.configure("posture", "soft", 1e-2)
        p0 = T[:3, 3].copy()

        def move(i: int) -> None:
            T[:3, 3] = circle(p0, i)
            tool.T_world_frame = T

        return move

    return _placo_collision_cost("ur5", steps, pairs, hull_dir, setup, 0.08, time_distances=True)


def placo_talos(steps: int, pairs, hull_dir: Path | None) -> dict:
    """PlaCo on the TALOS circle (feet hard; CoM, left hand on its circle and posture soft):
    solve time with and without its self-collision constraint on the same link pairs."""

    def setup(robot, pr, solver):
        for foot in robot.frames["feet"]:
            task = solver.add_frame_task(foot, pr.get_T_world_frame(foot))
            task.configure(foot, "hard", 1.0, 1.0)
        solver.add_com_task(pr.com_world()).configure("com", "soft", 1.0)
        p0 = pr.get_T_world_frame("gripper_left_joint")[:3, 3].copy()
        hand = solver.add_position_task("gripper_left_joint", p0.copy())
        hand.configure("hand", "soft", 1.0)
        joints = solver.add_joints_task()
        joints.set_joints({n: pr.get_joint(n) for n in pr.joint_names()})
        joints.configure("posture", "soft", 1e-1)

        def move(i: int) -> None:
            hand.target_world = circle(p0, i)

        return move

    return _placo_collision_cost("talos", steps, pairs, hull_dir, setup, 0.10)


def placo_manipulability(name: str, steps: int) -> dict:
    import placo

    out = {}
    robot = wbik.load_robot(name)
    ee = robot.frames["end_effectors"][0]
    for with_task in (False, True):
        robot, pr = _placo_robot(name)
        _placo_at_reference(robot, pr)
        solver = placo.KinematicsSolver(pr)
        solver.dt = DT
        solver.mask_fbase(True)
        T = pr.get_T_world_frame(ee).copy()
        hand = solver.add_position_task(ee, T[:3, 3])
        hand.configure("hand", "soft", 1.0)
        joints = solver.add_joints_task()
        joints.set_joints({n: pr.get_joint(n) for n in pr.joint_names()})
        joints.configure("posture", "soft", 1e-2)
        if with_task:
            manip = solver.add_manipulability_task(ee, "both", 1.0)
            manip.configure("manipulability", "soft", 1e-3)
        p0 = T[:3, 3].copy()
        times = []
        for i in range(steps):
            t0 = time.perf_counter()
            hand.target_world = circle(p0, i)
            solver.solve(True)
            pr.update_kinematics()
            times.append(time.perf_counter() - t0)
        out["with" if with_task else "without"] = stats(times)
    out["manipulability_cost"] = out["with"]["p50"] - out["without"]["p50"]
    return out


# --------------------------------------------------------------------------- report
def _fmt(t: dict) -> str:
    return f"{t['p50']:7.1f} us [{t['p95']:7.1f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--qp", default="proxqp", help="wbik backend for the steps")
    parser.add_argument("--no-placo", action="store_true", help="skip the PlaCo columns")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args(argv)
    n, report = args.steps, {}

    # ---- UR5 self-collision: rows, steps, PlaCo
    with_run, without_run = run_pair([ur5_case(True, args.qp), ur5_case(False, args.qp)], n)
    robot, _, _, avoid, _, _ = ur5_case(True, args.qp)
    rows = time_rows(robot, avoid, with_run["qs"])
    ur5 = {
        "rows": rows,
        "step_with": with_run["times"],
        "step_without": without_run["times"],
        "step_ratio": with_run["times"]["p50"] / without_run["times"]["p50"],
        "statuses": with_run["statuses"],
    }
    print(f"UR5 self-collision, {rows['pairs']} pairs ({rows['queries_per_step']:.1f} queries, "
          f"{rows['pairs_with_rows_per_step']:.1f} pairs with rows per step)")  # fmt: skip
    print(f"  rows           {_fmt(rows['times'])}")
    print(f"  step without   {_fmt(without_run['times'])}")
    print(f"  step with      {_fmt(with_run['times'])}   ratio {ur5['step_ratio']:.2f}")
    if not args.no_placo:
        pairs = sorted({(p.first_link, p.second_link) for p in avoid.pairs})
        for label, hull in (("meshes", False), ("convex hulls", True)):
            try:
                with tempfile.TemporaryDirectory() as tmp:
                    res = placo_ur5(n, [list(p) for p in pairs], Path(tmp) if hull else None)
                ur5[f"placo_{label}"] = res
                cost = res["collision_cost"]
                print(f"  PlaCo {label:12s}: {res['pairs']} pairs, step without "
                      f"{res['without']['p50']:.1f} us, with {res['with']['p50']:.1f} us: "
                      f"collision {cost:.1f} us ({cost / rows['times']['p50']:.1f}x wbik's "
                      f"rows), distances alone {res['distances_only']['p50']:.1f} us")  # fmt: skip
            except Exception as exc:  # a missing or failing peer is reported, not fatal
                ur5[f"placo_{label}"] = {"error": f"{type(exc).__name__}: {exc}"}
                print(f"  PlaCo {label}: {type(exc).__name__}: {exc}")
    report["ur5"] = ur5

    # ---- TALOS arm against torso: rows and steps (circle: rows present; across: rows bind)
    for motion in ("circle", "across"):
        with_run, without_run = run_pair(
            [talos_case(True, args.qp, motion), talos_case(False, args.qp, motion)], n
        )
        robot, _, _, avoid, _, _ = talos_case(True, args.qp, motion)
        rows = time_rows(robot, avoid, with_run["qs"])
        ratio = with_run["times"]["p50"] / without_run["times"]["p50"]
        report[f"talos_{motion}"] = {
            "rows": rows, "step_with": with_run["times"], "step_without": without_run["times"],
            "step_ratio": ratio, "statuses": with_run["statuses"],
        }  # fmt: skip
        print(f"TALOS left arm vs torso and base ({motion}), {rows['pairs']} pairs "
              f"({rows['queries_per_step']:.1f} queries, {rows['pairs_with_rows_per_step']:.1f} "
              f"pairs with rows per step)")  # fmt: skip
        print(f"  rows           {_fmt(rows['times'])}")
        print(f"  step without   {_fmt(without_run['times'])}")
        print(f"  step with      {_fmt(with_run['times'])}   ratio {ratio:.2f}  "
              f"{with_run['statuses']}")  # fmt: skip
        if motion == "circle" and not args.no_placo:
            pairs = sorted({(p.first_link, p.second_link) for p in avoid.pairs})
            for label, hull in (("meshes", False), ("convex hulls", True)):
                try:
                    with tempfile.TemporaryDirectory() as tmp:
                        res = placo_talos(n, [list(p) for p in pairs], Path(tmp) if hull else None)
                    report[f"talos_{motion}"][f"placo_{label}"] = res
                    cost = res["collision_cost"]
                    print(f"  PlaCo {label:12s}: {res['pairs']} pairs, step without "
                          f"{res['without']['p50']:.1f} us, with {res['with']['p50']:.1f} us: "
                          f"collision {cost:.1f} us ({cost / rows['times']['p50']:.1f}x wbik's "
                          f"rows)")  # fmt: skip
                except Exception as exc:  # a missing or failing peer is reported, not fatal
                    report[f"talos_{motion}"][f"placo_{label}"] = {
                        "error": f"{type(exc).__name__}: {exc}"
                    }
                    print(f"  PlaCo {label}: {type(exc).__name__}: {exc}")

    # ---- manipulability
    for name in ("panda", "xarm7"):
        res = manipulability_case(name, 20 * n)
        line = f"Manipulability {name:6s} task {_fmt(res['task'])}  constraint {_fmt(res['constraint'])}"
        if not args.no_placo:
            try:
                peer = placo_manipulability(name, n)
                res["placo"] = peer
                cost = peer["manipulability_cost"]
                line += f" | PlaCo task {cost:.1f} us ({cost / res['task']['p50']:.1f}x)"
            except Exception as exc:
                res["placo"] = {"error": f"{type(exc).__name__}: {exc}"}
                line += f" | PlaCo: {type(exc).__name__}: {exc}"
        report[f"manipulability_{name}"] = res
        print(line)

    if args.json:
        for case in report.values():
            case.pop("qs", None)
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
