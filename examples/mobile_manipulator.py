"""A mobile manipulator reaches beyond its arm: TIAGo's target is 1.6 m away, so the planar base
drives (the posture task never moves the base; the base has velocity limits of its own).

    python examples/mobile_manipulator.py
"""

from __future__ import annotations

import numpy as np

import wbik


def main() -> None:
    robot = wbik.load_robot("tiago")
    configuration = wbik.Configuration(robot)
    hand = wbik.PositionTask("hand_grasping_frame")
    start = configuration.frame_pose("hand_grasping_frame").translation
    goal = start + np.array([1.5, 0.6, 0.1])
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    solver = wbik.Solver(wbik.Stack(levels=[[hand], [posture]]), qp="proxqp")

    dt = 0.01
    base0 = configuration.frame_pose("base_link").translation
    for k in range(400):
        s = min((k + 1) / 300, 1.0)
        hand.set_target(start + (3 * s**2 - 2 * s**3) * (goal - start))
        result = solver.step(configuration, dt)
        configuration.integrate_inplace(result.velocity, dt)

    base = configuration.frame_pose("base_link").translation
    x, y, c, s = configuration.q[:4]
    error = np.linalg.norm(configuration.frame_pose("hand_grasping_frame").translation - goal)
    print(f"tiago reach: status {result.status}, hand error {error:.2e} m")
    print(f"  base moved {np.linalg.norm(base - base0):.2f} m to ({x:.2f}, {y:.2f}), "
          f"heading {np.degrees(np.arctan2(s, c)):.1f} deg")  # fmt: skip
    print(f"  arm inside its joint limits: {robot.within_limits(configuration.q, tol=1e-9)}")


if __name__ == "__main__":
    main()
