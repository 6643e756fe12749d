"""Pose of a robot frame in the world."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik import native
from wbik._checks import ROTATION_TOL, all_finite, check_rotation, check_rotation_rows
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task, as_cost
from wbik.tasks.keys import ABSENT, COMMON_KEYS, Key, collapse

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot


def as_se3(target: pin.SE3 | ArrayLike, what: str) -> pin.SE3:
    """Accept a ``pinocchio.SE3`` or a 4x4 homogeneous matrix whose rotation block is a proper
    rotation (:func:`wbik._checks.check_rotation`: no reflection, no scaling); reject
    non-finite values."""
    if isinstance(target, pin.SE3):
        M = target.homogeneous
    else:
        try:
            M = np.ascontiguousarray(target, dtype=float)
        except (TypeError, ValueError):
            M = None
        if M is None or M.shape != (4, 4):
            raise InvalidInputError(
                f"{what}: target must be a pinocchio.SE3 or a 4x4 matrix, got {target!r}"
            )
    # The native check runs every step (a microsecond); a pose it refuses is checked again by
    # the Python reference, which words the error.
    if native.pose_check(M, ROTATION_TOL) != 0:
        v = M.ravel().tolist()
        if not math.isfinite(sum(v)) and not np.isfinite(M).all():
            raise InvalidInputError(f"{what}: target pose has non-finite entries")
        check_rotation_rows(v[0:3], v[4:7], v[8:11], f"{what}: the target's rotation")
    return target.copy() if isinstance(target, pin.SE3) else pin.SE3(M[:3, :3], M[:3, 3])


class FrameTask(Task):
    r"""Drive the 6-D pose of ``frame`` to a target pose.

    Error (6,): :math:`e = \log_6(T_{0t}^{-1} T_{0f})`, the twist [m; rad] taking the target
    to the frame, in the target's axes (linear first). Jacobian:
    :math:`J = J_{\log_6}(T_{tf})\, {}^f J_f(q)` with the LOCAL frame Jacobian.
    This is Pink's frame task with the sign of both e and J flipped (same QP).

    Parameters
    ----------
    frame : str
        Frame name as in the URDF.
    position_cost, orientation_cost : float or (3,) array
        Costs of the translation [1/m] and rotation [1/rad] axes.
    cost : (6,) array, optional
        All six costs at once (instead of the two above).
    gain, mask, lower, upper, lm_damping, name
        The arguments every task takes; see :class:`~wbik.Task`.
    """

    toml_kind = "frame"
    toml_keys = {
        **COMMON_KEYS,
        "frame": Key.frame(required=True),
        "position_cost": Key.cost(),
        "orientation_cost": Key.cost(),
        "target": Key.target_of("pose"),
    }
    dim = 6

    def __init__(
        self,
        frame: str,
        *,
        position_cost: float | np.ndarray = 1.0,
        orientation_cost: float | np.ndarray = 1.0,
        cost: float | np.ndarray | None = None,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        self.frame = frame
        if cost is not None and (
            np.any(np.asarray(position_cost) != 1.0) or np.any(np.asarray(orientation_cost) != 1.0)
        ):
            raise InvalidInputError(
                f"{type(self).__name__}: give either cost (all six axes) or position_cost and "
                "orientation_cost, not both"
            )
        if cost is None:  # the six costs from the position and orientation ones
            cost = np.concatenate(
                [
                    as_cost(position_cost, 3, "position_cost"),
                    as_cost(orientation_cost, 3, "orientation_cost"),
                ]
            )
        super().__init__(
            cost=cost,
            gain=gain,
            mask=mask,
            lower=lower,
            upper=upper,
            lm_damping=lm_damping,
            name=name,
        )
        self.target: pin.SE3 | None = None
        #: Pinocchio id of ``frame`` on the bound robot (-1 until :meth:`bind`).
        self.frame_id = -1

    def default_name(self) -> str:
        return f"{type(self).__name__}({self.frame})"

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self.frame_id = robot.frame_id(self.frame)

    def toml_value(self, key: str) -> Any:
        """As :meth:`Task.toml_value`, with a pose's six costs written as ``position_cost``
        and ``orientation_cost`` (a subclass without those keys writes ``cost``)."""
        if key == "cost" and "position_cost" in self.toml_keys:
            return ABSENT
        if key == "position_cost":
            return collapse(self.cost[:3])
        if key == "orientation_cost":
            return collapse(self.cost[3:])
        return super().toml_value(key)

    def set_target(self, target: pin.SE3 | ArrayLike) -> None:
        """Set the target pose (``pinocchio.SE3`` or 4x4 matrix) in the world.

        Raises :class:`~wbik.InvalidInputError` when it is not finite or its rotation is not a
        rotation (``|R^T R - I| > 1e-6`` or ``det R < 0``).
        """
        self.target = as_se3(target, self.name)

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the frame's current pose."""
        self.ensure_bound(configuration)
        self.target = pin.SE3(configuration.data.oMf[self.frame_id])

    def require_target(self) -> pin.SE3:
        """The target, or :class:`~wbik.InvalidInputError` when none is set yet."""
        if self.target is None:
            raise InvalidInputError(f"{self.name}: no target set (call set_target first)")
        return self.target

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        T_tf = self.require_target().actInv(configuration.data.oMf[self.frame_id])
        J_local = pin.getFrameJacobian(
            configuration.model, configuration.data, self.frame_id, pin.LOCAL
        )
        return pin.log6(T_tf).vector, pin.Jlog6(T_tf) @ J_local

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        if not self.fills_in_place:
            super().fill_rows(configuration, dt, J, lo, hi)
            return
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)
        data = configuration.data
        T_tf = self.require_target().actInv(data.oMf[self.frame_id])
        J_local = pin.getFrameJacobian(configuration.model, data, self.frame_id, pin.LOCAL)
        np.matmul(pin.Jlog6(T_tf), J_local, out=J)
        np.multiply(pin.log6(T_tf).vector, -self.gain, out=lo)

    def placement_error(self, configuration: Configuration) -> np.ndarray:
        T_tf = self.require_target().actInv(configuration.data.oMf[self.frame_id])
        return pin.log6(T_tf).vector


class PositionTask(FrameTask):
    r"""Drive the position of ``frame`` to a target point.

    Error (3,) [m]: :math:`e = p_f - p_t` in world axes. Jacobian: the translation rows of the
    LOCAL_WORLD_ALIGNED frame Jacobian. ``PositionTask.inside_box`` keeps the point in a box.

    Parameters
    ----------
    frame : str
        Frame name as in the URDF.
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    toml_kind = "position"
    toml_keys = {**COMMON_KEYS, "frame": Key.frame(required=True), "target": Key.target_of("point")}
    dim = 3

    def __init__(
        self,
        frame: str,
        *,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        self.frame = frame
        Task.__init__(
            self,
            cost=cost,
            gain=gain,
            mask=mask,
            lower=lower,
            upper=upper,
            lm_damping=lm_damping,
            name=name,
        )
        self.target = None
        self.frame_id = -1

    @classmethod
    def inside_box(
        cls, frame: str, lower: ArrayLike | None, upper: ArrayLike | None, **kwargs: Any
    ) -> PositionTask:
        """An inequality task keeping ``frame``'s origin inside the world box [lower, upper] (m).

        Its default name, ``PositionTask.inside_box(frame)``, differs from a position target's
        on the same frame, so both can be in one stack (names are unique in a stack).
        """
        kwargs.setdefault("name", f"{cls.__name__}.inside_box({frame})")
        task = cls(
            frame,
            lower=None if lower is None else np.asarray(lower, dtype=float),
            upper=None if upper is None else np.asarray(upper, dtype=float),
            **kwargs,
        )
        task.target = np.zeros(3)
        return task

    def set_target(self, target: pin.SE3 | ArrayLike) -> None:
        """Set the target point (3,) in the world, or take the translation of an SE3."""
        if isinstance(target, pin.SE3):
            target = target.translation
        p = np.asarray(target, dtype=float)
        if p.shape != (3,) or not all_finite(p):
            raise InvalidInputError(f"{self.name}: target must be a finite (3,) point")
        self.target = p.copy()

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        self.ensure_bound(configuration)
        self.target = configuration.data.oMf[self.frame_id].translation.copy()

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        p = configuration.data.oMf[self.frame_id].translation
        J = pin.getFrameJacobian(
            configuration.model, configuration.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return p - self.require_target(), J[:3]

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        if not self.fills_in_place:
            Task.fill_rows(self, configuration, dt, J, lo, hi)
            return
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)
        data = configuration.data
        J[...] = pin.getFrameJacobian(
            configuration.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )[:3]
        np.subtract(self.require_target(), data.oMf[self.frame_id].translation, out=lo)
        lo *= self.gain  # -gain (p - p*)

    def placement_error(self, configuration: Configuration) -> np.ndarray:
        return configuration.data.oMf[self.frame_id].translation - self.require_target()


class OrientationTask(FrameTask):
    r"""Drive the orientation of ``frame`` to a target rotation.

    Error (3,) [rad]: :math:`e = \log_3(R_t^T R_f)`, in the frame's axes. Jacobian:
    :math:`J_{\log_3}(R_t^T R_f)` times the angular rows of the LOCAL frame Jacobian.

    Parameters
    ----------
    frame : str
        Frame name as in the URDF.
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    toml_kind = "orientation"
    toml_keys = {
        **COMMON_KEYS,
        "frame": Key.frame(required=True),
        "target": Key.target_of("orientation"),
    }
    dim = 3

    def __init__(
        self,
        frame: str,
        *,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        self.frame = frame
        Task.__init__(
            self,
            cost=cost,
            gain=gain,
            mask=mask,
            lower=lower,
            upper=upper,
            lm_damping=lm_damping,
            name=name,
        )
        self.target = None
        self.frame_id = -1

    def set_target(self, target: pin.SE3 | ArrayLike) -> None:
        """Set the target rotation (3x3 matrix, or the rotation of an SE3).

        Raises :class:`~wbik.InvalidInputError` unless it is a finite proper rotation
        (``|R^T R - I| <= 1e-6``, ``det R > 0``: reflections and scaled rotations rejected).
        """
        if isinstance(target, pin.SE3):
            target = target.rotation
        R = np.asarray(target, dtype=float)
        if R.shape != (3, 3) or not all_finite(R):
            raise InvalidInputError(
                f"{self.name}: target must be a finite 3x3 rotation, got {np.asarray(target)!r}"
            )
        check_rotation(R, f"{self.name}: target")
        self.target = R.copy()

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        self.ensure_bound(configuration)
        self.target = configuration.data.oMf[self.frame_id].rotation.copy()

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        R_tf = self.require_target().T @ configuration.data.oMf[self.frame_id].rotation
        J = pin.getFrameJacobian(configuration.model, configuration.data, self.frame_id, pin.LOCAL)
        return pin.log3(R_tf), pin.Jlog3(R_tf) @ J[3:]

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        if not self.fills_in_place:
            Task.fill_rows(self, configuration, dt, J, lo, hi)
            return
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)
        data = configuration.data
        R_tf = self.require_target().T @ data.oMf[self.frame_id].rotation
        J_local = pin.getFrameJacobian(configuration.model, data, self.frame_id, pin.LOCAL)
        np.matmul(pin.Jlog3(R_tf), J_local[3:], out=J)
        np.multiply(pin.log3(R_tf), -self.gain, out=lo)

    def placement_error(self, configuration: Configuration) -> np.ndarray:
        R_tf = self.require_target().T @ configuration.data.oMf[self.frame_id].rotation
        return pin.log3(R_tf)
