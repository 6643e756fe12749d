"""Memory over a long control loop: the 4-level TALOS stack of benchmarks/step.py.

    python benchmarks/memory.py [--steps 100000] [--no-jit]

Prints the peak resident set size after 10% of the steps and at the end (flat memory: the
same figure), and the growth of the Python heap over a window of 10,000 steps measured with
tracemalloc (per-step allocations that are never freed would show there).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import wbik  # noqa: E402
from benchmarks.step import DT, circle  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--no-jit", action="store_true", help="NumPy cascade only (jit=False)")
    args = parser.parse_args(argv)
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frames["end_effectors"][0])
    hand.set_target_from_configuration(conf)
    torso = wbik.OrientationTask(robot.frames["torso"][0])
    torso.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    polygon = wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02)
    stack = wbik.Stack(hard=feet, levels=[[polygon, hand], [torso], [posture]])
    solver = wbik.Solver(stack, jit=not args.no_jit)
    p0 = hand.target.copy()
    statuses: dict[str, int] = {}
    window = (args.steps // 10, min(args.steps, args.steps // 10 + 10_000))
    t0 = time.perf_counter()
    for i in range(args.steps):
        if i == window[0]:
            rss_early = peak_rss_mib()
            tracemalloc.start()
            heap_start = tracemalloc.get_traced_memory()[0]
        if i == window[1]:
            heap_growth = tracemalloc.get_traced_memory()[0] - heap_start
            tracemalloc.stop()
        hand.set_target(circle(p0, i))
        result = solver.step(conf, DT)
        conf.integrate_inplace(result.velocity, DT)
        statuses[result.status] = statuses.get(result.status, 0) + 1
        if (i + 1) % (args.steps // 10) == 0:
            print(f"  {i + 1} steps, {time.perf_counter() - t0:.1f} s", flush=True)
    if tracemalloc.is_tracing():
        heap_growth = tracemalloc.get_traced_memory()[0] - heap_start
        tracemalloc.stop()
    drift = max(float(np.linalg.norm(f.compute_error(conf))) for f in feet)
    print(
        f"peak RSS after {window[0]} steps: {rss_early:.1f} MiB; after {args.steps}: {peak_rss_mib():.1f} MiB"
    )
    print(f"Python heap growth over steps {window[0]}-{window[1]}: {heap_growth / 1024:.1f} KiB")
    print(f"statuses {statuses}; foot error at the end {drift:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
