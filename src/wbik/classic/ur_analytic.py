r"""Closed-form IK of the Universal Robots arms (UR3, UR5, UR10 and their e-series): 8 branches.

The UR arms have the standard-DH table (:mod:`wbik.dh`)
:math:`\alpha = (\pi/2, 0, 0, \pi/2, -\pi/2, 0)`, :math:`a = (0, a_2, a_3, 0, 0, 0)`,
:math:`d = (d_1, 0, 0, d_4, d_5, d_6)`. Joints 2, 3, 4 are parallel, so for a flange pose
:math:`{}^0T_6 = (R, p)` (in DH frame 0) the solution splits into three binary choices
(after Hawkins 2013, rederived here):

shoulder (:math:`\theta_1`)
    The wrist centre :math:`p_5 = p - d_6 z_6` satisfies
    :math:`p_5 \cdot z_1 = d_4` with :math:`z_1 = (\sin\theta_1, -\cos\theta_1, 0)`, so
    :math:`\theta_1 = \psi + \pi/2 \pm \arccos(d_4 / r)`,
    :math:`\psi = \operatorname{atan2}(p_{5y}, p_{5x})`, :math:`r = \|p_{5xy}\|`.
    Unreachable when :math:`r < |d_4|`; shoulder-singular when :math:`r \approx |d_4|` (both
    signs merge) or :math:`r \approx 0` (the wrist centre on the first axis: :math:`\theta_1`
    free).
wrist (:math:`\theta_5`, :math:`\theta_6`)
    :math:`R_{16} = R_z(\theta_{234}) R_y(-\theta_5) R_z(\theta_6)`, hence
    :math:`\cos\theta_5 = z_1 \cdot z_6`, :math:`|\sin\theta_5| = \|(R_{16}[2,0], R_{16}[2,1])\|`
    and :math:`\theta_5 = \operatorname{atan2}(\pm|\sin\theta_5|, \cos\theta_5)`;
    :math:`\theta_6 = \operatorname{atan2}(-R_{16}[2,1]/s_5,\ R_{16}[2,0]/s_5)`. Wrist-singular
    when :math:`\sin\theta_5 \approx 0` (axes 4 and 6 aligned): then only
    :math:`\theta_{234} \pm \theta_6` is determined and :math:`\theta_6` is taken from ``q_hint``.
elbow (:math:`\theta_2, \theta_3, \theta_4`)
    :math:`T_{14} = T_{16} T_{56}^{-1} T_{45}^{-1}` gives the planar 2-link problem
    (:mod:`wbik.classic.planar_2link`) of lengths :math:`|a_2|, |a_3|` for :math:`(x, y)` of
    :math:`T_{14}`, then :math:`\theta_4 = \theta_{234} - \theta_2 - \theta_3`. Unreachable when the
    cosine leaves [-1, 1]; elbow-singular (stretched arm) when :math:`\sin\theta_3 \approx 0`.

The URDF of a UR arm (ROS ``ur_description``) differs from the DH chain by constant transforms:
:math:`T_{urdf}(q) = B\, {}^0T_6(q)\, C` with :math:`B` the pose of frame ``base`` and :math:`C`
found at :math:`q = 0`; :class:`URAnalyticIK` checks this at random configurations (1e-9) when it
is built and refuses a robot it does not fit. Each branch is brought into the joint limits by
multiples of :math:`2\pi`, nearest ``q0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.classic.base import IKMethod, Outcome
from wbik.classic.chain import Chain
from wbik.classic.planar_2link import planar_2link
from wbik.classic.target import Target, parse_target
from wbik.dh import dh_transform
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

#: Standard DH parameters (d1, a2, a3, d4, d5, d6) [m] as Universal Robots publishes them.
UR_DH = {
    "ur3": (0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
    "ur5": (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    "ur10": (0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
    "ur3e": (0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
    "ur5e": (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
    "ur10e": (0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
}
_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
#: |sin| below which a joint counts as singular [-].
SINGULAR_SIN = 1e-9


def ur_table(params: tuple[float, ...]) -> list[dict[str, float]]:
    """The standard-DH table (wbik.dh rows) of a UR arm from (d1, a2, a3, d4, d5, d6)."""
    d1, a2, a3, d4, d5, d6 = params
    a = (0.0, a2, a3, 0.0, 0.0, 0.0)
    d = (d1, 0.0, 0.0, d4, d5, d6)
    return [{"a": a[i], "alpha": _ALPHA[i], "d": d[i], "theta": 0.0} for i in range(6)]


def ur_forward(params: tuple[float, ...], q: np.ndarray) -> np.ndarray:
    """Flange pose :math:`{}^0T_6(q)` (4, 4) as the product of the six DH matrices (numpy)."""
    T = np.eye(4)
    for row, qi in zip(ur_table(params), q):
        T = T @ dh_transform(row["a"], row["alpha"], row["d"], row["theta"] + qi)
    return T


@dataclass
class URBranch:
    """One IK branch: DH joint angles in (-pi, pi] [rad] and its labels and flags."""

    q: np.ndarray
    shoulder: str  # "left" | "right"  (sign of the arccos in theta1)
    wrist: str  # "up" | "down"       (sign of theta5)
    elbow: str  # "up" | "down"       (sign of theta3)
    singular: list[str] = field(default_factory=list)  # "shoulder", "wrist", "elbow"

    @property
    def label(self) -> str:
        return f"shoulder-{self.shoulder}/wrist-{self.wrist}/elbow-{self.elbow}"


def ur_inverse(
    params: tuple[float, ...], T06: np.ndarray, q_hint: np.ndarray | None = None
) -> tuple[list[URBranch], list[str]]:
    """All closed-form branches (up to 8) for the flange pose ``T06`` (4, 4) in DH frame 0.

    Returns ``(branches, notes)``: ``notes`` says why a family of branches is missing
    (``"out of reach (shoulder)"``, ``"out of reach (elbow)"``). ``q_hint`` (6,) supplies the
    angle that a singularity leaves free (default 0).
    """
    d1, a2, a3, d4, d5, d6 = params
    hint = np.zeros(6) if q_hint is None else np.asarray(q_hint, dtype=float)
    R, p = T06[:3, :3], T06[:3, 3]
    notes: list[str] = []
    p5 = p - d6 * R[:, 2]
    r = float(np.hypot(p5[0], p5[1]))
    out: list[URBranch] = []
    if r < abs(d4) - 1e-12:
        return [], ["out of reach (shoulder): wrist centre nearer the first axis than d4"]
    shoulder_singular = r < 1e-9 or abs(r - abs(d4)) < 1e-9
    psi = float(np.arctan2(p5[1], p5[0])) if r > 1e-12 else hint[0] - np.pi / 2
    phi = float(np.arccos(np.clip(d4 / r, -1.0, 1.0))) if r > 1e-12 else 0.0
    for s_sign, shoulder in ((1.0, "left"), (-1.0, "right")):
        t1 = psi + np.pi / 2 + s_sign * phi
        T01 = dh_transform(0.0, _ALPHA[0], d1, t1)
        T16 = np.linalg.solve(T01, T06)
        c5 = float(T16[2, 2])  # z1 . z6
        # |sin theta5| from the same row, (s5 c6, -s5 s6, c5): atan2 keeps theta5 accurate
        # near 0 and pi, where arccos(c5) would turn 1e-16 of rounding into 1e-8 rad
        s5_abs = float(np.hypot(T16[2, 0], T16[2, 1]))
        for w_sign, wrist in ((1.0, "up"), (-1.0, "down")):
            t5 = float(np.arctan2(w_sign * s5_abs, c5))
            s5 = w_sign * s5_abs
            flags = ["shoulder"] if shoulder_singular else []
            if abs(s5) < SINGULAR_SIN:
                flags.append("wrist")
                t6 = float(hint[5])
            else:
                t6 = float(np.arctan2(-T16[2, 1] / s5, T16[2, 0] / s5))
            T45 = dh_transform(0.0, _ALPHA[4], d5, t5)
            T56 = dh_transform(0.0, _ALPHA[5], d6, t6)
            T14 = T16 @ np.linalg.inv(T45 @ T56)
            t234 = float(np.arctan2(T14[1, 0], T14[0, 0]))
            planar = planar_2link(
                abs(a2), abs(a3), T14[0, 3] * np.sign(a2), T14[1, 3] * np.sign(a2)
            )
            if not planar:
                if "out of reach (elbow)" not in notes:
                    notes.append("out of reach (elbow)")
                continue
            if np.sign(a2) != np.sign(a3):  # pragma: no cover - every UR has a2, a3 < 0
                raise InvalidInputError("UR closed form assumes a2 and a3 of the same sign")
            for sol in planar:
                t2, t3 = sol.theta1, sol.theta2
                t4 = t234 - t2 - t3
                fl = flags + (["elbow"] if sol.singular else [])
                q = np.array([t1, t2, t3, t4, t5, t6])
                q = (q + np.pi) % (2 * np.pi) - np.pi
                out.append(URBranch(q, shoulder, wrist, sol.elbow, fl))
                if sol.singular:
                    break  # both elbows are the same configuration
    return out, notes


class URAnalyticIK(IKMethod):
    """Closed-form IK of a UR arm's frame (pose targets), the branch nearest ``q0``.

    Parameters
    ----------
    robot : Robot
        A UR arm (``ur5``, ``ur10``, ... from the registry, or any URDF of one).
    frame : str
        A frame fixed to the last link (default: the robot's first end effector).
    params : str or tuple, optional
        A key of :data:`UR_DH` or ``(d1, a2, a3, d4, d5, d6)`` [m]; default: the one whose
        name starts ``robot.name``, else the first that fits the model.
    tolerance : float
        Success threshold [m, rad].
    branch : str, optional
        Return this branch label (``"shoulder-left/wrist-up/elbow-up"``) instead of the nearest.
    """

    name = "closed-form"
    iterative = False

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        params: str | Sequence[float] | np.ndarray | None = None,
        branch: str | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        chain = self.chain
        if len(chain.joints) != 6 or any(j.kind != "revolute" for j in chain.joints):
            raise InvalidInputError(
                f"URAnalyticIK needs a chain of 6 revolute joints; frame {self.frame!r} of "
                f"robot {robot.name!r} has {len(chain.joints)} joints"
            )
        if params is None:
            keys = [k for k in UR_DH if robot.name.lower().replace("_", "") == k]
            candidates = [UR_DH[k] for k in keys] + [v for k, v in UR_DH.items() if k not in keys]
        elif isinstance(params, str):
            if params not in UR_DH:
                raise InvalidInputError(f"unknown UR arm {params!r}; known: {sorted(UR_DH)}")
            candidates = [UR_DH[params]]
        else:
            arr = np.asarray(params, dtype=float)
            if arr.shape != (6,) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(
                    "params must be (d1, a2, a3, d4, d5, d6), 6 finite numbers [m]"
                )
            candidates = [tuple(arr.tolist())]
        self.branch = branch
        self._idx = np.array([j.idx_q for j in chain.joints])
        self._lower = np.array([j.lower for j in chain.joints])
        self._upper = np.array([j.upper for j in chain.joints])
        for cand in candidates:
            fit = self._fit(cand)
            if fit is not None:
                self.params, self._B, self._C = cand, fit[0], fit[1]
                break
        else:
            raise InvalidInputError(
                f"robot {robot.name!r} frame {self.frame!r} does not match a UR DH table "
                "(T_urdf = B T_dh C to 1e-9): pass params=(d1, a2, a3, d4, d5, d6)"
            )

    def _full_q(self, q_dh: np.ndarray) -> np.ndarray:
        q = self.robot.q_ref.copy()
        q[self._idx] = q_dh
        return q

    def _fit(self, params: tuple[float, ...]) -> tuple[pin.SE3, pin.SE3] | None:
        """``(B, C)`` with ``T_urdf(q) = B T06(q) C`` checked at random q, or None."""
        model = self.robot.model
        zero = np.zeros(6)
        bases = []
        if model.existFrame("base"):
            bases.append(_frame(self.chain, "base", self._full_q(zero)))
        base_link = _frame(self.chain, model.frames[1].name, self._full_q(zero))
        bases += [base_link * pin.SE3(pin.rpy.rpyToMatrix(0, 0, np.pi), np.zeros(3)), base_link]
        rng = np.random.default_rng(7)
        for B in bases:
            C = (B * pin.SE3(ur_forward(params, zero))).actInv(self.chain.pose(self._full_q(zero)))
            ok = True
            for _ in range(10):
                q = rng.uniform(-np.pi, np.pi, 6)
                T = B * pin.SE3(ur_forward(params, q)) * C
                if not np.allclose(
                    T.homogeneous, self.chain.pose(self._full_q(q)).homogeneous, atol=1e-9
                ):
                    ok = False
                    break
            if ok:
                return B, C
        return None

    def flange_target(self, target: Any) -> np.ndarray:
        """The DH flange pose (4, 4) that puts the frame on ``target``."""
        t = parse_target(target, "pose")
        return (self._B.actInv(t.se3) * self._C.inverse()).homogeneous

    def solutions(
        self, target: Any, q_hint: np.ndarray | None = None
    ) -> tuple[list[URBranch], list[str]]:
        """All branches as model joint values (nearest ``q_hint`` modulo 2 pi, in the limits)."""
        hint = np.zeros(6) if q_hint is None else np.asarray(q_hint, dtype=float)[self._idx]
        branches, notes = ur_inverse(self.params, self.flange_target(target), hint)
        for b in branches:
            b.q = self._into_limits(b.q, hint)
        return branches, notes

    def _into_limits(self, q: np.ndarray, hint: np.ndarray) -> np.ndarray:
        """Shift each angle by a multiple of 2 pi: nearest ``hint`` within the limits."""
        out = q.copy()
        for i in range(6):
            k = np.round((hint[i] - q[i]) / (2 * np.pi))
            cands = q[i] + 2 * np.pi * np.arange(k - 2, k + 3)
            inside = cands[(cands >= self._lower[i] - 1e-12) & (cands <= self._upper[i] + 1e-12)]
            pool = inside if inside.size else cands
            out[i] = pool[np.argmin(np.abs(pool - hint[i]))]
        return out

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        branches, notes = self.solutions(target, q0)
        info = {"branches": len(branches), "notes": notes}
        if not branches:
            return q0.copy(), "unreachable", [], info
        q0c = q0[self._idx]

        def inside(b: URBranch) -> bool:
            return bool(np.all(b.q >= self._lower - 1e-12) and np.all(b.q <= self._upper + 1e-12))

        if self.branch is not None:
            chosen = [b for b in branches if b.label == self.branch]
            if not chosen:
                info["notes"] = notes + [f"branch {self.branch} does not exist for this target"]
                return q0.copy(), "unreachable", [], info
        else:
            chosen = [b for b in branches if inside(b)] or branches
        best = min(chosen, key=lambda b: float(np.linalg.norm(b.q - q0c)))
        q = q0.copy()
        q[self._idx] = best.q
        info.update(branch=best.label, singular=best.singular)
        return q, "singular" if best.singular else "converged", [], info


def _frame(chain: Chain, name: str, q: np.ndarray) -> pin.SE3:
    pin.framesForwardKinematics(chain.model, chain.data, q)
    return pin.SE3(chain.data.oMf[chain.model.getFrameId(name)])
