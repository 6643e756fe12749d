"""A humanoid reaches while standing: TALOS keeps both soles fixed and its centre of mass over
the support polygon (level 0, hard), reaches forward with the left hand (level 1), keeps the
torso upright (level 2) and returns towards half-sitting with what is left (level 3).

    python examples/humanoid_reach.py
"""

from __future__ import annotations

import numpy as np

import wbik


def main() -> None:
    robot = wbik.load_robot("talos")
    configuration = wbik.Configuration(robot)

    left, right = (wbik.FrameTask(f) for f in robot.frames["feet"])
    for foot in (left, right):
        foot.set_target_from_configuration(configuration)
    balance = wbik.CoMPolygonTask(robot.frames["feet"], foot_size=(0.2, 0.1), margin=0.02)
    hand = wbik.PositionTask("gripper_left_joint")
    start = configuration.frame_pose("gripper_left_joint").translation
    goal = start + np.array([0.25, -0.1, 0.2])
    torso = wbik.OrientationTask("torso_2_link", cost=0.5)
    torso.set_target_from_configuration(configuration)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)

    stack = wbik.Stack(hard=[left, right, balance], levels=[[hand], [torso], [posture]])
    solver = wbik.Solver(stack, qp="proxqp")
    print(stack)

    dt, steps = 0.01, 250
    feet0 = [configuration.frame_pose(f).translation for f in robot.frames["feet"]]
    worst_foot = 0.0
    for k in range(steps):
        s = min((k + 1) / 150, 1.0)
        hand.set_target(start + (3 * s**2 - 2 * s**3) * (goal - start))  # smooth, 1.5 s
        result = solver.step(configuration, dt)
        configuration.integrate_inplace(result.velocity, dt)
        for f, p0 in zip(robot.frames["feet"], feet0):
            worst_foot = max(
                worst_foot, np.linalg.norm(configuration.frame_pose(f).translation - p0)
            )

    reached = np.linalg.norm(configuration.frame_pose("gripper_left_joint").translation - goal)
    print(f"talos reach: status {result.status}, hand error {reached:.2e} m")
    print(f"  worst foot drift {worst_foot:.2e} m, CoM {np.round(configuration.com, 3)}")
    print(f"  CoM outside the polygon (with margin) by {balance.violation(configuration):.2e} m")
    for name, report in result.tasks.items():
        print(f"  level {report.level}  {name:<40} error {report.error:.2e}")


if __name__ == "__main__":
    main()
