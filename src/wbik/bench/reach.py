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
the wall clock, as TRAC-IK does on an idle machine. One untimed solve on the first target
comes first, so that what a solver builds on its first call is not counted as a solve.

A solved answer must also lie inside the joint limits (to 1e-12, the rounding of a joint put
on its limit); ``limit_violations`` counts the answers on target but outside them.

Robotics Toolbox's ``ik_LM`` (:mod:`wbik.bench.peers.rtb`) runs beside wbik when asked
(``rtb=True``; the toolbox is optional): the same targets, the same starts, target by target
in turn with wbik (so a drift of the machine's speed hits both alike), the same clock around
each call, the same independent check, on a model read from the same URDF whose forward
kinematics is checked against Pinocchio's before anything is timed. Its rows hold the ratios
``RTB time / wbik time`` (above 1: wbik faster). :func:`batch_throughput` times
:meth:`wbik.pose_ik.PosePlan.solve_batch` (many problems in one native call) on the same
targets.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from wbik import pose_ik
from wbik.bench.peers import rtb as rtb_peer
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
#: Slack of the joint-limit check of an answer [rad or m].
LIMIT_SLACK = 1e-12
#: ``ik_LM``'s settings: iterations per search (its default), searches (enough that the time
#: budget ends a failure first; the rows count the calls that ran out of searches inside it).
RTB_ILIMIT, RTB_SLIMIT = 30, 1000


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


def within_limits(robot: Robot, q: np.ndarray) -> bool:
    """Whether ``q`` is inside the joint limits (to :data:`LIMIT_SLACK`)."""
    qs = q[robot.limited_q]
    return bool(np.all(qs >= robot.lower - LIMIT_SLACK) and np.all(qs <= robot.upper + LIMIT_SLACK))


def reach_targets(robot: Robot, frame: str, targets: int, seed: int) -> list[pin.SE3]:
    """The protocol's targets: the placements of ``frame`` at ``targets`` configurations drawn
    uniformly inside the limits (seeded)."""
    fid = robot.frame_id(frame)
    data = robot.model.createData()
    rng = np.random.default_rng(seed)
    goals = []
    for _ in range(targets):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        goals.append(pin.SE3(data.oMf[fid]))
    return goals


def reach_starts(robot: Robot, kind: str, targets: int, seed: int) -> list[np.ndarray]:
    """The start of each target: the mid-range configuration, or random ones (seeded)."""
    if kind == "mid":
        return [mid_range(robot)] * targets
    if kind != "random":
        raise ValueError(f"start must be 'mid' or 'random', got {kind!r}")
    rng = np.random.default_rng([seed, 1])
    return [robot.random_configuration(rng) for _ in range(targets)]


class _Tally:
    """One side's per-target bookkeeping and its summary."""

    def __init__(self, targets: int, budget: float) -> None:
        self.budget = budget
        self.times = np.empty(targets)
        self.solved = np.zeros(targets, dtype=bool)
        self.iterations = np.zeros(targets)
        self.restarts = np.zeros(targets)
        self.mismatches = self.limit_violations = self.over_budget = 0

    def add(
        self, i: int, elapsed: float, on_target: bool, in_limits: bool, flag: bool,
        iterations: float, restarts: float,
    ) -> bool:  # fmt: skip
        ok = on_target and in_limits
        self.mismatches += ok != flag
        self.limit_violations += on_target and not in_limits
        self.over_budget += ok and elapsed > self.budget
        self.solved[i] = ok and elapsed <= self.budget
        self.times[i] = elapsed if self.solved[i] else self.budget
        self.iterations[i], self.restarts[i] = iterations, restarts
        return ok

    def summary(self) -> dict[str, Any]:
        ms, solved = self.times * 1e3, self.solved
        return {
            "targets": int(solved.size),
            "solved": int(solved.sum()),
            "solve_rate": 100.0 * solved.mean() if solved.size else float("nan"),
            "mean_ms": float(ms.mean()),
            "p50_ms": float(np.percentile(ms, 50)),
            "p95_ms": float(np.percentile(ms, 95)),
            "mean_solved_ms": float(ms[solved].mean()) if solved.any() else float("nan"),
            "iterations_mean": float(self.iterations.mean()),
            "restarts_mean": float(self.restarts.mean()),
            "success_flag_mismatches": int(self.mismatches),
            "limit_violations": int(self.limit_violations),
            "over_budget": int(self.over_budget),
        }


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
    rtb: bool = False,
) -> list[dict[str, Any]]:
    """Run the protocol on one robot; one result dict per start kind (see :func:`run_reach`).

    With ``rtb=True`` Robotics Toolbox's ``ik_LM`` solves the same problems, target by target
    in turn with wbik, and each row gets ``peers["rtb"]``; its forward kinematics is checked
    against Pinocchio's first (:class:`~wbik.bench.peers.rtb.KinematicsMismatch` if it
    differs).
    """
    if clock not in _CLOCKS:
        raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
    for kind in starts:
        if kind not in ("mid", "random"):
            raise ValueError(f"start must be 'mid' or 'random', got {kind!r}")
    tick = _CLOCKS[clock]
    robot = load_robot(name)
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    task = FrameTask(frame)
    stack = Stack(levels=[[task]])
    data = robot.model.createData()
    goals = reach_targets(robot, frame, targets, seed)
    budget = budget_ms * 1e-3
    arm, fk_error = None, float("nan")
    if rtb:
        arm = rtb_peer.RtbArm(robot, frame)
        fk_error = arm.check_fk(seed=seed)  # raises before anything is timed
        rtb_goals = [np.ascontiguousarray(g.homogeneous) for g in goals]
        rtb_tol = 0.5 * tolerance**2  # E = |e|^2 / 2 < tol: |e| < tolerance
    if goals:
        # One untimed solve a side first: what a side builds on its first call (wbik's pose
        # plan, about 1 ms) is set-up, not a solve.
        task.set_target(goals[0])
        solve_ik(robot, stack, mid_range(robot), tolerance=tolerance, time_budget=budget)
        if arm is not None:
            q0r = arm.from_pin(mid_range(robot))
            arm.solve(rtb_goals[0], q0r, tol=rtb_tol, ilimit=RTB_ILIMIT, slimit=RTB_SLIMIT)
    out = []
    total = targets * len(starts)
    done = 0
    for kind in starts:
        q0s = reach_starts(robot, kind, targets, seed)
        restart_rng = np.random.default_rng([seed, 2])
        mine = _Tally(targets, budget)
        theirs = _Tally(targets, budget)
        gave_up = 0
        with pose_ik.use_clock(tick):
            for i, goal in enumerate(goals):
                task.set_target(goal)
                q0 = q0s[i]
                t0 = tick()
                res = solve_ik(
                    robot, stack, q0, tolerance=tolerance, time_budget=budget,
                    restarts=1 << 30, rng=restart_rng,
                )  # fmt: skip
                elapsed = tick() - t0
                mine.add(
                    i, elapsed, six_axis_error(robot, data, fid, res.q, goal) <= tolerance,
                    within_limits(robot, res.q), res.success, res.iterations, res.restarts,
                )  # fmt: skip
                if arm is not None:
                    qr0 = arm.from_pin(q0)
                    t0 = tick()
                    sol = arm.solve(
                        rtb_goals[i], qr0, tol=rtb_tol, ilimit=RTB_ILIMIT, slimit=RTB_SLIMIT
                    )
                    elapsed = tick() - t0
                    q = arm.to_pin(sol.q)
                    theirs.add(
                        i, elapsed, six_axis_error(robot, data, fid, q, goal) <= tolerance,
                        within_limits(robot, q), bool(sol.success), sol.iterations,
                        max(sol.searches - 1, 0),
                    )  # fmt: skip
                    gave_up += not sol.success and elapsed < budget
                done += 1
                if progress is not None:
                    progress(done, total)
        row: dict[str, Any] = {
            "robot": name,
            "frame": frame,
            "nv": robot.nv,
            "start": kind,
            **mine.summary(),
        }
        rate, mean = row["solve_rate"], row["mean_ms"]
        row["meets_goals"] = bool(rate >= GOALS["solve_rate"] and mean <= GOALS["mean_ms"])
        if arm is not None:
            peer = theirs.summary()
            peer["searches_mean"] = peer.pop("restarts_mean") + 1.0
            peer["gave_up_within_budget"] = int(gave_up)
            peer["ratio_mean"] = peer["mean_ms"] / mean
            peer["ratio_p50"] = peer["p50_ms"] / row["p50_ms"]
            peer["fk_max_abs_error"] = fk_error
            peer["locked_joints"] = dict(arm.locked)
            row["peers"] = {"rtb": peer}
        out.append(row)
    return out


def batch_throughput(
    name: str = "panda",
    *,
    targets: int = 10_000,
    seed: int = 0,
    budget_ms: float = 5.0,
    tolerance: float = 1e-5,
    clock: str = "cpu",
) -> dict[str, Any]:
    """:meth:`wbik.pose_ik.PosePlan.solve_batch` on the reach problems of ``name`` (its targets
    and random starts, restarts inside the budget of each problem): one native call, timed in
    process CPU time (and wall time) around it, after an untimed call on one problem (which
    builds the native loop). ``solves_per_cpu_s`` is the number of
    converged answers (checked independently, inside the limits) per CPU second: per core,
    as the call runs on one thread."""
    if clock not in _CLOCKS:
        raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
    robot = load_robot(name)
    frame = robot.frames["end_effectors"][0]
    fid = robot.frame_id(frame)
    task = FrameTask(frame)
    stack = Stack(levels=[[task]])
    plan = pose_ik.plan(robot, stack, [task])
    if plan is None:  # pragma: no cover - a frame task on a default stack always is
        raise RuntimeError(f"{name}: the pose loop does not take the reach problem")
    goals = reach_targets(robot, frame, targets, seed)
    q0s = np.array(reach_starts(robot, "random", targets, seed))
    G = np.array([g.homogeneous for g in goals]).reshape(targets, 1, 4, 4)
    seeds = np.random.default_rng([seed, 3]).integers(2**63, size=targets, dtype=np.uint64)
    # untimed: the first call builds the native loop (set-up, not solves)
    plan.solve_batch(q0s[:1], G[:1], seeds[:1], tolerance=tolerance, time_budget=budget_ms * 1e-3)
    c0, w0 = time.process_time(), time.perf_counter()
    Q, success, iterations, times, _ = plan.solve_batch(
        q0s, G, seeds, tolerance=tolerance, time_budget=budget_ms * 1e-3, restarts=1 << 30,
        cpu_clock=clock == "cpu",
    )  # fmt: skip
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    data = robot.model.createData()
    ok = np.array(
        [
            six_axis_error(robot, data, fid, q, g) <= tolerance and within_limits(robot, q)
            for q, g in zip(Q, goals)
        ]
    )
    budget = budget_ms * 1e-3
    in_budget = ok & (np.asarray(times) <= budget)
    return {
        "robot": name,
        "frame": frame,
        "problems": targets,
        "start": "random",
        "converged": int(ok.sum()),
        "converged_in_budget": int(in_budget.sum()),
        "success_flag_mismatches": int((ok != success).sum()),
        "cpu_s": cpu,
        "wall_s": wall,
        "solves_per_cpu_s": float(ok.sum() / cpu) if cpu > 0 else float("nan"),
        "solves_per_wall_s": float(ok.sum() / wall) if wall > 0 else float("nan"),
        "cpu_ms_per_problem": 1e3 * cpu / targets,
        "iterations_mean": float(np.mean(iterations)),
    }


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
    rtb: bool = False,
    batch: str | None = None,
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
    rtb : bool
        Run Robotics Toolbox's ``ik_LM`` beside wbik (skipped, with the reason in
        ``peers["rtb"]``, when the toolbox is not installed).
    batch : str, optional
        Also time :meth:`~wbik.pose_ik.PosePlan.solve_batch` on this robot's problems
        (:func:`batch_throughput`).

    Returns
    -------
    dict
        ``settings``, ``goals``, ``published`` (TRAC-IK) and ``results``: one dict per robot
        and start with ``solve_rate`` (%), ``mean_ms`` (failures at the budget), ``p50_ms``,
        ``p95_ms``, ``mean_solved_ms``, ``iterations_mean``, ``restarts_mean``,
        ``success_flag_mismatches`` (``IKResult.success`` disagreeing with the independent
        check), ``limit_violations``, ``over_budget`` (right, but after the budget) and
        ``meets_goals``; with ``rtb``, ``peers["rtb"]`` in each row (the same figures for
        ``ik_LM``, ``ratio_mean`` and ``ratio_p50``: RTB / wbik, ``fk_max_abs_error``) and a
        top-level ``peers["rtb"]`` (status, version, settings); with ``batch``, ``batch``.
    """
    say = log or (lambda line: None)
    peers: dict[str, Any] = {}
    if rtb:
        missing = rtb_peer.rtb_missing()
        peers["rtb"] = {"status": "skipped", "reason": missing} if missing else {
            "status": "ran",
            "version": rtb_peer.rtb_version(),
            "method": "ik_LM (Chan, k=1)",
            "ilimit": RTB_ILIMIT,
            "slimit": RTB_SLIMIT,
            "tol": 0.5 * tolerance**2,
            "joint_limits": True,
        }  # fmt: skip
        if missing:
            say(missing)
    run_rtb = peers.get("rtb", {}).get("status") == "ran"
    results = []
    for name in robots:
        progress = progress_factory(f"reach {name}") if progress_factory else None
        rows = reach_robot(
            name, targets=targets, seed=seed, budget_ms=budget_ms, tolerance=tolerance,
            starts=starts, clock=clock, progress=progress, rtb=run_rtb,
        )  # fmt: skip
        if progress is not None and hasattr(progress, "close"):
            progress.close()
        for row in rows:
            line = (
                f"reach {name} ({row['start']} start): {row['solve_rate']:.2f} % solved, "
                f"mean {row['mean_ms']:.3f} ms"
            )
            peer = row.get("peers", {}).get("rtb")
            if peer is not None:
                line += (
                    f"; RTB ik_LM {peer['solve_rate']:.2f} %, {peer['mean_ms']:.3f} ms "
                    f"(ratio {peer['ratio_mean']:.2f}, FK check {peer['fk_max_abs_error']:.1e})"
                )
            say(line)
        results += rows
    extra: dict[str, Any] = {"peers": peers} if peers else {}
    if batch is not None:
        extra["batch"] = batch_throughput(
            batch, targets=targets, seed=seed, budget_ms=budget_ms, tolerance=tolerance,
            clock=clock,
        )  # fmt: skip
        b = extra["batch"]
        say(
            f"solve_batch {batch}: {b['converged']}/{b['problems']} converged, "
            f"{b['solves_per_cpu_s']:.0f} solves per CPU second"
        )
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
        **extra,
    }
