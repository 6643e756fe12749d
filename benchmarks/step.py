"""Per-step latency of wbik against Pink and PlaCo on identical stacks, in one run.

    python benchmarks/step.py [--steps 2000] [--json out.json]

Each case tracks a moving target (a 5 cm circle at 0.5 Hz) for ``--steps`` control steps of
dt = 10 ms. A step is timed from the task targets being set to the configuration being
integrated (kinematics update included) on both sides. Ratios are peer / wbik (above 1: wbik is
faster). In the ``-far`` layouts the circle is offset by 0.47 m: the hand chases it at the
velocity limits, which bind, so every step solves a QP. Pink runs one weighted level: the wbik
column for the same stack is a one-level stack (``Stack(levels=[[...]])``), whose step equals
Pink's away from singularities and velocity reversals (wbik's default smoothing damps those:
``docs/smoothing.md``; the figures are wbik's defaults). PlaCo runs its feet as hard tasks and the
rest soft, which is a two-level wbik stack. Stacks a peer cannot express are marked as such.
"""

from __future__ import annotations

import argparse
import json
import time
from functools import partial

import numpy as np
import pinocchio as pin

import wbik

DT = 0.01


def circle(p0: np.ndarray, i: int) -> np.ndarray:
    t = i * DT
    return p0 + 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0])


#: Offset [m] of the hand's circle in the "far" layouts: the hand chases it at the velocity
#: limits, which bind, so every step needs a QP.
FAR = np.array([0.3, 0.2, -0.3])


def percentiles(samples: list[float]) -> dict[str, float]:
    us = np.asarray(samples) * 1e6
    return {k: float(np.percentile(us, p)) for k, p in (("p50", 50), ("p95", 95), ("p99", 99))}


# --------------------------------------------------------------------------- wbik
def make_wbik(robot_name: str, layout: str, qp: str, *, jit: bool = True):
    """``(step(i), report())`` of the wbik case: one timed control step, then the figures."""
    far = layout.endswith("-far")
    layout = layout.removesuffix("-far")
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
    solver = wbik.Solver(stack, qp, jit=jit)
    p0 = conf.frame_pose(ee_frame).translation.copy() + (FAR if far else 0.0)
    target = conf.frame_pose(ee_frame)
    statuses: dict[str, int] = {}

    def step(i: int) -> None:
        if isinstance(hand, wbik.PositionTask):
            hand.set_target(circle(p0, i))
        else:
            target.translation = circle(p0, i)
            hand.set_target(target)
        result = solver.step(conf, DT)
        conf.integrate_inplace(result.velocity, DT)
        statuses[result.status] = statuses.get(result.status, 0) + 1

    def report() -> dict:
        err = float(np.linalg.norm(hand.compute_error(conf)[:3]))
        feet_err = max((float(np.linalg.norm(f.compute_error(conf))) for f in feet), default=0.0)
        return {"status": statuses, "hand_error": err, "foot_error": feet_err}

    return step, report


# --------------------------------------------------------------------------- Pink
def make_pink(robot_name: str, qp: str, far: bool = False):
    """``(step(i), report())`` of the same stack in Pink."""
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
    p0 = target.translation.copy() + (FAR if far else 0.0)

    def step(i: int) -> None:
        target.translation = circle(p0, i)
        hand.set_target(target)
        v = pink.solve_ik(conf, tasks, DT, solver=qp, safety_break=False)
        conf.integrate_inplace(v, DT)

    def report() -> dict:
        return {"hand_error": float(np.linalg.norm(hand.compute_error(conf)[:3]))}

    return step, report


# --------------------------------------------------------------------------- PlaCo
def make_placo(robot_name: str):
    """``(step(i), report())`` of the stack in PlaCo (feet hard, the rest soft)."""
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

    def step(i: int) -> None:
        if robot.family == "humanoid":
            hand.target_world = circle(p0, i)
        else:
            T[:3, 3] = circle(p0, i)
            hand.T_world_frame = T
        solver.solve(True)
        pr.update_kinematics()

    return step, dict


def run_in_blocks(cases: dict, steps: int, block: int = 100) -> dict:
    """Time ``steps`` control steps of each case, ``block`` steps of one case then of the next,
    in turn: a drift of the machine's speed (a shared 2-core VM) affects every side of a ratio
    alike, while each side runs warm as in a control loop (stepping the libraries one step
    each in turn would time every step with cold caches). A case that raises is reported with
    its error and dropped. The first 10 % of each case's steps are warm-up."""
    times = {name: [] for name in cases}
    errors = {}
    for start in range(0, steps, block):
        for name, (step, _report) in list(cases.items()):
            for i in range(start, min(start + block, steps)):
                t0 = time.perf_counter()
                try:
                    step(i)
                except Exception as exc:  # a missing or failing peer is reported, not fatal
                    errors[name] = {"error": f"{type(exc).__name__}: {exc}"}
                    del cases[name]
                    break
                times[name].append(time.perf_counter() - t0)
    out = dict(errors)
    for name, (_step, report) in cases.items():
        out[name] = {"times": percentiles(times[name][steps // 10 :]), **report()}
    return out


CASES = [
    # (robot, wbik layout, pink comparable, placo comparable)
    ("ur5", "one-level", True, True),
    ("panda", "one-level", True, True),
    ("talos", "one-level", True, False),
    ("g1", "one-level", True, False),
    ("talos", "one-level-far", True, False),
    ("talos", "feet-hard", False, True),
    ("g1", "feet-hard", False, True),
    ("talos", "4-levels", False, False),
    ("talos", "4-levels-far", False, False),  # limits and the CoM polygon active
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
        for qp in args.qp:
            # The same solver on both sides: wbik drives DAQP, ProxQP and OSQP natively.
            wqp = qp if qp in ("proxqp", "osqp", "daqp") else f"qpsolvers:{qp}"
            cases = {"wbik": make_wbik(robot, layout, wqp)}
            makers = {
                "pink": (pink_ok, partial(make_pink, robot, qp, layout.endswith("-far"))),
                "placo": (placo_ok, partial(make_placo, robot)),
            }
            res = {}
            for peer, (ok, make) in makers.items():
                if ok:
                    try:
                        cases[peer] = make()
                    except Exception as exc:  # a missing peer is reported, not fatal
                        res[peer] = {"error": f"{type(exc).__name__}: {exc}"}
            res.update(run_in_blocks(cases, args.steps))
            row = {"robot": robot, "stack": layout, "qp": qp, "wbik": res["wbik"]}
            row["pink"] = (
                res.get("pink")
                if pink_ok
                else {"error": "not expressible (Pink has no strict levels)"}
            )
            row["placo"] = (
                res.get("placo") if placo_ok else {"error": "not expressible (PlaCo: two levels)"}
            )
            rows.append(row)
            print(_format(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


def _format(row: dict) -> str:
    w = row["wbik"]["times"]
    out = f"{row['robot']:6s} {row['stack']:13s} {row['qp']:8s} wbik p50 {w['p50']:7.1f} p95 {w['p95']:7.1f} p99 {w['p99']:7.1f} us"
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
