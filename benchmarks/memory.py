"""Memory over a long control loop: the 4-level TALOS stack of benchmarks/step.py (ProxQP).

    python benchmarks/memory.py [--steps 100000] [--no-jit] [--collision]

Prints the peak resident set size after 10% of the steps and at the end (flat memory: the
same figure), and the growth of the Python heap over a window of 10,000 steps measured with
tracemalloc (per-step allocations that are never freed would show there). ``--collision``
soaks the TALOS circle of benchmarks/collision.py instead (left arm against torso and base,
self-collision rows hard) and also reports the smallest margin over the security distance,
measured every 100 steps with exact queries of every pair.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.step import make_wbik  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--no-jit", action="store_true", help="NumPy cascade only (jit=False)")
    parser.add_argument("--collision", action="store_true", help="the TALOS collision circle")
    args = parser.parse_args(argv)
    if args.collision:
        step, report = collision_soak(jit=not args.no_jit)
    else:
        step, report = make_wbik("talos", "4-levels", "proxqp", jit=not args.no_jit)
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
        step(i)
        if (i + 1) % (args.steps // 10) == 0:
            print(f"  {i + 1} steps, {time.perf_counter() - t0:.1f} s", flush=True)
    if tracemalloc.is_tracing():
        heap_growth = tracemalloc.get_traced_memory()[0] - heap_start
        tracemalloc.stop()
    figures = report()
    print(
        f"peak RSS after {window[0]} steps: {rss_early:.1f} MiB; after {args.steps}: {peak_rss_mib():.1f} MiB"
    )
    print(f"Python heap growth over steps {window[0]}-{window[1]}: {heap_growth / 1024:.1f} KiB")
    line = f"statuses {figures['status']}; foot error at the end {figures['foot_error']:.2e}"
    if "margin" in figures:
        line += f"; smallest margin over d_s {figures['margin'] * 1e3:.3f} mm"
    print(line)
    return 0


def collision_soak(jit: bool = True):
    """``(step(i), report())`` of the TALOS collision circle (benchmarks/collision.py)."""
    import numpy as np

    from benchmarks.collision import DT, talos_case

    _, conf, stack, avoid, set_targets, solver = talos_case(True, "proxqp", "circle")
    solver.jit = jit
    status: dict[str, int] = {}
    margin = [np.inf]
    feet = [t for t in stack.hard if t is not avoid]  # the feet's frame tasks

    def step(i: int) -> None:
        set_targets(i)
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
        status[res.status] = status.get(res.status, 0) + 1
        if i % 100 == 0:
            margin[0] = min(margin[0], float((avoid.distances(conf) - avoid.scene.d_s).min()))

    def report() -> dict:
        err = max(float(np.linalg.norm(f.compute_error(conf))) for f in feet)  # as step.py's
        return {"status": status, "foot_error": err, "margin": margin[0]}

    return step, report


if __name__ == "__main__":
    raise SystemExit(main())
