"""Scenario x backend x start runs: latency, per-level error, hard violation, failures.

Each run steps a scenario (``tasks/*.toml``) through :meth:`wbik.scenario.Scenario.run` with
a :class:`~wbik.Solver` whose per-level backends are wrapped by
:class:`~wbik.qp.recording.InstrumentedBackend`: ``warm`` lets each backend start from its
previous solution, ``cold`` makes every QP a cold start. The closed-form shortcut is off by
default (``shortcut=False``), so the backend solves every level of every step: the figures
compare solvers, not the shortcut.

Figures of one run (all JSON-ready):

* ``step_time_us``: per-step latency of ``Solver.step`` (p50, p95, p99, mean, max), in us,
  wall clock; ``step_cpu_us``: the same in process CPU time (on a shared machine the wall
  clock's tail also counts the time spent waiting for a core); ``qp_time_us``: the wall time
  spent inside the backend per step.
* ``levels``: per level, the Euclidean norm of its tasks' errors (task units) at the final
  sample and at the worst one.
* ``hard_violation``: the largest joint-position excess [rad or m], velocity excess
  [rad/s or m/s] and level-0 task error over the run, and their maximum.
* ``statuses``: steps ``ok`` / ``infeasible`` / ``degraded`` (they add up to ``steps``);
  ``failures``: the failed steps and, per cause (a level whose QP failed with its status, a
  hard task that did not hold), the number of steps it affected.
* ``qps``: QP solves (in all and per level), their failures and the failure statuses.
"""

from __future__ import annotations

import inspect
import platform
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np

from wbik.bench.backends import resolve_backends
from wbik.configuration import Configuration
from wbik.qp.recording import QPRecorder, instrument
from wbik.report import StepResult
from wbik.scenario import Scenario, load_stack, scenario_names
from wbik.solver import Solver

Progress = Callable[[int, int], None]


def percentiles_us(seconds: Sequence[float] | np.ndarray) -> dict[str, float]:
    """p50, p95, p99, mean and max of durations given in seconds, in microseconds."""
    us = np.asarray(seconds, dtype=float) * 1e6
    if us.size == 0:
        return {k: float("nan") for k in ("p50", "p95", "p99", "mean", "max")}
    p50, p95, p99 = np.percentile(us, [50, 95, 99])
    return {
        "p50": float(p50),
        "p95": float(p95),
        "p99": float(p99),
        "mean": float(us.mean()),
        "max": float(us.max()),
    }


class _Probe:
    """Stands in for the scenario's solver: steps the real one and notes what each step did."""

    def __init__(self, solver: Solver, wrappers: list, recorder: QPRecorder | None) -> None:
        self.solver = solver
        self.qp = solver.qp
        self.wrappers = wrappers
        self.recorder = recorder
        self.k = 0
        self.qp_time: list[float] = []
        self.cpu_time: list[float] = []
        self.causes: list[list[str]] = []

    def step(self, configuration: Configuration, dt: float, **kwargs: Any) -> StepResult:
        if self.recorder is not None:
            self.recorder.step = self.k
        before = sum(w.elapsed for w in self.wrappers)
        c0 = time.process_time()
        res = self.solver.step(configuration, dt, **kwargs)
        self.cpu_time.append(time.process_time() - c0)
        self.qp_time.append(sum(w.elapsed for w in self.wrappers) - before)
        # entries about the state the step started from are not failures
        self.causes.append([str(v) for v in res.violations if not v.kind.about_start])
        self.k += 1
        return res


def _solver_options(scenario: Scenario, shortcut: bool, polish: bool | None) -> dict:
    options = dict(scenario.solver_options)
    options["shortcut"] = shortcut
    if polish is not None and "polish" in inspect.signature(Solver).parameters:
        options["polish"] = polish
    return options


def level_errors(scenario: Scenario, errors: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per level: its tasks, and the norm of their errors at the final and the worst sample."""
    out: dict[str, dict] = {}
    for k, level in enumerate(scenario.stack.levels):
        names = [n for n, t in scenario.tasks.items() if any(t is u for u in level)]
        if not names:
            continue
        per_sample = np.sqrt(sum(np.asarray(errors[n], dtype=float) ** 2 for n in names))
        out[str(k)] = {
            "tasks": names,
            "final_error": float(per_sample[-1]),
            "max_error": float(per_sample.max()),
        }
    return out


def run_case(
    scenario: Scenario,
    qp: str,
    *,
    warm: bool = True,
    steps: int | None = None,
    shortcut: bool = False,
    polish: bool | None = False,
    recorder: QPRecorder | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run ``scenario`` once with backend ``qp`` and return its figures (see the module).

    Parameters
    ----------
    scenario : Scenario
        A loaded scenario (:func:`wbik.scenario.load_stack`); it can be reused across runs.
    qp : str
        Backend name (:func:`wbik.available_backends`).
    warm : bool
        Warm starts (``True``) or a cold start for every QP.
    steps : int, optional
        Number of control steps (default: the scenario's duration).
    shortcut : bool
        Let the cascade skip the QP of levels whose closed form is feasible.
    polish : bool, optional
        The solver's active-set polish of QP solutions, off by default so that the figures
        are the backends' own answers (``None``: the solver's default).
    recorder : QPRecorder, optional
        Records every QP (``--save-qps``).
    progress : callable, optional
        ``progress(done, total)`` after every step.

    Returns
    -------
    dict
        ``status`` is ``"ok"`` when the run completed (whatever its failures) and ``"error"``
        when it raised, with the message in ``error``.
    """
    base: dict[str, Any] = {
        "scenario": scenario.name,
        "robot": scenario.robot.name,
        "qp": qp,
        "start": "warm" if warm else "cold",
        "shortcut": shortcut,
    }
    solver = Solver(scenario.stack, qp, **_solver_options(scenario, shortcut, polish))
    wrappers = instrument(solver, warm=warm, recorder=recorder)
    probe = _Probe(solver, wrappers, recorder)
    # Scenario.run asks for its solver here; the probe stands in for a Solver (Any: duck-typed).
    cast(Any, scenario).make_solver = lambda qp=None: probe
    try:
        result = scenario.run(qp, steps=steps, progress=progress)
    except Exception as exc:  # a backend that crashes is a result, not the end of the bench
        return {**base, "status": "error", "error": f"{type(exc).__name__}: {exc}"}
    finally:
        del scenario.make_solver
    n = result.steps
    statuses = {s: 0 for s in ("ok", "infeasible", "degraded")}
    for s in result.statuses:
        statuses[s] = statuses.get(s, 0) + 1
    causes: dict[str, int] = {}
    for status, step_causes in zip(result.statuses, probe.causes):
        if status == "ok":
            continue
        for cause in dict.fromkeys(step_causes or ["unreported"]):
            causes[cause] = causes.get(cause, 0) + 1
    hard = [name for name, t in scenario.tasks.items() if scenario.stack.level_of(t) == 0]
    hard_task = max((float(np.max(result.errors[h])) for h in hard), default=0.0)
    position = float(result.position_limit_excess.max())
    velocity = float(result.velocity_limit_excess.max()) if n else 0.0
    per_level = {
        str(w.level): {"calls": w.calls, "failures": w.failures, "statuses": dict(w.statuses)}
        for w in wrappers
        if w.calls
    }
    calls = sum(w.calls for w in wrappers)
    failures = sum(w.failures for w in wrappers)
    return {
        **base,
        "status": "ok",
        "error": None,
        "steps": n,
        "dt": scenario.dt,
        "step_time_us": percentiles_us(result.solve_times),
        "step_cpu_us": percentiles_us(probe.cpu_time),
        "qp_time_us": percentiles_us(probe.qp_time),
        "levels": level_errors(scenario, result.errors),
        "hard_violation": {
            "position_limit": position,
            "velocity_limit": velocity,
            "hard_tasks": hard_task,
            "max": max(position, velocity, hard_task),
        },
        "statuses": statuses,
        "failures": {"steps": n - statuses["ok"], "causes": causes},
        "qps": {
            "calls": calls,
            "solved": calls - failures,
            "failures": failures,
            "per_step": calls / n if n else 0.0,
            "per_level": per_level,
        },
        "passed": result.passed,
        "failure_reason": result.failure_reason(),
        "wall_time_s": result.wall_time,
    }


def machine() -> dict[str, Any]:
    """Where the figures were measured."""
    import os
    from importlib import metadata

    versions = {}
    for dist in ("pin", "proxsuite", "osqp", "qpsolvers", "daqp", "quadprog", "piqp",
                 "clarabel", "casadi", "numpy", "pin-pink", "placo"):  # fmt: skip
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "versions": versions,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def run_bench(
    scenarios: Sequence[str] | None = None,
    backends: Sequence[str] | None = None,
    *,
    starts: Sequence[str] = ("warm", "cold"),
    steps: int | None = None,
    shortcut: bool = False,
    polish: bool | None = False,
    save_qps: str | None = None,
    peers: Sequence[str] | None = None,
    peer_repeats: int = 1,
    log: Callable[[str], None] | None = None,
    progress_factory: Callable[[str], Progress] | None = None,
) -> dict[str, Any]:
    """The whole bench: every scenario x usable backend x start, then the peers if asked.

    Parameters
    ----------
    scenarios : sequence of str, optional
        Shipped names or TOML paths (default: every file in ``tasks/``).
    backends : sequence of str, optional
        Backend names or aliases (default :data:`wbik.bench.DEFAULT_BACKENDS`); missing ones
        are listed under ``backends.missing`` with the reason.
    starts : sequence of str
        ``"warm"`` and/or ``"cold"``.
    steps : int, optional
        Control steps per run (default: each scenario's duration).
    shortcut, polish
        As in :func:`run_case`.
    save_qps : str, optional
        Folder: every run's QPs go to ``<folder>/<scenario>__<backend>__<start>.npz``.
    peers : sequence of str, optional
        Peer frameworks to run side by side (``"pink"``, ``"placo"``); ``None`` for none.
    peer_repeats : int
        Peer comparisons: runs per side, the fastest p50 kept (less noise on a busy machine).
    log : callable, optional
        Receives one line per run (progress on stderr in the CLI).
    progress_factory : callable, optional
        ``progress_factory(label)`` gives the per-step progress callback of a run.

    Returns
    -------
    dict
        ``settings``, ``machine``, ``backends`` (``requested``, ``used``, ``missing``),
        ``runs`` (one dict per run, see :func:`run_case`) and, with peers, ``peers``.
    """
    say = log or (lambda line: None)
    for s in starts:
        if s not in ("warm", "cold"):
            raise ValueError(f"start must be 'warm' or 'cold', got {s!r}")
    names = list(scenarios) if scenarios else scenario_names()
    usable, missing = resolve_backends(backends)
    for name, reason in missing.items():
        say(f"bench: backend {name} skipped: {reason}")
    loaded = [load_stack(name) for name in names]
    total = len(loaded) * len(usable) * len(starts)
    runs: list[dict] = []
    i = 0
    for scenario in loaded:
        for qp in usable:
            for start in starts:
                i += 1
                label = f"[{i}/{total}] {scenario.name} {qp} {start}"
                recorder = QPRecorder() if save_qps else None
                progress = progress_factory(label) if progress_factory else None
                run = run_case(
                    scenario, qp, warm=start == "warm", steps=steps, shortcut=shortcut,
                    polish=polish, recorder=recorder, progress=progress,
                )  # fmt: skip
                if progress is not None and hasattr(progress, "close"):
                    progress.close()
                if recorder is not None and save_qps is not None:
                    from wbik.bench.qplog import save_log

                    path = save_log(recorder, save_qps, run)
                    run["qp_file"] = str(path)
                runs.append(run)
                say(f"bench {label}: " + _one_line(run))
    out: dict[str, Any] = {
        "settings": {
            "scenarios": [s.name for s in loaded],
            "starts": list(starts),
            "steps": steps,
            "shortcut": shortcut,
            "polish": polish,
        },
        "machine": machine(),
        "backends": {
            "requested": list(backends) if backends else None,
            "used": usable,
            "missing": missing,
        },
        "runs": runs,
    }
    if peers is not None:
        from wbik.bench.peers import run_peers

        qp = usable[0] if usable else "proxqp"
        out["peers"] = run_peers(loaded, peers, qp=qp, steps=steps, repeats=peer_repeats, log=say)
    return out


def _one_line(run: dict) -> str:
    if run["status"] != "ok":
        return f"error: {run['error']}"
    t = run["step_time_us"]
    return (
        f"p50 {t['p50']:.0f} us, p99 {t['p99']:.0f} us, "
        f"{run['failures']['steps']} failed step(s), hard violation "
        f"{run['hard_violation']['max']:.2g}"
    )
