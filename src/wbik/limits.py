"""Hard box limits on the displacement dq = v dt (level 0, holding at every level).

Joint position limits (Pinocchio's URDF limits, only on 1-DoF non-base joints):

    max(q_min - q, -v_max dt) <= dq <= min(q_max - q, v_max dt)

clipped so that ``lower <= 0 <= upper``: from a start outside the limits only motion back
inside is allowed, and ``dq = 0`` is always feasible. Velocity limits apply to every tangent
coordinate that has one (the base only where the robot file gives base limits). Acceleration
limits bound the change from the previous step's velocity; where they cannot be met together
with the position limits, the position limits win and the coordinate is reported.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from wbik.exceptions import InvalidInputError
from wbik.violations import Violation, ViolationKind

if TYPE_CHECKING:
    from wbik.configuration import Configuration

#: A coordinate counts as "outside its limit" beyond this (rad or m): below it, rounding.
OUTSIDE_TOL = 1e-12
_MAX, _MIN = np.maximum.reduce, np.minimum.reduce


class JointLimits:
    """Position limits of the robot's limited joints, as bounds on dq [rad or m].

    Parameters
    ----------
    margin : float
        Keep q this far inside each limit (rad or m), default 0.
    """

    name = "joint_position_limits"

    def __init__(self, margin: float = 0.0) -> None:
        if not np.isfinite(margin) or margin < 0:
            raise InvalidInputError("JointLimits: margin must be finite and >= 0")
        self.margin = float(margin)

    def apply(
        self,
        configuration: Configuration,
        dt: float,
        lb: np.ndarray,
        ub: np.ndarray,
        v_prev: np.ndarray | None,
        report: list[Violation],
    ) -> None:
        """Narrow the box ``lb <= dq <= ub`` (in place, per velocity coordinate) to these limits for a step of ``dt`` seconds."""
        _intersect_position_bounds(configuration, self.margin, lb, ub, report)


def _intersect_position_bounds(
    configuration: Configuration,
    margin: float,
    lb: np.ndarray,
    ub: np.ndarray,
    report: list[Violation],
) -> None:
    """Intersect ``[lb, ub]`` with the position bounds, clipped so that they admit dq = 0."""
    r = configuration.robot
    if not r.limited_q.size:
        return
    q = configuration.q[r.limited_q_index]
    lo = r.lower - q
    hi = r.upper - q
    if margin:
        lo += margin
        hi -= margin
    if _MAX(lo) > OUTSIDE_TOL or _MIN(hi) < -OUTSIDE_TOL:
        outside = (lo > OUTSIDE_TOL) | (hi < -OUTSIDE_TOL)
        names = r.model.names
        for i in np.flatnonzero(outside):
            jid = next(
                j for j in range(1, r.model.njoints) if r.model.joints[j].idx_q == r.limited_q[i]
            )
            report.append(Violation(ViolationKind.START_OUTSIDE, f"joint limit {names[jid]}"))
    idx = r.limited_v_index
    np.minimum(lo, 0.0, out=lo)
    np.maximum(hi, 0.0, out=hi)
    if isinstance(idx, slice):  # views: intersect in place
        np.maximum(lb[idx], lo, out=lb[idx])
        np.minimum(ub[idx], hi, out=ub[idx])
    else:
        lb[idx] = np.maximum(lb[idx], lo)
        ub[idx] = np.minimum(ub[idx], hi)


def default_pair(limits: Sequence[Any]) -> tuple[JointLimits, VelocityLimits] | None:
    """The two limits when ``limits`` are one :class:`JointLimits` and one
    :class:`VelocityLimits` (the default pair, any order), else ``None``."""
    if len(limits) != 2:
        return None
    kinds = {type(lim): lim for lim in limits}
    if set(kinds) != {JointLimits, VelocityLimits}:
        return None
    return kinds[JointLimits], kinds[VelocityLimits]


def write_default_pair(
    configuration: Configuration,
    dt: float,
    pair: tuple[JointLimits, VelocityLimits],
    lb: np.ndarray,
    ub: np.ndarray,
    report: list[Violation],
) -> None:
    """``lb``, ``ub`` of the default pair in one pass: the velocity bounds written
    (:meth:`VelocityLimits.bound`), then the position bounds intersected
    (:meth:`JointLimits.apply`): what the two ``apply`` give from an unbounded box, by the
    same writers."""
    position, velocity = pair
    velocity.bound(configuration, dt, out=ub)
    np.negative(ub, out=lb)
    position.apply(configuration, dt, lb, ub, None, report)


class VelocityLimits:
    """``|v_i| <= scale * v_max,i`` for every tangent coordinate with a finite limit [rad/s, m/s]."""

    name = "velocity_limits"

    def __init__(self, scale: float = 1.0) -> None:
        if not np.isfinite(scale) or scale <= 0:
            raise InvalidInputError("VelocityLimits: scale must be > 0")
        self.scale = float(scale)

    def bound(
        self, configuration: Configuration, dt: float, out: np.ndarray | None = None
    ) -> np.ndarray:
        """``scale * v_max * dt`` (nv,): the bound on ``|dq|`` [rad or m] (``inf`` where a
        coordinate has no velocity limit), into ``out`` when given."""
        return np.multiply(configuration.robot.velocity_limit, self.scale * dt, out=out)

    def apply(
        self,
        configuration: Configuration,
        dt: float,
        lb: np.ndarray,
        ub: np.ndarray,
        v_prev: np.ndarray | None,
        report: list[Violation],
    ) -> None:
        """Narrow the box ``lb <= dq <= ub`` (in place, per velocity coordinate) to these limits for a step of ``dt`` seconds."""
        vmax = self.bound(configuration, dt)
        np.minimum(ub, vmax, out=ub)
        np.negative(vmax, out=vmax)
        np.maximum(lb, vmax, out=lb)


class AccelerationLimits:
    """``|v - v_prev| <= a_max dt`` per tangent coordinate [rad/s^2, m/s^2].

    Parameters
    ----------
    a_max : float or array (nv,)
        Acceleration limits; ``inf`` entries leave a coordinate free.
    """

    name = "acceleration_limits"

    def __init__(self, a_max: float | ArrayLike) -> None:
        a = np.asarray(a_max, dtype=float)
        if np.any(np.isnan(a)) or np.any(a <= 0):
            raise InvalidInputError("AccelerationLimits: a_max must be > 0")
        self.a_max = a

    def apply(
        self,
        configuration: Configuration,
        dt: float,
        lb: np.ndarray,
        ub: np.ndarray,
        v_prev: np.ndarray | None,
        report: list[Violation],
    ) -> None:
        """Narrow the box ``lb <= dq <= ub`` (in place, per velocity coordinate) to these limits for a step of ``dt`` seconds."""
        nv = configuration.model.nv
        a = np.broadcast_to(self.a_max, (nv,))
        if v_prev is None:
            return
        lo = (v_prev - a * dt) * dt
        hi = (v_prev + a * dt) * dt
        new_lb, new_ub = np.maximum(lb, lo), np.minimum(ub, hi)
        clash = new_lb > new_ub
        if np.any(clash):
            report.append(
                Violation(
                    ViolationKind.LIMITS_CLASH,
                    "acceleration limits",
                    detail=str(np.flatnonzero(clash).tolist()),
                )
            )
            new_lb[clash], new_ub[clash] = lb[clash], ub[clash]
        lb[:], ub[:] = new_lb, new_ub


def default_limits() -> list[JointLimits | VelocityLimits]:
    """Position and velocity limits, what every stack gets unless told otherwise."""
    return [JointLimits(), VelocityLimits()]
