r"""``wbik bench methods``: every applicable IK method and the QP stack on the same targets.

Protocol, per robot: ``--targets`` configurations drawn uniformly inside the joint limits
(seeded by ``--seed``) give reachable target poses of the robot's end effector by Pinocchio's
forward kinematics; every method starts from the same ``q0`` (``--start ref``: the reference
posture, ``mid``: the middle of the joint ranges) with the same tolerance on the position [m]
and rotation [rad] errors. Position-only methods (CCD, FABRIK) get the targets' positions, and
the QP stack is run on positions too for reference. Per method the table gives:

* success rate, mean and 95th-percentile wall time per target [ms] (failures included);
* median final position error [m] and rotation error [rad] (p95 in the JSON);
* joint-limit violations: results with a limited coordinate outside its limits;
* near a singularity: the target at full stretch (``q`` = 0 clipped into the limits, e.g.
  the UR arm straight out with its wrist aligned) and the same pose 1 cm further out along the
  shoulder-to-frame line (out of reach), from ``q0``: the status, the final error [m or rad]
  and, for the Jacobian methods, the largest step norm [rad].

The learned network (trained here on ``--learned-samples`` samples) is reported alone (error
percentiles) and as a warm start of the QP stack (solve rate and mean time against the cold
start). ``--plot FILE`` draws the error against the iterations for the first target.

Usage: ``python -m wbik.classic.compare --robots ur5 panda --targets 300 --json out.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, TextIO, cast

import numpy as np

from wbik._checks import split_names
from wbik.classic.base import IKMethod
from wbik.classic.result import ClassicIKResult
from wbik.classic.target import parse_target
from wbik.exceptions import InvalidInputError, WbikError

if TYPE_CHECKING:
    import pinocchio as pin

    from wbik.classic.chain import Chain
    from wbik.robot import Robot

DEFAULT_ROBOTS = ("ur5", "panda")
#: (row name, METHODS key, options, target kind)
ROWS: list[tuple[str, str, dict[str, Any], str]] = [
    ("closed-form", "closed-form", {}, "pose"),
    ("pinv", "pinv", {}, "pose"),
    ("dls", "dls", {}, "pose"),
    ("dls-sigma", "dls-sigma", {}, "pose"),
    ("dls-manip", "dls-manip", {}, "pose"),
    ("nullspace", "nullspace", {}, "pose"),
    ("nlp", "nlp", {}, "pose"),
    ("nlp-constrained", "nlp-constrained", {}, "pose"),
    ("learned", "learned", {}, "pose"),
    ("learned+qp", "learned+qp", {}, "pose"),
    ("qp", "qp", {}, "pose"),
    ("ccd", "ccd", {}, "position"),
    ("fabrik", "fabrik", {}, "position"),
    ("dls", "dls", {}, "position"),
    ("qp", "qp", {}, "position"),
]


class Progress:
    """A one-line progress report on stderr, refreshed at most once a second."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        self._last = 0.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, label: str, done: int, total: int, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and done < total and now - self._last < 1.0:
            return
        self._last = now
        line = f"{label}: {done}/{total}"
        if self._tty:
            self.stream.write("\r\033[K" + line + ("\n" if done >= total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wbik bench methods",
        description="Compare the classical IK methods and the QP stack on random targets.",
    )
    parser.add_argument("--robots", nargs="+", action="extend", metavar="NAME",
                        help="registry robots, spaces or commas between (default: "
                        f"{' '.join(DEFAULT_ROBOTS)})")  # fmt: skip
    parser.add_argument("--targets", type=int, default=200, help="targets per robot (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the targets")
    parser.add_argument("--tolerance", type=float, default=1e-6, help="success threshold [m, rad]")
    parser.add_argument(
        "--start", choices=("ref", "mid"), default="ref", help="q0: reference or mid-range"
    )
    parser.add_argument(
        "--restarts", type=int, default=0, help="random restarts of iterative methods"
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help='rows to run, named as in the table ("dls", "ccd (position)"); default all',
    )
    parser.add_argument("--learned-samples", type=int, default=20000, help="training samples")
    parser.add_argument("--learned-epochs", type=int, default=40, help="training epochs")
    parser.add_argument("--json", metavar="FILE", help="write every figure to FILE")
    parser.add_argument("--plot", metavar="FILE", help="error-vs-iterations figure (PNG, SVG, ...)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser


def stretch_configuration(robot: Robot) -> np.ndarray:
    """``q`` with every limited coordinate at 0 clipped into its limits (the arm stretched)."""
    q = robot.q_ref.copy()
    lq = robot.limited_q
    q[lq] = np.clip(np.zeros(lq.size), robot.lower, robot.upper)
    return q


def beyond_reach(chain: Chain, q_stretch: np.ndarray, distance: float) -> pin.SE3:
    """The stretched pose pushed ``distance`` [m] further along shoulder -> frame (unreachable)."""
    import pinocchio as pin

    T = chain.pose(q_stretch)
    shoulder = chain.data.oMi[chain.joints[min(1, len(chain.joints) - 1)].jid].translation
    u = T.translation - shoulder
    return pin.SE3(T.rotation, T.translation + distance * u / np.linalg.norm(u))


def _singular_report(r: ClassicIKResult) -> dict[str, Any]:
    return {
        "success": r.success,
        "status": r.status,
        "position_error": r.position_error,
        "rotation_error": r.rotation_error,
        "iterations": r.iterations,
        "max_step": r.info.get("max_step_norm"),
        "within_limits": r.within_limits,
    }


def start_configuration(robot: Robot, kind: str) -> np.ndarray:
    if kind == "ref":
        return robot.q_ref.copy()
    q = robot.q_ref.copy()
    q[robot.limited_q] = 0.5 * (robot.lower + robot.upper)
    return q


def _percentile(x: Sequence[float] | np.ndarray, p: float) -> float:
    return float(np.percentile(x, p)) if len(x) else float("nan")


def summarise(results: list[ClassicIKResult]) -> dict[str, Any]:
    """Success rate, times [ms], errors and limit violations of a list of results."""
    t = np.array([r.time for r in results]) * 1e3
    ep = np.array([r.position_error for r in results])
    er = np.array([r.rotation_error for r in results])
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    return {
        "n": len(results),
        "success_rate": float(np.mean([r.success for r in results])) if results else 0.0,
        "time_mean_ms": float(t.mean()) if t.size else 0.0,
        "time_p95_ms": _percentile(t, 95),
        "position_error_median": _percentile(ep, 50),
        "position_error_p95": _percentile(ep, 95),
        "rotation_error_median": _percentile(er, 50),
        "rotation_error_p95": _percentile(er, 95),
        "limit_violations": int(sum(not r.within_limits for r in results)),
        "iterations_mean": float(np.mean([r.iterations for r in results])) if results else 0.0,
        "statuses": statuses,
    }


def _make(
    row: str, key: str, robot: Robot, options: dict[str, Any], ctx: dict[str, Any]
) -> IKMethod | None:
    """Build the method of one row, or None when it does not apply to this robot."""
    from wbik.classic import make_method
    from wbik.classic.learned import LearnedIK, LearnedWarmStartIK

    common = {"tolerance": ctx["tolerance"]}
    iterative = {"restarts": ctx["restarts"], "seed": ctx["seed"]}
    try:
        if key == "learned":
            if "learned" not in ctx:
                ctx["progress"](f"[{robot.name}] training the network", 0, 1, force=True)
                ctx["learned"] = LearnedIK(
                    robot,
                    samples=ctx["learned_samples"],
                    epochs=ctx["learned_epochs"],
                    seed=ctx["seed"],
                    **common,
                )
            return ctx["learned"]
        if key == "learned+qp":
            if "learned" not in ctx:
                _make("learned", "learned", robot, {}, ctx)
            return LearnedWarmStartIK(ctx["learned"], **common)
        if key == "nullspace" and _chain_dofs(robot) <= 6:
            return None  # no redundancy: the projector is zero
        if key == "closed-form":
            return make_method(key, robot, **common, **options)
        return make_method(key, robot, **common, **iterative, **options)
    except InvalidInputError:
        return None  # not applicable (e.g. no closed form for this arm)


def _chain_dofs(robot: Robot) -> int:
    from wbik.classic.chain import Chain

    return Chain(robot, robot.frame("end_effectors")).n


def run_robot(name: str, args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    """All rows on one robot; returns its section of the JSON."""
    import wbik
    from wbik.classic.chain import Chain

    robot = wbik.load_robot(name)
    frame = robot.frame("end_effectors")
    chain = Chain(robot, frame)
    rng = np.random.default_rng(args.seed)
    poses = [chain.pose(robot.random_configuration(rng)) for _ in range(args.targets)]
    q0 = start_configuration(robot, args.start)
    stretch = chain.pose(stretch_configuration(robot))
    beyond = beyond_reach(chain, stretch_configuration(robot), 0.01)
    ctx: dict[str, Any] = {
        "tolerance": args.tolerance,
        "restarts": args.restarts,
        "seed": args.seed,
        "learned_samples": args.learned_samples,
        "learned_epochs": args.learned_epochs,
        "progress": progress,
    }
    rows: dict[str, Any] = {}
    histories: dict[str, list[float]] = {}
    for row, key, options, kind in ROWS:
        label = row if kind == "pose" else f"{row} (position)"
        if args.methods is not None and label not in args.methods:
            continue
        method = _make(row, key, robot, options, ctx)
        if method is None:
            continue
        results = []
        for i, T in enumerate(poses):
            target = parse_target(T, kind)
            results.append(method.solve(target, q0))
            progress(f"[{name}] {label}", i + 1, len(poses))
        summary = summarise(results)
        s = method.solve(parse_target(stretch, kind), q0)
        summary["stretch"] = _singular_report(s)
        summary["beyond"] = _singular_report(method.solve(parse_target(beyond, kind), q0))
        if key == "learned":
            summary["training_time_s"] = cast(Any, method).training_time  # a LearnedIK
            summary["position_error_p10_p50_p90"] = [
                _percentile([r.position_error for r in results], p) for p in (10, 50, 90)
            ]
            summary["rotation_error_p10_p50_p90"] = [
                _percentile([r.rotation_error for r in results], p) for p in (10, 50, 90)
            ]
        if key == "learned+qp":
            summary["warm_alone_success_rate"] = float(
                np.mean([r.info.get("warm", False) for r in results])
            )
        rows[label] = summary
        if method.iterative:
            histories[label] = [float(max(h)) for h in results[0].history] if results else []
    return {
        "robot": name,
        "frame": frame,
        "targets": args.targets,
        "start": args.start,
        "stretch_q": stretch_configuration(robot).tolist(),
        "methods": rows,
        "history_first_target": histories,
    }


def format_table(section: dict[str, Any]) -> str:
    """The terminal table of one robot."""
    head = (
        f"{'method':<22} {'success':>8} {'t mean':>9} {'t p95':>9} {'pos err':>9} {'rot err':>9} "
        f"{'limits':>6}  {'at full stretch':<28} 1 cm beyond reach"
    )
    lines = [
        f"{section['robot']} ({section['frame']}), {section['targets']} targets, "
        f"start {section['start']}",
        head,
        "-" * len(head),
    ]
    for label, s in section["methods"].items():
        cells = []
        for key in ("stretch", "beyond"):
            st = s[key]
            step = f" step {st['max_step']:.2g}" if st.get("max_step") else ""
            cells.append(
                f"{st['status'][:11]} {max(st['position_error'], st['rotation_error']):.1e} "
                f"{st['iterations']}it{step}"
            )
        stretch = f"{cells[0]:<28} {cells[1]}"
        lines.append(
            f"{label:<22} {100 * s['success_rate']:>7.1f}% {s['time_mean_ms']:>7.2f}ms "
            f"{s['time_p95_ms']:>7.2f}ms {s['position_error_median']:>9.1e} "
            f"{s['rotation_error_median']:>9.1e} {s['limit_violations']:>6}  {stretch}"
        )
    m = section["methods"]
    if "learned" in m:
        pe = m["learned"]["position_error_p10_p50_p90"]
        re_ = m["learned"]["rotation_error_p10_p50_p90"]
        trained = m["learned"]["training_time_s"]
        lines.append(
            f"learned alone: position error p10/p50/p90 {pe[0]:.3f}/{pe[1]:.3f}/{pe[2]:.3f} m, "
            f"rotation {re_[0]:.2f}/{re_[1]:.2f}/{re_[2]:.2f} rad (trained {trained:.1f} s)"
        )
    if "learned+qp" in m and "qp" in m:
        w, c = m["learned+qp"], m["qp"]
        lines.append(
            f"warm start: solve rate {100 * c['success_rate']:.1f}% -> "
            f"{100 * w['success_rate']:.1f}% "
            f"(warm start alone {100 * w['warm_alone_success_rate']:.1f}%), mean time "
            f"{c['time_mean_ms']:.2f} -> {w['time_mean_ms']:.2f} ms"
        )
    return "\n".join(lines)


def plot_histories(sections: list[dict[str, Any]], path: str) -> None:
    """Error against iterations for the first target of the first robot (semilog)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    section = sections[0]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = plt.cm.tab20(np.linspace(0, 1, 20))
    for i, (label, hist) in enumerate(section["history_first_target"].items()):
        if hist:
            ax.semilogy(
                np.arange(len(hist)),
                np.maximum(hist, 1e-16),
                marker=".",
                ms=3,
                color=colours[i % 20],
                ls="--" if "position" in label else "-",
                label=label,
            )
    ax.axhline(section.get("tolerance", 1e-6), color="grey", lw=0.8, ls="--")
    ax.set_xlabel("iteration")
    ax.set_ylabel("error  max(|p - p_t| [m], |log3| [rad])")
    ax.set_title(f"{section['robot']}: error against iterations, first target")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``wbik bench methods``; returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.targets < 1:
        print("error: --targets must be >= 1", file=sys.stderr)
        return 2
    progress = Progress(quiet=args.quiet)
    sections = []
    t0 = time.perf_counter()
    for name in split_names(args.robots) or list(DEFAULT_ROBOTS):
        try:
            section = run_robot(name, args, progress)
        except WbikError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        section["tolerance"] = args.tolerance
        sections.append(section)
        print(format_table(section))
        print()
    print(f"total {time.perf_counter() - t0:.1f} s")
    if args.json:
        out = {
            "command": ["wbik", "bench", "methods", *(argv if argv is not None else sys.argv[1:])],
            "seed": args.seed,
            "tolerance": args.tolerance,
            "robots": sections,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
        print(f"wrote {args.json}")
    if args.plot:
        plot_histories(sections, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
