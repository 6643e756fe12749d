"""Backend names for the bench: defaults, short aliases, and why a missing one is missing."""

from __future__ import annotations

from collections.abc import Iterable

from wbik.qp import available_backends, registry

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


def missing_reason(name: str) -> str:
    """Why backend ``name`` cannot run here (``""`` when it can)."""
    reason = registry.missing_reason(name)
    if reason is not None:
        return reason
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
