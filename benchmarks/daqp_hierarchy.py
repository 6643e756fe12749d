"""DAQP's prioritized constraints (a whole hierarchy in one call) against wbik's cascade.

    python benchmarks/daqp_hierarchy.py [--steps 300]

On the 4-level TALOS stack of benchmarks/step.py (feet hard; CoM in the support polygon and
hand; torso; posture), hand on its circle, each step's rows (the same arrays the solver
fills) go both to wbik's NumPy cascade (`wbik.cascade.solve_cascade`, DAQP per QP level) and
to one `daqp.solve(..., break_points=...)` call: level 0 the box and the hard rows, level k
its weighted equality rows (as soft equalities) and inequality rows. Prints the time of each
(p50, microseconds), how far apart the two steps are, and each level's weighted residual on
both sides (a strict hierarchy should leave the same optimum at every level). The motion is
integrated with wbik's step.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import daqp  # noqa: E402

import wbik  # noqa: E402
from wbik.cascade import solve_cascade  # noqa: E402
from wbik.cascade.layout import RowLayout  # noqa: E402
from wbik.limits import default_pair, write_default_pair  # noqa: E402
from wbik.qp import make_backend  # noqa: E402

DT = 0.01


def build():
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frames["end_effectors"][0])
    hand.set_target_from_configuration(conf)
    polygon = wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02)
    torso = wbik.OrientationTask(robot.frames["torso"][0])
    torso.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=feet, levels=[[polygon, hand], [torso], [posture]])
    return robot, conf, stack, hand


def daqp_rows(layout: RowLayout, lb: np.ndarray, ub: np.ndarray):
    """The hierarchy as DAQP's prioritized rows: (A, bupper, blower, sense, break_points)."""
    J, lo, hi, w = layout.arrays
    n = lb.shape[0]
    A, up, low, sense, breaks = [np.eye(n)], [ub], [lb], [np.zeros(n, dtype=np.int32)], []
    for k, (eq, ineq) in enumerate(layout.blocks):
        if eq.m:
            rows = slice(eq.rows[0].start, eq.rows[-1].stop)
            A.append(w[rows, None] * J[rows])
            target = w[rows] * lo[rows]
            up.append(target)
            low.append(target)
            sense.append(np.full(eq.m, 5 if k == 0 else 0, dtype=np.int32))
        if ineq.m:
            rows = slice(ineq.rows[0].start, ineq.rows[-1].stop)
            A.append(J[rows])
            # Level 0's hard rows admit x = 0 (as the solver clips them).
            up.append(np.maximum(hi[rows], 0.0) if k == 0 else hi[rows])
            low.append(np.minimum(lo[rows], 0.0) if k == 0 else lo[rows])
            sense.append(np.zeros(ineq.m, dtype=np.int32))
        breaks.append(sum(a.shape[0] for a in A))
    return (np.vstack(A), np.concatenate(up), np.concatenate(low), np.concatenate(sense),
            np.array(breaks, dtype=np.int32))  # fmt: skip


def level_residuals(layout: RowLayout, x: np.ndarray) -> list[float]:
    """Each level's weighted equality residual and inequality excess at ``x``."""
    J, lo, hi, w = layout.arrays
    out = []
    for eq, ineq in layout.blocks:
        r = 0.0
        if eq.m:
            rows = slice(eq.rows[0].start, eq.rows[-1].stop)
            r += float(np.linalg.norm(w[rows] * (J[rows] @ x - lo[rows])))
        if ineq.m:
            rows = slice(ineq.rows[0].start, ineq.rows[-1].stop)
            c = J[rows] @ x
            r += float(np.linalg.norm(np.maximum(lo[rows] - c, 0) + np.maximum(c - hi[rows], 0)))
        out.append(r)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args(argv)
    robot, conf, stack, hand = build()
    solver = wbik.Solver(stack, "daqp")
    for task in stack.tasks:
        task.bind(robot)
    layout = RowLayout(stack.levels, robot.nv)
    pair = default_pair(stack.limits)
    assert pair is not None
    backends = [make_backend("daqp") for _ in layout.levels]
    lb, ub = np.empty(robot.nv), np.empty(robot.nv)
    p0 = hand.target.copy()
    t_cascade, t_daqp, gaps, worse, flags = [], [], [], [], {}
    for i in range(args.steps):
        t = i * DT
        hand.set_target(p0 + 0.05 * np.array([0.0, np.sin(np.pi * t), np.cos(np.pi * t) - 1.0]))
        write_default_pair(conf, DT, pair, lb, ub, [])
        layout.fill(conf, DT)
        hard = layout.hard[1]
        t0 = time.perf_counter()
        ref = solve_cascade(
            layout.levels,
            hard.J,
            np.minimum(hard.lo, 0.0),
            np.maximum(hard.hi, 0.0),
            lb,
            ub,
            backends,
        )
        t_cascade.append(time.perf_counter() - t0)
        A, up, low, sense, breaks = daqp_rows(layout, lb, ub)
        H = 1e-9 * np.eye(robot.nv)  # the last priority: the smallest step among the optima
        f = np.zeros(robot.nv)
        t0 = time.perf_counter()
        x, _, flag, _ = daqp.solve(H, f, A[robot.nv :], up, low, sense, break_points=breaks)
        t_daqp.append(time.perf_counter() - t0)
        flags[flag] = flags.get(flag, 0) + 1
        x = np.asarray(x)
        gaps.append(float(np.abs(x - ref.x).max()))
        a, b = level_residuals(layout, ref.x), level_residuals(layout, x)
        worse.append(max(bi - ai for ai, bi in zip(a, b)))
        result = solver.step(conf, DT)
        conf.integrate_inplace(result.velocity, DT)
    us = lambda v: float(np.percentile(np.asarray(v) * 1e6, 50))  # noqa: E731
    print(f"TALOS 4 levels, {args.steps} steps")
    print(f"  wbik cascade (NumPy, DAQP per QP level): p50 {us(t_cascade):.0f} us")
    print(
        f"  DAQP hierarchy in one call:              p50 {us(t_daqp):.0f} us (exit flags {flags})"
    )
    print(f"  largest |x_daqp - x_cascade|: {max(gaps):.3g}; largest level residual DAQP minus "
          f"cascade: {max(worse):.3g} (positive: DAQP's is worse)")  # fmt: skip


if __name__ == "__main__":
    main()
