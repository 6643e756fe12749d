"""Smoothness of strict-priority motion: velocity reversals, joint acceleration and jerk.

Runs each case twice in one process, with the solver's smoothing and singularity damping off
(the cascade before issue #18) and with the defaults, and prints the figures side by side::

    python benchmarks/smoothness.py [--steps N] [--json out.json]

Cases (dt = 0.01 s, DAQP):

* ``talos_circle``: feet hard; CoM and left hand on a 5 cm circle at 0.5 Hz, 0.4 m ahead of the
  reference hand (ramped there in 0.5 s); torso orientation, right hand and posture below.
* ``talos_circle_near`` and ``ur5_circle``: smooth motions (a circle 0.1 m ahead of the TALOS
  hand; a 10 cm circle of the UR5 tool), where the level-1 error must stay that of the
  undamped cascade.
* ``panda_shelf``: the README's collision example (hand target beyond a shelf), without its
  acceleration limit.
* ``ur5_out_of_reach``: hand target 1.5 m away (out of reach), posture below.
* ``talos_out_of_reach``: feet hard; CoM; left hand target 1.5 m ahead; posture below.
* ``retarget_climb``: the shipped climbing excerpt (480 frames at 120 frames/s) retargeted onto
  Unitree G1 (``wbik.retarget``: terrain, contacts and limits hard, keypoints below). "before"
  is its cascade undamped (``damping=1e-12``), "default" the retargeter's defaults (its level
  damping from the frame rate; the cascade's smoothing is off there, docs/retargeting.md says
  why); its ``L1 error`` column is the tracking error, the mean keypoint distance (m).

Metrics over the actuated joints: ``reversal steps``, the share of steps in which some joint
goes from one velocity limit to the opposite one; ``rms acc`` (rad/s^2) and ``rms jerk``
(rad/s^3) of the joint velocities; ``L1 error``, the mean norm of the first task level's
errors after each step (task units).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

import wbik

DT = 0.01


@dataclass
class Case:
    name: str
    robot: str
    build: Callable  # (robot, configuration) -> (stack, level-1 tasks, per-step target update)


def _talos_base(robot, configuration):
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(configuration)
    com = wbik.CoMTask()
    com.set_target_from_configuration(configuration)
    return feet, com


def talos_circle(robot, configuration, ahead=0.4):
    feet, com = _talos_base(robot, configuration)
    hand = wbik.PositionTask("gripper_left_joint")
    start = configuration.frame_pose("gripper_left_joint").translation.copy()
    centre = start + np.array([ahead, 0.0, 0.0])
    torso = wbik.OrientationTask("torso_2_link")
    torso.set_target_from_configuration(configuration)
    right = wbik.PositionTask("gripper_right_joint")
    right.set_target_from_configuration(configuration)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=feet, levels=[[com, hand], [torso, right, posture]])
    omega = 2.0 * np.pi * 0.5

    def update(t):
        ramp = min(t / 0.5, 1.0)
        circle = 0.05 * np.array([0.0, np.cos(omega * t) - 1.0, np.sin(omega * t)])
        hand.set_target(start + ramp * (centre - start) + circle)

    return stack, [com, hand], update


def talos_circle_near(robot, configuration):
    return talos_circle(robot, configuration, ahead=0.1)


def ur5_circle(robot, configuration):
    frame = robot.frames["end_effectors"][0]
    hand = wbik.PositionTask(frame)
    start = configuration.frame_pose(frame).translation.copy()
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    omega = 2.0 * np.pi * 0.5

    def update(t):
        hand.set_target(start + 0.1 * np.array([np.cos(omega * t) - 1.0, np.sin(omega * t), 0]))

    return wbik.Stack(levels=[[hand], [posture]]), [hand], update


def talos_out_of_reach(robot, configuration):
    feet, com = _talos_base(robot, configuration)
    hand = wbik.PositionTask("gripper_left_joint")
    hand.set_target(configuration.frame_pose("gripper_left_joint").translation + [1.5, 0.0, 0.0])
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=feet, levels=[[com, hand], [posture]])
    return stack, [com, hand], lambda t: None


def ur5_out_of_reach(robot, configuration):
    frame = robot.frames["end_effectors"][0]
    hand = wbik.PositionTask(frame)
    hand.set_target(configuration.frame_pose(frame).translation + [1.5, 0.0, 0.0])
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    return wbik.Stack(levels=[[hand], [posture]]), [hand], lambda t: None


def panda_shelf(robot, configuration):
    hand = wbik.PositionTask("panda_hand_tcp")
    hand.set_target(configuration.frame_pose("panda_hand_tcp").translation + [0.0, 0.0, -0.35])
    shelf = wbik.Obstacle.box([0.4, 0.4, 0.02], pin.SE3(np.eye(3), np.array([0.31, 0.0, 0.3])))
    avoid = wbik.CollisionAvoidanceTask(
        obstacles=[shelf], security_distance=0.02, influence_distance=0.10
    )
    dexterity = wbik.ManipulabilityTask("panda_hand_tcp")
    stack = wbik.Stack(hard=[avoid], levels=[[hand], [dexterity]])
    return stack, [hand], lambda t: None


CASES = [
    Case("talos_circle", "talos", talos_circle),
    Case("talos_circle_near", "talos", talos_circle_near),
    Case("ur5_circle", "ur5", ur5_circle),
    Case("panda_shelf", "panda", panda_shelf),
    Case("ur5_out_of_reach", "ur5", ur5_out_of_reach),
    Case("talos_out_of_reach", "talos", talos_out_of_reach),
]


def run(case: Case, robot, steps: int, settings: dict) -> dict:
    configuration = wbik.Configuration(robot)
    stack, first, update = case.build(robot, configuration)
    solver = wbik.Solver(stack, qp="daqp", **settings)
    velocities, errors = [], []
    for i in range(steps):
        update(i * DT)
        result = solver.step(configuration, DT)
        configuration.integrate_inplace(result.velocity, DT)
        velocities.append(result.velocity.copy())
        errors.append(
            np.sqrt(sum(float(np.sum(t.compute_error(configuration) ** 2)) for t in first))
        )
    return metrics(robot, np.array(velocities), np.array(errors))


def metrics(robot, V: np.ndarray, errors: np.ndarray, dt: float = DT) -> dict:
    """The figures of the module docstring from the velocities (steps, nv)."""
    actuated = np.asarray(robot.limited_v, dtype=int)
    V = V[:, actuated]
    vmax = robot.velocity_limit[actuated]
    high, low = V >= vmax * (1 - 1e-6), V <= -vmax * (1 - 1e-6)
    reversal = (high[1:] & low[:-1]) | (low[1:] & high[:-1])
    acc = np.diff(V, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt
    return {
        "reversal_steps": float(reversal.any(axis=1).mean()),
        "reversals": int(reversal.sum()),
        "rms_acc": float(np.sqrt(np.mean(acc**2))),
        "rms_jerk": float(np.sqrt(np.mean(jerk**2))),
        "l1_error": float(errors.mean()),
    }


def run_retarget(settings: dict) -> dict:
    """The ``retarget_climb`` case: the example clip onto G1, the figures from its frames."""
    import wbik.retarget as rt

    clip = rt.example_clip()
    motion = rt.load_motion(clip)
    terrain = rt.Terrain.from_urdf(clip.parent / "multi_boxes.urdf")
    result = rt.retarget(motion, "g1_mocap", terrain, **settings)
    model, dt = result.robot.model, 1.0 / result.fps
    V = np.array([pin.difference(model, a, b) / dt for a, b in zip(result.q[:-1], result.q[1:])])
    tracking = result.metrics().series["tracking"]  # mean keypoint distance per frame [m]
    return metrics(result.robot, V, np.asarray(tracking[1:]), dt)


#: The retargeter undamped (the cascade before issue #18) and with its defaults.
RETARGET_BEFORE: dict = {"damping": 1e-12}
RETARGET_AFTER: dict = {}

#: The solver before issue #18: no smoothing, no singularity damping.
BEFORE: dict = {"smoothing": False}
AFTER: dict = {}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--json", default=None)
    parser.add_argument("--cases", default=",".join([*(c.name for c in CASES), "retarget_climb"]))
    parser.add_argument("--threshold", type=float, default=None, help="Smoothing.threshold")
    parser.add_argument("--null-space", type=float, default=None, help="Smoothing.null_space")
    parser.add_argument("--trust-region", type=int, default=None, help="Smoothing.trust_region")
    args = parser.parse_args(argv)
    settings = {
        k: v
        for k, v in (
            ("threshold", args.threshold),
            ("null_space", args.null_space),
            ("trust_region", None if args.trust_region is None else bool(args.trust_region)),
        )
        if v is not None
    }
    after = {"smoothing": wbik.Smoothing(**settings)} if settings else AFTER
    chosen = args.cases.split(",")
    robots: dict = {}
    rows = []
    print(
        f"{'case':20s} {'solver':8s} {'rev. steps':>10s} {'reversals':>9s} {'rms acc':>9s}"
        f" {'rms jerk':>10s} {'L1 error':>10s}"
    )
    for case in CASES:
        if case.name not in chosen:
            continue
        robot = robots.setdefault(case.robot, wbik.load_robot(case.robot))
        for label, kw in (("before", BEFORE), ("default", after)):
            m = run(case, robot, args.steps, kw)
            rows.append({"case": case.name, "solver": label, **m})
            print(
                f"{case.name:20s} {label:8s} {m['reversal_steps']:10.2%} {m['reversals']:9d}"
                f" {m['rms_acc']:9.1f} {m['rms_jerk']:10.0f} {m['l1_error']:10.2e}"
            )
    if "retarget_climb" in chosen:
        for label, kw in (("before", RETARGET_BEFORE), ("default", RETARGET_AFTER)):
            m = run_retarget(kw)
            rows.append({"case": "retarget_climb", "solver": label, **m})
            print(
                f"{'retarget_climb':20s} {label:8s} {m['reversal_steps']:10.2%} "
                f"{m['reversals']:9d} {m['rms_acc']:9.1f} {m['rms_jerk']:10.0f} "
                f"{m['l1_error']:10.2e}"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
