r"""The contact hold of a foot: while held, the robot's toe point keeps its x and y.

An equality task of 2 rows at level 0 on a point of the foot (the mapping's ``robot_toe``): with
:math:`e` its horizontal position error (target: where the hold began), :math:`J_{xy}\, dq =
-g\, e` while held, and the zero row :math:`0\, dq = 0` while free (no constraint; the
cascade's rank test drops it). The foot may still roll and turn about that point, as a human
foot does on its toes, and the ground rows keep it out of the surface. The stack keeps its
shape either way, so one solver (its previous velocity, its smoothing state, its warm
starts) serves every contact phase.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.tasks import PositionTask

if TYPE_CHECKING:
    from wbik.configuration import Configuration

#: The x and y axes of a position task.
HOLD_AXES = np.array([1, 1, 0], dtype=bool)


class FootHold(PositionTask):
    """Hold ``frame``'s x and y while :attr:`held` (see the module docstring)."""

    def __init__(self, frame: str, **kwargs: Any) -> None:
        super().__init__(frame, mask=HOLD_AXES, **kwargs)
        #: Whether the foot is held now.
        self.held = False

    def hold(self, configuration: Configuration) -> None:
        """Hold the point where ``configuration`` has it."""
        self.set_target_from_configuration(configuration)
        self.held = True

    def release(self) -> None:
        """Free the foot."""
        self.held = False

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.held:
            return super().compute_error_and_jacobian(configuration)
        return np.zeros(3), np.zeros((3, configuration.model.nv))
