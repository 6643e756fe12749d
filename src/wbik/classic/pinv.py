r"""Pseudo-inverse iteration: Whitney's resolved-rate control used as an IK solver.

Each iteration takes the Gauss-Newton step of the stacked error :math:`e(q)` (see
:mod:`wbik.classic.base`):

.. math:: \Delta q = -\alpha\, J_e^{+} e, \qquad
          J_e^{+} = V \Sigma^{+} U^T,\ \Sigma^{+}_{ii} = 1/\sigma_i \text{ if }
          \sigma_i > r\,\sigma_1 \text{ else } 0,

with :math:`J_e = U \Sigma V^T` (thin SVD) and ``rcond`` :math:`r`. Away from singularities the
convergence is quadratic. Near one, :math:`1/\sigma_{min}` makes the step explode (the joint
rates of resolved-rate control go unbounded); :mod:`wbik.classic.dls` damps it. Units: the
step is in rad (revolute) and m (prismatic); the error mixes m and rad rows.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.classic.base import JacobianIteration, positive, svd

if TYPE_CHECKING:
    from wbik.robot import Robot


class PseudoInverseIK(JacobianIteration):
    """Resolved-rate (Whitney 1969) IK: :math:`\\Delta q = -\\alpha J^+ e`.

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts, clamp_limits, patience, max_step
        See :class:`~wbik.classic.base.IKMethod` and
        :class:`~wbik.classic.base.JacobianIteration`; ``max_step`` (rad) caps the step norm
        (default: none, the plain method).
    gain : float
        Step length :math:`\\alpha` (1: the full Gauss-Newton step).
    rcond : float
        Singular values below ``rcond * sigma_max`` count as zero (default 1e-12: only exact
        singularities are cut, so the step blows up near them, as the method does).
    """

    name = "pinv"

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        gain: float = 1.0,
        rcond: float = 1e-12,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        self.gain = positive(gain, "gain")
        self.rcond = positive(rcond, "rcond")

    def step(self, J: np.ndarray, e: np.ndarray, q: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        U, s, Vt = svd(J)
        keep = s > self.rcond * (s[0] if s.size else 0.0)
        inv = np.zeros_like(s)
        inv[keep] = 1.0 / s[keep]
        info["sigma_min"] = float(s[-1]) if s.size else 0.0
        return -self.gain * (Vt.T @ (inv * (U.T @ e)))
