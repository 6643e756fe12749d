r"""Yoshikawa's manipulability of a frame: raising it (gradient task) and keeping a floor.

Index
-----
For the frame Jacobian :math:`J` (LOCAL_WORLD_ALIGNED, rows selected by ``rows``, columns
restricted to the task's joints, m x k),

.. math:: w(q) = \prod_{i=1}^{\min(m,k)} \sigma_i(J) = \sqrt{\det(J J^T)}\ (m \le k)
          \quad\text{or}\quad \sqrt{\det(J^T J)}\ (m > k),

in the product of the units of the kept rows: m^3 for ``"translation"``, 1 (rad/rad) for
``"rotation"``, m^3 for ``"all"``. LOCAL and LOCAL_WORLD_ALIGNED give the same w (they differ by
a rotation); WORLD (Jacobian at the world origin) does not, it is offered by
:func:`manipulability_and_gradient` for completeness.

Gradient
--------
With :math:`J = U \Sigma V^T`, :math:`\partial w/\partial q_j = \langle M, \partial J/\partial q_j
\rangle_F` where :math:`M = \sum_i (\prod_{l \ne i} \sigma_l) u_i v_i^T` (equal to
:math:`w\, (J^+)^T` at full rank, computed by a Cholesky solve there). The Jacobian's derivative
follows from its own columns (no kinematic Hessian needed; Pinocchio 3.8's Python bindings have
none). Column i of the LOCAL_WORLD_ALIGNED Jacobian is :math:`(l_i; \omega_i)`; for a tangent
coordinate j (revolute, prismatic, or any coordinate of a multi-DoF joint, in the tangent)

.. math:: \partial (l_i; \omega_i)/\partial q_j =
          (\omega_j \times l_i;\ \omega_j \times \omega_i)  \text{ if joint(j) is joint(i) or above it}, \\
          (\omega_i \times l_j;\ 0)                          \text{ otherwise (j below i: only the point moves)}.

Contracted with M this costs O(k^2): :math:`\nabla w_j = \omega_j \cdot \sum_{i \preceq} (l_i
\times M^l_i + \omega_i \times M^\omega_i) + l_j \cdot \sum_{i \succ} (M^l_i \times \omega_i)`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik import native
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot

_ROWS = {"all": slice(0, 6), "translation": slice(0, 3), "rotation": slice(3, 6)}
#: Below this ratio of the Cholesky diagonal's extremes the SVD path takes over (near-singular).
_CHOL_RTOL = 1e-5


def tangent_columns(
    robot_or_model: Robot | pin.Model, joints: Sequence[str] | None, *, skip_base: bool = True
) -> np.ndarray:
    """Tangent indices of ``joints`` (names), default every joint but a floating/planar base."""
    model: pin.Model = robot_or_model.model if hasattr(robot_or_model, "model") else robot_or_model
    base_nv = getattr(robot_or_model, "base_nv", 0) if skip_base else 0
    if joints is None:
        return np.arange(base_nv, model.nv)
    idx: list[int] = []
    for name in joints:
        if not model.existJointName(name):
            raise InvalidInputError(f"unknown joint {name!r}")
        j = model.joints[model.getJointId(name)]
        idx += range(j.idx_v, j.idx_v + j.nv)
    return np.array(sorted(set(idx)), dtype=int)


def ancestor_mask(model: pin.Model, cols: np.ndarray) -> np.ndarray:
    """A[a, b] = 1 when the joint of tangent column ``cols[a]`` is that of ``cols[b]`` or above it."""
    owner = np.empty(model.nv, dtype=int)
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        owner[j.idx_v : j.idx_v + j.nv] = jid
    supports = [set(model.supports[jid]) for jid in range(model.njoints)]
    own = owner[cols]
    return np.array([[a in supports[b] for b in own] for a in own], dtype=float)


class ManipulabilityKernel:
    """Manipulability w and its gradient for one frame, over a fixed set of tangent columns.

    Parameters
    ----------
    model : pinocchio.Model
    frame_id : int
    rows : {"all", "translation", "rotation"}
    cols : array of int
        Tangent columns of the Jacobian kept (the frame's support is taken inside them).
    reference : pin.LOCAL_WORLD_ALIGNED or pin.WORLD
    """

    def __init__(
        self,
        model: pin.Model,
        frame_id: int,
        rows: str,
        cols: np.ndarray,
        reference: pin.ReferenceFrame,
    ) -> None:
        if rows not in _ROWS:
            raise InvalidInputError(f"rows must be one of {sorted(_ROWS)}, got {rows!r}")
        if reference not in (pin.LOCAL_WORLD_ALIGNED, pin.WORLD):
            raise InvalidInputError("reference must be pin.LOCAL_WORLD_ALIGNED or pin.WORLD")
        self.model, self.frame_id, self.rows, self.reference = model, frame_id, rows, reference
        self.nv = model.nv
        # Only the columns that move the frame matter: the others are zero in J and in dJ.
        # The derivative runs over all of them (a left-out joint inside the chain still bends
        # the kept columns); the index itself uses the kept ones.
        support: list[int] = []
        for jid in model.supports[model.frames[frame_id].parentJoint]:
            if jid == 0:  # the universe (pinocchio gives it idx_v = -1, nv = 1)
                continue
            j = model.joints[jid]
            support += range(j.idx_v, j.idx_v + j.nv)
        self.active = np.array(support, dtype=int)
        self.k = len(self.active)
        kept = set(int(c) for c in cols)
        self._keep = np.array([i for i, c in enumerate(support) if c in kept], dtype=int)
        self._keep_all = len(self._keep) == self.k
        self.all_cols = self.k == self.nv
        # above[i, j] = 1: joint(active[j]) is joint(active[i]) or above it.
        above = np.ascontiguousarray(ancestor_mask(model, self.active).T, dtype=np.int64)
        self._sel = _ROWS[rows]
        self._m = self._sel.stop - self._sel.start
        self._grad = np.zeros(self.k)
        self._native = native.Manipulability(
            self.nv, self.active.tolist(), self._keep.tolist(), above,
            reference == pin.WORLD, self._sel.start, self._m, _CHOL_RTOL,
        )  # fmt: skip

    def jacobian(self, data: pin.Data) -> np.ndarray:
        """The (6, k) frame Jacobian on the frame's support columns."""
        J = pin.getFrameJacobian(self.model, data, self.frame_id, self.reference)
        return J if self.all_cols else J[:, self.active]

    def gradient(self, data: pin.Data) -> tuple[float, np.ndarray]:
        r"""``(w, grad)``, ``grad`` (k,) over the support columns :attr:`active` (native:
        ``src/native/manipulability.cpp``; ``grad`` is its buffer, overwritten by the next
        call).

        The weight matrix ``M`` (``dw = <M, dJr>_F``) comes from a Cholesky solve of the
        Gram matrix at full rank, from the SVD near a singularity; then ``grad_j = W_j .
        sum_{i: j above i} (L x Ml + W x Ma)_i + L_j . sum_i T_ji (W x Ml)_i``, with ``T =
        A^T`` (WORLD) or ``A^T - 1`` (LOCAL_WORLD_ALIGNED: minus the sum over the i below j).
        A non-finite Jacobian gives ``w`` and ``grad`` NaN.
        """
        J = pin.getFrameJacobian(self.model, data, self.frame_id, self.reference)
        return self._native.gradient(J, self._grad), self._grad

    def value(self, data: pin.Data) -> float:
        """The index w alone."""
        J = self.jacobian(data)[self._sel]
        return float(
            np.prod(np.linalg.svd(J if self._keep_all else J[:, self._keep], compute_uv=False))
        )

    def evaluate(self, data: pin.Data) -> tuple[float, np.ndarray]:
        """``(w, grad)`` with ``grad`` over all nv tangent coordinates (zeros off the columns)."""
        w, g = self.gradient(data)
        full = np.zeros(self.nv)
        full[self.active] = g
        return w, full


def manipulability_and_gradient(
    configuration: Configuration,
    frame: str | int,
    rows: str = "all",
    *,
    reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED,
    joints: Sequence[str] | None = None,
) -> tuple[float, np.ndarray]:
    """Manipulability ``w`` of ``frame`` and its gradient (nv,) [units of w per rad or m].

    The gradient is with respect to the tangent coordinates (``q ⊕ h e_j``); columns of joints
    outside ``joints`` (default: all but a floating/planar base) are left out of the Jacobian.
    """
    robot = configuration.robot
    fid = robot.frame_id(frame) if isinstance(frame, str) else int(frame)
    kernel = ManipulabilityKernel(
        configuration.model, fid, rows, tangent_columns(robot, joints), reference
    )
    return kernel.evaluate(configuration.data)


def frame_jacobian_derivative(
    configuration: Configuration,
    frame: str | int,
    reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED,
) -> np.ndarray:
    """Derivative of the frame Jacobian along each tangent coordinate: H (nv, 6, nv), H[j] = dJ/dq_j.

    The explicit tensor (O(nv^3)); the tasks use the O(nv^2) contraction instead.
    """
    robot = configuration.robot
    model, data = configuration.model, configuration.data
    fid = robot.frame_id(frame) if isinstance(frame, str) else int(frame)
    J = pin.getFrameJacobian(model, data, fid, reference)
    A = ancestor_mask(model, np.arange(model.nv)).astype(bool)
    L, W = J[:3].T, J[3:].T  # (nv, 3)
    H = np.zeros((model.nv, 6, model.nv))
    for j in range(model.nv):
        for i in range(model.nv):
            if A[j, i]:
                if reference == pin.WORLD:
                    H[j, :3, i] = np.cross(W[j], L[i]) + np.cross(L[j], W[i])
                else:
                    H[j, :3, i] = np.cross(W[j], L[i])
                H[j, 3:, i] = np.cross(W[j], W[i])
            elif reference != pin.WORLD:
                H[j, :3, i] = np.cross(W[i], L[j])
    return H


class _RebindsOnArrival:
    """Pickling and ``copy.deepcopy`` leave the kernel behind (it holds the Pinocchio model
    and the native core's object): the copy binds again to its robot on arrival."""

    robot: Any
    bind: Any

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_kernel": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.robot is not None:
            self.bind(self.robot)


class ManipulabilityTask(_RebindsOnArrival, Task):
    r"""Raise the manipulability of ``frame`` by gradient projection (for a low priority level).

    Error (k,) [rad or m]: :math:`e = -\alpha\, \nabla_q \log w(q)`, capped to
    :math:`|e| \le` ``max_step``, on the task's tangent coordinates (default all but a
    floating/planar base); Jacobian: the matching rows of the identity. The task asks
    ``dq = gain * alpha * grad log w``: one gradient-ascent step of ``log w`` per control step
    (Liégeois's gradient projection; in the cascade it acts in the null space of the levels
    above, which is what strict priority means here). ``log w`` makes the step independent of
    w's units and grows it near singularities, where the cap keeps it bounded.

    Its rows span every coordinate it covers, so nothing below its level can move those: share
    the lowest level with the posture task (weighted), or make it the last level.

    Parameters
    ----------
    frame : str
        Frame whose Jacobian is measured.
    rows : {"all", "translation", "rotation"}
        Rows of the LOCAL_WORLD_ALIGNED Jacobian in the index.
    alpha : float
        Step per unit of gradient of ``log w`` [rad^2] (default 0.01).
    max_step : float
        Cap on the Euclidean norm of the requested step [rad] (default 0.05).
    joints : list of str, optional
        Joints whose columns enter the index and whose coordinates the task moves.
    cost, gain, lm_damping, name
        As for every task (cost in 1/rad); see :class:`~wbik.Task`.
    """

    toml_kind = "manipulability"
    toml_keys = {
        "cost": COMMON_KEYS["cost"],
        "gain": COMMON_KEYS["gain"],
        "frame": Key.frame(required=True),
        "rows": Key.choice(["all", "translation", "rotation"]),
        "alpha": Key.number(minimum=0.0, unit="rad^2"),
        "max_step": Key.number(positive=True, unit="rad"),
        "joints": Key.joints(),
    }
    dim = 0  # known at bind

    def __init__(
        self,
        frame: str,
        rows: str = "all",
        *,
        alpha: float = 0.01,
        max_step: float = 0.05,
        joints: Sequence[str] | None = None,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        if rows not in _ROWS:
            raise InvalidInputError(f"ManipulabilityTask: rows must be one of {sorted(_ROWS)}")
        if not np.isfinite(alpha) or alpha < 0 or not np.isfinite(max_step) or max_step <= 0:
            raise InvalidInputError("ManipulabilityTask: alpha >= 0 and max_step > 0 required")
        self.frame, self.rows = frame, rows
        self.alpha, self.max_step = float(alpha), float(max_step)
        self.joints = None if joints is None else list(joints)
        super().__init__(cost=cost, gain=gain, lm_damping=lm_damping, name=name)
        self._kernel: ManipulabilityKernel | None = None

    def default_name(self) -> str:
        return f"{type(self).__name__}({self.frame}, {self.rows})"

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        cols = tangent_columns(robot, self.joints)
        self._cols = cols
        self._kernel = ManipulabilityKernel(
            robot.model, robot.frame_id(self.frame), self.rows, cols, pin.LOCAL_WORLD_ALIGNED
        )
        self.dim = len(cols)
        self.finalize_dims()
        self._J = np.zeros((self.dim, robot.nv))
        self._J[np.arange(self.dim), cols] = 1.0
        # Where the kernel's support columns sit among the task's rows (-1: not a task row).
        pos = {int(c): i for i, c in enumerate(cols)}
        act = self._kernel.active
        self._rows_of = np.array([pos[int(c)] for c in act if int(c) in pos], dtype=int)
        self._grad_of = np.array([i for i, c in enumerate(act) if int(c) in pos], dtype=int)
        # Fixed-base arm: the support is the task's coordinates, in order (no scatter).
        self._direct = len(act) == self.dim and bool((act == cols).all())

    def manipulability(self, configuration: Configuration) -> float:
        """The index w at ``configuration`` (units of the kept rows, see the module notes)."""
        self.ensure_bound(configuration)
        assert self._kernel is not None  # made by bind
        return self._kernel.value(configuration.data)

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        assert self._kernel is not None  # made by bind
        w, g = self._kernel.gradient(configuration.data)
        if w <= 0.0:  # exactly singular: no direction of log w
            return np.zeros(self.dim), self._J
        scale = -self.alpha / w  # e = -alpha grad log w
        norm = math.sqrt(float(g @ g)) * -scale
        if norm > self.max_step:
            scale *= self.max_step / norm
        if self._direct:
            return g * scale, self._J
        e = np.zeros(self.dim)
        e[self._rows_of] = g[self._grad_of] * scale
        return e, self._J

    def compute_rows(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)
        e, J = self.compute_error_and_jacobian(configuration)
        if not self.all_axes:
            e, J = e[self.mask], J[self.mask]
        e *= -self.gain
        return J, e, e, self.masked_cost


class ManipulabilityConstraint(_RebindsOnArrival, Task):
    r"""Keep the manipulability of ``frame`` at or above ``w_min`` (an inequality task).

    Error (1,) [units of w]: :math:`e = w(q)`; Jacobian (1, nv): :math:`\nabla_q w`. The row
    asks :math:`\nabla w \cdot dq \ge` ``gain`` :math:`(w_{min} - w)`: inactive (a negative
    bound) while w is above the floor, pushing back by the fraction ``gain`` of the shortfall
    per step when below. Hard at level 0 (from below the floor the solver only forbids losing
    more) or an inequality task at any level.

    Parameters
    ----------
    frame : str
    w_min : float
        Floor of the index, in its units (m^3 for "translation" and "all", 1 for "rotation").
    rows, joints
        As for :class:`ManipulabilityTask`.
    cost, gain, lm_damping, name
        The arguments every task takes; see :class:`~wbik.Task`.
    """

    toml_kind = "manipulability_constraint"
    toml_keys = {
        "cost": COMMON_KEYS["cost"],
        "gain": COMMON_KEYS["gain"],
        "frame": Key.frame(required=True),
        "w_min": Key.number(required=True, minimum=0.0, unit='m^3, or 1 for rows = "rotation"'),
        "rows": Key.choice(["all", "translation", "rotation"]),
        "joints": Key.joints(),
    }
    dim = 1

    def __init__(
        self,
        frame: str,
        w_min: float,
        rows: str = "all",
        *,
        joints: Sequence[str] | None = None,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        if rows not in _ROWS:
            raise InvalidInputError(
                f"ManipulabilityConstraint: rows must be one of {sorted(_ROWS)}"
            )
        if not np.isfinite(w_min) or w_min < 0:
            raise InvalidInputError("ManipulabilityConstraint: w_min must be finite and >= 0")
        self.frame, self.rows, self.w_min = frame, rows, float(w_min)
        self.joints = None if joints is None else list(joints)
        super().__init__(lower=self.w_min, cost=cost, gain=gain, lm_damping=lm_damping, name=name)
        self._kernel: ManipulabilityKernel | None = None

    def default_name(self) -> str:
        return f"{type(self).__name__}({self.frame}, {self.rows})"

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self._kernel = ManipulabilityKernel(
            robot.model,
            robot.frame_id(self.frame),
            self.rows,
            tangent_columns(robot, self.joints),
            pin.LOCAL_WORLD_ALIGNED,
        )

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        assert self._kernel is not None  # made by bind
        w, g = self._kernel.evaluate(configuration.data)
        return np.array([w]), g[None, :]
