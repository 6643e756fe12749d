"""Backend names for the bench: defaults, short aliases, and why a missing one is missing."""

from __future__ import annotations

import functools
import importlib.util
from collections.abc import Iterable

from wbik.qp import available_backends

#: What ``wbik bench`` compares by default (each one that is missing is reported, not fatal).
DEFAULT_BACKENDS = (
    "proxqp",
    "osqp",
    "daqp",
    "qpsolvers:daqp",
    "qpsolvers:quadprog",
    "qpsolvers:piqp",
    "qpsolvers:clarabel",
    "casadi:qpoases",
    "casadi:hpipm",
)

#: Short names accepted by ``--qp`` (``quadprog`` is ``qpsolvers:quadprog``, ...; ``daqp`` is
#: wbik's own DAQP backend, ``qpsolvers:daqp`` the same solver through qpsolvers).
ALIASES = {
    "quadprog": "qpsolvers:quadprog",
    "piqp": "qpsolvers:piqp",
    "clarabel": "qpsolvers:clarabel",
    "qpoases": "casadi:qpoases",
    "hpipm": "casadi:hpipm",
    "highs": "casadi:highs",
    "qrqp": "casadi:qrqp",
}


def canonical(name: str) -> str:
    """The full backend name of ``name`` (aliases expanded, spaces stripped)."""
    name = name.strip()
    return ALIASES.get(name, name)


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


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


def missing_reason(name: str) -> str:
    """Why backend ``name`` cannot run here (``""`` when it can)."""
    if name in available_backends():
        return ""
    kind, _, solver = name.partition(":")
    if name == "proxqp":
        return "proxsuite is not installed (pip install proxsuite)"
    if name == "osqp":
        return "osqp is not installed (pip install osqp)"
    if name == "daqp":
        return "daqp >= 0.11 is not installed (pip install 'daqp>=0.11')"
    if kind == "qpsolvers" and solver:
        if not _has("qpsolvers"):
            return "qpsolvers is not installed (pip install qpsolvers)"
        return f"qpsolvers finds no {solver!r} solver here (pip install {solver})"
    if kind == "casadi" and solver:
        if not _has("casadi"):
            return "casadi is not installed (pip install casadi)"
        if solver == "hpipm":
            import casadi

            if not casadi.has_conic("hpipm"):
                return "this CasADi build has no hpipm plugin"
            probe = _hpipm_probe()
            return (
                "CasADi's hpipm interface only takes optimal-control (stage-structured) QPs; "
                "a cascade level is a dense QP" + (f" (probed: {probe})" if probe else "")
            )
        return f"CasADi has no conic plugin {solver!r} usable here"
    return "unknown backend name; known: " + ", ".join(
        sorted(set(DEFAULT_BACKENDS) | set(available_backends()))
    )


def resolve_backends(names: Iterable[str] | None = None) -> tuple[list[str], dict[str, str]]:
    """Split requested backends into usable ones and missing ones with the reason.

    Parameters
    ----------
    names : iterable of str, optional
        Backend names or aliases (default :data:`DEFAULT_BACKENDS`).

    Returns
    -------
    usable : list of str
        Full names that run here, in the order asked, without duplicates.
    missing : dict of str to str
        Each name that cannot run, with the reason.
    """
    usable: list[str] = []
    missing: dict[str, str] = {}
    for raw in DEFAULT_BACKENDS if names is None else names:
        if not raw.strip():
            continue
        name = canonical(raw)
        reason = missing_reason(name)
        if reason:
            missing[name] = reason
        elif name not in usable:
            usable.append(name)
    return usable, missing
