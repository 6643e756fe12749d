"""QP logs: every QP a run solved, saved to a file, and replayed on every backend.

``wbik bench --save-qps DIR`` writes one file per run, ``DIR/<scenario>__<backend>__<start>.npz``
(numpy's zip of arrays), holding each QP of the run as the backend received it
(``H, g, A, b, C, l, u, lb, ub``: ``min 1/2 x^T H x + g^T x, A x = b, l <= C x <= u,
lb <= x <= ub``), its cascade level and control step, whether the backend could warm-start,
and the solution it returned. ``meta`` is a JSON string describing the run. Array ``F__data``
holds field ``F`` of every QP raveled end to end, ``F__shape`` (k, 2) their shapes (a vector
is ``(n, -1)``, a missing solution ``(-1, -1)``).

``wbik bench qps DIR`` replays every QP on every backend, the way qpbenchmark compares
solvers on fixed problem sets: first success within tolerance, then time. By default each
backend replays a run's QPs in their order with one instance per level and the warm-start
flags of the run, so a backend replaying its own run reproduces the run's solutions;
``cold=True`` solves every QP from scratch.

Success within tolerance: the backend returned a solution, its primal residual (largest
violation of any row or bound) is at most ``primal_tol`` and its cost is at most
``cost_abs + cost_rel |f*|`` above the best cost ``f*`` that any backend (or the run) reached
within ``primal_tol`` on that QP.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from wbik.bench.backends import resolve_backends
from wbik.bench.scenarios import percentiles_us
from wbik.qp import make_backend
from wbik.qp.recording import QP_FIELDS, QPArrays, QPRecord, QPRecorder

FORMAT = "wbik-qp-log/1"
_FIELDS = (*QP_FIELDS, "x")


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text)


def save_log(recorder: QPRecorder, folder: str | Path, run: dict[str, Any]) -> Path:
    """Write the QPs of ``recorder`` for ``run`` (a :func:`run_case` dict) into ``folder``.

    Returns
    -------
    Path
        ``folder/<scenario>__<backend>__<start>.npz``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_safe(run['scenario'])}__{_safe(run['qp'])}__{run['start']}.npz"
    records = recorder.records
    arrays: dict[str, Any] = {}  # Any: numpy types savez's ** as its allow_pickle
    for f in _FIELDS:
        shapes, chunks = [], []
        for r in records:
            a = getattr(r, f)
            if a is None:
                shapes.append((-1, -1))
                continue
            a = np.asarray(a, dtype=float)
            shapes.append((a.shape[0], a.shape[1] if a.ndim == 2 else -1))
            chunks.append(a.ravel())
        arrays[f"{f}__data"] = np.concatenate(chunks) if chunks else np.zeros(0)
        arrays[f"{f}__shape"] = np.asarray(shapes, dtype=np.int64).reshape(-1, 2)
    meta = {
        "format": FORMAT,
        "scenario": run["scenario"],
        "robot": run.get("robot"),
        "qp": run["qp"],
        "start": run["start"],
        "shortcut": run.get("shortcut"),
        "count": len(records),
        "step": [r.step for r in records],
        "level": [r.level for r in records],
        "warm": [bool(r.warm) for r in records],
        "status": [r.status for r in records],
        "time": [r.time for r in records],
    }
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    return path


def load_log(path: str | Path) -> tuple[dict[str, Any], list[QPRecord]]:
    """Read a file written by :func:`save_log`: ``(meta, records)``."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: not a wbik QP log ({meta.get('format')!r})")
        fields: dict[str, list] = {}
        for f in _FIELDS:
            data, shapes = z[f"{f}__data"], z[f"{f}__shape"]
            out: list[np.ndarray | None] = []
            pos = 0
            for rows, cols in shapes:
                if rows < 0:
                    out.append(None)
                    continue
                size = rows * (cols if cols >= 0 else 1)
                chunk = data[pos : pos + size]
                pos += size
                out.append(chunk.reshape(rows, cols) if cols >= 0 else chunk.copy())
            fields[f] = out
    records = []
    for i in range(meta["count"]):
        records.append(
            QPRecord(
                *cast(QPArrays, tuple(fields[f][i] for f in QP_FIELDS)), level=meta["level"][i],
                step=meta["step"][i], warm=meta["warm"][i], x=fields["x"][i],
                status=meta["status"][i], time=meta["time"][i],
            )
        )  # fmt: skip
    return meta, records


def log_files(paths: Iterable[str | Path]) -> list[Path]:
    """The ``.npz`` QP logs in ``paths`` (files, or folders searched recursively), sorted."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.rglob("*.npz"))
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f"no QP log file or folder {str(p)!r}")
    return out


def primal_residual(r: QPRecord, x: np.ndarray) -> float:
    """Largest violation of the equalities, the rows and the bounds at ``x`` (0 if feasible)."""
    worst = 0.0
    if r.A.shape[0]:
        worst = max(worst, float(np.abs(r.A @ x - r.b).max()))
    if r.C.shape[0]:
        c = r.C @ x
        worst = max(worst, float(np.max(np.maximum(r.l - c, 0.0))), float(np.max(c - r.u)))
    worst = max(worst, float(np.max(r.lb - x)), float(np.max(x - r.ub)), 0.0)
    return worst


def cost(r: QPRecord, x: np.ndarray) -> float:
    """``1/2 x^T H x + g^T x``."""
    return float(0.5 * x @ r.H @ x + r.g @ x)


def replay_records(
    records: Sequence[QPRecord], backend: str, *, cold: bool = False, eps: float = 1e-9
) -> list[tuple[np.ndarray | None, float]]:
    """Solve ``records`` in order on new instances of ``backend`` (one per level).

    Returns, per record, the solution (``None`` on failure) and the time of the solve [s].
    Without ``cold`` each solve follows the record's warm-start flag, so replaying a run's
    QPs on the backend that solved them reproduces its solutions.
    """
    instances: dict[int, Any] = {}
    out: list[tuple[np.ndarray | None, float]] = []
    for r in records:
        solver = instances.get(r.level)
        if solver is None:
            solver = instances[r.level] = make_backend(backend, eps)
        t0 = time.perf_counter()
        try:
            sol = solver.solve(*r.arrays, warm=(not cold) and r.warm)
            x = sol.x if sol.ok else None
        except Exception:  # a crash is a failed solve
            x = None
        out.append((x, time.perf_counter() - t0))
    return out


def replay(
    paths: Sequence[str | Path],
    backends: Sequence[str] | None = None,
    *,
    cold: bool = False,
    primal_tol: float = 1e-6,
    cost_abs: float = 1e-9,
    cost_rel: float = 1e-6,
    eps: float = 1e-9,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Replay saved QPs on backends and score them (see the module).

    Parameters
    ----------
    paths : sequence of str or Path
        QP log files or folders.
    backends : sequence of str, optional
        Backend names or aliases (default :data:`wbik.bench.DEFAULT_BACKENDS`).
    cold : bool
        Solve every QP from scratch instead of following the run's warm starts.
    primal_tol, cost_abs, cost_rel : float
        Success tolerances.
    eps : float
        Tolerance handed to the backends (as :class:`~wbik.Solver` does).
    log : callable, optional
        Receives progress lines.

    Returns
    -------
    dict
        ``files``, ``problems``, ``backends`` (``used``, ``missing``) and ``results``: per
        backend ``problems``, ``solved``, ``success``, ``success_rate``, ``time_us``
        (percentiles of one solve), ``max_primal_residual``, ``max_cost_gap`` and
        ``reproduction`` (against the solutions of the runs made with that backend:
        ``problems`` and ``max_abs_diff``).
    """
    say = log or (lambda line: None)
    files = log_files(paths)
    logs = [(f, *load_log(f)) for f in files]
    usable, missing = resolve_backends(backends)
    for name, reason in missing.items():
        say(f"bench qps: backend {name} skipped: {reason}")
    n_problems = sum(len(recs) for _, _, recs in logs)
    # solutions[backend][(file index, record index)] = (x or None, time)
    solutions: dict[str, dict[tuple[int, int], tuple[np.ndarray | None, float]]] = {}
    for b, name in enumerate(usable, start=1):
        say(f"bench qps [{b}/{len(usable)}] {name}: {n_problems} QPs from {len(files)} file(s)")
        sols: dict[tuple[int, int], tuple[np.ndarray | None, float]] = {}
        for fi, (_, _, records) in enumerate(logs):
            for ri, found in enumerate(replay_records(records, name, cold=cold, eps=eps)):
                sols[(fi, ri)] = found
        solutions[name] = sols
    # Best cost within the primal tolerance, over every backend and the run itself.
    best: dict[tuple[int, int], float] = {}
    for fi, (_, _, records) in enumerate(logs):
        for ri, r in enumerate(records):
            candidates = [r.x] + [solutions[name][(fi, ri)][0] for name in usable]
            costs = [
                cost(r, x)
                for x in candidates
                if x is not None and primal_residual(r, x) <= primal_tol
            ]
            best[(fi, ri)] = min(costs) if costs else np.nan
    results: dict[str, Any] = {}
    for name in usable:
        solved = success = 0
        times, worst_res, worst_gap = [], 0.0, 0.0
        repro_n, repro_diff = 0, 0.0
        for fi, (_, meta, records) in enumerate(logs):
            own = meta["qp"] == name
            for ri, r in enumerate(records):
                x, t = solutions[name][(fi, ri)]
                times.append(t)
                if x is None:
                    continue
                solved += 1
                res = primal_residual(r, x)
                f_best = best[(fi, ri)]
                gap = max(cost(r, x) - f_best, 0.0) if np.isfinite(f_best) else np.inf
                worst_res = max(worst_res, res)
                worst_gap = max(worst_gap, gap)
                if res <= primal_tol and gap <= cost_abs + cost_rel * abs(f_best):
                    success += 1
                if own and r.x is not None:
                    repro_n += 1
                    repro_diff = max(repro_diff, float(np.abs(x - r.x).max()))
        results[name] = {
            "problems": n_problems,
            "solved": solved,
            "success": success,
            "success_rate": success / n_problems if n_problems else float("nan"),
            "time_us": percentiles_us(times),
            "max_primal_residual": worst_res,
            "max_cost_gap": worst_gap,
            "reproduction": {"problems": repro_n, "max_abs_diff": repro_diff if repro_n else None},
        }
    return {
        "files": [str(f) for f in files],
        "problems": n_problems,
        "mode": "cold" if cold else "as recorded",
        "tolerances": {"primal": primal_tol, "cost_abs": cost_abs, "cost_rel": cost_rel},
        "backends": {"used": usable, "missing": missing},
        "results": results,
    }
