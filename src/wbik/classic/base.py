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

This module holds the methods' base classes (:class:`IKMethod`, and :class:`JacobianIteration`,
the loop the Jacobian methods share) and their small helpers; the interface's pieces have a
module each, and are importable from here too: :mod:`~wbik.classic.target` (:class:`Target`,
:func:`parse_target`), :mod:`~wbik.classic.result` (:class:`ClassicIKResult`, ``STATUSES``),
:mod:`~wbik.classic.chain` (:class:`Chain`, :class:`ChainJoint`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from wbik.classic.chain import Chain
from wbik.classic.chain import ChainJoint as ChainJoint
from wbik.classic.result import STATUSES as STATUSES
from wbik.classic.result import ClassicIKResult
from wbik.classic.target import Target, parse_target
from wbik.exceptions import InvalidInputError
from wbik.robot import Robot

#: What :meth:`IKMethod._solve` returns: ``(q, status, history, info)``.
Outcome = tuple[np.ndarray, str, list[tuple[float, float]], dict[str, Any]]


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
