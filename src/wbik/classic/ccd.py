r"""Cyclic coordinate descent (Wang and Chen 1991), the animation workhorse, on a Pinocchio chain.

One sweep visits the chain's joints from the tip to the root and moves each one alone to bring
the end-effector point :math:`p` closest to the target :math:`t`:

revolute joint (axis :math:`a`, origin :math:`o`, world)
    with :math:`u = p - o` and :math:`v = t - o` projected on the plane normal to :math:`a`
    (:math:`u_\perp = u - (a\cdot u) a`), the best rotation is
    :math:`\theta = \operatorname{atan2}(a \cdot (u_\perp \times v_\perp),\ u_\perp \cdot v_\perp)`
    [rad], clipped into the joint limits, and :math:`p \leftarrow o + R(a, \theta) u`;
prismatic joint
    :math:`d = a \cdot (t - p)` [m], clipped, and :math:`p \leftarrow p + d a`.

Joints nearer the root do not move when a joint moves, so one forward kinematics per sweep gives
every axis; :math:`p` is updated in closed form in between. Position targets only: a pose
target's translation is used. Each joint respects its limits (the clip is exact for CCD,
which optimises one joint at a time). Continuous joints (cos, sin) move by their angle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.classic.base import IKMethod, Outcome, Stagnation
from wbik.classic.target import Target

if TYPE_CHECKING:
    from wbik.robot import Robot


def cross(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``a x u`` for a (3,) ``a`` and a (3,) or (k, 3) ``u`` (np.cross costs ~20 us a call)."""
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    return np.stack([a[1] * z - a[2] * y, a[2] * x - a[0] * z, a[0] * y - a[1] * x], axis=-1)


def rotate(axis: np.ndarray, angle: float, u: np.ndarray) -> np.ndarray:
    """Rodrigues: ``u`` (3,) or (k, 3) rotated by ``angle`` [rad] about the unit ``axis``."""
    c, s = np.cos(angle), np.sin(angle)
    return u * c + cross(axis, u) * s + np.multiply.outer(u @ axis, axis) * (1.0 - c)


class CCDIK(IKMethod):
    """Cyclic coordinate descent on the chain of ``frame`` (position targets).

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts
        See :class:`~wbik.classic.base.IKMethod`; an iteration is one sweep. Default cap: 500.
    patience : int
        Stagnation: stop after this many sweeps without a relative decrease of 1e-3.
    """

    name = "ccd"
    solves_pose = False

    def __init__(
        self, robot: Robot, frame: str | None = None, *, patience: int = 50, **kwargs: Any
    ) -> None:
        kwargs.setdefault("max_iterations", 500)
        super().__init__(robot, frame, **kwargs)
        self.chain.require_one_dof("CCD", ("revolute", "continuous", "prismatic"))
        self.patience = int(patience)
        self._reversed = list(reversed(self.chain.joints))

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        chain, model, data = self.chain, self.chain.model, self.chain.data
        t = target.position
        q = chain.clamp(q0.copy())
        history = []
        stagnation = Stagnation(self.patience)
        status = "max_iterations"
        for k in range(self.max_iterations + 1):
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacement(model, data, chain.fid)
            p = data.oMf[chain.fid].translation.copy()
            err = float(np.linalg.norm(p - t))
            history.append((err, 0.0))
            if err <= self.tolerance:
                status = "converged"
                break
            if k == self.max_iterations:
                break
            if stagnation(err):
                status = "stagnated"
                break
            for joint in self._reversed:
                oMi = data.oMi[joint.jid]
                a = oMi.rotation @ joint.axis
                value = chain.angle(q, joint)
                if joint.kind == "prismatic":
                    new = float(np.clip(value + a @ (t - p), joint.lower, joint.upper))
                    p = p + (new - value) * a
                else:
                    o = oMi.translation
                    u, v = p - o, t - o
                    u_perp = u - (a @ u) * a
                    v_perp = v - (a @ v) * a
                    if u_perp @ u_perp < 1e-24 or v_perp @ v_perp < 1e-24:
                        continue  # the point is on the axis: this joint cannot move it
                    theta = float(np.arctan2(cross(a, u_perp) @ v_perp, u_perp @ v_perp))
                    new = float(np.clip(value + theta, joint.lower, joint.upper))
                    p = o + rotate(a, new - value, u)
                chain.set_angle(q, joint, new)
        return q, status, history, {}
