"""``wbik bench``: compare QP backends, IK methods and peer frameworks on wbik's own problems.

* :mod:`wbik.bench.backends`: which backends are asked for, which are missing and why.
* :mod:`wbik.bench.scenarios`: every scenario (``tasks/*.toml``) x backend x warm/cold start:
  per-step latency, per-level task error, hard-constraint violation, failures and causes.
* :mod:`wbik.bench.peers`: the same stacks through Pink and PlaCo, side by side, with ratios.
* :mod:`wbik.bench.reach`: the TRAC-IK reach protocol on :func:`wbik.solve_ik`.
* :mod:`wbik.bench.qplog`: the QPs of a run saved to files, replayed on every backend.
* :mod:`wbik.bench.report`: terminal tables, JSON, plots and the markdown page.
"""

from typing import Any

__all__ = ["DEFAULT_BACKENDS", "resolve_backends", "run_bench", "run_case"]


def __getattr__(name: str) -> Any:  # lazy: `wbik robots` need not import the bench
    if name in ("DEFAULT_BACKENDS", "resolve_backends"):
        from wbik.bench import backends

        return getattr(backends, name)
    if name in ("run_bench", "run_case"):
        from wbik.bench import scenarios

        return getattr(scenarios, name)
    raise AttributeError(f"module 'wbik.bench' has no attribute {name!r}")
