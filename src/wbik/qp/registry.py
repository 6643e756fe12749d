"""The one table of QP backends: names, availability, why one is missing, and its class.

Each :class:`BackendEntry` is a backend (``"proxqp"``) or a family of them (``"qpsolvers"``:
the names ``"qpsolvers:NAME"``). :func:`available_backends`, :func:`make_backend` and
:func:`missing_reason` (``wbik bench``'s report) all read :data:`BACKENDS`; a new backend is
one module in :mod:`wbik.qp` and one entry here. Nothing heavy is imported until asked: the
package a backend needs is imported when availability is checked, the backend's class when an
instance is made.
"""

from __future__ import annotations

import difflib
import functools
import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from wbik.exceptions import SolverNotFoundError
from wbik.qp.base import QPBackend

# hpipm is left out: CasADi hands it only problems with an optimal-control (stage) structure,
# and a cascade level is a dense QP.
CASADI_PLUGINS = ("qpoases", "daqp", "osqp", "proxqp", "highs", "qrqp")


@dataclass(frozen=True)
class BackendEntry:
    """One row of :data:`BACKENDS`.

    Attributes
    ----------
    name : str
        The backend's name, or a family's prefix (``family=True``: members are
        ``f"{name}:{member}"``).
    target : str
        ``"module:Class"`` of the backend, imported on first use. A family's class takes the
        member name first: ``Class(member, eps)``; a single backend's ``Class(eps)``.
    requires : str
        The module that must import for the backend (or any family member) to be usable.
    missing : str
        Why it is unusable when ``requires`` does not import (or ``usable`` says no): the
        package to install.
    usable : callable, optional
        ``usable(module) -> bool`` on the imported ``requires`` module: a further check (an
        API version). Single backends only.
    members : callable, optional
        ``members(module) -> iterable of str``: the family's members usable here, in order.
    member_missing : callable, optional
        ``member_missing(module, member) -> str``: why a family member is not among them.
    """

    name: str
    target: str
    requires: str
    missing: str
    family: bool = False
    usable: Callable[[ModuleType], bool] | None = None
    members: Callable[[ModuleType], Iterable[str]] | None = None
    member_missing: Callable[[ModuleType, str], str] | None = None

    def module(self) -> ModuleType | None:
        """The ``requires`` module, or ``None`` when it does not import."""
        try:
            return importlib.import_module(self.requires)
        except ImportError:
            return None

    def available(self) -> list[str]:
        """The backend names of this entry usable here."""
        mod = self.module()
        if mod is None:
            return []
        if self.family:
            assert self.members is not None
            return [f"{self.name}:{m}" for m in self.members(mod)]
        return [self.name] if self.usable is None or self.usable(mod) else []

    def matches(self, name: str) -> str | None:
        """The member of ``name`` (``""`` for a single backend) if it is this entry's."""
        if not self.family:
            return "" if name == self.name else None
        kind, _, member = name.partition(":")
        return member if kind == self.name and member else None

    def backend_class(self) -> type[QPBackend]:
        module, _, cls = self.target.partition(":")
        out: type[QPBackend] = getattr(importlib.import_module(module), cls)
        return out


@functools.cache
def _hpipm_probe() -> str:
    """Why CasADi's hpipm cannot take a cascade level: try a 2-variable dense QP."""
    try:
        import casadi as ca
        import numpy as np

        spec = {"h": ca.Sparsity.dense(2, 2), "a": ca.Sparsity.dense(1, 2)}
        solver = ca.conic("wbik_probe", "hpipm", spec, {"error_on_fail": False})
        solver(h=np.eye(2), g=np.ones(2), a=np.ones((1, 2)), lba=-1.0, uba=1.0)
    except Exception as exc:  # the interface refuses dense structure at init
        text = " ".join(str(exc).split())
        cut = text.find("HPIPM:")
        if cut < 0:
            return text[-100:]
        end = text.find(".", cut)
        return text[cut : end if end > 0 else cut + 100]
    return ""


def _casadi_member_missing(casadi: ModuleType, plugin: str) -> str:
    if plugin == "hpipm":
        if not casadi.has_conic("hpipm"):
            return "this CasADi build has no hpipm plugin"
        probe = _hpipm_probe()
        return (
            "CasADi's hpipm interface only takes optimal-control (stage-structured) QPs; "
            "a cascade level is a dense QP" + (f" (probed: {probe})" if probe else "")
        )
    return f"CasADi has no conic plugin {plugin!r} usable here"


#: Every backend wbik knows, in the order it prefers them (:func:`available_backends`' order).
BACKENDS: tuple[BackendEntry, ...] = (
    BackendEntry(
        "proxqp",
        "wbik.qp.proxqp_backend:ProxQPBackend",
        requires="proxsuite",
        missing="proxsuite is not installed (pip install proxsuite)",
    ),
    BackendEntry(
        "osqp",
        "wbik.qp.osqp_backend:OSQPBackend",
        requires="osqp",
        missing="osqp is not installed (pip install osqp)",
    ),
    BackendEntry(
        "daqp",
        "wbik.qp.daqp_backend:DAQPBackend",
        requires="daqp",
        missing="daqp >= 0.11 is not installed (pip install 'daqp>=0.11')",
        # the reusable-workspace API (daqp 0.11) the backend drives
        usable=lambda daqp: hasattr(daqp, "Model"),
    ),
    BackendEntry(
        "qpsolvers",
        "wbik.qp.qpsolvers_backend:QPSolversBackend",
        requires="qpsolvers",
        missing="qpsolvers is not installed (pip install qpsolvers)",
        family=True,
        members=lambda qpsolvers: qpsolvers.available_solvers,
        member_missing=lambda _, s: f"qpsolvers finds no {s!r} solver here (pip install {s})",
    ),
    BackendEntry(
        "casadi",
        "wbik.qp.casadi_backend:CasadiBackend",
        requires="casadi",
        missing="casadi is not installed (pip install casadi)",
        family=True,
        members=lambda casadi: [p for p in CASADI_PLUGINS if casadi.has_conic(p)],
        member_missing=_casadi_member_missing,
    ),
)


def _entry(name: str) -> tuple[BackendEntry, str] | None:
    """The entry ``name`` belongs to and its member (``""`` for a single backend)."""
    for entry in BACKENDS:
        member = entry.matches(name)
        if member is not None:
            return entry, member
    return None


@functools.lru_cache(maxsize=1)
def available_backends() -> tuple[str, ...]:
    """Backend names usable here, in the order wbik prefers them."""
    return tuple(name for entry in BACKENDS for name in entry.available())


def _suggestions(name: str) -> str:
    """`` (did you mean 'qpsolvers:quadprog'?)`` for a bare family member or a near miss."""
    names = available_backends()
    close = [n for n in names if ":" in n and n.partition(":")[2] == name]
    close += [n for n in difflib.get_close_matches(name, names, n=3) if n not in close]
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def make_backend(name: str, eps: float = 1e-9) -> QPBackend:
    """A new backend instance for ``name``; raises :class:`SolverNotFoundError` listing choices."""
    if not isinstance(name, str) or name not in available_backends():
        hint = _suggestions(name) if isinstance(name, str) else ""
        raise SolverNotFoundError(
            f"unknown or uninstalled QP backend {name!r}{hint}; "
            f"available: {', '.join(available_backends())}"
        )
    found = _entry(name)
    assert found is not None  # every available name comes from an entry
    entry, member = found
    cls: Any = entry.backend_class()
    return cls(member, eps) if entry.family else cls(eps)


def missing_reason(name: str) -> str | None:
    """Why backend ``name`` cannot run here: ``""`` when it can, ``None`` when no entry of
    :data:`BACKENDS` knows the name."""
    if name in available_backends():
        return ""
    found = _entry(name)
    if found is None:
        return None
    entry, member = found
    mod = entry.module()
    if mod is None or not entry.family:
        return entry.missing
    if entry.member_missing is None:
        return f"{entry.name} has no {member!r} here"
    return entry.member_missing(mod, member)


__all__ = ["BACKENDS", "BackendEntry", "available_backends", "make_backend", "missing_reason"]
