r"""Forward kinematics as CasADi expressions, generated from a Pinocchio model's joints.

For joint :math:`i` with parent :math:`\lambda(i)`, constant placement :math:`{}^{\lambda}M_i`
(``model.jointPlacements[i]``) and joint motion :math:`X_J(q_i)`,

.. math:: {}^0M_i = {}^0M_{\lambda(i)}\ {}^{\lambda}M_i\ X_J(q_i), \qquad
          {}^0M_f = {}^0M_{parent(f)}\ {}^{j}M_f,

with :math:`X_J` by joint type, in Pinocchio's own coordinates (so the same ``q`` goes in):

===========================  ===========  ================================================
joint                        q            :math:`X_J`
===========================  ===========  ================================================
RX, RY, RZ, RevoluteUnal.    angle        rotation :math:`R(a, q)` about the axis
RUBX/Y/Z, RUB unaligned      (cos, sin)   :math:`c I + s [a]_\times + (1 - c) a a^T`
PX, PY, PZ, PrismaticUnal.   m            translation :math:`q a`
Planar                       x, y, c, s   :math:`R_z` from (c, s), translation (x, y, 0)
FreeFlyer                    xyz, quat    quaternion (x, y, z, w) matrix, translation xyz
Spherical                    quat         quaternion matrix
SphericalZYX                 3 angles     :math:`R_z(q_0) R_y(q_1) R_x(q_2)`
Translation                  xyz          translation
===========================  ===========  ================================================

Quaternions are read as Eigen reads them (the unnormalised formula; unit norm is the caller's
constraint). Other joint types raise :class:`~wbik.exceptions.InvalidInputError`.
"""

from __future__ import annotations

from collections.abc import Iterable

import casadi as ca
import numpy as np
import pinocchio as pin

from wbik.exceptions import InvalidInputError

_AXIS = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _skew(a: ca.SX | ca.DM) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def axis_rotation(axis: np.ndarray, c: ca.SX, s: ca.SX) -> ca.SX:
    """Rodrigues' rotation about unit ``axis`` with cosine ``c`` and sine ``s``."""
    a = ca.DM(axis)
    return c * ca.DM.eye(3) + s * _skew(a) + (1 - c) * (a @ a.T)


def quaternion_matrix(x: ca.SX, y: ca.SX, z: ca.SX, w: ca.SX) -> ca.SX:
    """Rotation matrix of the quaternion (x, y, z, w), Eigen's ``toRotationMatrix`` formula."""
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def _rot(axis: str, angle: ca.SX) -> ca.SX:
    return axis_rotation(np.array(_AXIS[axis]), ca.cos(angle), ca.sin(angle))


def joint_axis(joint: pin.JointModel) -> np.ndarray:
    """Axis of a 1-DoF joint in its own frame."""
    short = joint.shortname()
    if short[-1] in _AXIS and not short.endswith("Unaligned"):
        return np.array(_AXIS[short[-1]])
    inner = joint.extract()
    axis = getattr(inner, "axis", None)
    if axis is None:
        raise InvalidInputError(f"cannot read the axis of joint type {short}")
    return np.asarray(axis, dtype=float)


def joint_motion(joint: pin.JointModel, q: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(R, p)`` of the joint motion :math:`X_J(q)` for this joint's coordinates ``q``."""
    short = joint.shortname()
    zero = ca.SX.zeros(3, 1)
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"):
        return axis_rotation(joint_axis(joint), ca.cos(q[0]), ca.sin(q[0])), zero
    if short.startswith("JointModelRUB") or short == "JointModelRevoluteUnboundedUnaligned":
        return axis_rotation(joint_axis(joint), q[0], q[1]), zero
    if short in ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"):
        return ca.SX.eye(3), ca.DM(joint_axis(joint)) * q[0]
    if short == "JointModelPlanar":
        c, s = q[2], q[3]
        R = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
        return R, ca.vertcat(q[0], q[1], 0)
    if short == "JointModelFreeFlyer":
        return quaternion_matrix(q[3], q[4], q[5], q[6]), ca.vertcat(q[0], q[1], q[2])
    if short == "JointModelSpherical":
        return quaternion_matrix(q[0], q[1], q[2], q[3]), zero
    if short == "JointModelSphericalZYX":
        return _rot("Z", q[0]) @ _rot("Y", q[1]) @ _rot("X", q[2]), zero
    if short == "JointModelTranslation":
        return ca.SX.eye(3), ca.vertcat(q[0], q[1], q[2])
    raise InvalidInputError(f"symbolic kinematics: joint type {short} is not supported")


#: Joint types whose coordinates carry a unit-norm constraint: (offset, length) in their q.
UNIT_NORM = {
    "JointModelFreeFlyer": (3, 4),
    "JointModelSpherical": (0, 4),
    "JointModelPlanar": (2, 2),
    "JointModelRUBX": (0, 2),
    "JointModelRUBY": (0, 2),
    "JointModelRUBZ": (0, 2),
    "JointModelRevoluteUnboundedUnaligned": (0, 2),
}


class SymbolicKinematics:
    """Symbolic placements of a Pinocchio model's joints and frames as functions of ``q``.

    Parameters
    ----------
    model : pinocchio.Model
    q : casadi.SX (nq, 1), optional
        The configuration symbol (a fresh one by default).
    joints : iterable of int, optional
        Joint indices whose placements are needed (their ancestors are added); default all.
    """

    def __init__(
        self, model: pin.Model, q: ca.SX | None = None, joints: Iterable[int] | None = None
    ) -> None:
        self.model = model
        self.q = ca.SX.sym("q", model.nq) if q is None else q
        needed = set(range(1, model.njoints)) if joints is None else set()
        for jid in joints or ():
            needed |= set(model.supports[jid]) - {0}
        self.R: dict[int, ca.SX] = {0: ca.SX.eye(3)}
        self.p: dict[int, ca.SX] = {0: ca.SX.zeros(3, 1)}
        for jid in sorted(needed):  # parents have smaller indices in Pinocchio
            joint = model.joints[jid]
            parent = model.parents[jid]
            M = model.jointPlacements[jid]
            Rj, pj = joint_motion(joint, self.q[joint.idx_q : joint.idx_q + joint.nq])
            Rp = self.R[parent] @ ca.DM(M.rotation)
            pp = self.R[parent] @ ca.DM(M.translation) + self.p[parent]
            self.R[jid] = Rp @ Rj
            self.p[jid] = Rp @ pj + pp

    def frame(self, fid: int) -> tuple[ca.SX, ca.SX]:
        """``(R, p)`` of frame ``fid`` in the world."""
        f = self.model.frames[fid]
        j = f.parentJoint
        if j not in self.R:
            raise InvalidInputError(f"frame {f.name!r}: its joint was not generated")
        R = self.R[j] @ ca.DM(f.placement.rotation)
        p = self.R[j] @ ca.DM(f.placement.translation) + self.p[j]
        return R, p

    def function(self, frames: Iterable[int] | None = None) -> ca.Function:
        """``casadi.Function`` q -> (12, n) matrix: column k is ``[p; vec(R)]`` of frame k.

        ``frames`` lists frame indices (default: every frame of the model).
        """
        frames = range(len(self.model.frames)) if frames is None else frames
        cols = []
        for fid in frames:
            R, p = self.frame(fid)
            cols.append(ca.vertcat(p, ca.reshape(R, 9, 1)))
        return ca.Function("fk", [self.q], [ca.horzcat(*cols)])


def log3(R: ca.SX) -> ca.SX:
    r"""Symbolic :math:`\log_3(R)` (3,), smooth at the identity.

    :math:`\omega = \tfrac12 f(c)\, \mathrm{vee}(R - R^T)` with :math:`c = (\mathrm{tr} R - 1)/2`
    and :math:`f(c) = \arccos(c)/\sqrt{1 - c^2} = \theta/\sin\theta`, replaced near
    :math:`c = 1` by its series :math:`1 + (1-c)/3 + 2(1-c)^2/15` (error below 1e-18 there) so
    that value and derivatives stay finite at zero rotation; the other branch sees a clamped
    ``c`` for the same reason. Valid for :math:`\theta < \pi`.
    """
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1) / 2
    edge = 1 - 1e-6
    cs = ca.fmin(ca.fmax(c, -1 + 1e-12), edge)
    f_far = ca.acos(cs) / ca.sqrt(1 - cs * cs)
    u = 1 - c
    f_near = 1 + u / 3 + 2 * u * u / 15
    f = ca.if_else(c > edge, f_near, f_far)
    vee = ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    return 0.5 * f * vee
