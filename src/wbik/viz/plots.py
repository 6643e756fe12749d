"""Matplotlib plots of a scenario run: each task's error over time and each step's solve time
(Agg: no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wbik.viz.extra import require_module

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from wbik.scenario import ScenarioResult


def plot_result(result: ScenarioResult, path: str | Path | None = None) -> Figure:
    """Task errors over time (top) and per-step solve time (bottom) of a run.

    Parameters
    ----------
    result : ScenarioResult
    path : path-like, optional
        Also save the figure there (PNG by the suffix, 110 dpi).

    Returns
    -------
    matplotlib.figure.Figure
        Axes 0: title "Task errors", x "time [s]", y "error (task units)", log scale, one line
        per task labelled ``name (level k)``. Axes 1: title "Solve time per step", x
        "time [s]", y "solve time [ms]".
    """
    require_module("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sc = result.scenario
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_err, ax_time = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    floor = 1e-16
    for name, err in result.errors.items():
        level = sc.stack.level_of(sc.tasks[name])
        ax_err.semilogy(result.times, np.maximum(err, floor), label=f"{name} (level {level})")
    for tol in {*sc.criteria.max_error.values(), *sc.criteria.final_error.values()}:
        ax_err.axhline(max(tol, floor), color="grey", lw=0.6, ls=":")
    ax_err.set_title("Task errors")
    ax_err.set_ylabel("error (task units)")
    ax_err.set_xlabel("time [s]")
    ax_err.grid(True, which="major", alpha=0.3)
    ax_err.legend(fontsize=8, ncols=2, loc="best")
    ms = result.solve_times * 1e3
    ax_time.plot(result.times[1:], ms, lw=0.8, color="tab:blue", label="step")
    p = result.step_time_percentiles()
    ax_time.axhline(p["p50"] * 1e3, color="tab:green", ls="--", lw=0.8,
                    label=f"p50 {p['p50'] * 1e3:.2f} ms")  # fmt: skip
    ax_time.axhline(p["p99"] * 1e3, color="tab:red", ls="--", lw=0.8,
                    label=f"p99 {p['p99'] * 1e3:.2f} ms")  # fmt: skip
    ax_time.set_title("Solve time per step")
    ax_time.set_ylabel("solve time [ms]")
    ax_time.set_xlabel("time [s]")
    ax_time.set_ylim(bottom=0)
    ax_time.grid(True, alpha=0.3)
    ax_time.legend(fontsize=8, loc="upper right")
    status = "PASS" if result.passed else "FAIL"
    fig.suptitle(f"{sc.name} ({sc.robot.name}, qp {result.qp}): {status}")
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def write_plot(result: ScenarioResult, path: str | Path) -> Path:
    """Save :func:`plot_result` to ``path``; returns the path."""
    path = Path(path)
    plot_result(result, path)
    return path
