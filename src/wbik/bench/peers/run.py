"""The comparison: each side (wbik, Pink, PlaCo) stepped through a scenario and timed the same
way, its accuracy measured with wbik's own tasks, and the ratios (see :mod:`wbik.bench.peers`).
"""

from __future__ import annotations

import functools
import importlib.util
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from wbik.bench.peers.mapping import NotExpressible
from wbik.bench.peers.pink import PinkSide, pink_solver
from wbik.bench.peers.placo import PlacoSide
from wbik.bench.scenarios import level_errors, percentiles_us
from wbik.configuration import Configuration
from wbik.scenario import Scenario

#: Peer name -> (Python module that must import, what to install).
PEERS = {"pink": ("pink", "pin-pink"), "placo": ("placo", "placo>=0.10")}


class Side(Protocol):
    """One solver stepping a scenario (:class:`WbikSide`,
    :class:`~wbik.bench.peers.pink.PinkSide`, :class:`~wbik.bench.peers.placo.PlacoSide`):
    what :func:`drive` needs of it."""

    def sync(self) -> None:
        """Copy the scenario's current targets into the solver's own tasks."""
        ...

    def step(self, dt: float) -> None:
        """One control step: solve and integrate ``dt`` seconds."""
        ...

    @property
    def q(self) -> np.ndarray:
        """The configuration reached."""
        ...


def peer_missing(name: str) -> str:
    """Why peer ``name`` cannot run here (``""`` when it can)."""
    if name not in PEERS:
        return f"unknown peer; known: {', '.join(PEERS)}"
    module, package = PEERS[name]
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    return "" if found else f"{module} is not installed (pip install {package})"


class WbikSide:
    """wbik itself, as a user runs it (the scenario's solver options, shortcut on)."""

    name = "wbik"

    def __init__(self, scenario: Scenario, qp: str) -> None:
        self.solver = scenario.make_solver(qp)
        self.configuration = scenario.configuration()
        self.mapping = "the scenario's stack"

    def sync(self) -> None:
        pass

    def step(self, dt: float) -> None:
        res = self.solver.step(self.configuration, dt)
        self.configuration.integrate_inplace(res.velocity, dt)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q


def drive(scenario: Scenario, side: Side, steps: int | None = None) -> dict[str, Any]:
    """Step one side through the scenario; time ``solve + integrate``, measure wbik errors.

    ``position_limit_excess`` is the largest excursion outside the joint limits [rad or m].
    """
    n = scenario.steps if steps is None else int(steps)
    dt = scenario.dt
    names = list(scenario.tasks)
    tasks = [scenario.tasks[k] for k in names]
    probe = Configuration(scenario.robot, scenario.q0)
    errors = np.zeros((n + 1, len(names)))
    times = np.zeros(n)
    cpu = np.zeros(n)
    failed: dict[str, int] = {}
    robot = scenario.robot
    excess = np.zeros(n + 1)
    scenario.set_targets(0.0)
    for j, task in enumerate(tasks):
        errors[0, j] = task.violation(probe)
    for k in range(n):
        scenario.set_targets((k + 1) * dt)
        side.sync()
        c0, t0 = time.process_time(), time.perf_counter()
        try:
            side.step(dt)
        except Exception as exc:  # a failed step keeps the configuration
            key = f"{type(exc).__name__}: {' '.join(str(exc).split())[:80]}"
            failed[key] = failed.get(key, 0) + 1
        times[k] = time.perf_counter() - t0
        cpu[k] = time.process_time() - c0
        probe.update(side.q)
        for j, task in enumerate(tasks):
            errors[k + 1, j] = task.violation(probe)
        ql = probe.q[robot.limited_q]
        if ql.size:
            excess[k + 1] = max(
                float(np.max(robot.lower - ql)), float(np.max(ql - robot.upper)), 0.0
            )
    return {
        "steps": n,
        "step_time_us": percentiles_us(times),
        "step_cpu_us": percentiles_us(cpu),
        "levels": level_errors(scenario, {k: errors[:, j] for j, k in enumerate(names)}),
        "failed_steps": sum(failed.values()),
        "failure_causes": failed,
        "position_limit_excess": float(excess.max()),
    }


def _best_of(
    scenario: Scenario, make: Callable[[], Side], steps: int | None, repeats: int
) -> dict[str, Any]:
    best: dict[str, Any] | None = None
    for _ in range(max(int(repeats), 1)):
        out = drive(scenario, make(), steps)
        if best is None or out["step_time_us"]["p50"] < best["step_time_us"]["p50"]:
            best = out
    assert best is not None  # at least one repeat
    return best


def run_peers(
    scenarios: Sequence[Scenario],
    peers: Sequence[str],
    *,
    qp: str = "proxqp",
    steps: int | None = None,
    repeats: int = 1,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """wbik, Pink and PlaCo side by side on each scenario (see the module).

    Parameters
    ----------
    scenarios : sequence of Scenario
        Loaded scenarios.
    peers : sequence of str
        ``"pink"`` and/or ``"placo"`` (empty: both).
    qp : str
        wbik's backend; Pink uses the same solver through qpsolvers where it can.
    steps : int, optional
        Control steps per run (default: each scenario's duration).
    repeats : int
        Runs per side; the one with the lowest p50 is kept.
    log : callable, optional
        Receives one line per comparison.

    Returns
    -------
    list of dict
        Per scenario: ``scenario``, ``qp``, ``wbik`` (figures or ``None`` when no peer
        ran) and ``peers``: per peer ``status`` (``"ok"``, ``"not expressible"``,
        ``"missing"`` or ``"error"``), ``reason``, ``mapping``, figures and ``ratio_p50`` /
        ``ratio_p99`` (peer / wbik, wall clock), ``ratio_cpu_p50`` (CPU time).
    """
    say = log or (lambda line: None)
    names = list(peers) or list(PEERS)
    missing = {n: peer_missing(n) for n in names}
    for n, reason in missing.items():
        if reason:
            say(f"bench peers: {n} skipped: {reason}")
    out = []
    for scenario in scenarios:
        entry: dict[str, Any] = {"scenario": scenario.name, "qp": qp, "wbik": None, "peers": {}}
        makers: dict[str, Callable[[], Any]] = {}
        for n in names:
            if missing[n]:
                entry["peers"][n] = {"status": "missing", "reason": missing[n]}
                continue
            make: Callable[[], Any]
            try:
                if n == "pink":
                    solver = pink_solver(qp)
                    make = functools.partial(PinkSide, scenario, solver)
                else:
                    make = functools.partial(PlacoSide, scenario)
                side = make()  # raises NotExpressible before any run
                entry["peers"][n] = {"status": "ok", "mapping": side.mapping}
                if n == "pink":
                    entry["peers"][n]["solver"] = side.solver
                makers[n] = make
            except NotExpressible as exc:
                entry["peers"][n] = {"status": "not expressible", "reason": str(exc)}
            except Exception as exc:
                entry["peers"][n] = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
        if makers:
            wbik = _best_of(scenario, functools.partial(WbikSide, scenario, qp), steps, repeats)
            entry["wbik"] = wbik
            for n, make in makers.items():
                try:
                    fig = _best_of(scenario, make, steps, repeats)
                except Exception as exc:
                    entry["peers"][n] = {
                        "status": "error",
                        "reason": f"{type(exc).__name__}: {exc}",
                    }
                    continue
                p, w = fig["step_time_us"], wbik["step_time_us"]
                entry["peers"][n].update(fig)
                entry["peers"][n]["ratio_p50"] = p["p50"] / w["p50"]
                entry["peers"][n]["ratio_p99"] = p["p99"] / w["p99"]
                pc, wc = fig["step_cpu_us"], wbik["step_cpu_us"]
                entry["peers"][n]["ratio_cpu_p50"] = pc["p50"] / wc["p50"]
        for n, res in entry["peers"].items():
            if res["status"] == "ok":
                say(
                    f"bench peers {scenario.name} {n}: p50 {res['step_time_us']['p50']:.0f} us "
                    f"({res['ratio_p50']:.2f}x wbik)"
                )
            else:
                say(f"bench peers {scenario.name} {n}: {res['status']}: {res['reason']}")
        out.append(entry)
    return out
