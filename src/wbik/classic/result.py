"""What every classical method returns: :class:`ClassicIKResult` and its :data:`STATUSES`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Statuses a result can carry.
STATUSES = (
    "converged",  # tolerance reached
    "max_iterations",  # iteration cap reached without the tolerance
    "stagnated",  # the error stopped decreasing (local minimum, limits, singularity)
    "diverged",  # the iterate became non-finite (e.g. a pseudo-inverse step at a singularity)
    "unreachable",  # closed forms: the target is out of reach
    "singular",  # closed forms: a solution at a singular configuration (one is chosen)
    "infeasible",  # NLP: IPOPT found no point meeting the constraints
    "approximate",  # learned IK: a prediction outside the tolerance (not refined)
    "failed",  # anything else (solver error)
)


@dataclass
class ClassicIKResult:
    """What every method's :meth:`~wbik.classic.base.IKMethod.solve` returns.

    Attributes
    ----------
    q : ndarray (nq,)
        The configuration found (always finite; the best iterate for iterative methods).
    success : bool
        Position error, and rotation error for a pose target, within ``tolerance``.
    position_error : float
        :math:`\\|p(q) - p_t\\|` [m], from a fresh Pinocchio forward kinematics.
    rotation_error : float
        :math:`\\|\\log_3(R_t^T R(q))\\|` [rad] (computed for pose targets; 0 for positions).
    iterations : int
        Iterations (Jacobian steps, CCD/FABRIK sweeps, IPOPT iterations; 0 for closed forms).
    time : float
        Wall time of the solve [s], validation excluded.
    method : str
        Name of the method.
    status : str
        One of :data:`STATUSES`.
    mode : str
        ``"pose"`` or ``"position"``: what was solved.
    history : ndarray (k, 2)
        Position [m] and rotation [rad] error per iteration (the start first).
    within_limits : bool
        Every limited coordinate of ``q`` inside its limits (to 1e-9).
    info : dict
        Method-specific details (branches, damping, singular values, solver status, ...).
    """

    q: np.ndarray
    success: bool
    position_error: float
    rotation_error: float
    iterations: int
    time: float
    method: str
    status: str
    mode: str
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    within_limits: bool = True
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def errors(self) -> tuple[float, float]:
        """``(position_error [m], rotation_error [rad])``."""
        return self.position_error, self.rotation_error

    def __repr__(self) -> str:
        return (
            f"ClassicIKResult({self.method}: success={self.success}, status={self.status!r}, "
            f"errors=({self.position_error:.2e} m, {self.rotation_error:.2e} rad), "
            f"iterations={self.iterations}, time={1e3 * self.time:.3f} ms)"
        )
