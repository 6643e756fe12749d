"""How much each level of the cascade is damped, so that strict priorities move smoothly.

Three rules, each zero where it is not needed (``docs/smoothing.md`` derives and measures them;
``benchmarks/smoothness.py`` gives the figures). For a task level k (never the hard level 0),
with ``W_k A_k`` its weighted rows projected on the free space the levels above leave,
``sigma`` their smallest singular value, ``w`` the level's largest row cost and ``r`` its
weighted residual at the start of the level (``W_k (b_k - A_k x_{k-1})``):

1. **Singular damping** (Nakamura and Hanafusa's singularity-robust inverse, with a
   Levenberg-Marquardt scale): with ``s = sigma / w`` and ``f = max(0, 1 - (s / eps)^2)``,
   the level's least squares gets ``w^2 f max(eps^2, |r / w|^2)`` of damping. Far from a
   singularity (``s >= eps``) it is zero and the step is exactly the undamped one; at a
   singularity it bounds the step, also for a target out of reach.
2. **Null-space damping**: the free space a near-singular level leaves turns quickly with the
   configuration, and a level below it that steps across it at full speed hops between
   opposite velocity limits. Each level below gets ``mu F |r / w|^2`` more (Levenberg-
   Marquardt's damping, scaled by ``F``, the largest ``f`` of the task levels above).
3. **Trust region**: when a level's damped step leaves the joint box, its damping is raised
   to the least value that brings it back inside (coordinates already on a bound excepted),
   instead of letting the QP jump between vertices of the box; the level's QP runs only if
   that step still violates a bound or an inequality row, with that damping.

Everything a rule adds is proximal (towards the levels above's optimum) and lies in the level's
own row space, so a lower level never degrades a higher one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from wbik._checks import check_number
from wbik.cascade.records import RANK_RTOL
from wbik.exceptions import InvalidInputError

_ALL = np.logical_and.reduce


@dataclass(frozen=True)
class Smoothing:
    """The damping rules of the module docstring.

    Parameters
    ----------
    threshold : float
        ``eps``: a level is near a singularity when the smallest singular value of its
        projected weighted rows, divided by its largest row cost, is below it (m/rad for
        position rows, rad/rad for orientation rows). 0 turns rules 1 and 2 off. 0.1 by
        default (0.05 before 2026-12-24 left TALOS's wrist in a growing two-step oscillation
        at s = 0.07, ``docs/smoothing.md``).
    null_space : float
        ``mu`` of rule 2 (dimensionless). 0 turns it off.
    trust_region : {"after_reversal", "always", "never"}
        When rule 3 applies. ``"after_reversal"`` (default): from a step whose answer would
        reverse a joint (:func:`reversed_between_bounds`: its velocity changes sign by half
        its box's width or more, on a bound before or after; the signature of the box QP
        hopping between vertices), which is solved again with rule 3, until ``release``
        steps in a row in which every level's step fits the box; elsewhere a saturated level
        gets its exact box QP, which moves the unsaturated joints at full speed (rule 3 slows
        the whole level down with its damping).
        ``"always"``: every saturated level; ``"never"``: rule 3 off.
    release : int
        With ``"after_reversal"``: rule 3 turns off after this many steps in a row in which
        no level needed it (and on again at the next reversal).
    """

    threshold: float = 0.1
    null_space: float = 100.0
    trust_region: Literal["after_reversal", "always", "never"] = "after_reversal"
    release: int = 25

    def __post_init__(self) -> None:
        check_number(self.threshold, "Smoothing: threshold", minimum=0.0)
        check_number(self.null_space, "Smoothing: null_space", minimum=0.0)
        if isinstance(self.release, bool) or not isinstance(self.release, int) or self.release < 1:
            raise InvalidInputError(f"Smoothing: release must be an int >= 1, got {self.release!r}")
        if self.trust_region not in ("after_reversal", "always", "never"):
            raise InvalidInputError(
                "Smoothing: trust_region must be 'after_reversal', 'always' or 'never', "
                f"got {self.trust_region!r}"
            )

    @classmethod
    def off(cls) -> Smoothing:
        """No rule: the undamped cascade (each saturated level's exact box QP)."""
        return cls(threshold=0.0, null_space=0.0, trust_region="never")

    @property
    def enabled(self) -> bool:
        """Whether any rule is on."""
        return self.threshold > 0.0 or self.trust_region != "never"

    def singular_factor(self, sigma: float, w: float) -> float:
        """``f`` of rule 1 for the smallest singular value ``sigma`` and largest cost ``w``."""
        if self.threshold <= 0.0 or w <= 0.0:
            return 0.0
        s = sigma / (w * self.threshold)
        return 1.0 - s * s if s < 1.0 else 0.0

    def damping(self, f: float, above: float, r2: float, w: float) -> float:
        """Rules 1 and 2: the damping added to a level (units of its squared rows).

        ``f`` the level's own singular factor, ``above`` the largest of the levels above,
        ``r2`` the squared norm of its weighted residual, ``w`` its largest row cost.
        """
        if w <= 0.0:
            return 0.0
        scaled = r2 / (w * w)
        eps2 = self.threshold * self.threshold
        return w * w * (f * max(eps2, scaled) + self.null_space * above * scaled)


#: A reversal (smoothing rule 3's trigger): a joint's velocity changes sign by at least this
#: share of its box's width ``ub - lb`` and is on a bound before or after. 1 would be only
#: bound to bound; a half also catches the box QP swinging a joint from one bound to well
#: past zero, the first hop of its vertex hopping (the Panda on the shelf, issue #18).
REVERSAL_SWING = 0.5


def reversed_between_bounds(
    dq: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    dq_prev: np.ndarray,
    lb_prev: np.ndarray,
    ub_prev: np.ndarray,
    swing: float = REVERSAL_SWING,
) -> bool:
    """Whether a coordinate reversed in a step: it changed sign by at least
    ``swing * (ub - lb)`` (:data:`REVERSAL_SWING`), on one of its bounds (``lb, ub`` this
    step's box, ``lb_prev, ub_prev`` the previous step's) before or after."""
    f = np.flatnonzero(dq * dq_prev < 0.0)  # first the few coordinates that changed sign
    if not f.size:
        return False
    x, lo, hi, xp, lop, hip = dq[f], lb[f], ub[f], dq_prev[f], lb_prev[f], ub_prev[f]
    # (an infinite bound is never reached by a finite x, nor an infinite width swung across)
    keep = 1.0 - 1e-9  # "on its bound": within 1e-9 of it (x = 0 is always inside)
    with np.errstate(invalid="ignore"):
        at = (x >= hi * keep) | (x <= lo * keep) | (xp >= hip * keep) | (xp <= lop * keep)
        wide = np.abs(x - xp) >= swing * (hi - lo)
    return bool(np.any(at & wide))


def task_sigma(C: np.ndarray, ref: float) -> float | None:
    """The smallest singular value of a task's projected rows ``C`` (m, r) among those above
    ``RANK_RTOL * ref`` (``ref``: the largest entry of its unprojected rows); smaller ones are
    directions the levels above pin down, where the task has no authority, not a singularity.
    ``None`` when none is."""
    m, r = C.shape
    G = C @ C.T if m <= r else C.T @ C
    if not G.size:
        return None
    floor = (RANK_RTOL * ref) ** 2
    g = np.linalg.eigvalsh(G)
    kept = g[g > floor]
    return float(np.sqrt(kept[0])) if kept.size else None


class LevelSpectrum:
    """A level's rows in an orthonormal basis ``B`` (n, r) of their projected row space.

    The damped step for damping ``lam`` is ``B (C^T C + lam I)^-1 C^T r`` with ``C = W A B``,
    evaluated through the eigenvectors of ``C^T C`` so that many values of ``lam`` cost one
    product each. ``C``'s rows of one task give that task's projected singular values.
    """

    def __init__(self, B: np.ndarray, WA: np.ndarray, r: np.ndarray):
        self.B, self.r = B, r
        self.C = C = WA @ B
        g, V = np.linalg.eigh(C.T @ C)
        self.g = np.maximum(g, 0.0)
        self.BV = B @ V
        self.c = V.T @ (C.T @ r)

    def step(self, lam: float) -> np.ndarray:
        return self.BV @ (self.c / (self.g + lam))

    def steps(self, lams: np.ndarray) -> np.ndarray:
        """The steps (n, len(lams)) for each damping."""
        return self.BV @ (self.c[:, None] / (self.g[:, None] + lams[None, :]))


def fit_in_box(
    spectrum: LevelSpectrum,
    lam0: float,
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> float:
    """Rule 3: the least damping ``lam >= lam0`` whose step keeps ``x + step`` in the box
    (and ``lo <= C (x + step) <= hi`` for ``rows = (C, lo, hi)``, the levels above's rows).

    Coordinates and rows with no room in the direction the undamped step pushes them
    (already on a bound) are left to the QP. The extra damping is bracketed by powers of ten
    from ``1e-8`` times the level's scale, then narrowed by geometric bisection to 1e-12
    relative, keeping the feasible end; ``src/native/closed_form.cpp`` runs the same search.
    """
    G = None if rows is None or not rows[0].shape[0] else rows[0]
    room_hi = ub - x
    room_lo = lb - x
    if G is not None:
        c = G @ x
        room_hi = np.concatenate([room_hi, rows[2] - c])  # type: ignore[index]
        room_lo = np.concatenate([room_lo, rows[1] - c])  # type: ignore[index]

    def moves(s: np.ndarray) -> np.ndarray:
        return s if G is None else np.concatenate([s, G @ s])

    s0 = moves(spectrum.step(lam0))
    free = ~(((s0 > 0) & (room_hi <= 1e-12)) | ((s0 < 0) & (room_lo >= -1e-12)))
    hi_room, lo_room = room_hi[free], room_lo[free]

    def feasible(extra: float) -> bool:
        m = moves(spectrum.step(lam0 + extra))[free]
        return bool(_ALL(m <= hi_room) and _ALL(m >= lo_room))

    if feasible(0.0):
        return lam0
    scale = max(float(spectrum.g.max(initial=0.0)), lam0, 1e-12)
    hi, lo, decades = 1e-8 * scale, 0.0, 0
    while not feasible(hi):
        # Up to 1e4 * scale, counted: comparing hi with 1e4 * scale would let rounding add a
        # decade on one side of the native/NumPy pair and not the other.
        if decades == 12:
            return lam0 + hi
        lo, hi, decades = hi, 10.0 * hi, decades + 1
    for _ in range(100):
        if hi - lo <= 1e-12 * hi:
            break
        mid = np.sqrt(lo * hi) if lo > 0.0 else 0.5 * hi
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return lam0 + hi
