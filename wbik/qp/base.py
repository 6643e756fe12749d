"""The one small interface every QP backend implements.

Every backend solves, in dense form,

    min_x 1/2 x^T H x + g^T x   s.t.   A x = b,   l <= C x <= u,   lb <= x <= ub

(``A``/``C`` may have zero rows; infinite entries of ``l, u, lb, ub`` mean "no bound").
A backend instance is persistent: it keeps its solver objects for the last problem shape and
warm-starts from its previous solution, so build one per QP of a cascade.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np


@dataclass
class QPSolution:
    """Result of one QP solve: ``x`` is ``None`` when the backend found no solution.

    ``candidate`` is the backend's last iterate when it stopped without a solution (``None``
    when it has none): polishing may still certify a point near it. ``duals`` are the
    multipliers ``(y, z, zb)`` of the equality rows, inequality rows and box, in the sign
    convention of :mod:`wbik.qp.certify`, when the backend returns them (``None`` otherwise).
    """

    x: np.ndarray | None
    status: str
    iterations: int = 0
    candidate: np.ndarray | None = None
    duals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def ok(self) -> bool:
        return self.x is not None and bool(np.isfinite(self.x).all())


class QPBackend:
    """Base class of the backends; subclasses implement :meth:`solve`."""

    name = "base"
    #: An active-set backend returns the exact optimum of the active set it finds: polishing
    #: its answers would only repeat the work (it still polishes a failed solve's last iterate).
    exact = False
    #: Whether :meth:`solve` starts from the previous answer when ``warm`` (a cold retry then
    #: differs from the first try).
    warm_starts = True

    def __init__(self, eps: float = 1e-9, max_iter: int = 10000):
        self.eps = eps
        self.max_iter = max_iter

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
        raise NotImplementedError

    def reset(self) -> None:
        """Forget solver objects and warm starts (next solve is cold)."""


class QuietStdout:
    """Mute C-level stdout (fd 1): osqp 1.x prints "Polishing not needed" even with verbose off."""

    _devnull = None

    def __enter__(self):
        if QuietStdout._devnull is None:
            QuietStdout._devnull = os.open(os.devnull, os.O_WRONLY)
        sys.stdout.flush()
        self._saved = os.dup(1)
        os.dup2(QuietStdout._devnull, 1)

    def __exit__(self, *exc):
        os.dup2(self._saved, 1)
        os.close(self._saved)
