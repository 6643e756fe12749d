"""An arm tracks a circle: the Panda's hand follows a 10 cm circle with a fixed orientation.

Level 1 is the hand's 6-D pose, level 2 a posture that resolves the seventh joint; joint
position and velocity limits hold at every step (the default limits of a Stack).

    python examples/arm_circle.py [--html replay.html]
"""

from __future__ import annotations

import argparse

import numpy as np
import pinocchio as pin

import wbik


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--html", help="also write an HTML replay (needs wbik[viz])")
    args = parser.parse_args()

    robot = wbik.load_robot("panda")
    configuration = wbik.Configuration(robot)  # at robot.q_ref

    hand = wbik.FrameTask("panda_hand_tcp", position_cost=1.0, orientation_cost=0.5)
    hand.set_target_from_configuration(configuration)
    start = hand.target.copy()
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)

    stack = wbik.Stack(levels=[[hand], [posture]])
    solver = wbik.Solver(stack, qp="proxqp")

    dt, radius, period = 0.01, 0.10, 2.0
    qs, errors, times = [configuration.q.copy()], [], []
    for k in range(400):
        t = (k + 1) * dt
        phi = 2 * np.pi * t / period  # a circle in the y-z plane through the start point
        p = start.translation + radius * np.array([0.0, np.cos(phi) - 1.0, np.sin(phi)])
        hand.set_target(pin.SE3(start.rotation, p))
        result = solver.step(configuration, dt)
        configuration.integrate_inplace(result.velocity, dt)
        errors.append(np.linalg.norm(hand.compute_error(configuration)))
        times.append(result.solve_time)
        qs.append(configuration.q.copy())

    print(f"panda circle: {len(errors)} steps, status {result.status}")
    print(f"  worst tracking error {max(errors):.2e} (m, rad), final {errors[-1]:.2e}")
    print(f"  step time p50 {np.percentile(times, 50) * 1e3:.3f} ms, "
          f"p99 {np.percentile(times, 99) * 1e3:.3f} ms")  # fmt: skip
    print(f"  inside joint limits: {robot.within_limits(configuration.q, tol=1e-9)}")
    if args.html:
        from wbik.viz import animation_html

        page = animation_html(robot, np.arange(len(qs)) * dt, np.array(qs), title="panda circle")
        with open(args.html, "w", encoding="utf-8") as f:
            f.write(page)
        print(f"  wrote {args.html}")


if __name__ == "__main__":
    main()
