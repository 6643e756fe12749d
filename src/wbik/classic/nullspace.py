r"""Null-space projection for redundant arms (Liégeois 1977): a secondary objective for free.

.. math:: \Delta q = -J_e^{\#} e + (I - J_e^{+} J_e)\, k\, \nabla h(q),

where :math:`J_e^{\#}` is the primary (damped or plain) inverse of the stacked error's Jacobian
(:mod:`wbik.classic.dls`) and :math:`I - J_e^{+} J_e = V_0 V_0^T` the orthogonal projector onto
the null space of :math:`J_e` (:math:`V_0`: right singular vectors of the singular values below
``rcond`` times the largest, and those beyond the row count). Since :math:`J_e (I - J_e^+ J_e)
= 0`, the secondary motion leaves the error unchanged to first order while it climbs :math:`h`:

``"joint_centering"`` (Liégeois)
    :math:`h(q) = -\tfrac12 \sum_i \big((q_i - \bar q_i)/(q_i^{max} - q_i^{min})\big)^2`,
    :math:`\bar q` the mid-range, over the limited chain joints (dimensionless; gradient in 1/rad
    or 1/m).
``"manipulability"`` (Yoshikawa)
    :math:`h(q) = w(q) = \sqrt{\det(J J^T)}` of the frame Jacobian (translation rows for a
    position target), with the analytic gradient of
    :func:`wbik.tasks.manipulability_task.manipulability_and_gradient`.
a callable
    ``objective(q) -> (h, grad)`` with ``grad`` over the robot's nv tangent coordinates.

The secondary motion perturbs the error at second order, :math:`O(\|k \nabla h\|^2)`, which
would keep the iteration from ever reaching a tight tolerance; its gain therefore fades as the
error vanishes, :math:`k \min(1, \|e\| / e_{fade})`, which keeps the quadratic convergence of
the primary step. Iterations stop at the tolerance; ``secondary_iterations`` more steps then
spend the redundancy on :math:`h` at full gain, each followed by one primary (Gauss-Newton)
correction, and the best point within the tolerance is returned.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.classic.base import JacobianIteration, Outcome, positive, svd
from wbik.classic.dls import DAMPING_RULES, damping_factor
from wbik.classic.target import Target
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

OBJECTIVES = ("joint_centering", "manipulability")


class NullSpaceIK(JacobianIteration):
    """Primary pose (or position) task and a secondary objective in its null space.

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts, clamp_limits, patience, max_step
        See :class:`~wbik.classic.base.JacobianIteration`.
    objective : {"joint_centering", "manipulability"} or callable
        Secondary objective :math:`h` to increase (see the module docstring).
    gain : float
        Secondary gain :math:`k` (units: rad per unit of :math:`\\nabla h`), default 0.1.
    damping, rule, epsilon, w0
        Primary inverse, as :class:`~wbik.classic.dls.DampedLeastSquaresIK` (default: the
        adaptive ``"singular_value"`` rule, exact pseudo-inverse away from singularities).
    rcond : float
        Relative threshold defining the null space.
    fade : float
        :math:`e_{fade}`: error norm below which the secondary gain fades (default 1e-2).
    secondary_iterations : int
        Extra iterations after convergence, spent on :math:`h` (default 0).
    """

    name = "nullspace"

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        objective: str | Callable[[np.ndarray], tuple[float, np.ndarray]] = "joint_centering",
        gain: float = 0.1,
        damping: float = 0.05,
        rule: str = "singular_value",
        epsilon: float = 0.05,
        w0: float = 1e-3,
        rcond: float = 1e-9,
        fade: float = 1e-2,
        secondary_iterations: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        if not callable(objective) and objective not in OBJECTIVES:
            raise InvalidInputError(
                f"objective must be one of {OBJECTIVES} or a callable, got {objective!r}"
            )
        if rule not in DAMPING_RULES:
            raise InvalidInputError(f"rule must be one of {DAMPING_RULES}, got {rule!r}")
        self.objective = objective
        self.gain = positive(gain, "gain", allow_zero=True)
        self.damping = positive(damping, "damping")
        self.rule = rule
        self.epsilon = positive(epsilon, "epsilon")
        self.w0 = positive(w0, "w0")
        self.rcond = positive(rcond, "rcond")
        self.fade = positive(fade, "fade")
        self.secondary_iterations = int(secondary_iterations)
        chain = self.chain
        lq = dict(zip(robot.limited_q.tolist(), zip(robot.lower, robot.upper)))
        # limited chain coordinates: (position in the chain columns, idx_q, mid, range)
        rows = [
            (i, j.idx_q, 0.5 * (lq[j.idx_q][0] + lq[j.idx_q][1]), lq[j.idx_q][1] - lq[j.idx_q][0])
            for i, j in enumerate(chain.joints)
            if j.nq == 1 and j.nv == 1 and j.idx_q in lq
        ]
        self._c_q = np.array([r[1] for r in rows], dtype=int)
        self._c_mid = np.array([r[2] for r in rows])
        self._c_range = np.array([r[3] for r in rows])
        # column of each chain joint among the chain columns (1-DoF joints only matter here)
        offsets = np.cumsum([0] + [j.nv for j in chain.joints])
        self._c_col = np.array([offsets[r[0]] for r in rows], dtype=int)

    # ------------------------------------------------------------------ objectives
    def secondary(self, q: np.ndarray, rows: str = "all") -> tuple[float, np.ndarray]:
        """``(h, grad)`` of the secondary objective, ``grad`` over the chain columns."""
        chain = self.chain
        if callable(self.objective):
            h, g = self.objective(q)
            g = np.asarray(g, dtype=float)
            if g.shape != (self.robot.nv,):
                raise InvalidInputError(f"objective gradient must have shape ({self.robot.nv},)")
            return float(h), g[chain.cols]
        if self.objective == "joint_centering":
            z = (q[self._c_q] - self._c_mid) / self._c_range
            grad = np.zeros(chain.n)
            grad[self._c_col] = -z / self._c_range
            return float(-0.5 * z @ z), grad
        from wbik.configuration import Configuration
        from wbik.tasks.manipulability_task import manipulability_and_gradient

        conf = Configuration(self.robot, q)
        joints = [j.name for j in chain.joints]
        w, g = manipulability_and_gradient(
            conf, chain.fid, rows, reference=pin.LOCAL_WORLD_ALIGNED, joints=joints
        )
        return float(w), g[chain.cols]

    def projector(self, J: np.ndarray) -> np.ndarray:
        """Orthogonal projector :math:`I - J^+ J` (n, n) onto the null space of ``J``."""
        _, s, Vt_full = np.linalg.svd(J, full_matrices=True)
        rank = int(np.count_nonzero(s > self.rcond * (s[0] if s.size else 0.0)))
        V0 = Vt_full[rank:].T
        return V0 @ V0.T

    def step(self, J: np.ndarray, e: np.ndarray, q: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        gain = self.gain * min(1.0, float(np.linalg.norm(e)) / self.fade)
        return self.full_step(J, e, q, info, gain)

    def full_step(
        self, J: np.ndarray, e: np.ndarray, q: np.ndarray, info: dict[str, Any], gain: float
    ) -> np.ndarray:
        r""":math:`-J^{\#} e + (I - J^+ J)\, k \nabla h(q)` with secondary gain ``gain``."""
        U, s, Vt = svd(J)
        lam = damping_factor(s, self.rule, self.damping, self.epsilon, self.w0)
        denom = s * s + lam * lam
        gains = np.divide(s, denom, out=np.zeros_like(s), where=denom > 0)
        primary = -(Vt.T @ (gains * (U.T @ e)))
        if gain == 0.0:
            return primary
        h, grad = self.secondary(q, "all" if e.size == 6 else "translation")
        info["objective"] = h
        return primary + gain * (self.projector(J) @ grad)

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        q, status, history, info = super()._solve(target, q0)
        if status == "converged" and self.secondary_iterations and self.gain > 0:
            chain = self.chain
            rows = "all" if target.is_pose else "translation"
            best, best_h = q, self.secondary(q, rows)[0]
            for _ in range(self.secondary_iterations):
                e, J = chain.error_and_jacobian(q, target)
                q = chain.integrate(q, self.full_step(J, e, q, info, self.gain))
                if self.clamp_limits:
                    chain.clamp(q)
                e, J = chain.error_and_jacobian(q, target)  # one primary correction
                q = chain.integrate(q, self.full_step(J, e, q, info, 0.0))
                if self.clamp_limits:
                    chain.clamp(q)
                ep, er = chain.errors(q, target)
                history.append((ep, er))
                h = self.secondary(q, rows)[0]
                if max(ep, er) <= self.tolerance and h > best_h:
                    best, best_h = q.copy(), h
            q = best
        rows = "translation" if not target.is_pose else "all"
        info["objective"] = self.secondary(q, rows)[0]
        return q, status, history, info
