"""``wbik bench``: the command-line side of :mod:`wbik.bench` (wired into :mod:`wbik.cli`).

* ``wbik bench [SCENARIO ...] [--qp A,B] [--start warm,cold] [--steps N] [--peers [P,Q]]
  [--json F] [--plot F] [--markdown F] [--save-qps DIR]``: every scenario (all of ``tasks/``
  by default) x backend x start; a table on stdout, progress on stderr.
* ``wbik bench reach [--robots ur5 panda] [--targets N] [--seed S] [--budget-ms 5]
  [--starts mid,random] [--clock cpu|wall] [--no-rtb] [--batch ROBOT|none] [--json F]``: the
  TRAC-IK reach protocol, with Robotics Toolbox's ``ik_LM`` on the same targets (skipped,
  named, when it is not installed) and ``PosePlan.solve_batch``'s throughput.
* ``wbik bench qps DIR [DIR ...] [--qp A,B] [--cold] [--json F]``: replay saved QPs.
* ``wbik bench methods ...``: the IK-method comparison of :mod:`wbik.classic.compare`.

Missing backends and peers are reported by name (stderr and the JSON) and the rest runs.
Exit codes as for the other commands: 0 done, 2 an error (nothing could run, bad input).
"""

from __future__ import annotations

import argparse
import shlex
from functools import partial

from wbik._checks import split_names
from wbik._progress import ProgressBar
from wbik.exceptions import InvalidInputError

#: Words after ``wbik bench`` that select a mode instead of naming a scenario.
MODES = ("reach", "qps", "methods")


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``wbik bench`` (the scenario bench)."""
    p.add_argument("scenario", nargs="*", help="scenario names or .toml paths (default: all)")
    p.add_argument(
        "--qp",
        action="append",
        metavar="A,B",
        help="backends, comma-separated (default: proxqp, osqp, daqp, qpsolvers:daqp, "
        "quadprog, piqp, clarabel, qpoases, hpipm; short names allowed)",
    )
    p.add_argument("--start", default="warm,cold", help="warm, cold or warm,cold (default)")
    p.add_argument("--steps", type=int, metavar="N", help="control steps per run")
    p.add_argument(
        "--peers",
        nargs="?",
        const="",
        metavar="P,Q",
        help="also run the stacks through Pink and PlaCo (or the peers named)",
    )
    p.add_argument(
        "--peer-repeats",
        type=int,
        default=1,
        metavar="K",
        help="runs per side in the peer comparison, fastest kept (default 1)",
    )
    p.add_argument(
        "--shortcut",
        action="store_true",
        help="let levels with a feasible closed form skip their QP",
    )
    p.add_argument(
        "--polish", action="store_true", help="keep the solver's active-set polish of QP solutions"
    )
    p.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="latencies shown in wall time (default) or process CPU time (both are in the JSON)",
    )
    p.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    p.add_argument("--plot", metavar="FILE", help="write a latency plot (PNG)")
    p.add_argument("--markdown", metavar="FILE", help="write the tables as a markdown page")
    p.add_argument("--save-qps", metavar="DIR", help="write every QP of every run into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _command(argv: list[str]) -> str:
    return "wbik " + " ".join(shlex.quote(a) for a in argv)


def bench(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    """``wbik bench [SCENARIO ...]``."""
    from wbik.bench import report
    from wbik.bench.scenarios import run_bench

    starts = split_names([args.start]) or []
    for s in starts:
        if s not in ("warm", "cold"):
            raise InvalidInputError(f"--start takes warm and/or cold, got {s!r}")
    if args.steps is not None and args.steps < 1:
        raise InvalidInputError(f"--steps must be >= 1, got {args.steps}")
    quiet = args.quiet
    log = (lambda line: None) if quiet else report.log_line
    factory = None if quiet else ProgressBar
    peers = None if args.peers is None else split_names([args.peers])
    result = run_bench(
        args.scenario or None,
        split_names(args.qp),
        starts=starts,
        steps=args.steps,
        shortcut=args.shortcut,
        polish=None if args.polish else False,
        save_qps=args.save_qps,
        peers=peers,
        peer_repeats=args.peer_repeats,
        log=log,
        progress_factory=factory,
    )
    if not result["backends"]["used"]:
        raise InvalidInputError(
            "no usable QP backend: "
            + "; ".join(f"{n}: {r}" for n, r in result["backends"]["missing"].items())
        )
    command = _command(["bench", *(argv or [])])
    result["command"] = command
    result["settings"]["clock"] = args.clock
    print(f"per-step latency in us ({args.clock} clock); level errors final/worst sample")
    print(report.bench_table(result, clock=args.clock))
    written = []
    if args.json:
        written.append(("json", report.write_json(args.json, result)))
    if args.plot:
        written.append(("plot", report.write_plot(result, args.plot, args.clock)))
    if args.markdown:
        from pathlib import Path

        page = report.markdown_page(
            "wbik bench",
            [("QP backends on the scenarios", report.bench_table(result, True))],
            command,
            report.machine_line(result["machine"]),
        )
        Path(args.markdown).write_text(page, encoding="utf-8")
        written.append(("markdown", Path(args.markdown)))
    if args.save_qps:
        written.append(("QP logs", __import__("pathlib").Path(args.save_qps)))
    for what, path in written:
        print(f"wrote {what}: {path.resolve()}")
    return 0


def reach(argv: list[str]) -> int:
    """``wbik bench reach``."""
    from wbik.bench import report
    from wbik.bench.reach import ROBOTS, run_reach

    p = argparse.ArgumentParser(
        prog="wbik bench reach",
        description="The TRAC-IK reach protocol on wbik.solve_ik: random reachable poses, "
        "mid-range (and random) starts, a time budget, 1e-5 on all six pose axes.",
    )
    p.add_argument(
        "--robots",
        nargs="+",
        action="extend",
        metavar="NAME",
        help=f"robots, spaces or commas between (default: {', '.join(ROBOTS)})",
    )
    p.add_argument("--targets", type=int, default=10_000, help="targets per robot (10000)")
    p.add_argument("--seed", type=int, default=0, help="seed of targets, starts and restarts")
    p.add_argument("--budget-ms", type=float, default=5.0, help="budget per target (5 ms)")
    p.add_argument("--tolerance", type=float, default=1e-5, help="per-axis tolerance (1e-5)")
    p.add_argument("--starts", default="mid,random", help="mid and/or random (default both)")
    p.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="measure CPU time (default; robust on a shared machine) or wall time",
    )
    p.add_argument(
        "--rtb",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also run Robotics Toolbox's ik_LM on the same targets (default; skipped with a "
        "message when roboticstoolbox-python is not installed)",
    )
    p.add_argument(
        "--batch",
        default="panda",
        metavar="ROBOT",
        help="time PosePlan.solve_batch on this robot's targets (default panda; none: skip)",
    )
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    if args.targets < 1 or not args.budget_ms > 0 or not args.tolerance > 0:
        raise InvalidInputError("--targets must be >= 1, --budget-ms and --tolerance > 0")
    starts = split_names([args.starts]) or []
    for s in starts:
        if s not in ("mid", "random"):
            raise InvalidInputError(f"--starts takes mid and/or random, got {s!r}")
    robots = split_names(args.robots) or list(ROBOTS)
    from wbik.robot import robot_names

    batch = None if args.batch.lower() == "none" else args.batch
    unknown = [r for r in [*robots, *([batch] if batch else [])] if r not in robot_names()]
    if unknown:
        raise InvalidInputError(f"unknown robot(s) {', '.join(unknown)}; see `wbik robots`")
    log = (lambda line: None) if args.quiet else report.log_line
    factory = None if args.quiet else partial(ProgressBar, unit="targets")
    result = run_reach(
        robots,
        targets=args.targets,
        seed=args.seed,
        budget_ms=args.budget_ms,
        tolerance=args.tolerance,
        starts=starts,
        clock=args.clock,
        log=log,
        progress_factory=factory,
        rtb=args.rtb,
        batch=batch,
    )
    result["command"] = _command(["bench", "reach", *argv])
    print(report.reach_table(result))
    goals = result["goals"]
    print(
        f"goals (mid-range start): >= {goals['solve_rate']} % solved and mean <= "
        f"{goals['mean_ms']} ms; clock {args.clock}, failures counted at {args.budget_ms:g} ms"
    )
    rtb = result.get("peers", {}).get("rtb")
    if rtb is not None and rtb["status"] != "ran":
        print(rtb["reason"])
    elif rtb is not None:
        print()
        print(report.reach_rtb_table(result))
        print(
            f"Robotics Toolbox {rtb['version']} {rtb['method']}: ilimit {rtb['ilimit']}, "
            f"slimit {rtb['slimit']}, tol {rtb['tol']:.1e} (E = |e|^2/2), joint limits on; "
            "ratio = RTB / wbik (above 1: wbik faster); FK check: largest difference of its "
            "end-effector placement from Pinocchio's at random configurations"
        )
    if "batch" in result:
        print(report.batch_line(result["batch"]))
    if args.json:
        print(f"wrote json: {report.write_json(args.json, result).resolve()}")
    return 0


def qps(argv: list[str]) -> int:
    """``wbik bench qps DIR``."""
    from wbik.bench import report
    from wbik.bench.qplog import replay

    p = argparse.ArgumentParser(
        prog="wbik bench qps",
        description="Replay the QPs saved by `wbik bench --save-qps DIR` on every backend: "
        "success within tolerance, then time.",
    )
    p.add_argument("paths", nargs="+", metavar="DIR", help="QP log folders or .npz files")
    p.add_argument("--qp", action="append", metavar="A,B", help="backends (default: all)")
    p.add_argument("--cold", action="store_true", help="cold-start every QP")
    p.add_argument("--primal-tol", type=float, default=1e-6, help="primal residual (1e-6)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    log = (lambda line: None) if args.quiet else report.log_line
    try:
        result = replay(
            args.paths, split_names(args.qp), cold=args.cold, primal_tol=args.primal_tol, log=log
        )
    except (FileNotFoundError, ValueError) as exc:
        raise InvalidInputError(str(exc)) from None
    if not result["problems"]:
        raise InvalidInputError(f"no QPs found in {', '.join(args.paths)}")
    if not result["backends"]["used"]:
        raise InvalidInputError("no usable QP backend")
    result["command"] = _command(["bench", "qps", *argv])
    print(f"{result['problems']} QPs from {len(result['files'])} file(s), {result['mode']}")
    print(report.qps_table(result))
    if args.json:
        print(f"wrote json: {report.write_json(args.json, result).resolve()}")
    return 0


def methods(argv: list[str]) -> int:
    """``wbik bench methods ...``: hand over to ``wbik.classic.compare.main``."""
    import importlib

    try:
        compare = importlib.import_module("wbik.classic.compare")
    except ImportError as exc:
        if getattr(exc, "name", None) in ("wbik.classic", "wbik.classic.compare", None):
            raise InvalidInputError(
                "wbik bench methods needs wbik.classic.compare, which this installation lacks"
                f" ({exc})"
            ) from None
        raise InvalidInputError(
            f"wbik bench methods: wbik.classic.compare needs {exc.name}, which is not installed"
        ) from None
    return int(compare.main(list(argv)) or 0)


def run_mode(mode: str, argv: list[str]) -> int:
    """Dispatch ``wbik bench MODE ...``."""
    return {"reach": reach, "qps": qps, "methods": methods}[mode](argv)
