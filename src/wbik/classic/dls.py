r"""Damped least squares (Wampler 1986; Nakamura and Hanafusa 1986): a bounded step everywhere.

Each iteration minimises :math:`\|J_e \Delta q + e\|^2 + \lambda^2 \|\Delta q\|^2`:

.. math:: \Delta q = -J_e^T (J_e J_e^T + \lambda^2 I)^{-1} e
          = -\sum_i \frac{\sigma_i}{\sigma_i^2 + \lambda^2}\, v_i u_i^T e,

so that every singular direction gains at most :math:`1/(2\lambda)` and
:math:`\|\Delta q\| \le \|e\| / (2\lambda)` whatever the configuration (the pseudo-inverse
gains :math:`1/\sigma_i`, unbounded at a singularity). The price is a bias: far from
singularities a fixed :math:`\lambda` slows convergence. The adaptive rules switch the damping
on only near a singularity:

``"singular_value"`` (Maciejewski and Klein 1988; Chiaverini 1997)
    :math:`\lambda^2 = (1 - (\sigma_{min}/\varepsilon)^2)\,\lambda_{max}^2` when
    :math:`\sigma_{min} < \varepsilon`, else 0.
``"manipulability"`` (Nakamura and Hanafusa 1986)
    :math:`\lambda = \lambda_{max} (1 - w/w_0)^2` when :math:`w < w_0`, else 0, with
    Yoshikawa's :math:`w = \prod_i \sigma_i = \sqrt{\det J_e J_e^T}`.

Units: :math:`\lambda` has the units of the singular values (m/rad on translation rows, 1 on
rotation rows); :math:`\varepsilon` likewise; :math:`w_0` those of :math:`w`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.classic.base import JacobianIteration, positive, svd
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

DAMPING_RULES = ("fixed", "singular_value", "manipulability")


def damping_factor(s: np.ndarray, rule: str, damping: float, epsilon: float, w0: float) -> float:
    """The damping :math:`\\lambda` of ``rule`` for singular values ``s`` (descending)."""
    if rule == "fixed":
        return damping
    if rule == "singular_value":
        smin = float(s[-1]) if s.size else 0.0
        if smin >= epsilon:
            return 0.0
        return float(np.sqrt(1.0 - (smin / epsilon) ** 2)) * damping
    w = float(np.prod(s))
    return damping * (1.0 - w / w0) ** 2 if w < w0 else 0.0


class DampedLeastSquaresIK(JacobianIteration):
    """Damped least squares IK, fixed or adaptive damping.

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts, clamp_limits, patience, max_step
        See :class:`~wbik.classic.base.JacobianIteration`.
    damping : float
        :math:`\\lambda` (``"fixed"``) or :math:`\\lambda_{max}` (adaptive rules), default 0.05.
    rule : {"fixed", "singular_value", "manipulability"}
        How :math:`\\lambda` is chosen at each iteration.
    epsilon : float
        Singular-value threshold of ``"singular_value"``, default 0.05.
    w0 : float
        Manipulability threshold of ``"manipulability"``, default 1e-3.
    gain : float
        Step length (1: the full damped step).
    """

    name = "dls"

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        damping: float = 0.05,
        rule: str = "fixed",
        epsilon: float = 0.05,
        w0: float = 1e-3,
        gain: float = 1.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        if rule not in DAMPING_RULES:
            raise InvalidInputError(f"rule must be one of {DAMPING_RULES}, got {rule!r}")
        self.rule = rule
        self.damping = positive(damping, "damping")
        self.epsilon = positive(epsilon, "epsilon")
        self.w0 = positive(w0, "w0")
        self.gain = positive(gain, "gain")
        if rule != "fixed":
            self.name = f"dls-{'sigma' if rule == 'singular_value' else 'manip'}"

    def step(self, J: np.ndarray, e: np.ndarray, q: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        U, s, Vt = svd(J)
        lam = damping_factor(s, self.rule, self.damping, self.epsilon, self.w0)
        info["lambda"] = lam
        denom = s * s + lam * lam
        gains = np.divide(s, denom, out=np.zeros_like(s), where=denom > 0)
        return -self.gain * (Vt.T @ (gains * (U.T @ e)))
