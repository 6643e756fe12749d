"""User-given linear rows on the velocity."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from wbik._checks import check_vector
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot
    from wbik.scenario.reader import KeyPath
    from wbik.scenario.task_tables import TaskContext


def _rows(context: TaskContext, value: Any, key: KeyPath) -> np.ndarray:
    """``A`` of a scenario file: rows of nv numbers."""
    if not isinstance(value, list) or not value:
        raise context.error(
            key, f"expected an array of rows (nv numbers each), got {context.describe(value)}"
        )
    nv = context.robot.nv
    return np.array([context.vector(row, key + (i,), nv) for i, row in enumerate(value)])


class LinearTask(Task):
    r"""Rows :math:`A v = b` on the velocity v (nv) [units of b per second of A's], or a band
    ``lower <= A v <= upper`` when bounds are given. In displacement form the rows are
    :math:`A\,dq = b\,dt`. The error reported is :math:`A v - b` of the last step's v.

    Parameters
    ----------
    A : array (m, nv)
        The rows, finite.
    b : array (m,), optional
        The right-hand side (an equality); or give ``lower`` / ``upper`` for a band.
    cost, mask, lower, upper, name
        As for every task (see :class:`~wbik.Task`); the rows are velocities, not an error to
        correct, so there is no ``gain`` and no ``lm_damping``.
    """

    constant_jacobian = True
    toml_kind = "linear"
    toml_keys = {
        **{k: COMMON_KEYS[k] for k in ("cost", "mask", "lower", "upper")},
        "A": Key.custom(_rows, required=True),
        "b": Key.vector(),  # one entry per row of A: from_toml
    }

    @classmethod
    def from_toml(cls, table: Mapping[str, Any], context: TaskContext) -> LinearTask:
        """As :meth:`Task.from_toml`, with ``b`` checked to have one entry per row of ``A``."""
        kw = context.keywords(cls, table, exclude=("b",))
        if "b" in table:
            kw["b"] = context.vector(table["b"], context.key + ("b",), len(kw["A"]))
        return cls(**kw)

    def __init__(
        self,
        A: ArrayLike,
        b: ArrayLike | None = None,
        *,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        cost: float | np.ndarray = 1.0,
        mask: np.ndarray | None = None,
        name: str | None = None,
    ) -> None:
        try:
            A = np.atleast_2d(np.asarray(A, dtype=float))
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"LinearTask: A must be a 2-D array of numbers, got {A!r}"
            ) from None
        if A.ndim != 2 or A.shape[0] == 0 or not np.all(np.isfinite(A)):
            raise InvalidInputError(
                f"LinearTask: A must be a finite 2-D array with at least one row, got shape "
                f"{A.shape}"
            )
        self.dim = A.shape[0]
        self.A = A
        if b is None and lower is None and upper is None:
            raise InvalidInputError("LinearTask needs b (equality) or lower/upper (band)")
        self.b = None if b is None else check_vector(b, self.dim, "LinearTask: b")
        # Its rows are velocities, not an error to correct: no gain, no Levenberg-Marquardt.
        super().__init__(cost=cost, mask=mask, lower=lower, upper=upper, name=name)

    def bind(self, robot: Robot) -> None:
        if self.A.shape[1] != robot.nv:
            raise InvalidInputError(
                f"{self.name}: A must have {robot.nv} columns (nv of {robot.name!r}), got {self.A.shape[1]}"
            )
        super().bind(robot)

    def set_target(self, b: ArrayLike) -> None:
        """Set the right-hand side ``b`` (dim,), finite."""
        self.b = check_vector(b, self.dim, f"{self.name}: b").copy()

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Nothing to take: ``b`` stays (it is a velocity, not a function of q)."""
        pass

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.dim), self.A

    def compute_rows(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        self.ensure_bound(configuration)
        m = self.mask
        J = self.A[m]
        if not self.is_inequality:
            assert self.b is not None  # an equality has b (the constructor checks)
            r = self.b[m] * dt
            return J, r, r, self.cost[m]
        lo = np.full(J.shape[0], -np.inf) if self.lower is None else self.lower[m] * dt
        hi = np.full(J.shape[0], np.inf) if self.upper is None else self.upper[m] * dt
        return J, lo, hi, self.cost[m]

    def violation(self, configuration: Configuration) -> float:
        return 0.0
