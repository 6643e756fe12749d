"""QP backends behind one interface, chosen by name.

Names: ``"proxqp"``, ``"osqp"``, ``"daqp"`` (its own API, when the daqp package is installed),
``"qpsolvers:NAME"`` (any solver qpsolvers reaches) and ``"casadi:NAME"`` (a CasADi conic
plugin). :func:`available_backends` lists what is installed.
"""

from __future__ import annotations

import functools

from wbik.exceptions import SolverNotFoundError
from wbik.qp.base import QPBackend, QPSolution

# hpipm is left out: CasADi hands it only problems with an optimal-control (stage) structure,
# and a cascade level is a dense QP.
_CASADI_PLUGINS = ("qpoases", "daqp", "osqp", "proxqp", "highs", "qrqp")


@functools.lru_cache(maxsize=1)
def available_backends() -> tuple[str, ...]:
    """Backend names usable here, in the order wbik prefers them."""
    names = []
    try:
        import proxsuite  # noqa: F401

        names.append("proxqp")
    except ImportError:
        pass
    try:
        import osqp  # noqa: F401

        names.append("osqp")
    except ImportError:
        pass
    try:
        import daqp

        if hasattr(daqp, "Model"):  # the reusable-workspace API (daqp 0.11) the backend drives
            names.append("daqp")
    except ImportError:
        pass
    try:
        import qpsolvers

        names += [f"qpsolvers:{s}" for s in qpsolvers.available_solvers]
    except ImportError:
        pass
    try:
        import casadi

        names += [f"casadi:{p}" for p in _CASADI_PLUGINS if casadi.has_conic(p)]
    except ImportError:
        pass
    return tuple(names)


def make_backend(name: str, eps: float = 1e-9) -> QPBackend:
    """A new backend instance for ``name``; raises :class:`SolverNotFoundError` listing choices."""
    if not isinstance(name, str) or name not in available_backends():
        raise SolverNotFoundError(
            f"unknown or uninstalled QP backend {name!r}; available: {', '.join(available_backends())}"
        )
    if name == "proxqp":
        from wbik.qp.proxqp_backend import ProxQPBackend

        return ProxQPBackend(eps)
    if name == "osqp":
        from wbik.qp.osqp_backend import OSQPBackend

        return OSQPBackend(eps)
    if name == "daqp":
        from wbik.qp.daqp_backend import DAQPBackend

        return DAQPBackend(eps)
    kind, _, solver = name.partition(":")
    if kind == "qpsolvers":
        from wbik.qp.qpsolvers_backend import QPSolversBackend

        return QPSolversBackend(solver, eps)
    from wbik.qp.casadi_backend import CasadiBackend

    return CasadiBackend(solver, eps)


__all__ = ["QPBackend", "QPSolution", "available_backends", "make_backend"]
