"""A scenario's stack in a peer's terms: two levels (hard equalities, one weighted level), or
:class:`NotExpressible` with the reason (see :mod:`wbik.bench.peers`)."""

from __future__ import annotations

import numpy as np

from wbik.limits import JointLimits, VelocityLimits
from wbik.scenario import Scenario
from wbik.tasks import Task


class NotExpressible(Exception):
    """The stack cannot be written in the peer's terms (the message says why)."""


def two_levels(scenario: Scenario, peer: str) -> tuple[list[str], list[str], str]:
    """The scenario's tasks as (hard names, weighted names, how) or raise NotExpressible."""
    tasks, stack = scenario.tasks, scenario.stack
    bands = [n for n, t in tasks.items() if t.is_inequality]
    if bands:
        raise NotExpressible(
            f"inequality task(s) {', '.join(bands)}: {peer} takes equality tasks only"
        )
    for lim in stack.limits:
        if isinstance(lim, JointLimits) and lim.margin == 0.0:
            continue
        if isinstance(lim, VelocityLimits) and lim.scale == 1.0:
            continue
        raise NotExpressible(f"limit {type(lim).__name__} as configured has no {peer} equivalent")
    by_level = []
    for level in stack.levels:
        by_level.append([n for n, t in tasks.items() if any(t is u for u in level)])
    hard, soft = by_level[0], [names for names in by_level[1:] if names]
    if hard:
        if len(soft) > 1:
            raise NotExpressible(
                f"{1 + len(soft)} strict levels (hard + {len(soft)}): {peer} has two, hard "
                "equalities and one weighted level"
            )
        return hard, soft[0] if soft else [], "level 0 hard, level 1 weighted"
    if len(soft) > 2:
        raise NotExpressible(
            f"{len(soft)} strict levels: {peer} has two, hard equalities and one weighted level"
        )
    if len(soft) == 2:
        return soft[0], soft[1], "level 1 as hard equalities, level 2 weighted"
    return [], soft[0] if soft else [], "one weighted level"


def axes_cost(task: Task) -> np.ndarray:
    """The task's cost per axis, 0 on the axes its mask leaves out."""
    return np.where(task.mask, task.cost, 0.0)


def uniform_cost(values: np.ndarray, what: str, peer: str) -> float:
    """The one cost of ``values`` (all equal), or NotExpressible for per-axis costs."""
    values = np.asarray(values, dtype=float)
    if values.size and np.ptp(values) > 0:
        raise NotExpressible(f"{what}: per-axis costs, {peer} takes one weight")
    return float(values[0]) if values.size else 0.0
