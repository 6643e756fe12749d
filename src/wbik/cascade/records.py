"""The cascade's records and thresholds: a level's rows, how it was solved, the result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Relative threshold (on the pivoted-QR diagonal, close to the singular values) under which a
#: direction of a level is not frozen: the level has no real authority there.
RANK_RTOL = 1e-7
#: Slack allowed on inequality rows when checking the closed-form solution.
FEAS_TOL = 1e-12
#: A hard inequality counts as violated at the start beyond this (task units): below, rounding.
START_TOL = 1e-12
#: Relaxation (m, rad) of the frozen rows and bounds of a level QP below the first: negligible
#: next to any tolerance, and the joint-limit box is restored exactly by the final clip.
DEGENERACY_RELAX = 1e-12


@dataclass
class LevelRows:
    """The rows of one level, assembled from its tasks for one step."""

    A: np.ndarray  # (m_e, n) equality rows
    b: np.ndarray  # (m_e,)
    w: np.ndarray  # (m_e,) per-row cost
    C: np.ndarray  # (m_i, n) inequality rows
    lo: np.ndarray  # (m_i,)
    hi: np.ndarray  # (m_i,)
    wc: np.ndarray  # (m_i,) per-row slack cost
    mu: float = 0.0  # Levenberg-Marquardt damping of the level
    # The equality rows of each task whose Jacobian varies with the configuration (the tasks
    # the singular damping examines; joint-space tasks have no singularity).
    tasks: tuple[slice, ...] = ()

    @property
    def empty(self) -> bool:
        return self.A.shape[0] == 0 and self.C.shape[0] == 0


@dataclass
class LevelInfo:
    """How one level was solved: ``"closed_form"``, ``"qp"``, ``"qp_failed"`` or ``"empty"``.

    ``rank`` is the rank of the level's equality rows on the free space the levels above
    leave it: the number of directions it freezes for the levels below (the last level
    freezes none, and reports its rank all the same; 0 for a level of inequalities only).
    ``sigma_min`` is the smallest singular value of the level's weighted rows projected on
    its free space, divided by its largest row cost (the quantity
    :class:`~wbik.cascade.smoothing.Smoothing` compares with its threshold; ``None`` where
    it was not computed: the hard level, a level without equality rows, smoothing off);
    ``damping`` the damping that smoothing added to the level (units of its squared rows),
    ``trust_region`` whether its trust-region rule set that damping.
    """

    method: str
    qp_status: str = ""
    iterations: int = 0
    rank: int = 0
    sigma_min: float | None = None
    damping: float = 0.0
    trust_region: bool = False


@dataclass
class CascadeResult:
    x: np.ndarray
    levels: list[LevelInfo] = field(default_factory=list)
