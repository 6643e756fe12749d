"""The reach benchmark (TRAC-IK's protocol) on :func:`wbik.solve_ik`.

Per robot: ``targets`` configurations drawn uniformly inside the joint limits (seeded), their
forward kinematics giving the target pose of the end effector; the solver starts at the
mid-range configuration (``mid``; continuous joints at 0) or, in the second column, at a
random configuration inside the limits (``random``), with random restarts allowed inside a
``budget_ms`` budget per target. A target is solved when the returned configuration, checked
independently with a fresh forward kinematics pass, is within ``tolerance`` of the target on
all six axes (TRAC-IK's ``diffRelative``: ``R_t^T (p - p_t)`` in metres and
``log3(R_t^T R)`` in radians) and the solver returned within the budget. The mean time counts
every failure at the budget.

``clock="cpu"`` (default) measures budgets and times in process CPU time, so figures taken on a
shared machine are not inflated by time the process spent waiting for a core; ``"wall"`` uses
the wall clock, as TRAC-IK does on an idle machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from wbik import pose_ik
from wbik.ik import solve_ik
from wbik.robot import Robot, load_robot
from wbik.stack import Stack
from wbik.tasks import FrameTask

#: The robots of the benchmark, in report order.
ROBOTS = ("ur5", "ur10", "panda", "xarm7", "kinova", "z1")
#: TRAC-IK 1.5.1 as published (solve rate %, mean ms), for reference in reports.
TRAC_IK_PUBLISHED = {"ur5": (99.17, 0.37), "panda": (99.88, 0.37), "iiwa": (99.92, 0.28)}
#: Goals of the benchmark: solve rate (%) at least, mean time (ms) at most, mid-range starts.
GOALS = {"solve_rate": 99.5, "mean_ms": 0.3}

_CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def mid_range(robot: Robot) -> np.ndarray:
    """Mid-range configuration: limited joints at the middle of their range, others neutral."""
    q = pin.neutral(robot.model)
    q[robot.limited_q] = 0.5 * (robot.lower + robot.upper)
    return q


def six_axis_error(
    robot: Robot, data: pin.Data, frame_id: int, q: np.ndarray, target: pin.SE3
) -> float:
    """Largest of TRAC-IK's six axis errors of ``frame_id`` at ``q`` (m and rad)."""
    pin.framesForwardKinematics(robot.model, data, q)
    T = data.oMf[frame_id]
    dp = target.rotation.T @ (T.translation - target.translation)
    dr = pin.log3(target.rotation.T @ T.rotation)
    return float(max(np.abs(dp).max(), np.abs(dr).max()))


def reach_robot(
    name: str,
    *,
    targets: int = 10_000,
    seed: int = 0,
    budget_ms: float = 5.0,
    tolerance: float = 1e-5,
    starts: Sequence[str] = ("mid", "random"),
    clock: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the protocol on one robot; one result dict per start kind (see :func:`run_reach`)."""
    if clock not in _CLOCKS:
        raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
    tick = _CLOCKS[clock]
    robot = load_robot(name)
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    task = FrameTask(frame)
    stack = Stack(levels=[[task]])
    data = robot.model.createData()
    rng = np.random.default_rng(seed)
    goals = []
    for _ in range(targets):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        goals.append(pin.SE3(data.oMf[fid]))
    budget = budget_ms * 1e-3
    mid = mid_range(robot)
    out = []
    total = targets * len(starts)
    done = 0
    for kind in starts:
        if kind not in ("mid", "random"):
            raise ValueError(f"start must be 'mid' or 'random', got {kind!r}")
        start_rng = np.random.default_rng([seed, 1])
        restart_rng = np.random.default_rng([seed, 2])
        times = np.empty(targets)
        solved = np.zeros(targets, dtype=bool)
        iterations = np.zeros(targets)
        restarts = np.zeros(targets)
        mismatches = 0
        with pose_ik.use_clock(tick):
            for i, goal in enumerate(goals):
                task.set_target(goal)
                q0 = robot.random_configuration(start_rng) if kind == "random" else mid
                t0 = tick()
                res = solve_ik(
                    robot, stack, q0, tolerance=tolerance, time_budget=budget,
                    restarts=1 << 30, rng=restart_rng,
                )  # fmt: skip
                elapsed = tick() - t0
                ok = six_axis_error(robot, data, fid, res.q, goal) <= tolerance
                mismatches += ok != res.success
                solved[i] = ok and elapsed <= budget
                times[i] = elapsed if solved[i] else budget
                iterations[i], restarts[i] = res.iterations, res.restarts
                done += 1
                if progress is not None:
                    progress(done, total)
        ms = times * 1e3
        rate = 100.0 * solved.mean() if targets else float("nan")
        out.append(
            {
                "robot": name,
                "frame": frame,
                "nv": robot.nv,
                "start": kind,
                "targets": targets,
                "solved": int(solved.sum()),
                "solve_rate": rate,
                "mean_ms": float(ms.mean()),
                "p50_ms": float(np.percentile(ms, 50)),
                "p95_ms": float(np.percentile(ms, 95)),
                "mean_solved_ms": float(ms[solved].mean()) if solved.any() else float("nan"),
                "iterations_mean": float(iterations.mean()),
                "restarts_mean": float(restarts.mean()),
                "success_flag_mismatches": int(mismatches),
                "meets_goals": bool(rate >= GOALS["solve_rate"] and ms.mean() <= GOALS["mean_ms"]),
            }
        )
    return out


def run_reach(
    robots: Sequence[str] = ROBOTS,
    *,
    targets: int = 10_000,
    seed: int = 0,
    budget_ms: float = 5.0,
    tolerance: float = 1e-5,
    starts: Sequence[str] = ("mid", "random"),
    clock: str = "cpu",
    log: Callable[[str], None] | None = None,
    progress_factory: Callable[[str], Callable[[int, int], None]] | None = None,
) -> dict[str, Any]:
    """The reach benchmark on several robots.

    Parameters
    ----------
    robots : sequence of str
        Robot names (default :data:`ROBOTS`).
    targets : int
        Targets per robot (the protocol uses 10,000).
    seed : int
        Seed of the targets, the random starts and the restarts.
    budget_ms : float
        Time budget per target [ms].
    tolerance : float
        Tolerance on each of the six axes [m, rad].
    starts : sequence of str
        ``"mid"`` (the protocol) and/or ``"random"`` (random seeds as starts).
    clock : str
        ``"cpu"`` or ``"wall"`` (see the module).
    log, progress_factory
        Progress reporting, as in :func:`wbik.bench.run_bench`.

    Returns
    -------
    dict
        ``settings``, ``goals``, ``published`` (TRAC-IK) and ``results``: one dict per robot
        and start with ``solve_rate`` (%), ``mean_ms`` (failures at the budget), ``p50_ms``,
        ``p95_ms``, ``mean_solved_ms``, ``iterations_mean``, ``restarts_mean``,
        ``success_flag_mismatches`` (``IKResult.success`` disagreeing with the independent
        check) and ``meets_goals``.
    """
    say = log or (lambda line: None)
    results = []
    for name in robots:
        progress = progress_factory(f"reach {name}") if progress_factory else None
        rows = reach_robot(
            name, targets=targets, seed=seed, budget_ms=budget_ms, tolerance=tolerance,
            starts=starts, clock=clock, progress=progress,
        )  # fmt: skip
        if progress is not None and hasattr(progress, "close"):
            progress.close()
        for row in rows:
            say(
                f"reach {name} ({row['start']} start): {row['solve_rate']:.2f} % solved, "
                f"mean {row['mean_ms']:.3f} ms"
            )
        results += rows
    return {
        "settings": {
            "robots": list(robots),
            "targets": targets,
            "seed": seed,
            "budget_ms": budget_ms,
            "tolerance": tolerance,
            "starts": list(starts),
            "clock": clock,
        },
        "goals": dict(GOALS),
        "published": {
            k: {"solve_rate": v[0], "mean_ms": v[1]} for k, v in TRAC_IK_PUBLISHED.items()
        },
        "results": results,
    }
