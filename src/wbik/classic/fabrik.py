r"""FABRIK (Aristidou and Lasenby 2011) on joint positions, mapped back to joint angles.

The chain is seen as points :math:`x_0, \dots, x_m` (the distinct joint origins, base to tip;
joints sharing an origin form one multi-axis group) and the end-effector point
:math:`x_{m+1}`, with constant distances :math:`d_k = \|x_{k+1} - x_k\|` (a point is fixed in
the body of the joints before it, which rotate about axes through the point before it).

One iteration:

1. *backward reaching* from the target :math:`t`: :math:`x'_{m+1} = t`, then
   :math:`x'_k = x'_{k+1} + d_k\, (x_k - x'_{k+1}) / \|x_k - x'_{k+1}\|`;
2. *forward reaching* from the fixed base: :math:`x''_0 = x_0`,
   :math:`x''_{k+1} = x''_k + d_k\, (x'_{k+1} - x''_k) / \|x'_{k+1} - x''_k\|`;
3. *map back to joint angles*, group by group from the base: the joints of group :math:`k`
   turn about their axes (through :math:`x_k`) to bring the points below it onto their
   FABRIK positions in the least-squares sense. For one hinge the best angle is closed-form,
   :math:`\theta = \operatorname{atan2}(\sum_j w_j\, a \cdot (u_{j\perp} \times
   v_{j\perp}),\ \sum_j w_j\, u_{j\perp} \cdot v_{j\perp})` with :math:`u_j = x_j - x_k`,
   :math:`v_j = x''_j - x_k` projected normal to the axis :math:`a` (the end effector weighs as
   much as all other points); a multi-axis group takes a few such passes. Angles are clipped
   into the joint limits, and forward kinematics then gives the real points for the next
   iteration.

Fitting every point below (rather than only the next one) is what makes the map converge on
arms with offsets: aiming only the next point left FABRIK stuck far from the target on the
Panda. The result is always a valid configuration; FABRIK's points serve only as goals.
Revolute and continuous joints only (a prismatic joint changes the distances FABRIK relies
on). Position targets only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.classic.base import IKMethod, Outcome, Stagnation
from wbik.classic.ccd import cross, rotate
from wbik.classic.target import Target

if TYPE_CHECKING:
    from wbik.robot import Robot

#: Joint origins closer than this [m] belong to one group.
_SAME_POINT = 1e-9


class FABRIKIK(IKMethod):
    """FABRIK with hinge constraints on the chain of ``frame`` (position targets).

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts
        See :class:`~wbik.classic.base.IKMethod`; an iteration is one backward-forward pass.
        Default cap: 500.
    group_passes : int
        Passes over the joints of a multi-axis group when fitting one point (default 3).
    patience : int
        Stagnation: stop after this many iterations without a relative decrease of 1e-3.
    """

    name = "fabrik"
    solves_pose = False

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        group_passes: int = 3,
        patience: int = 50,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("max_iterations", 500)
        super().__init__(robot, frame, **kwargs)
        self.chain.require_one_dof("FABRIK", ("revolute", "continuous"))
        self.group_passes = int(group_passes)
        self.patience = int(patience)
        chain = self.chain
        data = chain.data
        pin.forwardKinematics(chain.model, data, robot.q_ref)
        pin.updateFramePlacement(chain.model, data, chain.fid)
        groups: list[list] = []
        for joint in chain.joints:
            o = data.oMi[joint.jid].translation
            if groups and np.linalg.norm(o - data.oMi[groups[-1][0].jid].translation) < _SAME_POINT:
                groups[-1].append(joint)
            else:
                groups.append([joint])
        self.groups = groups
        m = len(groups)
        # point weights per group fit: the points below, the end effector as heavy as the rest
        self._weights = []
        for k in range(m):
            w = np.ones(m - k)
            w[-1] = max(m - k - 1, 1)
            self._weights.append(w / w.sum())

    def _points(self, q: np.ndarray) -> np.ndarray:
        """Group origins and the end-effector point (m + 2, 3) at ``q`` (runs FK)."""
        chain = self.chain
        pin.forwardKinematics(chain.model, chain.data, q)
        pin.updateFramePlacement(chain.model, chain.data, chain.fid)
        pts = [chain.data.oMi[g[0].jid].translation for g in self.groups]
        pts.append(chain.data.oMf[chain.fid].translation)
        return np.array(pts)

    def _fit_group(self, q: np.ndarray, k: int, goal: np.ndarray) -> None:
        r"""Turn group ``k``'s joints to bring the points below it onto ``goal`` (least squares).

        A rotation by :math:`\theta` about axis :math:`a` through :math:`o` moves every point
        below rigidly; the angle minimising :math:`\sum_j w_j \|x_j(\theta) - g_j\|^2` is
        :math:`\operatorname{atan2}(\sum_j w_j\, a\cdot(u_{j\perp} \times v_{j\perp}),
        \sum_j w_j\, u_{j\perp}\cdot v_{j\perp})` with :math:`u_j = x_j - o`,
        :math:`v_j = g_j - o` (weights: the end effector counts as much as all the others).
        """
        chain = self.chain
        data = chain.data
        group = self.groups[k]
        passes = 1 if len(group) == 1 else self.group_passes
        w = self._weights[k]
        for _ in range(passes):
            pts = self._points(q)[k + 1 :]
            o = data.oMi[group[0].jid].translation.copy()
            for joint in reversed(group):
                a = data.oMi[joint.jid].rotation @ joint.axis
                U, V = pts - o, goal - o
                Up = U - np.outer(U @ a, a)
                Vp = V - np.outer(V @ a, a)
                sin = float(w @ (cross(a, Up) * Vp).sum(axis=1))  # a . (Up x Vp)
                cos = float(w @ (Up * Vp).sum(axis=1))
                if abs(sin) + abs(cos) < 1e-24:
                    continue  # no point below moves with this joint
                value = chain.angle(q, joint)
                new = float(np.clip(value + np.arctan2(sin, cos), joint.lower, joint.upper))
                chain.set_angle(q, joint, new)
                # the points below turn with the joint; the axes of the joints above in the
                # group do not (they are nearer the root)
                pts = o + rotate(a, new - value, U)

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        t = target.position
        q = self.chain.clamp(q0.copy())
        x = self._points(q)
        d = np.linalg.norm(np.diff(x, axis=0), axis=1)
        history = []
        stagnation = Stagnation(self.patience)
        status = "max_iterations"
        m = len(self.groups)
        for it in range(self.max_iterations + 1):
            err = float(np.linalg.norm(x[-1] - t))
            history.append((err, 0.0))
            if err <= self.tolerance:
                status = "converged"
                break
            if it == self.max_iterations:
                break
            if stagnation(err):
                status = "stagnated"
                break
            # 1. backward reaching (unconstrained points, from the target)
            xb = x.copy()
            xb[-1] = t
            for k in range(m - 1, -1, -1):
                r = x[k] - xb[k + 1]
                nr = np.linalg.norm(r)
                xb[k] = xb[k + 1] + (d[k] / nr) * r if nr > 1e-15 else x[k]
            # 2. forward reaching from the fixed base (unconstrained points) ...
            xf = xb.copy()
            xf[0] = x[0]
            for k in range(m):
                r = xb[k + 1] - xf[k]
                nr = np.linalg.norm(r)
                xf[k + 1] = xf[k] + (d[k] / nr) * r if nr > 1e-15 else xb[k + 1]
            # 3. ... mapped to joint angles, group by group from the base
            for k in range(m):
                self._fit_group(q, k, xf[k + 1 :])
            x = self._points(q)
        return q, status, history, {"groups": [[j.name for j in g] for g in self.groups]}
