"""The progress bar of long runs (``wbik run``, ``wbik bench``), on stderr."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """A plain-text progress bar on ``stream``, shown only once a run has lasted ``delay`` s.

    Call it as ``bar(done, total)`` after each unit of work (``unit``: what is counted) and
    :meth:`close` at the end. On a terminal the line is redrawn in place; elsewhere (a log) a
    line is written at most once a second.
    """

    def __init__(
        self, label: str, stream: TextIO | None = None, delay: float = 1.0, unit: str = "steps"
    ):
        self.label, self.unit = label, unit
        self.stream = sys.stderr if stream is None else stream
        self.delay = delay
        self.start = time.perf_counter()
        self.shown = False
        self._last = 0.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.delay:
            return
        period = 0.1 if self._tty else 1.0
        if done < total and now - self._last < period:
            return
        self._last = now
        width = 30
        filled = int(width * done / max(total, 1))
        line = (
            f"{self.label} [{'#' * filled}{'.' * (width - filled)}] "
            f"{100 * done / max(total, 1):3.0f}% {done}/{total} {self.unit} {elapsed:.1f} s"
        )
        self.stream.write(("\r" if self._tty else "") + line + ("" if self._tty else "\n"))
        self.stream.flush()
        self.shown = True

    def message(self, text: str) -> None:
        """Print ``text`` on stdout without breaking the bar (on a terminal, the bar's line
        is cleared first and redrawn at the next update)."""
        if self.shown and self._tty:
            self.stream.write("\r\033[K")
            self.stream.flush()
        print(text, flush=True)

    def close(self) -> None:
        if self.shown and self._tty:
            self.stream.write("\n")
            self.stream.flush()
