"""QP backends behind one interface, chosen by name.

Names: ``"proxqp"``, ``"osqp"``, ``"daqp"`` (its own API, when the daqp package is installed),
``"qpsolvers:NAME"`` (any solver qpsolvers reaches) and ``"casadi:NAME"`` (a CasADi conic
plugin). :func:`available_backends` lists what is installed. The backends are one table,
:data:`wbik.qp.registry.BACKENDS`.
"""

from __future__ import annotations

from wbik.qp.base import QPBackend, QPSolution
from wbik.qp.registry import available_backends, make_backend

__all__ = ["QPBackend", "QPSolution", "available_backends", "make_backend"]
