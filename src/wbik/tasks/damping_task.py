"""Least velocity: a regulariser for the last level."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot


class DampingTask(Task):
    r"""Minimise :math:`|\mathrm{cost} \cdot dq|^2` over all tangent coordinates, base included.

    Error: 0 (nv); Jacobian: identity. Placed last, it picks the least motion among the
    solutions the levels above leave free.

    Parameters
    ----------
    cost : float
        Its weight [1/(rad or m)] (a scalar: every coordinate alike).
    name : str, optional
        See :class:`~wbik.Task`.
    """

    constant_jacobian = True
    toml_kind = "damping"
    toml_keys = {"cost": COMMON_KEYS["cost"]}
    dim = 0

    def __init__(self, *, cost: float = 1.0, name: str | None = None) -> None:
        super().__init__(cost=cost, gain=0.0, name=name)

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self.dim = robot.nv
        self.finalize_dims()
        self._eye = np.eye(robot.nv)

    def set_target(self, target: Any = None) -> None:
        """Accepted and ignored: the task pulls ``dq`` to zero, it has no target."""

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Nothing to take: the task has no target."""

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.dim), self._eye
