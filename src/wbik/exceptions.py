"""One exception hierarchy for wbik: catch :class:`WbikError` to catch them all."""

from __future__ import annotations


class WbikError(Exception):
    """Base class of every error wbik raises on purpose."""


class InvalidInputError(WbikError, ValueError):
    """An argument is malformed: unknown name, wrong shape, non-finite value."""


class SolverNotFoundError(InvalidInputError):
    """A QP backend name is unknown or its package is not installed."""


class InfeasibleError(WbikError, RuntimeError):
    """Hard constraints could not all hold (raised only when ``strict=True``).

    Attributes
    ----------
    violated : list of str
        Names of the constraints or hard tasks that could not hold.
    """

    def __init__(self, message: str, violated: list[str] | None = None) -> None:
        super().__init__(message)
        self.violated = list(violated or [])


class MissingDependencyError(WbikError, ImportError):
    """An optional dependency is not installed (the message names the extra that brings it)."""
