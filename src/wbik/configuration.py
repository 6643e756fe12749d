"""Kinematic state of a robot at one configuration q: the per-step *data* side.

One forward-kinematics pass (joint placements and joint Jacobians) runs per ``update(q)``;
every frame pose and frame Jacobian the tasks ask for is then read from it without recomputation.
The centre of mass and its Jacobian are computed on first request, once per q.

Conventions
-----------
* ``q`` (nq,) lives on the configuration manifold (free-flyer: xyz + unit quaternion xyzw;
  planar: x, y, cos, sin; continuous joints: cos, sin).
* ``v`` (nv,) is a tangent velocity (m/s, rad/s); ``dq = v * dt`` a tangent displacement.
* Frame Jacobians map v to a spatial velocity ``[linear; angular]`` expressed in the chosen
  reference: ``pin.LOCAL`` (frame axes, at the frame origin), ``pin.WORLD`` (world axes, at the
  world origin) or ``pin.LOCAL_WORLD_ALIGNED`` (world axes, at the frame origin).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik._checks import check_dt, check_vector
from wbik.exceptions import InvalidInputError
from wbik.robot import Robot

#: A unit quaternion or a unit (cos, sin) pair in q is accepted when its norm is within this of
#: 1 (relative): further off it would scale the robot (Pinocchio reads it as it is).
UNIT_NORM_TOL = 1e-6


def unit_norm_groups(model: pin.Model) -> list[tuple[str, str, int, int]]:
    """The pieces of q that must have unit norm: ``(joint name, kind, idx_q, size)`` for every
    quaternion (free flyer xyzw in ``q[idx+3 : idx+7]``, spherical joint) and every (cos, sin)
    pair (continuous joint, planar base in ``q[idx+2 : idx+4]``)."""
    groups = []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        kind = joint.shortname()
        name = model.names[jid]
        if kind == "JointModelFreeFlyer":
            groups.append((name, "free-flyer quaternion", joint.idx_q + 3, 4))
        elif kind == "JointModelSpherical":
            groups.append((name, "spherical-joint quaternion", joint.idx_q, 4))
        elif kind == "JointModelPlanar":
            groups.append((name, "planar (cos, sin)", joint.idx_q + 2, 2))
        elif joint.nq == 2 and joint.nv == 1:  # continuous (JointModelRUB*)
            groups.append((name, "continuous-joint (cos, sin)", joint.idx_q, 2))
    return groups


#: What :func:`unit_index` returns: the groups, the gather indices and the group starts.
UnitIndex = tuple[list[tuple[str, str, int, int]], np.ndarray, np.ndarray]


def unit_index(model: pin.Model) -> UnitIndex:
    """``(groups, gather, starts)``: the groups of :func:`unit_norm_groups`, the indices of their
    entries in q, and where each group starts in that gather (for ``np.add.reduceat``)."""
    groups = unit_norm_groups(model)
    gather = np.array([i for _, _, start, size in groups for i in range(start, start + size)])
    starts = np.cumsum([0] + [size for *_, size in groups[:-1]]) if groups else np.zeros(0)
    return groups, gather.astype(int), np.asarray(starts, dtype=int)


def check_q(q: ArrayLike, index: UnitIndex, nq: int, what: str = "q") -> np.ndarray:
    """``q`` as a float vector of ``nq``, finite, with the unit-norm pieces of ``index``
    (:func:`unit_index` of the model) of unit norm to ``UNIT_NORM_TOL``; else raise naming
    ``what``, the index range, the joint and the norm found."""
    q = check_vector(q, nq, what)
    groups, gather, starts = index
    if groups:
        norms = np.sqrt(np.add.reduceat(q[gather] ** 2, starts))
        bad = np.abs(norms - 1.0) > UNIT_NORM_TOL
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            name, kind, start, size = groups[k]
            raise InvalidInputError(
                f"{what}[{start}:{start + size}] = {q[start : start + size].tolist()}: the "
                f"{kind} of joint {name!r} must have unit norm, got norm {norms[k]:.6g}"
            )
    return q


_ROWS = {"all": slice(0, 6), "translation": slice(0, 3), "rotation": slice(3, 6)}
_REFERENCES = {
    pin.LOCAL: pin.LOCAL,
    pin.WORLD: pin.WORLD,
    pin.LOCAL_WORLD_ALIGNED: pin.LOCAL_WORLD_ALIGNED,
    "local": pin.LOCAL,
    "world": pin.WORLD,
    "local_world_aligned": pin.LOCAL_WORLD_ALIGNED,
}


class Configuration:
    """Robot kinematics at configuration ``q``.

    Parameters
    ----------
    robot : Robot
        The (constant) robot model.
    q : ndarray, optional
        Configuration (nq,). Defaults to ``robot.q_ref``.
    """

    def __init__(self, robot: Robot, q: np.ndarray | None = None) -> None:
        if not isinstance(robot, Robot):
            hint = (
                "; wrap a Pinocchio model: wbik.Configuration(wbik.Robot(model))"
                if isinstance(robot, pin.Model)
                else ""
            )
            raise InvalidInputError(
                f"Configuration: expected a wbik.Robot, got {type(robot).__name__}{hint}"
            )
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.q = check_vector(robot.q_ref if q is None else q, robot.model.nq, "q").copy()
        self._com_ready = False
        self.update(self.q)

    # ------------------------------------------------------------------ state
    def check_configuration(self, q: np.ndarray) -> np.ndarray:
        """Validate ``q``: shape (nq,), finite, and every quaternion (free-flyer base, spherical
        joint) and (cos, sin) pair (planar base, continuous joint) of unit norm to within
        ``UNIT_NORM_TOL`` (relative): a pair such as (2, 0) would scale the robot.

        Raises
        ------
        InvalidInputError
            Naming the index range, the joint and the norm found.
        """
        index = getattr(self, "_unit_idx", None)
        if index is None:
            index = self._unit_idx = unit_index(self.model)
        return check_q(q, index, self.model.nq, "q")

    def update(self, q: np.ndarray | None = None) -> None:
        """Run forward kinematics at ``q`` (joint placements, joint Jacobians, frame poses)."""
        if q is not None:
            self.q[:] = self.check_configuration(q)
        self._kinematics()

    def _kinematics(self) -> None:
        pin.computeJointJacobians(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)
        self._com_ready = False
        self._jacobians_ready = True

    def update_placements(self, q: np.ndarray | None = None) -> None:
        """Joint and frame placements at ``q`` only (one forward-kinematics pass, no
        Jacobians), for code that reads poses first: the Jacobians and the CoM are computed
        when first asked for (:meth:`ensure_jacobians`, :meth:`ensure_com`)."""
        if q is not None:
            self.q[:] = self.check_configuration(q)
        pin.framesForwardKinematics(self.model, self.data, self.q)
        self._com_ready = False
        self._jacobians_ready = False

    def ensure_jacobians(self) -> None:
        """Compute the joint Jacobians at ``q`` if :meth:`update_placements` left them out."""
        if not self._jacobians_ready:
            pin.computeJointJacobians(self.model, self.data, self.q)
            self._jacobians_ready = True

    # ------------------------------------------------------------------ frames
    def _frame_index(self, frame: str | int) -> int:
        """Frame id of a name, or an integer id checked to be in ``[0, nframes)``."""
        if isinstance(frame, str):
            return self.robot.frame_id(frame)
        n = self.model.nframes
        if isinstance(frame, (bool, np.bool_)) or not isinstance(frame, (int, np.integer)):
            raise InvalidInputError(
                f"frame must be a frame name or an integer id, got {type(frame).__name__} {frame!r}"
            )
        if not 0 <= frame < n:
            raise InvalidInputError(
                f"frame id {int(frame)} is out of range: robot {self.robot.name!r} has {n} "
                f"frames (ids 0 to {n - 1})"
            )
        return int(frame)

    def frame_pose(self, frame: str | int) -> pin.SE3:
        """Pose of ``frame`` in the world (``pinocchio.SE3``, a copy).

        ``frame`` is a name or an integer frame id in ``[0, nframes)`` (negative ids are not
        counted from the end).
        """
        return pin.SE3(self.data.oMf[self._frame_index(frame)])

    def frame_jacobian(
        self, frame: str | int, reference: pin.ReferenceFrame | str = pin.LOCAL
    ) -> np.ndarray:
        """Jacobian (6, nv) of ``frame``'s spatial velocity ``[linear; angular]``.

        ``reference`` is ``pin.LOCAL``, ``pin.WORLD`` or ``pin.LOCAL_WORLD_ALIGNED`` (or their
        lower-case names); there is no default-by-accident: LOCAL is stated here.
        """
        fid = self._frame_index(frame)
        try:
            rf = _REFERENCES[reference]
        except (KeyError, TypeError):
            raise InvalidInputError(
                f"reference must be pin.LOCAL, pin.WORLD or pin.LOCAL_WORLD_ALIGNED, got {reference!r}"
            ) from None
        return pin.getFrameJacobian(self.model, self.data, fid, rf)

    # ------------------------------------------------------------------ centre of mass
    def ensure_com(self) -> None:
        """Compute the CoM and its Jacobian at ``q`` (once per configuration)."""
        if not self._com_ready:
            self.ensure_jacobians()
            # From the joint Jacobians _kinematics computed: no second kinematics pass.
            pin.jacobianCenterOfMass(self.model, self.data, False)
            self._com_ready = True

    @property
    def com(self) -> np.ndarray:
        """Centre of mass in the world (3,), metres."""
        self.ensure_com()
        return self.data.com[0].copy()

    @property
    def com_jacobian(self) -> np.ndarray:
        """Jacobian (3, nv) of the centre of mass in world axes."""
        self.ensure_com()
        return self.data.Jcom.copy()

    # ------------------------------------------------------------------ singularity measures
    def jacobian_singular_values(
        self,
        frame: str | int,
        rows: str = "all",
        reference: pin.ReferenceFrame | str = pin.LOCAL_WORLD_ALIGNED,
        *,
        include_base: bool = False,
    ) -> np.ndarray:
        """Singular values of a frame Jacobian; ``rows`` is "all", "translation" or "rotation".

        The columns of a floating or planar base are left out unless ``include_base``: the
        base can move a frame in every direction, which would hide the limbs' singularities
        (the same columns as :class:`~wbik.ManipulabilityTask`).
        """
        if rows not in _ROWS:
            raise InvalidInputError(f"rows must be one of {sorted(_ROWS)}, got {rows!r}")
        J = self.frame_jacobian(frame, reference)[_ROWS[rows]]
        if not include_base and self.robot.base_nv:
            J = J[:, self.robot.base_nv :]
        return np.linalg.svd(J, compute_uv=False)

    def manipulability(
        self, frame: str | int, rows: str = "all", *, include_base: bool = False
    ) -> float:
        """Yoshikawa's index ``sqrt(det(J J^T))`` of the frame Jacobian (rows selectable, base
        columns as in :meth:`jacobian_singular_values`)."""
        s = self.jacobian_singular_values(frame, rows, include_base=include_base)
        return float(np.prod(s))

    def condition_number(
        self, frame: str | int, rows: str = "all", *, include_base: bool = False
    ) -> float:
        """Ratio of the largest to the smallest singular value (``inf`` at a singularity)."""
        s = self.jacobian_singular_values(frame, rows, include_base=include_base)
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    # ------------------------------------------------------------------ manifold
    def integrate(self, v: np.ndarray, dt: float) -> np.ndarray:
        """Configuration reached from ``q`` after velocity ``v`` for ``dt`` seconds (new array).

        ``v`` (nv,) must be finite; ``dt`` a real number > 0 and finite (NumPy scalars
        accepted, ``bool`` rejected: see :func:`wbik._checks.check_dt`).
        """
        dt = check_dt(dt, "integrate: dt")
        v = check_vector(v, self.model.nv, "v")
        return pin.integrate(self.model, self.q, v * dt)

    def integrate_inplace(self, v: np.ndarray, dt: float) -> None:
        """Move to ``integrate(v, dt)`` and update kinematics there (same checks of ``v`` and
        ``dt``, O(1) in the common case: this runs in control loops)."""
        if type(dt) is not float or not 0.0 < dt < math.inf:
            dt = check_dt(dt, "integrate_inplace: dt")
        if not (
            isinstance(v, np.ndarray)
            and v.shape == (self.model.nv,)
            and (math.isfinite(v @ v) or np.isfinite(v).all())
        ):
            v = check_vector(v, self.model.nv, "v")
        # pin.integrate keeps quaternions and cos/sin pairs on the manifold: no re-validation.
        self.q = pin.integrate(self.model, self.q, v * dt)
        self._kinematics()

    def difference(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """Tangent vector (nv,) taking ``q_a`` to ``q_b``: ``integrate(q_a, d) == q_b``."""
        q_a = self.check_configuration(q_a)
        q_b = self.check_configuration(q_b)
        return pin.difference(self.model, q_a, q_b)

    def copy(self) -> Configuration:
        """A new configuration of the same robot at the same ``q``."""
        return Configuration(self.robot, self.q)

    def __reduce__(self) -> tuple[type[Configuration], tuple[Robot, np.ndarray]]:
        """Pickle (and deep-copy) as ``(robot, q)``: the kinematics are recomputed at ``q``.

        The robot pickles as its recipe (see :meth:`wbik.Robot.__reduce__`) and is shared, not
        copied, by ``copy.deepcopy``.
        """
        return (type(self), (self.robot, self.q.copy()))

    def __repr__(self) -> str:
        return f"Configuration({self.robot.name!r}, q={np.array2string(self.q, precision=3)})"
