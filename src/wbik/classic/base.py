r"""The common interface of the classical IK methods: ``robot, frame, target, q0 -> result``.

Every method is a class built once per (robot, frame) (it may precompute the chain, a symbolic
model or a trained network) whose :meth:`IKMethod.solve` takes a target and a start and returns
a :class:`ClassicIKResult`.

Targets
-------
A ``pinocchio.SE3`` or a (4, 4) homogeneous matrix is a *pose* target; a (3,) vector is a
*position* target. A method that only solves positions (CCD, FABRIK, the planar 2-link arm)
uses the translation of a pose target and says so in ``result.mode``.

Errors (the same for every method, from a fresh Pinocchio forward kinematics of ``result.q``)
-----------------------------------------------------------------------------------------------
.. math:: e_p = \|p(q) - p_t\| \ [\mathrm{m}], \qquad
          e_R = \|\log_3(R_t^T R(q))\| \ [\mathrm{rad}],

and ``success`` means :math:`e_p \le` ``tolerance`` and, for a pose target,
:math:`e_R \le` ``tolerance``. The iterative methods drive the stacked error
:math:`e = (p - p_t;\ \log_3(R_t^T R))` whose Jacobian is
:math:`J_e = (J_v;\ J_{\log_3}(R_t^T R)\, R^T J_\omega)` with :math:`(J_v; J_\omega)` the
LOCAL_WORLD_ALIGNED frame Jacobian (:meth:`Chain.error_and_jacobian`).

Never NaN: a method whose iterate becomes non-finite stops with ``status="diverged"`` and returns
its last finite iterate; unreachable or singular targets are reported in ``status``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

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

#: Statuses a result can carry.
STATUSES = (
    "converged",  # tolerance reached
    "max_iterations",  # iteration cap reached without the tolerance
    "stagnated",  # the error stopped decreasing (local minimum, limits, singularity)
    "diverged",  # the iterate became non-finite (e.g. a pseudo-inverse step at a singularity)
    "unreachable",  # closed forms: the target is out of reach
    "singular",  # closed forms: a solution at a singular configuration (one is chosen)
    "infeasible",  # NLP: IPOPT found no point meeting the constraints
    "approximate",  # learned IK: a prediction outside the tolerance (not refined)
    "failed",  # anything else (solver error)
)


#: What :meth:`IKMethod._solve` returns: ``(q, status, history, info)``.
Outcome = tuple[np.ndarray, str, list[tuple[float, float]], dict[str, Any]]


@dataclass
class Target:
    """A parsed IK target: a position (3,) [m] and, for a pose, a rotation (3, 3)."""

    position: np.ndarray
    rotation: np.ndarray | None = None

    @property
    def is_pose(self) -> bool:
        return self.rotation is not None

    @property
    def se3(self) -> pin.SE3:
        """The target as an SE3 (identity rotation for a position target)."""
        R = np.eye(3) if self.rotation is None else self.rotation
        return pin.SE3(R, self.position)

    def position_only(self) -> Target:
        return Target(self.position)


def parse_target(target: Any, mode: str | None = None) -> Target:
    """Validate ``target`` (SE3, 4x4 matrix or 3-vector) and return a :class:`Target`.

    ``mode`` ``"pose"`` or ``"position"`` forces the kind; ``None`` infers it from the shape.
    """
    if isinstance(target, Target):
        out = target
    elif isinstance(target, pin.SE3):
        out = Target(np.array(target.translation, dtype=float), np.array(target.rotation))
    else:
        try:
            arr = np.asarray(target, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(
                "target must be a pinocchio.SE3, a 4x4 matrix or a 3-vector, got "
                f"{type(target).__name__}"
            ) from None
        if arr.shape == (3,):
            out = Target(arr.copy())
        elif arr.shape == (4, 4):
            if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
                raise InvalidInputError("target: last row of a 4x4 pose must be (0, 0, 0, 1)")
            out = Target(arr[:3, 3].copy(), arr[:3, :3].copy())
        else:
            raise InvalidInputError(
                f"target must be a pinocchio.SE3, a 4x4 matrix or a 3-vector, got shape {arr.shape}"
            )
    if not np.all(np.isfinite(out.position)) or (
        out.rotation is not None and not np.all(np.isfinite(out.rotation))
    ):
        raise InvalidInputError("target has non-finite entries")
    if out.rotation is not None:
        R = out.rotation
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise InvalidInputError("target rotation is not a rotation matrix (R^T R != I)")
    if mode is None:
        return out
    if mode == "position":
        return out.position_only()
    if mode == "pose":
        if not out.is_pose:
            raise InvalidInputError("mode='pose' needs an SE3 or 4x4 target, got a 3-vector")
        return out
    raise InvalidInputError(f"mode must be 'pose', 'position' or None, got {mode!r}")


@dataclass
class ClassicIKResult:
    """What every method's :meth:`IKMethod.solve` returns.

    Attributes
    ----------
    q : ndarray (nq,)
        The configuration found (always finite; the best iterate for iterative methods).
    success : bool
        Position error, and rotation error for a pose target, within ``tolerance``.
    position_error : float
        :math:`\\|p(q) - p_t\\|` [m], from a fresh Pinocchio forward kinematics.
    rotation_error : float
        :math:`\\|\\log_3(R_t^T R(q))\\|` [rad] (computed for pose targets; 0 for positions).
    iterations : int
        Iterations (Jacobian steps, CCD/FABRIK sweeps, IPOPT iterations; 0 for closed forms).
    time : float
        Wall time of the solve [s], validation excluded.
    method : str
        Name of the method.
    status : str
        One of :data:`STATUSES`.
    mode : str
        ``"pose"`` or ``"position"``: what was solved.
    history : ndarray (k, 2)
        Position [m] and rotation [rad] error per iteration (the start first).
    within_limits : bool
        Every limited coordinate of ``q`` inside its limits (to 1e-9).
    info : dict
        Method-specific details (branches, damping, singular values, solver status, ...).
    """

    q: np.ndarray
    success: bool
    position_error: float
    rotation_error: float
    iterations: int
    time: float
    method: str
    status: str
    mode: str
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    within_limits: bool = True
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def errors(self) -> tuple[float, float]:
        """``(position_error [m], rotation_error [rad])``."""
        return self.position_error, self.rotation_error

    def __repr__(self) -> str:
        return (
            f"ClassicIKResult({self.method}: success={self.success}, status={self.status!r}, "
            f"errors=({self.position_error:.2e} m, {self.rotation_error:.2e} rad), "
            f"iterations={self.iterations}, time={1e3 * self.time:.3f} ms)"
        )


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


class IKMethod:
    """Base class: a method bound to one robot and one frame.

    Parameters
    ----------
    robot : Robot
        The robot.
    frame : str
        The frame to place (default: the robot's first end effector).
    tolerance : float
        Success threshold on the position error [m] and the rotation error [rad].
    max_iterations : int
        Iteration cap of iterative methods.
    restarts : int
        On failure, restarts from configurations drawn uniformly inside the limits (seeded
        by ``seed``), keeping the best result. Default 0: a single start.
    include_base : bool
        Whether a free-flyer or planar base moves (default: held at ``q0``).
    """

    name: str = "method"
    #: Whether the method solves pose targets (otherwise it solves the position part).
    solves_pose: bool = True
    #: Whether iterations mean anything (closed forms: False).
    iterative: ClassVar[bool] = True

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        tolerance: float = 1e-6,
        max_iterations: int = 200,
        restarts: int = 0,
        seed: int | None = 0,
        include_base: bool = False,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInputError(f"robot must be a wbik.Robot, got {type(robot).__name__}")
        if frame is None:
            frame = robot.frame("end_effectors")
        self.robot = robot
        self.frame = frame
        self.tolerance = positive(tolerance, "tolerance")
        if not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise InvalidInputError(
                f"max_iterations must be an integer >= 1, got {max_iterations!r}"
            )
        self.max_iterations = int(max_iterations)
        if not isinstance(restarts, (int, np.integer)) or restarts < 0:
            raise InvalidInputError(f"restarts must be an integer >= 0, got {restarts!r}")
        self.restarts = int(restarts)
        self.rng = np.random.default_rng(seed)
        self.chain = Chain(robot, frame, include_base=include_base)

    # ------------------------------------------------------------------ public
    def solve(
        self, target: Any, q0: np.ndarray | None = None, *, mode: str | None = None
    ) -> ClassicIKResult:
        """Solve for ``target`` from ``q0`` (default ``robot.q_ref``).

        Parameters
        ----------
        target : pinocchio.SE3, ndarray (4, 4) or ndarray (3,)
            Pose or position of the frame in the world [m].
        q0 : ndarray (nq,), optional
            Start (iterative methods) or branch selector (closed forms).
        mode : {"pose", "position"}, optional
            Force the kind of target (a pose target's translation alone for ``"position"``).

        Returns
        -------
        ClassicIKResult
        """
        target = parse_target(target, mode)
        if target.is_pose and not self.solves_pose:
            target = target.position_only()
        q0 = self.check_q(self.robot.q_ref if q0 is None else q0)
        t0 = time.perf_counter()
        best: tuple[np.ndarray, float, float, bool, str, list, dict] | None = None
        start = q0
        iterations = 0
        for attempt in range(self.restarts + 1):
            q, status, history, info = self._solve(target, start)
            iterations += max(len(history) - 1, 0)
            if not np.all(np.isfinite(q)):  # never hand back NaN
                q, status = start.copy(), "diverged"
            ep, er = self.chain.errors(q, target)
            ok = ep <= self.tolerance and er <= self.tolerance
            if (
                best is None
                or (ok and not best[3])
                or (ok == best[3] and ep + er < best[1] + best[2])
            ):
                best = (q, ep, er, ok, status, history, info)
            if ok or attempt == self.restarts:
                break
            start = self.robot.random_configuration(self.rng)
        elapsed = time.perf_counter() - t0
        assert best is not None  # the loop runs at least once
        q, ep, er, ok, status, history, info = best
        if ok and status in ("max_iterations", "stagnated", "failed", "infeasible", "approximate"):
            status = "converged"  # within tolerance whatever the solver's own verdict
        info = dict(info, attempts=attempt + 1)
        return ClassicIKResult(
            q=q,
            success=bool(ok),
            position_error=ep,
            rotation_error=er,
            iterations=iterations,
            time=elapsed,
            method=self.name,
            status=status,
            mode="pose" if target.is_pose else "position",
            history=np.asarray(history, dtype=float).reshape(-1, 2),
            within_limits=self.robot.within_limits(q, 1e-9),
            info=info,
        )

    def check_q(self, q: Any) -> np.ndarray:
        """Validate a configuration: shape (nq,), finite, unit base quaternion."""
        try:
            arr = np.array(q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(f"q0 must be an array of {self.robot.nq} numbers") from None
        if arr.shape != (self.robot.nq,):
            raise InvalidInputError(f"q0 must have shape ({self.robot.nq},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(
                f"q0 has non-finite entries at indices {np.flatnonzero(~np.isfinite(arr)).tolist()}"
            )
        if self.robot.base == "free_flyer" and abs(np.linalg.norm(arr[3:7]) - 1.0) > 1e-6:
            raise InvalidInputError("q0: base quaternion q[3:7] must have unit norm")
        return arr

    # ------------------------------------------------------------------ to implement
    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        """Return ``(q, status, history, info)``; ``history`` holds (position, rotation) errors."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.robot.name!r}, {self.frame!r})"


def positive(value: Any, what: str, *, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (or >= 0), else :class:`InvalidInputError`."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise InvalidInputError(
            f"{what} must be finite and {'>=' if allow_zero else '>'} 0, got {value!r}"
        )
    return x


class Stagnation:
    """Stopping rule: no relative improvement of ``min_decrease`` in ``patience`` iterations."""

    def __init__(self, patience: int = 20, min_decrease: float = 1e-3) -> None:
        self.patience = patience
        self.min_decrease = min_decrease
        self.best = np.inf
        self.since = 0

    def __call__(self, error: float) -> bool:
        if error < (1.0 - self.min_decrease) * self.best:
            self.best = error
            self.since = 0
            return False
        self.since += 1
        return self.since >= self.patience


class JacobianIteration(IKMethod):
    r"""Shared loop of the Jacobian methods: :math:`q_{k+1} = q_k \oplus \Delta q_k`.

    Subclasses give :meth:`step` (the update over the chain columns). Stopping rules: the
    tolerance (``"converged"``), the iteration cap (``"max_iterations"``), stagnation
    (``"stagnated"``: the error norm did not drop by a relative ``1e-3`` in ``patience``
    iterations) and a non-finite step (``"diverged"``). Limited coordinates are clipped into
    their limits after every step when ``clamp_limits`` (the simplest way to respect them).
    """

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        clamp_limits: bool = True,
        patience: int = 20,
        max_step: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        self.clamp_limits = bool(clamp_limits)
        self.patience = int(patience)
        self.max_step = None if max_step is None else positive(max_step, "max_step")
        self.last_steps: list[float] = []

    def step(self, J: np.ndarray, e: np.ndarray, q: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The update (n,) over the chain columns from Jacobian ``J`` and error ``e``."""
        raise NotImplementedError

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        chain = self.chain
        q = q0.copy()
        if self.clamp_limits:
            chain.clamp(q)
        history: list[tuple[float, float]] = []
        stagnation = Stagnation(self.patience)
        info: dict[str, Any] = {}
        self.last_steps = []
        best_q, best_err = q.copy(), np.inf
        status = "max_iterations"
        pose = target.is_pose
        for k in range(self.max_iterations + 1):
            e, J = chain.error_and_jacobian(q, target)
            ep = float(np.linalg.norm(e[:3]))
            er = float(np.linalg.norm(e[3:])) if pose else 0.0
            history.append((ep, er))
            err = max(ep, er)
            if err < best_err:
                best_q, best_err = q.copy(), err
            if err <= self.tolerance:
                status = "converged"
                break
            if k == self.max_iterations:
                break
            if stagnation(float(np.linalg.norm(e))):
                status = "stagnated"
                break
            dq = self.step(J, e, q, info)
            norm = float(np.linalg.norm(dq))
            self.last_steps.append(norm)
            if not np.isfinite(norm):
                status = "diverged"
                break
            if self.max_step is not None and norm > self.max_step:
                dq *= self.max_step / norm
            q = chain.integrate(q, dq)
            if self.clamp_limits:
                chain.clamp(q)
        info["max_step_norm"] = max(self.last_steps, default=0.0)
        return best_q, status, history, info


def svd(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD ``J = U diag(s) Vt``."""
    return np.linalg.svd(J, full_matrices=False)


MethodFactory = Callable[..., IKMethod]
