"""The one small interface every QP backend implements.

Every backend solves, in dense form,

    min_x 1/2 x^T H x + g^T x   s.t.   A x = b,   l <= C x <= u,   lb <= x <= ub

(``A``/``C`` may have zero rows; infinite entries of ``l, u, lb, ub`` mean "no bound").
A backend instance is persistent: it keeps its solver objects for the last problem shape and
warm-starts from its previous solution, so build one per QP of a cascade.
"""

from __future__ import annotations

import sys
import threading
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
    """Base class of the backends; subclasses implement :meth:`_solve`."""

    name = "base"
    #: An active-set backend returns the exact optimum of the active set it finds: its answer
    #: is certified as it is (cheap, with its multipliers) and polished only when that fails;
    #: an iterative backend's answer is polished first.
    exact = False
    #: Whether :meth:`solve` starts from the previous answer when ``warm`` (a cold retry then
    #: differs from the first try).
    warm_starts = True

    def __init__(self, eps: float = 1e-9, max_iter: int | None = 10000) -> None:
        self.eps = eps
        #: Iteration bound (``None``: the solver's own, for one that takes none).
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
        """Solve; never raises: a solver's error (a non-convex ``H``, a failed setup) is a
        failed solve, ``x = None``, its status naming the exception, and the next solve
        starts afresh (:meth:`reset`)."""
        try:
            return self._solve(H, g, A, b, C, l, u, lb, ub, warm)
        except Exception as exc:  # a backend error is a failed solve, never a crash
            self.reset()
            return QPSolution(None, f"error: {type(exc).__name__}: {exc}")

    def _solve(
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
        warm: bool,
    ) -> QPSolution:
        """The backend's solve (may raise; :meth:`solve` catches)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget solver objects and warm starts (next solve is cold)."""


class _MutedStdout:
    """Stand-in for ``sys.stdout`` that drops the writes of the threads inside a
    :class:`QuietStdout` block and forwards everything else to the stream it wraps."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        if threading.get_ident() in QuietStdout._depth:
            return len(text)
        return self._stream.write(text)

    def writelines(self, lines):
        for line in lines:
            self.write(line)

    def __getattr__(self, name):  # flush, fileno, encoding, buffer, isatty, ...
        return getattr(self._stream, name)


class QuietStdout:
    """Drop what a QP solver prints on Python's ``sys.stdout`` from the calling thread.

    osqp 1.x prints "Polishing not needed - no active set detected at optimal point" whatever
    its ``verbose`` setting (its C code calls ``c_print`` unconditionally when polishing finds
    no active row; the Python wheel routes ``c_print`` to ``PySys_WriteStdout``), and qpOASES
    prints its licence banner whenever CasADi creates a solver (through CasADi's logger, also
    on ``sys.stdout``). No setting avoids either.

    The file descriptor 1 is never touched: while any thread is inside a block, ``sys.stdout``
    is a forwarding stand-in (installed by the first thread in, removed by the last one out,
    under one lock) that drops the writes of those threads only. Other threads' output goes
    through unchanged, blocks nest and overlap across threads, and the original stream is
    restored when the last block ends (unless someone replaced ``sys.stdout`` meanwhile: their
    stream is then left in place). Output written straight to fd 1 from C (``printf``) is not
    caught: backends that would do it are set up so that they do not (see
    :mod:`wbik.qp.casadi_backend`).
    """

    _lock = threading.Lock()
    #: Threads inside a block -> nesting depth.
    _depth: dict[int, int] = {}
    #: The stand-in while one is installed.
    _proxy: _MutedStdout | None = None

    def __enter__(self):
        me = threading.get_ident()
        with QuietStdout._lock:
            if not QuietStdout._depth:
                current = sys.stdout
                if isinstance(current, _MutedStdout):  # one left in place by a third party
                    QuietStdout._proxy = current
                elif current is not None:
                    QuietStdout._proxy = _MutedStdout(current)
                    sys.stdout = QuietStdout._proxy
            QuietStdout._depth[me] = QuietStdout._depth.get(me, 0) + 1
        return self

    def __exit__(self, *exc):
        me = threading.get_ident()
        with QuietStdout._lock:
            depth = QuietStdout._depth.pop(me) - 1
            if depth:
                QuietStdout._depth[me] = depth
            elif not QuietStdout._depth:
                proxy, QuietStdout._proxy = QuietStdout._proxy, None
                if proxy is not None and sys.stdout is proxy:
                    sys.stdout = proxy._stream
