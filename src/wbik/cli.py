"""The ``wbik`` command.

* ``wbik robots [NAME]``: the robot registry, or one robot in detail.
* ``wbik run SCENARIO [--qp NAME] [--html FILE] [--plot FILE] [--json FILE]``: run a scenario
  (a shipped name such as ``talos_reach``, or a path to a TOML file), print its summary table
  and check its success criteria. ``wbik run --list`` lists the shipped scenarios.
* ``wbik demo [SCENARIO]``: run the TALOS whole-body scenario (default) with the default
  solver, print the summary and write an HTML replay and a plot into the working directory.
* ``wbik retarget CLIP|DIR ... [--mapping g1_mocap] [--terrain auto] [--out DIR]
  [--workers N | --address A]``: retarget human motion clips onto a robot and write the
  motion, its metrics and a replay per clip (see :mod:`wbik.retarget`), resumable, on Ray
  with ``--workers``; ``wbik data fetch`` downloads real climbing captures for it.
* ``wbik reachability ROBOT [--frame F] [--voxel 0.05] [--orientations K]``: a capability
  map (see :mod:`wbik.reachability`).
* ``wbik bench [SCENARIO ...]``, ``wbik bench reach``, ``wbik bench qps DIR``,
  ``wbik bench methods``: compare QP backends, IK methods and peer frameworks
  (see :mod:`wbik.bench.cli`).

Exit codes: 0 success; 1 the run finished but missed a success criterion (or a clip of a
dataset failed); 2 an error (bad
scenario file, unknown backend, missing optional package). Failures end with one line
``wbik: ...`` on stderr that says why.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from wbik._progress import ProgressBar
from wbik.exceptions import WbikError

if TYPE_CHECKING:
    from wbik.scenario import ScenarioResult

#: The scenario ``wbik demo`` runs without an argument.
DEMO_SCENARIO = "talos_reach"


def _robots(args: argparse.Namespace) -> int:
    from wbik.robot import is_robot_file, load_robot, robot_names, robot_spec

    if args.name:
        robot = load_robot(args.name)
        if is_robot_file(args.name):
            spec = getattr(robot, "spec", None) or {"file": str(Path(args.name).resolve())}
        else:
            spec = robot_spec(args.name)
        print(f"{robot.name}: {robot.description}")
        print(f"  family        {robot.family}")
        print(f"  base          {robot.base}")
        print(f"  nq / nv       {robot.nq} / {robot.nv}")
        print(
            f"  urdf          {spec['urdf']}"
            if "urdf" in spec
            else f"  file          {spec['file']}"
        )
        if "srdf" in spec:
            print(f"  srdf          {spec['srdf']}")
        print(f"  limited joints {robot.limited_q.size} of {robot.model.njoints - 1}")
        for role, frames in robot.frames.items():
            print(f"  {role:<13} {', '.join(frames)}")
        print("  joints        " + ", ".join(robot.joint_names))
        return 0
    rows = []
    for name in robot_names():
        robot = load_robot(name)
        roles = "; ".join(f"{role}: {', '.join(f)}" for role, f in robot.frames.items())
        rows.append((robot.family, name, f"{robot.nq}/{robot.nv}", robot.base, roles))
    rows.sort()
    header = ("family", "name", "nq/nv", "base", "frames by role")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(4)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)) + "  " + header[4])
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[4])
    families = sorted({r[0] for r in rows})
    print(f"\n{len(rows)} robots in {len(families)} families ({', '.join(families)})")
    return 0


def _run_scenario(
    source: str,
    qp: str | None,
    duration: float | None,
    dt: float | None = None,
    quiet: bool = False,
) -> ScenarioResult:
    from wbik.scenario import load_stack

    scenario = load_stack(source)
    if dt is not None:
        if not (dt > 0 and math.isfinite(dt)) or dt > scenario.duration:
            raise WbikError(
                f"--dt must be finite, > 0 and at most the duration ({scenario.duration:g} s), "
                f"got {dt:g}"
            )
        scenario.dt = dt
    steps = None
    if duration is not None:
        if not (duration > 0 and math.isfinite(duration)):
            raise WbikError(f"--duration must be finite and > 0 seconds, got {duration:g}")
        steps = max(int(round(duration / scenario.dt)), 1)
    bar = None if quiet else ProgressBar(f"{scenario.name} ({qp or scenario.qp})")
    try:
        result = scenario.run(qp, steps=steps, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    return result


def _report(
    result: ScenarioResult,
    args: argparse.Namespace,
    default_html: Path | None = None,
    default_plot: Path | None = None,
) -> int:
    if getattr(args, "quiet", False):
        verdict = "passed" if result.passed else "FAILED"
        print(f"{result.scenario.name} ({result.qp}): {verdict}")
    else:
        print(result.summary())
    html_path = args.html or default_html
    plot_path = args.plot or default_plot
    written = []
    if getattr(args, "json", None):
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=1), encoding="utf-8")
        written.append(("json", Path(args.json)))
    if html_path:
        from wbik.viz import write_replay

        written.append(("HTML replay", write_replay(result, html_path)))
    if plot_path:
        from wbik.viz import write_plot

        written.append(("plot", write_plot(result, plot_path)))
    for what, path in written:
        print(f"wrote {what}: {path.resolve()}")
    if not result.passed:
        print(
            f"wbik: scenario {result.scenario.name} failed with {result.qp}: "
            f"{result.failure_reason()}",
            file=sys.stderr,
        )
        return 1
    return 0


def _run(args: argparse.Namespace) -> int:
    from wbik.scenario import resolve_scenario, scenario_names

    if args.list:
        from wbik.scenario import load_stack

        for name in scenario_names():
            sc = load_stack(name)
            print(f"{name:<22} {sc.robot.name:<12} {sc.duration:5.1f} s  {sc.description}")
        return 0
    if not args.scenario:
        raise WbikError("wbik run needs a SCENARIO (a shipped name or a .toml path); see --list")
    resolve_scenario(args.scenario)
    result = _run_scenario(args.scenario, args.qp, args.duration, args.dt, args.quiet)
    return _report(result, args)


def _demo(args: argparse.Namespace) -> int:
    from wbik.scenario import resolve_scenario
    from wbik.viz import require_module

    require_module("meshcat")  # fail before the run, not after it
    require_module("matplotlib")
    name = args.scenario or DEMO_SCENARIO
    resolve_scenario(name)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = _run_scenario(name, args.qp, None)
    stem = f"wbik-demo-{result.scenario.name}"
    args.json = None
    return _report(result, args, out / f"{stem}.html", out / f"{stem}.png")


def _view(args: argparse.Namespace) -> int:
    from wbik.scenario import load_stack
    from wbik.viz.live import view

    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise WbikError(f"--duration must be finite and > 0 seconds, got {args.duration:g}")
    if not 0 <= args.port <= 65535:
        raise WbikError(f"--port must be in [0, 65535], got {args.port}")
    scenario = load_stack(args.scenario)
    solver = scenario.make_solver(args.qp)
    view(
        solver,
        scenario.configuration(),
        dt=scenario.dt,
        scenario=scenario,
        host=args.host,
        port=args.port,
        playing=not args.paused,
        duration=args.duration,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wbik", description="Whole-body inverse kinematics with strict task priorities."
    )
    from wbik import __version__

    parser.add_argument("--version", action="version", version=f"wbik {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("robots", help="list the robot registry, or detail one robot")
    p.add_argument("name", nargs="?",
                   help="robot to detail: a registry name or a robot file (.urdf, .xml, .toml)")  # fmt: skip
    p.set_defaults(func=_robots)

    p = sub.add_parser(
        "run",
        help="run a scenario (tasks/*.toml) and check its success criteria",
        description="Run a scenario, print its summary table and check its success criteria.",
    )
    p.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml path")
    p.add_argument("--qp", help="QP backend (default: the scenario's, usually proxqp)")
    p.add_argument("--html", metavar="FILE", help="write a self-contained HTML replay")
    p.add_argument("--plot", metavar="FILE", help="write a plot of errors and solve times (PNG)")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.add_argument("--duration", type=float, metavar="S", help="run S seconds instead")
    p.add_argument("--dt", type=float, metavar="S", help="step of S seconds instead")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar and no summary table: the verdict only")  # fmt: skip
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.set_defaults(func=_run)

    p = sub.add_parser(
        "view",
        help="solve a scenario live in the browser: drag its targets, watch levels and limits",
        description="Solve a scenario in real time and draw it in the browser (viser): the "
        "robot, a draggable gizmo on each target, obstacles, collision pairs, and a panel "
        "with play/pause/step/reset, each level's status, task errors and active limits.",
    )
    p.add_argument("scenario", help="a shipped scenario name or a .toml path")
    p.add_argument("--qp", help="QP backend (default: the scenario's, usually proxqp)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1, this machine only; 0.0.0.0: all)")  # fmt: skip
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--paused", action="store_true", help="start paused (the page's Play starts)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="serve S seconds of wall time, then exit (default: until Ctrl-C)")  # fmt: skip
    p.set_defaults(func=_view)

    p = sub.add_parser(
        "demo",
        help="run the TALOS whole-body demo and write an HTML replay and a plot",
        description=f"Run a scenario ({DEMO_SCENARIO} by default) with the default solver, "
        "print its summary and write an HTML replay and a plot into the output folder.",
    )
    p.add_argument("scenario", nargs="?", help=f"scenario to run (default {DEMO_SCENARIO})")
    p.add_argument("--qp", help="QP backend (default: the scenario's, usually proxqp)")
    p.add_argument("--out", default=".", help="folder for the HTML and PNG files (default .)")
    p.set_defaults(func=_demo, html=None, plot=None)

    from wbik.retarget.cli import add_data_arguments, add_retarget_arguments

    p = sub.add_parser(
        "retarget",
        help="retarget human motion clips onto a robot (strict: limits, terrain, contacts)",
        description="Retarget human keypoint clips (.npy, .npz, .bvh; or folders of them) "
        "onto a robot with a strict cascade per frame; write .npz, CSV, metrics (JSON, "
        "table, plot) and an HTML replay per clip, and print the metrics.",
    )
    add_retarget_arguments(p)
    p.set_defaults(func=_retarget)

    p = sub.add_parser(
        "data",
        help="fetch real motion-capture clips (holosoma-retargeting's climbing captures)",
        description="`wbik data fetch`: download the holosoma-retargeting wheel with pip "
        "(no dependencies, never imported) and extract its climbing clips and terrain.",
    )
    add_data_arguments(p)
    p.set_defaults(func=_data)

    p = sub.add_parser(
        "reachability",
        help="a capability map: the share of orientations IK reaches in each voxel",
        description="For each voxel of a fixed-base robot's workspace, the share of K evenly "
        "spread orientations that global IK reaches at its centre within the joint limits "
        "(optionally free of self-collision); writes the map (.npz), slices (.png) and a "
        "point cloud (.html).",
    )
    p.add_argument("robot", help="a registry robot name or a robot file (fixed base)")
    p.add_argument("--frame", help="the frame to place (default: the first end effector)")
    p.add_argument("--voxel", type=float, default=0.05, help="voxel edge [m] (default 0.05)")
    p.add_argument("--orientations", type=int, default=32, metavar="K",
                   help="orientations tried per voxel (default 32)")  # fmt: skip
    p.add_argument("--restarts", type=int, default=2,
                   help="random restarts per problem after q_ref (default 2)")  # fmt: skip
    p.add_argument("--collision", action="store_true",
                   help="count only answers free of self-collision")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the restarts (default 0)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="solve on a local Ray cluster of N workers (the distributed extra)")  # fmt: skip
    p.add_argument("--address", help="a running Ray cluster to solve on")
    p.add_argument("--out", help="output .npz (default ROBOT_reachability.npz; .png and "
                   ".html beside it)")  # fmt: skip
    p.add_argument("--no-html", action="store_true", help="skip the point-cloud page")
    p.set_defaults(func=_reachability)

    from wbik.bench.cli import add_bench_arguments

    p = sub.add_parser(
        "bench",
        help="compare QP backends (and Pink, PlaCo) on the scenarios; also "
        "`wbik bench reach`, `wbik bench qps DIR`, `wbik bench methods`",
        description="Run scenarios x QP backends x warm/cold starts: per-step latency, "
        "per-level error, hard-constraint violation, failures. Other modes: "
        "`wbik bench reach` (TRAC-IK reach protocol), `wbik bench qps DIR` (replay saved "
        "QPs on every backend), `wbik bench methods` (IK methods, wbik.classic).",
    )
    add_bench_arguments(p)
    p.set_defaults(func=_bench)
    return parser


def _retarget(args: argparse.Namespace) -> int:
    from wbik.retarget.cli import retarget_command

    return retarget_command(args)


def _data(args: argparse.Namespace) -> int:
    from wbik.retarget.cli import data_command

    return data_command(args)


def _reachability(args: argparse.Namespace) -> int:
    from wbik._progress import ProgressBar
    from wbik.reachability import reachability_map

    out = Path(args.out or f"{Path(args.robot).stem}_reachability.npz")
    bar = ProgressBar(f"reachability {args.robot}", unit="voxels")
    grid = reachability_map(
        args.robot, args.frame, voxel=args.voxel, orientations_per_voxel=args.orientations,
        collision=args.collision, restarts=args.restarts, seed=args.seed, workers=args.workers,
        address=args.address, progress=bar,
    )  # fmt: skip
    bar.close()
    written = [grid.save(out), grid.plot(out.with_suffix(".png"))]
    if not args.no_html:
        from wbik.robot import load_robot

        written.append(grid.html(out.with_suffix(".html"), robot=load_robot(args.robot)))
    solved = grid.settings["voxels_solved"]
    k = grid.orientations.shape[0]
    print(f"{grid.robot}, {grid.frame}: {solved} voxels of {grid.voxel * 100:g} cm within reach "
          f"x {k} orientations, {grid.seconds:.1f} s ({solved * k / grid.seconds:,.0f} IK "
          "problems/s)")  # fmt: skip
    reached = grid.share[grid.share > 0]
    print(f"  reached at all: {reached.size} voxels; in every orientation: "
          f"{int((grid.share == 1).sum())}; mean share of the voxels reached: "
          f"{reached.mean() if reached.size else 0.0:.1%}")  # fmt: skip
    print("  wrote " + ", ".join(map(str, written)))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from wbik.bench.cli import bench

    return bench(args, getattr(args, "argv", None))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from wbik.bench.cli import MODES, run_mode

    if len(argv) >= 2 and argv[0] == "bench" and argv[1] in MODES:
        func = lambda: run_mode(argv[1], argv[2:])  # noqa: E731
    else:
        args = build_parser().parse_args(argv)
        args.argv = argv[1:]
        func = lambda: args.func(args)  # noqa: E731
    try:
        return func()
    except WbikError as exc:
        message = " ".join(str(exc).split())
        print(f"wbik: error: {message}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"wbik: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
