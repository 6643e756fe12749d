"""The ``viz`` extra: the optional packages pictures need, and the error naming it."""

from __future__ import annotations

from types import ModuleType

from wbik.exceptions import WbikError


class VizUnavailableError(WbikError, ImportError):
    """A picture needs an optional package that is not installed (the ``viz`` extra)."""


def require_module(module: str) -> ModuleType:
    """``module``, imported, or :class:`VizUnavailableError` naming the viz extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise VizUnavailableError(
            f"{module} is not installed: pictures need the viz extra (pip install 'wbik[viz]')"
        ) from exc
