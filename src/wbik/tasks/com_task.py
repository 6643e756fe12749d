"""Position of the centre of mass."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from wbik._checks import all_finite
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration


class CoMTask(Task):
    r"""Drive the centre of mass to a target point.

    Error (3,) [m]: :math:`e = c(q) - c^*` in world axes; Jacobian: :math:`J_{com}(q)`
    (3, nv). ``mask=[True, True, False]`` keeps the horizontal axes only.

    Parameters
    ----------
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    toml_kind = "com"
    toml_keys = {**COMMON_KEYS, "target": Key.target_of("point")}
    dim = 3

    def __init__(
        self,
        *,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        super().__init__(
            cost=cost,
            gain=gain,
            mask=mask,
            lower=lower,
            upper=upper,
            lm_damping=lm_damping,
            name=name,
        )
        self.target: np.ndarray | None = None

    def default_name(self) -> str:
        return "CoMTask"

    def set_target(self, target: ArrayLike) -> None:
        """Set the target CoM (3,) in the world [m]."""
        c = np.asarray(target, dtype=float)
        if c.shape != (3,) or not all_finite(c):
            raise InvalidInputError(f"{self.name}: target must be a finite (3,) point")
        self.target = c.copy()

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the centre of mass at ``configuration``."""
        self.target = configuration.com

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.target is None:
            raise InvalidInputError(f"{self.name}: no target set (call set_target first)")
        configuration.ensure_com()
        data = configuration.data
        return data.com[0] - self.target, data.Jcom

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        if not self.fills_in_place or self.target is None:
            super().fill_rows(configuration, dt, J, lo, hi)
            return
        configuration.ensure_com()
        data = configuration.data
        J[...] = data.Jcom
        np.subtract(self.target, data.com[0], out=lo)
        lo *= self.gain  # -gain (c - c*)
