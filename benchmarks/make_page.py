"""Regenerate ``benchmarks/README.md`` (and ``benchmarks/results.json``) on this machine.

    python benchmarks/make_page.py                 # the page as published (a few minutes)
    python benchmarks/make_page.py --quick         # a fast smoke run (small counts)

It runs, in one process: ``wbik bench`` on representative scenarios with every QP backend
(warm and cold), the same stacks through Pink and PlaCo, a replay of the QPs saved by those
runs on every backend, and ``wbik bench reach`` (the TRAC-IK protocol, 10,000 targets per
robot, with Robotics Toolbox's ``ik_LM`` on the same targets where roboticstoolbox-python is
installed, and ``PosePlan.solve_batch``'s throughput on Panda). The page states the command and
the machine.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path

from wbik._progress import ProgressBar
from wbik.bench import report
from wbik.bench.qplog import replay
from wbik.bench.reach import GOALS, ROBOTS, run_reach
from wbik.bench.scenarios import run_bench

HERE = Path(__file__).resolve().parent
#: Scenarios of the page: two arms, a mobile bimanual stack, a humanoid (4 levels).
SCENARIOS = ("ur5_reach", "panda_circle", "tiago_dual_bimanual", "talos_reach")
#: Runs whose QPs are replayed on every backend.
REPLAYED = ("ur5_reach__proxqp__warm", "talos_reach__proxqp__warm")
#: Latencies on the page: process CPU time (this machine is shared; JSON holds both clocks).
CLOCK = "cpu"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small counts (smoke run)")
    parser.add_argument("--targets", type=int, default=None, help="reach targets per robot")
    parser.add_argument("--steps", type=int, default=None, help="steps per scenario run")
    parser.add_argument("--peer-repeats", type=int, default=3, help="runs per peer side")
    parser.add_argument("--out", default=str(HERE / "README.md"), help="the page")
    parser.add_argument("--json", default=str(HERE / "results.json"), help="all figures")
    args = parser.parse_args(argv)
    targets = args.targets or (200 if args.quick else 10_000)
    steps = args.steps or (40 if args.quick else None)
    argv_used = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(["python benchmarks/make_page.py", *map(shlex.quote, argv_used)])

    def progress(label: str) -> ProgressBar:
        return ProgressBar(label)

    with tempfile.TemporaryDirectory() as tmp:
        bench = run_bench(
            SCENARIOS, None, starts=("warm", "cold"), steps=steps, save_qps=tmp,
            peers=["pink", "placo"], peer_repeats=args.peer_repeats, log=report.log_line,
            progress_factory=progress,
        )  # fmt: skip
        files = [Path(tmp) / f"{name}.npz" for name in REPLAYED]
        qps = replay([f for f in files if f.exists()], None, log=report.log_line)
        qps_cold = replay([f for f in files if f.exists()], None, cold=True, log=report.log_line)
    reach = run_reach(
        ROBOTS, targets=targets, seed=0, log=report.log_line,
        progress_factory=lambda label: ProgressBar(label, unit="targets"), rtb=True,
        batch="panda",
    )  # fmt: skip
    rtb = reach["peers"]["rtb"]
    if rtb["status"] == "ran":
        rtb_text = (
            f"\n\nRobotics Toolbox {rtb['version']}'s `ik_LM` on the same targets and starts, "
            "target by target in turn with wbik, the same clock around each call and the same "
            "independent check (joint limits too); its model read from the same URDF, its "
            "forward kinematics checked against Pinocchio's first (FK check: the largest "
            f"difference). Settings: `ilimit={rtb['ilimit']}`, `slimit={rtb['slimit']}`, "
            f"`tol={rtb['tol']:.1e}` (its E = |e|^2/2), `joint_limits=True`. Ratio = RTB / "
            "wbik (above 1: wbik faster).\n\n" + report.reach_rtb_table(reach, True)
        )
    else:
        rtb_text = f"\n\n{rtb['reason']}."
    rtb_text += "\n\n" + report.batch_line(reach["batch"]) + "."
    for data in (bench, qps, qps_cold):
        for k in ("files",):
            data.pop(k, None)
    for run in bench["runs"]:
        run.pop("qp_file", None)
    results = {"command": command, "bench": bench, "qps": qps, "qps_cold": qps_cold,
               "reach": reach}  # fmt: skip
    report.write_json(args.json, results)

    steps_note = f"{steps} steps per run" if steps else "each scenario's full duration"
    sections = [
        (
            "QP backends on the scenarios",
            f"`wbik bench {' '.join(SCENARIOS)}` ({steps_note}; the closed-form shortcut "
            "off, so the backend solves every level of every step; the solver's polish off, so "
            "the figures are the backends' own answers). Latency is `Solver.step` per control "
            "step in microseconds of process CPU time (`--clock cpu`: on this shared machine "
            "the wall clock's tail counts waits for a core; `results.json` has both), `qp p50` "
            "the wall time spent in the backend; level errors are "
            "the norms of each level's task errors (final / worst sample, task units); hard "
            "violation the largest joint-limit excess or level-0 task error over the run.\n\n"
            + report.table(report.BENCH_HEADER, report.bench_rows(bench, CLOCK), True)
            + "\n\n"
            + "\n".join(f"- `{n}` not run: {r}" for n, r in bench["backends"]["missing"].items()),
        ),
        (
            "wbik, Pink and PlaCo side by side",
            "The same stacks, timed the same way (solve + integrate per step in CPU time, targets "
            "set before the clock starts); wbik with its default options (shortcut on). Ratio "
            "= peer p50 / wbik p50 (above 1: wbik is faster). Errors are measured with wbik's "
            f"tasks on every side. Each side ran {args.peer_repeats} times; the fastest p50 is "
            "shown.\n\n" + report.peers_table(bench["peers"], True, CLOCK),
        ),
        (
            "The QPs of the runs, replayed on every backend",
            f"{qps['problems']} QPs saved by `--save-qps` from the runs "
            f"{', '.join(f'`{r}`' for r in REPLAYED)}, replayed with `wbik bench qps` on every "
            "backend: first success within tolerance (primal residual <= 1e-6, cost within "
            "1e-9 + 1e-6 |f*| of the best any backend reached), then the time of one solve "
            "(wrapper included). Following the run's warm starts:\n\n"
            + report.qps_table(qps, True)
            + "\n\nEvery QP solved from a cold start:\n\n"
            + report.qps_table(qps_cold, True),
        ),
        (
            "Reach benchmark (TRAC-IK protocol)",
            f"`wbik bench reach --targets {targets}`: per robot {targets} configurations drawn "
            "inside the joint limits (seed 0), forward kinematics gives the target, "
            "`wbik.solve_ik` starts at the mid-range configuration (first column) or at a "
            "random one (second), with random restarts inside a 5 ms budget; solved when the "
            "pose is within 1e-5 on all six axes (m, rad; checked independently with "
            "Pinocchio's forward kinematics, TRAC-IK's criterion) and the answer is inside the "
            "joint limits, failures counted at 5 ms in the mean. Times are process CPU time "
            "(`--clock cpu`), so "
            "other jobs on this shared machine do not inflate them. Goals: at least "
            f"{GOALS['solve_rate']} % and a mean of at most {GOALS['mean_ms']} ms per robot.\n\n"
            + report.reach_table(reach, True)
            + rtb_text,
        ),
    ]
    page = report.markdown_page(
        "wbik benchmarks", sections, command, report.machine_line(bench["machine"])
    )
    Path(args.out).write_text(page, encoding="utf-8")
    print(f"wrote {args.out} and {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
