"""Typed records of what a step could not hold: :class:`Violation` and its :class:`ViolationKind`.

A step's report lists them in ``StepResult.violations``; ``StepResult.violated`` gives the
same as messages for people. Code decides on the records (``kind``, ``about_start``), never by
reading a message.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class ViolationKind(enum.Enum):
    """Why a name is in a step's report."""

    #: A joint started outside its position limit; the step only moves it back.
    START_OUTSIDE = "start outside, moving back"
    #: A hard inequality (a collision pair inside d_s, a band) was violated at the start; the
    #: step only moves back.
    VIOLATED_AT_START = "violated at start, only moving back"
    #: A hard equality task's linearised rows could not hold (conflicting hard constraints).
    NOT_HELD = "not held"
    #: A hard task measured at the returned step is off by more than the solver's tolerance.
    OFF_AFTER_STEP = "off after the step"
    #: Acceleration limits could not hold together with the position limits.
    LIMITS_CLASH = "limits clash"
    #: A level's QP found no certified answer, even from the fallback.
    QP_FAILED = "QP failed"
    #: The cascade's answer was not finite and was replaced by zero motion.
    NON_FINITE = "non-finite solution"

    @property
    def about_start(self) -> bool:
        """Whether it describes the state the step started from, not a failure of the step."""
        return self in (ViolationKind.START_OUTSIDE, ViolationKind.VIOLATED_AT_START)


@dataclass(frozen=True)
class Violation:
    """One entry of a step's report.

    Attributes
    ----------
    kind : ViolationKind
        What happened.
    name : str
        The task, joint, limit or level concerned (a task's ``name``; ``"joint limit NAME"``;
        ``"level K"``).
    value : float or None
        How far off, in the task's units, where it applies (``OFF_AFTER_STEP``).
    detail : str
        More for people (a QP's status, tangent indices).
    """

    kind: ViolationKind
    name: str
    value: float | None = None
    detail: str = ""

    def __str__(self) -> str:
        k = self.kind
        if k is ViolationKind.NOT_HELD:
            return self.name
        if k is ViolationKind.OFF_AFTER_STEP:
            return f"{self.name} (off by {self.value:.3g} after the step)"
        if k is ViolationKind.QP_FAILED:
            return f"{self.name} QP failed ({self.detail})"
        if k is ViolationKind.NON_FINITE:
            return "non-finite solution replaced by zero motion"
        if k is ViolationKind.LIMITS_CLASH:
            return f"{self.name} on tangent indices {self.detail}"
        return f"{self.name} ({k.value})"
