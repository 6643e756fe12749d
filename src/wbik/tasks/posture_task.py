"""Joint posture: all joints, a subset, or named joints to given values."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik._checks import all_finite, check_number
from wbik.configuration import Configuration, check_q, unit_index
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.robot import Robot
    from wbik.scenario.reader import KeyPath
    from wbik.scenario.task_tables import TaskContext


class PostureTask(Task):
    r"""Drive the joints (never the floating or planar base) to a target configuration.

    Error [rad or m]: :math:`e = (q \ominus q^*)` restricted to the task's tangent indices
    (``pin.difference(q*, q)``); Jacobian: the matching rows of the identity. ``joints``
    restricts the task to a subset; by default every non-base joint.

    Parameters
    ----------
    joints : list of str, optional
        The joints driven (default every joint but the base).
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    constant_jacobian = True
    toml_kind = "posture"
    toml_keys = {**COMMON_KEYS, "joints": Key.joints(), "target": Key.target_of("posture")}
    dim = 0  # known at bind

    def __init__(
        self,
        *,
        joints: Sequence[str] | None = None,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        self.joints = None if joints is None else list(joints)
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
        self._idx = np.zeros(0, dtype=int)

    def default_name(self) -> str:
        return type(self).__name__

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        names = self.joints
        if names is None:
            names = robot.joint_names[1:] if robot.base != "fixed" else robot.joint_names
        idx: list[int] = []
        for name in names:
            jid = robot.joint_id(name)
            if robot.base != "fixed" and jid == 1:
                raise InvalidInputError(
                    f"{self.name}: the base joint {name!r} cannot be in a posture"
                )
            j = robot.model.joints[jid]
            idx += range(j.idx_v, j.idx_v + j.nv)
        if not idx:
            raise InvalidInputError(
                f"{self.name}: no joint to drive (joints={names!r}): the task would have no rows"
            )
        self._idx = np.array(idx, dtype=int)
        contiguous = len(idx) and idx == list(range(idx[0], idx[0] + len(idx)))
        self._sel: slice | np.ndarray = (
            slice(idx[0], idx[0] + len(idx)) if contiguous else self._idx
        )
        self.dim = len(idx)
        self.finalize_dims()
        self._J = np.zeros((self.dim, robot.nv))
        self._J[np.arange(self.dim), self._idx] = 1.0
        self._written: np.ndarray | None = None  # the solver block view holding these rows
        self._unit_idx = unit_index(robot.model)
        if self.target is not None:
            check_q(self.target, self._unit_idx, robot.nq, f"{self.name}: target")

    @property
    def indices(self) -> np.ndarray:
        """The velocity coordinates the task drives (its rows are these rows of the identity),
        in row order; empty before :meth:`bind`."""
        return self._idx

    def set_target(self, q_target: ArrayLike) -> None:
        """Set the target configuration (nq,): finite, with unit quaternions and (cos, sin)
        pairs as in :meth:`wbik.Configuration.check_configuration` (checked here once the task
        is bound to a robot, else when it is bound)."""
        if self.robot is not None:
            q = check_q(q_target, self._unit_idx, self.robot.nq, f"{self.name}: target")
        else:
            q = np.asarray(q_target, dtype=float)
            if q.ndim != 1:
                raise InvalidInputError(
                    f"{self.name}: target must be a vector (nq,), got shape {q.shape}"
                )
            if not all_finite(q):
                raise InvalidInputError(
                    f"{self.name}: target has non-finite entries at indices "
                    f"{np.flatnonzero(~np.isfinite(q)).tolist()}"
                )
        self.target = q.copy()

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the configuration itself (its ``q``)."""
        self.ensure_bound(configuration)
        self.target = configuration.q.copy()

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.target is None:
            raise InvalidInputError(f"{self.name}: no target set (call set_target first)")
        e = pin.difference(configuration.model, self.target, configuration.q)[self._sel]
        return e, self._J

    def placement_error(self, configuration: Configuration) -> np.ndarray | None:
        if self.target is None:
            return None
        return pin.difference(configuration.model, self.target, configuration.q)[self._sel]

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        if not self.fills_in_place or self.target is None or self.robot is not configuration.robot:
            super().fill_rows(configuration, dt, J, lo, hi)
            return
        if J is not self._written:  # the rows of the identity: written once per block
            J[...] = self._J
            self._written = J
        e = pin.difference(configuration.model, self.target, configuration.q)
        np.multiply(e[self._sel], -self.gain, out=lo)


def _joint_values(context: TaskContext, value: Any, key: KeyPath) -> dict[str, float]:
    """``joints = { NAME = value }`` of a scenario file: at least one joint of the robot."""
    values: dict[str, float] = {}
    for name, x in context.table(value, key).items():
        context.joint(name, key + (name,))
        values[name] = context.number(x, key + (name,), unit="rad or m")
    if not values:
        raise context.error(key, "expected at least one joint = value")
    return values


class JointTask(PostureTask):
    """Drive named joints to given values (rad or m; a continuous joint takes its angle).

    Example: ``JointTask({"elbow_joint": 1.2, "wrist_1_joint": -1.0})``.

    Parameters
    ----------
    targets : dict of str to float
        Joint name to target value [rad or m].
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    toml_kind = "joint"
    toml_keys = {**COMMON_KEYS, "joints": Key.custom(_joint_values, required=True, arg="targets")}

    def __init__(
        self,
        targets: Mapping[str, float],
        *,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        if not targets:
            raise InvalidInputError("JointTask needs at least one joint")
        self.values = self._values(targets, "JointTask")
        super().__init__(
            joints=list(self.values),
            cost=cost,
            gain=gain,
            mask=mask,
            lower=lower,
            upper=upper,
            lm_damping=lm_damping,
            name=name,
        )

    @staticmethod
    def _values(targets: Mapping[str, float], what: str) -> dict[str, float]:
        """``{joint: finite float}`` (rad or m), or raise naming the joint and the value."""
        if not isinstance(targets, Mapping):
            raise InvalidInputError(
                f"{what}: targets must be a mapping {{joint name: value}}, got {targets!r}"
            )
        return {
            k: check_number(v, f"{what}: the value of joint {k!r} (rad or m)")
            for k, v in targets.items()
        }

    def default_name(self) -> str:
        return f"JointTask({', '.join(self.values)})"

    def toml_value(self, key: str) -> Any:
        """As :meth:`Task.toml_value`; ``joints`` is the table of target values."""
        return dict(self.values) if key == "joints" else super().toml_value(key)

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        q = robot.q_ref.copy()
        for name, value in self.values.items():
            j = robot.model.joints[robot.joint_id(name)]
            if j.nq == 2 and j.nv == 1:
                q[j.idx_q : j.idx_q + 2] = np.cos(value), np.sin(value)
            elif j.nq == 1:
                q[j.idx_q] = value
            else:
                raise InvalidInputError(f"{self.name}: joint {name!r} is not a 1-DoF joint")
        self.target = q

    # Joint values by name, not a configuration: PostureTask's set_target does not apply.
    def set_target(self, targets: Mapping[str, float]) -> None:  # type: ignore[override]
        """Set new values for (some of) the task's joints."""
        values = self._values(targets, self.name)
        unknown = set(values) - set(self.values)
        if unknown:
            raise InvalidInputError(f"{self.name}: joints {sorted(unknown)} are not in this task")
        self.values.update(values)
        if self.robot is not None:
            self.bind(self.robot)
