"""Compare QP backends on one whole-body stack: the same steps with each installed backend.

``shortcut=False`` makes every backend solve every level (no closed-form skip), so the
timings compare the QP solvers; the velocities are compared with ProxQP's.

    python examples/compare_solvers.py [--steps 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wbik

PREFERRED = ("proxqp", "osqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:clarabel")


def run(robot, qp: str, steps: int) -> tuple[np.ndarray, list[float], float]:
    configuration = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(configuration)
    balance = wbik.CoMPolygonTask(robot.frames["feet"], foot_size=(0.2, 0.1), margin=0.02)
    hand = wbik.PositionTask("gripper_right_joint")
    start = configuration.frame_pose("gripper_right_joint").translation
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=[*feet, balance], levels=[[hand], [posture]])
    solver = wbik.Solver(stack, qp=qp, shortcut=False)
    dt, velocities, times = 0.01, [], []
    wall = time.perf_counter()
    for k in range(steps):
        t = (k + 1) * dt
        hand.set_target(start + 0.1 * np.array([np.sin(np.pi * t), 0.0, 1.0 - np.cos(np.pi * t)]))
        result = solver.step(configuration, dt)
        configuration.integrate_inplace(result.velocity, dt)
        velocities.append(result.velocity)
        times.append(result.solve_time)
    return np.array(velocities), times, time.perf_counter() - wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    robot = wbik.load_robot("talos")
    installed = wbik.available_backends()
    backends = [b for b in PREFERRED if b in installed]
    print(f"talos, feet + balance hard, hand, posture; {args.steps} steps of 10 ms, shortcut off")
    header = ("backend", "p50 [ms]", "p99 [ms]", "total [s]", "max |v - v_proxqp|")
    print(f"{header[0]:<22}{header[1]:>10}{header[2]:>10}{header[3]:>11}{header[4]:>21}")
    reference = None
    for qp in backends:
        v, times, wall = run(robot, qp, args.steps)
        if reference is None:
            reference = v
        diff = float(np.max(np.abs(v - reference)))
        p50, p99 = (np.percentile(times, p) * 1e3 for p in (50, 99))
        print(f"{qp:<22}{p50:>10.3f}{p99:>10.3f}{wall:>11.2f}{diff:>21.2e}")


if __name__ == "__main__":
    main()
