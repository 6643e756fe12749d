r"""The serial chain from the root to a frame, and its kinematics (one Pinocchio Data, reused).

:class:`Chain` lists the joints that move the frame (:class:`ChainJoint`: kind, indices, axis,
limits), gives the frame's pose and errors to a :class:`~wbik.classic.target.Target`, and the
stacked error :math:`e = (p - p_t;\ \log_3(R_t^T R))` with its Jacobian
:math:`J_e = (J_v;\ J_{\log_3}(R_t^T R)\, R^T J_\omega)` over the chain's columns
(:meth:`Chain.error_and_jacobian`), which the iterative methods drive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wbik.classic.target import Target
from wbik.exceptions import InvalidInputError
from wbik.robot import Robot

#: Joint kinds handled by the chain-walking methods (CCD, FABRIK): one tangent coordinate each.
_REVOLUTE = {"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"}
_CONTINUOUS = {
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
}
_PRISMATIC = {"JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"}
_AXES = {
    "X": np.array([1.0, 0.0, 0.0]),
    "Y": np.array([0.0, 1.0, 0.0]),
    "Z": np.array([0.0, 0.0, 1.0]),
}


@dataclass
class ChainJoint:
    """One joint of the chain from the root to a frame."""

    jid: int
    name: str
    kind: str  # "revolute" | "continuous" | "prismatic" | "other"
    idx_q: int
    idx_v: int
    nq: int
    nv: int
    axis: np.ndarray | None  # joint axis in the joint frame (1-DoF joints)
    lower: float = -np.inf
    upper: float = np.inf


def _joint_axis(joint: pin.JointModel) -> np.ndarray | None:
    short = joint.shortname()
    if short in _REVOLUTE | _CONTINUOUS | _PRISMATIC:
        if "Unaligned" in short:
            return np.array(joint.extract().axis, dtype=float)
        return _AXES[short[-1]].copy()
    return None


class Chain:
    """The serial chain from the root to ``frame`` and its kinematics (one Data, reused).

    Parameters
    ----------
    robot : Robot
    frame : str
        Frame name as in the URDF.
    include_base : bool
        Whether a free-flyer or planar base is a decision variable (default: held at ``q0``).
    """

    def __init__(self, robot: Robot, frame: str, *, include_base: bool = False) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInputError(f"robot must be a wbik.Robot, got {type(robot).__name__}")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.frame = frame
        self.fid = robot.frame_id(frame)
        model = self.model
        limited = dict(zip(robot.limited_q.tolist(), zip(robot.lower, robot.upper)))
        self.joints: list[ChainJoint] = []
        for jid in model.supports[model.frames[self.fid].parentJoint]:
            if jid == 0:
                continue
            joint = model.joints[jid]
            if joint.nv == 0 or (robot.base_nv and jid == 1 and not include_base):
                continue
            short = joint.shortname()
            kind = (
                "revolute"
                if short in _REVOLUTE
                else "continuous"
                if short in _CONTINUOUS
                else "prismatic"
                if short in _PRISMATIC
                else "other"
            )
            lo, hi = (
                limited.get(joint.idx_q, (-np.inf, np.inf)) if joint.nq == 1 else (-np.inf, np.inf)
            )
            self.joints.append(
                ChainJoint(
                    jid,
                    model.names[jid],
                    kind,
                    joint.idx_q,
                    joint.idx_v,
                    joint.nq,
                    joint.nv,
                    _joint_axis(joint),
                    float(lo),
                    float(hi),
                )
            )
        if not self.joints:
            raise InvalidInputError(f"frame {frame!r} of robot {robot.name!r} is moved by no joint")
        #: Tangent columns of the chain (nv indices), base to tip.
        self.cols = np.array(
            [i for j in self.joints for i in range(j.idx_v, j.idx_v + j.nv)], dtype=int
        )
        self.n = len(self.cols)

    # ------------------------------------------------------------------ kinematics
    def pose(self, q: np.ndarray) -> pin.SE3:
        """World pose of the frame at ``q`` (a copy)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.SE3(self.data.oMf[self.fid])

    def errors(self, q: np.ndarray, target: Target) -> tuple[float, float]:
        """``(position error [m], rotation error [rad])`` of the frame at ``q``."""
        T = self.pose(q)
        ep = float(np.linalg.norm(T.translation - target.position))
        er = 0.0
        if target.rotation is not None:
            er = float(np.linalg.norm(pin.log3(target.rotation.T @ T.rotation)))
        return ep, er

    def error_and_jacobian(self, q: np.ndarray, target: Target) -> tuple[np.ndarray, np.ndarray]:
        r"""Stacked error ``e`` (3 or 6) and its Jacobian (3 or 6, n) over the chain columns.

        :math:`e = (p - p_t; \log_3(R_t^T R))`, :math:`J_e = (J_v; J_{\log_3} R^T J_\omega)`.
        """
        J = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
        J = J[:, self.cols]
        oMf = self.data.oMf[self.fid]
        ep = oMf.translation - target.position
        if target.rotation is None:
            return ep, J[:3]
        Rerr = target.rotation.T @ oMf.rotation
        eR = pin.log3(Rerr)
        JR = pin.Jlog3(Rerr) @ (oMf.rotation.T @ J[3:])
        return np.concatenate([ep, eR]), np.vstack([J[:3], JR])

    def integrate(self, q: np.ndarray, dq_chain: np.ndarray) -> np.ndarray:
        """``q (+) dq`` on the manifold, with ``dq`` over the chain columns."""
        dq = np.zeros(self.model.nv)
        dq[self.cols] = dq_chain
        return pin.integrate(self.model, q, dq)

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """``q`` with its limited coordinates clipped into the joint limits (in place)."""
        r = self.robot
        if r.limited_q.size:
            q[r.limited_q] = np.clip(q[r.limited_q], r.lower, r.upper)
        return q

    # ------------------------------------------------------------------ 1-DoF joint angles
    def angle(self, q: np.ndarray, joint: ChainJoint) -> float:
        """Joint variable [rad or m]; a continuous joint's angle from its (cos, sin) pair."""
        if joint.kind == "continuous":
            return float(np.arctan2(q[joint.idx_q + 1], q[joint.idx_q]))
        return float(q[joint.idx_q])

    def set_angle(self, q: np.ndarray, joint: ChainJoint, value: float) -> None:
        if joint.kind == "continuous":
            q[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            q[joint.idx_q] = value

    def require_one_dof(self, method: str, kinds: tuple[str, ...]) -> None:
        """Raise unless every chain joint is of one of ``kinds``."""
        for j in self.joints:
            if j.kind not in kinds:
                raise InvalidInputError(
                    f"{method} handles {', '.join(kinds)} joints; joint {j.name!r} of robot "
                    f"{self.robot.name!r} is a {self.model.joints[j.jid].shortname()}"
                )
