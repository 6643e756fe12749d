r"""wbik's own QP stack as one more method: :func:`wbik.solve_ik` on a one-level stack.

The stack holds one :class:`~wbik.FrameTask` (pose target) or :class:`~wbik.PositionTask`
(position target) and the default hard joint position and velocity limits; each iteration is
one cascade step with ``dt = 1`` (a full Gauss-Newton step under the limits, see
:mod:`wbik.solver`). ``solve_ik`` stops at a per-axis error of ``tolerance / 2`` (its log6
criterion; the norms of :mod:`wbik.classic.base` then fall within ``tolerance``), at its
iteration cap or on stagnation. Restarts are the base class's (as for every method), so the
comparison treats all iterative methods alike. The error history is ``solve_ik``'s (per-axis
maximum, in both columns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.classic.base import IKMethod, Outcome
from wbik.classic.target import Target

if TYPE_CHECKING:
    from wbik.robot import Robot


class QPStackIK(IKMethod):
    """The QP stack (``wbik.solve_ik``) behind the common interface.

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts
        See :class:`~wbik.classic.base.IKMethod`.
    qp : str
        QP backend name (default ``"proxqp"``).
    """

    name = "qp"

    def __init__(
        self, robot: Robot, frame: str | None = None, *, qp: str = "proxqp", **kwargs: Any
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        self.qp = qp

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        import wbik

        if target.is_pose:
            task = wbik.FrameTask(self.frame)
            task.set_target(target.se3)
        else:
            task = wbik.PositionTask(self.frame)
            task.set_target(target.position)
        res = wbik.solve_ik(
            self.robot,
            wbik.Stack(levels=[[task]]),
            q0,
            qp=self.qp,
            tolerance=0.5 * self.tolerance,
            max_iterations=self.max_iterations,
            restarts=0,
        )
        history = [(h, h if target.is_pose else 0.0) for h in res.history]
        status = (
            "converged"
            if res.success
            else ("max_iterations" if res.iterations >= self.max_iterations else "stagnated")
        )
        return np.array(res.q), status, history, {}
