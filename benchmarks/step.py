"""Per-step latency of wbik against Pink and PlaCo on identical stacks, in one run.

    python benchmarks/step.py [--steps 2000] [--json out.json]

Each case tracks a moving target (a 5 cm circle at 0.5 Hz) for ``--steps`` control steps of
dt = 10 ms. A step is timed from the task targets being set to the configuration being
integrated (kinematics update included) on both sides. Ratios are peer / wbik (above 1: wbik is
faster). Pink runs one weighted level: the wbik column for the same stack is a one-level stack
(``Stack(levels=[[...]])``), whose step equals Pink's. PlaCo runs its feet as hard tasks and the
rest soft, which is a two-level wbik stack. Stacks a peer cannot express are marked as such.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pinocchio as pin

import wbik

DT = 0.01


def circle(p0: np.ndarray, i: int) -> np.ndarray:
    t = i * DT
    return p0 + 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0])


def percentiles(samples: list[float]) -> dict[str, float]:
    us = np.asarray(samples) * 1e6
    return {k: float(np.percentile(us, p)) for k, p in (("p50", 50), ("p95", 95), ("p99", 99))}


# --------------------------------------------------------------------------- wbik
def wbik_case(robot_name: str, layout: str, qp: str, steps: int) -> dict:
    robot = wbik.load_robot(robot_name)
    conf = wbik.Configuration(robot)
    foot_cost = 10.0 if layout == "one-level" else 1.0  # weighted like Pink's feet when soft
    feet = [
        wbik.FrameTask(f, position_cost=foot_cost, orientation_cost=foot_cost)
        for f in robot.frames.get("feet", [])
    ]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    ee_frame = robot.frames["end_effectors"][0]
    posture = wbik.PostureTask(cost=1e-1)
    posture.set_target(robot.q_ref)
    if robot.family == "humanoid":
        hand = wbik.PositionTask(ee_frame)
        com = wbik.CoMTask(cost=1.0)
        com.set_target_from_configuration(conf)
    else:
        hand = wbik.FrameTask(ee_frame, position_cost=1.0, orientation_cost=0.5)
        com = None
    hand.set_target_from_configuration(conf)
    if layout == "one-level":
        stack = wbik.Stack([[*feet, *([com] if com else []), hand, posture]])
    elif layout == "feet-hard":
        stack = wbik.Stack(hard=feet, levels=[[*([com] if com else []), hand, posture]])
    elif layout == "4-levels":
        polygon = wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02)
        torso = wbik.OrientationTask(robot.frames.get("torso", robot.frames["base"])[0])
        torso.set_target_from_configuration(conf)
        stack = wbik.Stack(hard=feet, levels=[[polygon, hand], [torso], [posture]])
    else:
        raise ValueError(layout)
    solver = wbik.Solver(stack, qp)
    p0 = conf.frame_pose(ee_frame).translation.copy()
    target = conf.frame_pose(ee_frame)
    times = []
    statuses = set()
    for i in range(steps):
        t0 = time.perf_counter()
        if isinstance(hand, wbik.PositionTask):
            hand.set_target(circle(p0, i))
        else:
            target.translation = circle(p0, i)
            hand.set_target(target)
        result = solver.step(conf, DT)
        conf.integrate_inplace(result.velocity, DT)
        times.append(time.perf_counter() - t0)
        statuses.add(result.status)
    err = float(np.linalg.norm(hand.compute_error(conf)[:3]))
    return {
        "times": percentiles(times[steps // 10 :]),
        "status": sorted(statuses),
        "hand_error": err,
    }


# --------------------------------------------------------------------------- Pink
def pink_case(robot_name: str, qp: str, steps: int) -> dict:
    import pink
    from pink.tasks import ComTask, FrameTask, PostureTask

    robot = wbik.load_robot(robot_name)
    model = robot.model
    conf = pink.Configuration(model, model.createData(), robot.q_ref.copy())
    tasks = []
    for foot in robot.frames.get("feet", []):
        task = FrameTask(foot, position_cost=10.0, orientation_cost=10.0)
        task.set_target_from_configuration(conf)
        tasks.append(task)
    ee_frame = robot.frames["end_effectors"][0]
    if robot.family == "humanoid":
        hand = FrameTask(ee_frame, position_cost=1.0, orientation_cost=0.0)
        com = ComTask(cost=1.0)
        com.set_target_from_configuration(conf)
        tasks.append(com)
    else:
        hand = FrameTask(ee_frame, position_cost=1.0, orientation_cost=0.5)
    hand.set_target_from_configuration(conf)
    posture = PostureTask(cost=1e-1)
    posture.set_target(robot.q_ref)
    tasks += [hand, posture]
    target = conf.get_transform_frame_to_world(ee_frame).copy()
    p0 = target.translation.copy()
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        target.translation = circle(p0, i)
        hand.set_target(target)
        v = pink.solve_ik(conf, tasks, DT, solver=qp, safety_break=False)
        conf.integrate_inplace(v, DT)
        times.append(time.perf_counter() - t0)
    err = float(np.linalg.norm(hand.compute_error(conf)[:3]))
    return {"times": percentiles(times[steps // 10 :]), "hand_error": err}


# --------------------------------------------------------------------------- PlaCo
def placo_case(robot_name: str, steps: int) -> dict:
    import placo

    robot = wbik.load_robot(robot_name)
    spec = robot.spec
    from wbik._resources import example_robot_data_dir

    erd = example_robot_data_dir()
    # PlaCo does not resolve package:// names: hand it the URDF text with absolute mesh paths.
    text = (erd / spec["urdf"]).read_text().replace("package://", f"{erd.parent.parent}/")
    pr = placo.RobotWrapper(str(erd / spec["urdf"]), placo.Flags.ignore_collisions, text)
    solver = placo.KinematicsSolver(pr)
    solver.dt = DT
    solver.enable_velocity_limits(True)
    ee_frame = robot.frames["end_effectors"][0]
    # Start from wbik's reference posture (same joint names).
    for name in robot.joint_names[1 if robot.base != "fixed" else 0 :]:
        j = robot.model.joints[robot.model.getJointId(name)]
        if j.nq == 1:
            pr.set_joint(name, float(robot.q_ref[j.idx_q]))
    if robot.base == "free_flyer":
        pr.set_T_world_fbase(pin.XYZQUATToSE3(robot.q_ref[:7]).homogeneous)
    else:
        solver.mask_fbase(True)
    pr.update_kinematics()
    for foot in robot.frames.get("feet", []):
        task = solver.add_frame_task(foot, pr.get_T_world_frame(foot))
        task.configure(foot, "hard", 1.0, 1.0)
    if robot.family == "humanoid":
        com = solver.add_com_task(pr.com_world())
        com.configure("com", "soft", 1.0)
        hand = solver.add_position_task(ee_frame, pr.get_T_world_frame(ee_frame)[:3, 3])
        hand.configure("hand", "soft", 1.0)
    else:
        hand = solver.add_frame_task(ee_frame, pr.get_T_world_frame(ee_frame))
        hand.configure("hand", "soft", 1.0, 0.5)
    joints = solver.add_joints_task()
    joints.set_joints({n: pr.get_joint(n) for n in pr.joint_names()})
    joints.configure("posture", "soft", 1e-2)
    p0 = pr.get_T_world_frame(ee_frame)[:3, 3].copy()
    T = pr.get_T_world_frame(ee_frame).copy()
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        if robot.family == "humanoid":
            hand.target_world = circle(p0, i)
        else:
            T[:3, 3] = circle(p0, i)
            hand.T_world_frame = T
        solver.solve(True)
        pr.update_kinematics()
        times.append(time.perf_counter() - t0)
    return {"times": percentiles(times[steps // 10 :])}


CASES = [
    # (robot, wbik layout, pink comparable, placo comparable)
    ("ur5", "one-level", True, True),
    ("panda", "one-level", True, True),
    ("talos", "one-level", True, False),
    ("g1", "one-level", True, False),
    ("talos", "feet-hard", False, True),
    ("g1", "feet-hard", False, True),
    ("talos", "4-levels", False, False),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument(
        "--qp",
        nargs="*",
        default=["proxqp", "daqp", "osqp"],
        help="solvers, by their Pink names (wbik: its native backend for proxqp, osqp, daqp)",
    )
    args = parser.parse_args(argv)
    rows = []
    for robot, layout, pink_ok, placo_ok in CASES:
        placo_res = None
        if placo_ok:
            try:
                placo_res = placo_case(robot, args.steps)
            except Exception as exc:  # a missing or failing peer is reported, not fatal
                placo_res = {"error": f"{type(exc).__name__}: {exc}"}
        for qp in args.qp:
            # The same solver on both sides: wbik drives DAQP, ProxQP and OSQP natively.
            wqp = qp if qp in ("proxqp", "osqp", "daqp") else f"qpsolvers:{qp}"
            w = wbik_case(robot, layout, wqp, args.steps)
            row = {"robot": robot, "stack": layout, "qp": qp, "wbik": w}
            if pink_ok:
                try:
                    row["pink"] = pink_case(robot, qp, args.steps)
                except Exception as exc:
                    row["pink"] = {"error": f"{type(exc).__name__}: {exc}"}
            else:
                row["pink"] = {"error": "not expressible (Pink has no strict levels)"}
            row["placo"] = (
                placo_res if placo_ok else {"error": "not expressible (PlaCo: two levels)"}
            )
            rows.append(row)
            print(_format(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


def _format(row: dict) -> str:
    w = row["wbik"]["times"]
    out = f"{row['robot']:6s} {row['stack']:10s} {row['qp']:8s} wbik p50 {w['p50']:7.1f} p95 {w['p95']:7.1f} p99 {w['p99']:7.1f} us"
    for peer in ("pink", "placo"):
        res = row[peer]
        if "times" in res:
            p = res["times"]
            out += f" | {peer} p50 {p['p50']:7.1f} us ({p['p50'] / w['p50']:.1f}x)"
        elif "not expressible" not in res.get("error", ""):
            out += f" | {peer}: {res['error'][:60]}"
    return out


if __name__ == "__main__":
    raise SystemExit(main())
