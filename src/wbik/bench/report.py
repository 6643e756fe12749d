"""Bench output: terminal tables, JSON, a plot and the markdown page (progress bars:
:class:`wbik._progress.ProgressBar`)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


# ------------------------------------------------------------------------- progress
def log_line(line: str) -> None:
    """Print one progress line on stderr."""
    print(line, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------- tables
def _g(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if x == 0:
        return "0"
    return f"{x:.{digits}g}" if abs(x) < 1e-2 or abs(x) >= 1e5 else f"{x:.{digits + 1}g}"


def _us(x: float) -> str:
    return "-" if x is None or math.isnan(x) else f"{x:.0f}" if x >= 10 else f"{x:.1f}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool = False) -> str:
    """Aligned plain-text table, or a GitHub markdown table with ``markdown=True``."""
    if markdown:
        out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(out)
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths))]
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def _levels(levels: dict) -> str:
    return " ".join(f"L{k} {_g(v['final_error'])}/{_g(v['max_error'])}" for k, v in levels.items())


def _key(clock: str) -> str:
    if clock not in ("wall", "cpu"):
        raise ValueError(f"clock must be 'wall' or 'cpu', got {clock!r}")
    return "step_time_us" if clock == "wall" else "step_cpu_us"


def bench_rows(result: dict[str, Any], clock: str = "wall") -> list[list[str]]:
    """Rows of :data:`BENCH_HEADER`, latencies from the ``clock`` (``"wall"`` or ``"cpu"``)."""
    key = _key(clock)
    rows = []
    for run in result["runs"]:
        if run["status"] != "ok":
            rows.append([run["scenario"], run["qp"], run["start"], *["-"] * 6, run["error"][:60]])
            continue
        t, q = run[key], run["qp_time_us"]
        causes = run["failures"]["causes"]
        failed = str(run["failures"]["steps"])
        if causes:
            top = max(causes, key=causes.get)
            failed += f" ({top[:40]}{'; ...' if len(causes) > 1 else ''})"
        rows.append(
            [
                run["scenario"],
                run["qp"],
                run["start"],
                _us(t["p50"]),
                _us(t["p95"]),
                _us(t["p99"]),
                _us(q["p50"]),
                _levels(run["levels"]),
                _g(run["hard_violation"]["max"]),
                failed,
            ]
        )
    return rows


BENCH_HEADER = (
    "scenario",
    "qp",
    "start",
    "p50 us",
    "p95 us",
    "p99 us",
    "qp p50 us",
    "level error final/worst",
    "hard viol.",
    "failed steps",
)


def bench_table(result: dict[str, Any], markdown: bool = False, clock: str = "wall") -> str:
    """The scenario x backend x start table, the missing backends, and the peers if any."""
    parts = [table(BENCH_HEADER, bench_rows(result, clock), markdown)]
    missing = result["backends"]["missing"]
    if missing:
        parts.append(
            "\n".join(
                (f"- missing `{n}`: {r}" if markdown else f"missing {n}: {r}")
                for n, r in missing.items()
            )
        )
    if result.get("peers"):
        parts.append(peers_table(result["peers"], markdown, clock))
    return "\n\n".join(parts)


def peers_table(peers: list[dict[str, Any]], markdown: bool = False, clock: str = "wall") -> str:
    """wbik and each peer per scenario: p50/p99, ratio (peer / wbik), level errors."""
    key = _key(clock)
    ratio = "ratio_p50" if clock == "wall" else "ratio_cpu_p50"
    header = (
        "scenario",
        "side",
        "how",
        "p50 us",
        "p99 us",
        "ratio p50",
        "level error final/worst",
        "failed",
    )
    rows = []
    for entry in peers:
        w = entry["wbik"]
        if w is not None:
            t = w[key]
            rows.append(
                [entry["scenario"], f"wbik ({entry['qp']})", "the scenario's stack", _us(t["p50"]),
                 _us(t["p99"]), "1", _levels(w["levels"]), str(w["failed_steps"])]
            )  # fmt: skip
        for name, res in entry["peers"].items():
            if res["status"] != "ok":
                rows.append([entry["scenario"], name, f"{res['status']}: {res['reason']}",
                             "-", "-", "-", "-", "-"])  # fmt: skip
                continue
            t = res[key]
            side = name + (f" ({res['solver']})" if "solver" in res else "")
            failed = str(res["failed_steps"])
            if res["failure_causes"]:
                failed += f" ({max(res['failure_causes'], key=res['failure_causes'].get)[:50]})"
            rows.append(
                [entry["scenario"], side, res["mapping"], _us(t["p50"]), _us(t["p99"]),
                 f"{res[ratio]:.2f}", _levels(res["levels"]), failed]
            )  # fmt: skip
    return table(header, rows, markdown)


def reach_table(reach: dict[str, Any], markdown: bool = False) -> str:
    """Per robot: solve rate and mean time from the mid-range start and from random starts."""
    by: dict[str, dict[str, Any]] = {}
    for r in reach["results"]:
        by.setdefault(r["robot"], {})[r["start"]] = r
    starts = reach["settings"]["starts"]
    header = ["robot", "nv"]
    for s in starts:
        label = "mid-range start" if s == "mid" else "random start"
        header += [f"{label}: solved", "mean ms", "p50 ms", "p95 ms"]
    header.append("TRAC-IK (published)")
    rows = []
    for robot, per in by.items():
        any_row = next(iter(per.values()))
        row = [robot, str(any_row["nv"])]
        for s in starts:
            r = per.get(s)
            if r is None:
                row += ["-"] * 4
                continue
            row += [f"{r['solve_rate']:.2f} %", f"{r['mean_ms']:.3f}", f"{r['p50_ms']:.3f}",
                    f"{r['p95_ms']:.3f}"]  # fmt: skip
        pub = reach["published"].get(robot)
        row.append(f"{pub['solve_rate']:.2f} %, {pub['mean_ms']:.2f} ms" if pub else "-")
        rows.append(row)
    return table(header, rows, markdown)


def reach_rtb_table(reach: dict[str, Any], markdown: bool = False) -> str:
    """wbik and Robotics Toolbox's ``ik_LM`` on the same targets and starts: solve rate and
    mean time of each (failures at the budget), and the ratios RTB / wbik (above 1: wbik
    faster). Empty when the toolbox did not run."""
    rows = []
    for r in reach["results"]:
        peer = r.get("peers", {}).get("rtb")
        if peer is None:
            continue
        rows.append(
            [r["robot"], r["start"], f"{r['solve_rate']:.2f} %", f"{r['mean_ms']:.3f}",
             f"{peer['solve_rate']:.2f} %", f"{peer['mean_ms']:.3f}",
             f"{peer['ratio_mean']:.2f}", f"{peer['ratio_p50']:.2f}",
             _g(peer["fk_max_abs_error"])]
        )  # fmt: skip
    if not rows:
        return ""
    header = ("robot", "start", "wbik solved", "wbik mean ms", "RTB ik_LM solved",
              "RTB mean ms", "ratio mean", "ratio p50", "FK check")  # fmt: skip
    return table(header, rows, markdown)


def batch_line(batch: dict[str, Any]) -> str:
    """One line on :meth:`~wbik.pose_ik.PosePlan.solve_batch`'s throughput."""
    b = batch
    return (
        f"solve_batch on {b['robot']} ({b['problems']} problems, random starts, restarts "
        f"inside the budget): {b['converged']} converged ({b['converged_in_budget']} inside "
        f"the budget), {b['cpu_s']:.2f} s CPU ({b['wall_s']:.2f} s wall): "
        f"{b['solves_per_cpu_s']:,.0f} converged solves per second per core, "
        f"{b['cpu_ms_per_problem']:.3f} ms CPU per problem"
    )


def qps_table(replay: dict[str, Any], markdown: bool = False) -> str:
    """Per backend: success within tolerance on the replayed QPs, then time."""
    header = ("backend", "QPs", "solved", "success", "p50 us", "p95 us", "mean us",
              "max primal res.", "max cost gap", "own run reproduced to")  # fmt: skip
    rows = []
    order = sorted(
        replay["results"].items(), key=lambda kv: (-kv[1]["success"], kv[1]["time_us"]["p50"])
    )
    for name, r in order:
        rep = r["reproduction"]
        own = (
            "-"
            if rep["max_abs_diff"] is None
            else f"{_g(rep['max_abs_diff'])} ({rep['problems']} QPs)"
        )
        rows.append(
            [name, str(r["problems"]), str(r["solved"]),
             f"{r['success']} ({100 * r['success_rate']:.1f} %)", _us(r["time_us"]["p50"]),
             _us(r["time_us"]["p95"]), _us(r["time_us"]["mean"]), _g(r["max_primal_residual"]),
             _g(r["max_cost_gap"]), own]
        )  # fmt: skip
    out = table(header, rows, markdown)
    missing = replay["backends"]["missing"]
    if missing:
        out += "\n\n" + "\n".join(
            (f"- missing `{n}`: {r}" if markdown else f"missing {n}: {r}")
            for n, r in missing.items()
        )
    return out


# ------------------------------------------------------------------------- files
def _clean(obj: Any) -> Any:
    """NaN and infinities as ``null`` (strict JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented strict JSON; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(data), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_plot(result: dict[str, Any], path: str | Path, clock: str = "wall") -> Path:
    """A PNG of the per-step latency (p50 bar, p95 and p99 marks) of every run, log scale."""
    key = _key(clock)
    from wbik.viz import require_module

    require_module("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in result["runs"] if r["status"] == "ok"]
    labels = [f"{r['scenario']}  {r['qp']}  {r['start']}" for r in runs]
    p50 = [r[key]["p50"] for r in runs]
    p95 = [r[key]["p95"] for r in runs]
    p99 = [r[key]["p99"] for r in runs]
    fig, ax = plt.subplots(figsize=(9, 1.0 + 0.28 * max(len(runs), 1)))
    y = list(range(len(runs)))
    colors = ["tab:blue" if r["start"] == "warm" else "tab:orange" for r in runs]
    ax.barh(y, p50, color=colors, alpha=0.8, label="p50 (blue warm, orange cold)")
    ax.scatter(p95, y, marker="|", color="k", s=80, label="p95")
    ax.scatter(p99, y, marker="x", color="tab:red", s=25, label="p99")
    for i, r in enumerate(runs):
        if r["failures"]["steps"]:
            ax.annotate(f" {r['failures']['steps']} failed", (p99[i], i), fontsize=7, va="center")
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel(f"per-step latency of Solver.step [us, {clock} clock]")
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)
    ax.grid(axis="x", which="both", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def machine_line(machine: dict[str, Any]) -> str:
    """One line describing where the figures were measured."""
    v = machine.get("versions", {})
    libs = ", ".join(f"{k} {v[k]}" for k in sorted(v))
    return (
        f"{machine.get('date', '')}, {machine.get('cpus')} CPU(s), {machine.get('processor')}, "
        f"{machine.get('platform')}, Python {machine.get('python')}; {libs}"
    )


def markdown_page(
    title: str, sections: Sequence[tuple[str, str]], command: str, machine: str
) -> str:
    """A markdown page: title, how it was made, then ``(heading, body)`` sections."""
    out = [f"# {title}", "", "Regenerate this page (figures measured on the machine named below):",
           "", "```bash", command, "```", "", f"Machine: {machine}.", ""]  # fmt: skip
    for heading, body in sections:
        out += [f"## {heading}", "", body.rstrip(), ""]
    return "\n".join(out)
