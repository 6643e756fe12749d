"""A backend wrapper that times, optionally cold-starts and optionally records every QP.

The cascade hands each level's QP to ``backend.solve(H, g, A, b, C, l, u, lb, ub)``;
:class:`InstrumentedBackend` wraps any :class:`~wbik.qp.QPBackend` behind that same call, so
benchmarks can see every QP without touching the cascade. Nothing changes for a solver that
does not use it (no wrapper, no cost). :func:`instrument` installs one wrapper per level into a
:class:`~wbik.Solver`.

    solver = Solver(stack, "proxqp", shortcut=False)
    log = QPRecorder()
    wrappers = instrument(solver, warm=True, recorder=log)
    for k in range(steps):
        log.step = k
        solver.step(configuration, dt)
    log.records[0].H, log.records[0].x   # the first QP and the solution the backend returned
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from wbik.qp import make_backend
from wbik.qp.base import QPBackend, QPSolution

#: The fields of one QP, in the order of :meth:`QPBackend.solve`.
QP_FIELDS = ("H", "g", "A", "b", "C", "l", "u", "lb", "ub")
#: One QP's arrays, in the order of :data:`QP_FIELDS`.
QPArrays = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
    np.ndarray, np.ndarray, np.ndarray, np.ndarray,
]  # fmt: skip


@dataclass
class QPRecord:
    """One QP as a backend received it, and what that backend returned.

    ``min 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub``.

    Attributes
    ----------
    H, g, A, b, C, l, u, lb, ub : ndarray
        The problem (copies).
    level : int
        Cascade level the QP belongs to.
    step : int
        Control step during which it was solved.
    warm : bool
        Whether the backend was allowed to warm-start from its previous solution.
    x : ndarray or None
        The solution the backend returned (``None`` when it failed).
    status : str
        The backend's status string.
    time : float
        Wall time of the backend call [s].
    """

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    l: np.ndarray  # noqa: E741
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    level: int = 0
    step: int = 0
    warm: bool = True
    x: np.ndarray | None = None
    status: str = ""
    time: float = 0.0

    @property
    def arrays(self) -> QPArrays:
        """``(H, g, A, b, C, l, u, lb, ub)``, ready for ``backend.solve(*record.arrays)``."""
        return cast(QPArrays, tuple(getattr(self, f) for f in QP_FIELDS))


@dataclass
class QPRecorder:
    """Collects :class:`QPRecord` objects; set ``step`` before each control step."""

    step: int = 0
    records: list[QPRecord] = field(default_factory=list)

    def add(self, arrays: tuple, level: int, warm: bool, sol: QPSolution, elapsed: float) -> None:
        """Append a copy of one QP and its solution."""
        copies = cast(QPArrays, tuple(np.array(a, dtype=float, copy=True) for a in arrays))
        x = None if sol.x is None else np.array(sol.x, dtype=float, copy=True)
        self.records.append(
            QPRecord(*copies, level=level, step=self.step, warm=warm, x=x,
                     status=str(sol.status), time=elapsed)
        )  # fmt: skip


class InstrumentedBackend(QPBackend):
    """Wrap ``inner``: time each solve, force cold starts if asked, record if asked.

    Parameters
    ----------
    inner : QPBackend
        The backend that does the work.
    level : int
        Cascade level this instance serves (stored in the records).
    warm : bool
        ``False`` makes every solve a cold start (``warm=False`` passed to ``inner``).
    recorder : QPRecorder, optional
        Where to record each QP; ``None`` records nothing.

    Attributes
    ----------
    calls, failures : int
        Solves so far and how many of them returned no solution.
    elapsed : float
        Total time in ``inner.solve`` [s].
    statuses : dict of str to int
        Count of each status string of the failed solves.
    """

    def __init__(
        self,
        inner: QPBackend,
        *,
        level: int = 0,
        warm: bool = True,
        recorder: QPRecorder | None = None,
    ) -> None:
        super().__init__(inner.eps, inner.max_iter)
        self.inner = inner
        self.name = inner.name
        self.exact = inner.exact
        self.level = level
        self.warm = warm
        self.recorder = recorder
        self.calls = 0
        self.failures = 0
        self.elapsed = 0.0
        self.statuses: dict[str, int] = {}

    def solve(
        self,
        H: np.ndarray,
        g: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        C: np.ndarray,
        l: np.ndarray,  # noqa: E741
        u: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        warm: bool = True,
    ) -> QPSolution:
        warm = bool(warm and self.warm)
        t0 = time.perf_counter()
        sol = self.inner.solve(H, g, A, b, C, l, u, lb, ub, warm=warm)
        elapsed = time.perf_counter() - t0
        self.calls += 1
        self.elapsed += elapsed
        if not sol.ok:
            self.failures += 1
            self.statuses[str(sol.status)] = self.statuses.get(str(sol.status), 0) + 1
        if self.recorder is not None:
            self.recorder.add((H, g, A, b, C, l, u, lb, ub), self.level, warm, sol, elapsed)
        return sol

    def reset(self) -> None:
        self.inner.reset()


def instrument(
    solver,
    *,
    warm: bool = True,
    recorder: QPRecorder | None = None,
    levels: int | None = None,
) -> list[InstrumentedBackend]:
    """Give ``solver`` one :class:`InstrumentedBackend` per level, before its first step.

    Parameters
    ----------
    solver : Solver
        A :class:`~wbik.Solver` that has not stepped yet (its backends are replaced).
    warm, recorder
        As in :class:`InstrumentedBackend`.
    levels : int, optional
        Number of levels (default: those of ``solver.stack``).

    Returns
    -------
    list of InstrumentedBackend
        The wrappers, level by level (read their counters after the run).
    """
    n = len(solver.stack.levels) if levels is None else int(levels)
    wrappers = [
        InstrumentedBackend(make_backend(solver.qp, solver.eps), level=k, warm=warm,
                            recorder=recorder)
        for k in range(n)
    ]  # fmt: skip
    solver.backend_factory = wrappers.__getitem__  # the solver asks for level k's backend
    return wrappers


__all__ = ["QP_FIELDS", "InstrumentedBackend", "QPRecord", "QPRecorder", "instrument"]
