r"""Closed-form IK of the planar two-link arm, both elbow branches.

For links of lengths :math:`l_1, l_2` [m] and a target :math:`(x, y)` in the arm's plane
(origin on the first axis), the cosine law gives the elbow angle

.. math:: \cos\theta_2 = \frac{x^2 + y^2 - l_1^2 - l_2^2}{2 l_1 l_2}, \qquad
          \theta_2 = \pm \arccos(\cos\theta_2),

and the shoulder angle :math:`\theta_1 = \operatorname{atan2}(y, x) -
\operatorname{atan2}(l_2 \sin\theta_2,\ l_1 + l_2 \cos\theta_2)` [rad]. The target is
*unreachable* when the cosine leaves :math:`[-1, 1]` (farther than :math:`l_1 + l_2` or nearer
than :math:`|l_1 - l_2|`); at :math:`\cos\theta_2 = \pm 1` (stretched or folded) both branches
coincide and the configuration is singular; at the origin with :math:`l_1 = l_2`,
:math:`\theta_1` is free (0 is returned, flagged singular).

:class:`Planar2LinkIK` reads :math:`l_1, l_2`, the plane and the joint-zero offsets from any
Pinocchio chain of two parallel revolute joints (such as ``Robot.from_dh`` of two rows with
:math:`\alpha = 0`), so its answers are joint values of that model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.classic.base import IKMethod, Outcome
from wbik.classic.chain import Chain
from wbik.classic.target import Target
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

#: Tolerance on the cosine law's |cos| - 1 [-]: within it the arm is stretched or folded
#: (theta2 below ~1.4e-5 rad from 0 or pi). Rounding in a target computed by forward
#: kinematics moves the cosine by ~1e-11 at full stretch, where it is ill-conditioned.
_EDGE = 1e-10


@dataclass
class Planar2LinkSolution:
    """One branch: joint angles [rad], elbow sign and flags."""

    theta1: float
    theta2: float
    elbow: str  # "up" (theta2 >= 0) or "down"
    singular: bool


def planar_2link(l1: float, l2: float, x: float, y: float) -> list[Planar2LinkSolution]:
    """Both branches for the target ``(x, y)`` [m], ``[]`` when it is unreachable.

    The list holds the ``elbow="up"`` (:math:`\\theta_2 \\ge 0`) branch then ``"down"``; at the
    workspace boundary both are the same configuration (flagged ``singular``).
    """
    for value, what in ((l1, "l1"), (l2, "l2"), (x, "x"), (y, "y")):
        if not np.isfinite(value):
            raise InvalidInputError(f"{what} must be finite, got {value!r}")
    if l1 <= 0 or l2 <= 0:
        raise InvalidInputError(f"link lengths must be > 0, got l1={l1}, l2={l2}")
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if abs(c2) > 1.0 + _EDGE:
        return []
    c2 = float(np.clip(c2, -1.0, 1.0))
    singular = abs(abs(c2) - 1.0) <= _EDGE
    out = []
    for sign, elbow in ((1.0, "up"), (-1.0, "down")):
        t2 = sign * float(np.arccos(c2))
        k1, k2 = l1 + l2 * np.cos(t2), l2 * np.sin(t2)
        at_origin = x * x + y * y < 1e-24
        t1 = 0.0 if at_origin else float(np.arctan2(y, x) - np.arctan2(k2, k1))
        out.append(Planar2LinkSolution(_wrap(t1), t2, elbow, singular or at_origin))
    return out


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


class Planar2LinkIK(IKMethod):
    """Closed-form IK of a two-revolute-joint planar chain (position targets).

    Parameters
    ----------
    robot : Robot
        A chain whose frame is moved by exactly two revolute joints with parallel axes.
    frame : str
        The end frame (default: the robot's first end effector).
    tolerance : float
        Success threshold [m].
    elbow : {"nearest", "up", "down"}
        Which branch :meth:`solve` returns: the one nearest ``q0`` (default) or a fixed one.
    """

    name = "planar-2link"
    solves_pose = False
    iterative = False

    def __init__(
        self, robot: Robot, frame: str | None = None, *, elbow: str = "nearest", **kwargs: Any
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        if elbow not in ("nearest", "up", "down"):
            raise InvalidInputError(f"elbow must be 'nearest', 'up' or 'down', got {elbow!r}")
        self.elbow = elbow
        chain = self.chain
        if len(chain.joints) != 2 or any(j.kind != "revolute" for j in chain.joints):
            raise InvalidInputError(
                f"Planar2LinkIK needs a chain of two revolute joints; frame {self.frame!r} has "
                f"{[(j.name, j.kind) for j in chain.joints]}"
            )
        # Geometry at q = 0: axes, plane basis, lengths and joint-zero offsets.
        q = robot.q_ref.copy()
        j1, j2 = chain.joints
        q[j1.idx_q] = q[j2.idx_q] = 0.0
        chain.pose(q)
        data = chain.data
        z1 = data.oMi[j1.jid].rotation @ j1.axis
        z2 = data.oMi[j2.jid].rotation @ j2.axis
        if abs(abs(z1 @ z2) - 1.0) > 1e-9:
            raise InvalidInputError("Planar2LinkIK: the two joint axes are not parallel")
        self._sign2 = float(np.sign(z1 @ z2))  # joint 2 turns the other way if anti-parallel
        o1 = data.oMi[j1.jid].translation
        p2 = data.oMi[j2.jid].translation
        pf = data.oMf[chain.fid].translation
        u = (p2 - o1) - ((p2 - o1) @ z1) * z1  # link 1 in the plane
        v = (pf - p2) - ((pf - p2) @ z1) * z1  # link 2 in the plane
        self.l1, self.l2 = float(np.linalg.norm(u)), float(np.linalg.norm(v))
        if self.l1 < 1e-9 or self.l2 < 1e-9:
            raise InvalidInputError("Planar2LinkIK: a link has zero length in the arm's plane")
        ex = u / self.l1
        ey = np.cross(z1, ex)
        self._origin, self._z, self._ex, self._ey = o1.copy(), z1, ex, ey
        self._height = float((pf - o1) @ z1)  # the plane the frame moves in
        self._offset2 = float(np.arctan2(v @ ey, v @ ex))  # link 2 relative to link 1 at q2 = 0

    def branches(self, target: Any) -> list[tuple[np.ndarray, Planar2LinkSolution]]:
        """Both branches as full configurations (from ``robot.q_ref``), ``[]`` if unreachable."""
        from wbik.classic.target import parse_target

        t = parse_target(target, "position").position
        r = t - self._origin
        if abs(r @ self._z - self._height) > 1e-9:
            return []  # off the plane the frame moves in
        x, y = float(r @ self._ex), float(r @ self._ey)
        out = []
        j1, j2 = self.chain.joints
        for sol in planar_2link(self.l1, self.l2, x, y):
            q = self.robot.q_ref.copy()
            # the model's angles: link 1 lies along ex at q1 = 0, link 2 at offset2 from it
            abs2 = sol.theta1 + sol.theta2  # absolute angle of link 2
            q[j1.idx_q] = _wrap(sol.theta1)
            q[j2.idx_q] = _wrap(self._sign2 * (abs2 - sol.theta1 - self._offset2))
            out.append((q, sol))
        return out

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        found = self.branches(target.position)
        if not found:
            return q0.copy(), "unreachable", [], {"branches": 0}
        if self.elbow == "nearest":
            q, sol = min(found, key=lambda b: float(np.linalg.norm(_wrap_vec(b[0] - q0))))
        else:
            q, sol = next(b for b in found if b[1].elbow == self.elbow)
        q = _with_chain(q0, q, self.chain)
        return (
            q,
            "singular" if sol.singular else "converged",
            [],
            {
                "branches": len(found),
                "elbow": sol.elbow,
            },
        )


def _wrap_vec(dq: np.ndarray) -> np.ndarray:
    return (dq + np.pi) % (2.0 * np.pi) - np.pi


def _with_chain(q0: np.ndarray, q: np.ndarray, chain: Chain) -> np.ndarray:
    out = q0.copy()
    for j in chain.joints:
        out[j.idx_q] = q[j.idx_q]
    return out
