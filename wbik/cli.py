"""The ``wbik`` command: ``wbik robots [NAME]``."""

from __future__ import annotations

import argparse
import sys

from wbik.exceptions import WbikError


def _robots(args: argparse.Namespace) -> int:
    from wbik.robot import load_robot, robot_names, robot_spec

    if args.name:
        robot = load_robot(args.name)
        spec = robot_spec(args.name)
        print(f"{robot.name}: {robot.description}")
        print(f"  family        {robot.family}")
        print(f"  base          {robot.base}")
        print(f"  nq / nv       {robot.nq} / {robot.nv}")
        print(f"  urdf          {spec['urdf']}")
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wbik", description="Whole-body inverse kinematics with strict task priorities."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("robots", help="list the robot registry, or detail one robot")
    p.add_argument("name", nargs="?", help="robot to detail")
    p.set_defaults(func=_robots)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except WbikError as exc:
        print(f"wbik: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
