"""Pose of one robot frame relative to another (bimanual holds, tool in hand)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik.tasks.frame_task import FrameTask, as_se3
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot


class RelativeFrameTask(FrameTask):
    r"""Drive the pose of ``frame`` expressed in ``root`` to a target.

    With :math:`T_{rf} = T_{0r}^{-1} T_{0f}` and target :math:`T_{rt}`:
    error (6,) [m; rad] :math:`e = \log_6(T_{rt}^{-1} T_{rf})`; Jacobian
    :math:`J = J_{\log_6}(T_{tf}) \left({}^f J_f - \mathrm{Ad}_{T_{fr}}\, {}^r J_r\right)`,
    both frame Jacobians LOCAL. Moving both frames together leaves the error unchanged.

    Parameters
    ----------
    frame, root : str
        The frame driven and the frame its pose is expressed in.
    position_cost, orientation_cost : float or (3,) array
        Costs of the translation [1/m] and rotation [1/rad] axes.
    cost, gain, mask, lower, upper, lm_damping, name
        The arguments every task takes (costs in 1/[error]); see :class:`~wbik.Task`.
    """

    toml_kind = "relative_frame"
    toml_keys = {
        **COMMON_KEYS,
        "frame": Key.frame(required=True),
        "root": Key.frame(required=True),
        "position_cost": Key.cost(),
        "orientation_cost": Key.cost(),
        "target": Key.target_of("pose", world=False),  # in root's axes
    }

    def __init__(
        self,
        frame: str,
        root: str,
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
        self.root = root
        self._rid = -1
        super().__init__(
            frame, position_cost=position_cost, orientation_cost=orientation_cost,
            cost=cost, gain=gain, mask=mask, lower=lower, upper=upper, lm_damping=lm_damping, name=name,
        )  # fmt: skip

    def default_name(self) -> str:
        return f"RelativeFrameTask({self.frame} in {self.root})"

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self._rid = robot.frame_id(self.root)

    def set_target(self, target: pin.SE3 | ArrayLike) -> None:
        """Target pose of ``frame`` in ``root``'s axes (``pinocchio.SE3`` or 4x4)."""
        self.target = as_se3(target, self.name)

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        self.ensure_bound(configuration)
        oMf = configuration.data.oMf
        self.target = oMf[self._rid].actInv(oMf[self.frame_id])

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        model, data = configuration.model, configuration.data
        T_rf = data.oMf[self._rid].actInv(data.oMf[self.frame_id])
        T_tf = self.require_target().actInv(T_rf)
        J_f = pin.getFrameJacobian(model, data, self.frame_id, pin.LOCAL)
        J_r = pin.getFrameJacobian(model, data, self._rid, pin.LOCAL)
        J_rel = J_f - T_rf.inverse().action @ J_r
        return pin.log6(T_tf).vector, pin.Jlog6(T_tf) @ J_rel
