r"""IK as a nonlinear program, solved by IPOPT through CasADi.

Decision variables: the chain's coordinates :math:`x` of ``q`` (Pinocchio's coordinates:
angles, metres, (cos, sin) pairs, quaternions), the rest of ``q`` held at ``q0``. Forward
kinematics comes from :mod:`wbik.classic.casadi_fk` (generated from the model's joint
placements and types, exact to rounding against Pinocchio) and the pose error lives in the
tangent space of :math:`SO(3) \times \mathbb{R}^3`:

.. math:: e(x) = \big(p(x) - p_t;\ \log_3(R_t^T R(x))\big) \quad [\mathrm{m};\ \mathrm{rad}].

``formulation="least_squares"`` (default)
    :math:`\min_x \tfrac12 (w_p \|e_p\|^2 + w_R \|e_R\|^2) + \tfrac12 w_q \|x - x_{post}\|^2`
``formulation="constrained"``
    :math:`\min_x \tfrac12 w_q \|x - x_{post}\|^2` subject to :math:`e(x) = 0` (the posture
    cost then picks one solution of a redundant arm; IPOPT reports an unreachable target as
    infeasible)

both subject to the joint limits as bounds :math:`x_{min} \le x \le x_{max}` and
:math:`\|\cdot\| = 1` on each quaternion and (cos, sin) pair. Units of the weights:
:math:`w_p` [1/m²], :math:`w_R` [1/rad²], :math:`w_q` [1/rad²]. One IPOPT solver is built per
(robot, frame, target kind) and reused: the target, ``q0`` and the posture are parameters.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import casadi as ca
import numpy as np

from wbik.classic.base import IKMethod, Outcome, positive
from wbik.classic.casadi_fk import UNIT_NORM, SymbolicKinematics, log3
from wbik.classic.target import Target
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

FORMULATIONS = ("least_squares", "constrained")
_STATUS = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Restoration_Failed": "failed",
    "User_Requested_Stop": "converged",
}


class _Recorder(ca.Callback):
    """IPOPT iteration callback that keeps every iterate x (for the error history)."""

    def __init__(self, nx: int, ng: int, npar: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng, self.npar = nx, ng, npar
        self.xs: list[np.ndarray] = []
        self.stop_f = -1.0  # objective value at which to stop (IPOPT: User_Requested_Stop)
        self.construct("recorder", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        if name == "lam_p":
            return ca.Sparsity.dense(self.npar)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Sequence[ca.DM]) -> list[int]:
        self.xs.append(np.array(arg[0], dtype=float).ravel())
        return [1 if float(arg[1]) <= self.stop_f else 0]


class NLPIK(IKMethod):
    r"""IPOPT on the IK nonlinear program (see the module docstring).

    Parameters
    ----------
    robot, frame, tolerance, max_iterations, restarts, include_base
        See :class:`~wbik.classic.base.IKMethod`; iterations are IPOPT's (cap 200).
    formulation : {"least_squares", "constrained"}
    position_weight, rotation_weight : float
        :math:`w_p, w_R` of the least-squares objective.
    posture_weight : float
        :math:`w_q` (default 0 for least squares, 1e-3 for the constrained form).
    posture : ndarray (nq,), optional
        :math:`x_{post}` as a full configuration (default ``robot.q_ref``).
    stop_tolerance : float, optional
        Least squares without posture cost: stop IPOPT once :math:`\|e\|` is below this
        (default ``tolerance * 1e-3``).
    ipopt_options : dict, optional
        Extra IPOPT options (``{"tol": 1e-10}``), without the ``ipopt.`` prefix.
    """

    name = "nlp"

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        formulation: str = "least_squares",
        position_weight: float = 1.0,
        rotation_weight: float = 1.0,
        posture_weight: float | None = None,
        posture: np.ndarray | None = None,
        ipopt_options: dict[str, Any] | None = None,
        stop_tolerance: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, **kwargs)
        self.stop_tolerance = positive(
            self.tolerance * 1e-3 if stop_tolerance is None else stop_tolerance, "stop_tolerance"
        )
        if formulation not in FORMULATIONS:
            raise InvalidInputError(
                f"formulation must be one of {FORMULATIONS}, got {formulation!r}"
            )
        self.formulation = formulation
        if formulation == "constrained":
            self.name = "nlp-constrained"
        self.wp = positive(position_weight, "position_weight")
        self.wr = positive(rotation_weight, "rotation_weight")
        if posture_weight is None:
            posture_weight = 1e-3 if formulation == "constrained" else 0.0
        self.wq = positive(posture_weight, "posture_weight", allow_zero=True)
        self.posture = self.check_q(robot.q_ref if posture is None else posture)
        self.ipopt_options = dict(ipopt_options or {})
        chain = self.chain
        model = robot.model
        # decision variables: every q coordinate of the chain joints
        self._xq = np.array(
            [i for j in chain.joints for i in range(j.idx_q, j.idx_q + j.nq)], dtype=int
        )
        lo = np.full(self._xq.size, -np.inf)
        hi = np.full(self._xq.size, np.inf)
        where = {int(iq): k for k, iq in enumerate(self._xq)}
        for iq, low, up in zip(robot.limited_q.tolist(), robot.lower, robot.upper):
            if iq in where:
                lo[where[iq]], hi[where[iq]] = low, up
        self._lbx, self._ubx = lo, hi
        self._unit = []  # slices (in x) of unit-norm groups
        for j in chain.joints:
            short = model.joints[j.jid].shortname()
            if short in UNIT_NORM:
                off, n = UNIT_NORM[short]
                start = where[j.idx_q + off]
                self._unit.append(slice(start, start + n))
        self._solvers: dict[bool, tuple] = {}

    def _build(self, pose: bool) -> tuple[ca.Function, _Recorder, int]:
        model = self.robot.model
        nx = self._xq.size
        x = ca.SX.sym("x", nx)
        qf = ca.SX.sym("qfixed", model.nq)
        pt = ca.SX.sym("p_target", 3)
        Rt = ca.reshape(ca.SX.sym("R_target", 9), 3, 3)
        xpost = ca.SX.sym("x_posture", nx)
        pos = {int(iq): k for k, iq in enumerate(self._xq)}
        q = ca.vertcat(*[x[pos[i]] if i in pos else qf[i] for i in range(model.nq)])
        kin = SymbolicKinematics(
            model, q, joints=[self.chain.model.frames[self.chain.fid].parentJoint]
        )
        R, p = kin.frame(self.chain.fid)
        ep = p - pt
        err = [ep]
        if pose:
            err.append(log3(Rt.T @ R))
        e = ca.vertcat(*err)
        posture = 0.5 * self.wq * ca.sumsqr(x - xpost)
        g: Any = [ca.sumsqr(x[s]) - 1 for s in self._unit]
        if self.formulation == "least_squares":
            f = 0.5 * self.wp * ca.sumsqr(ep) + posture
            if pose:
                f += 0.5 * self.wr * ca.sumsqr(err[1])
        else:
            f = posture
            g = [e] + g
        g = ca.vertcat(*g) if g else ca.SX.zeros(0, 1)
        params = ca.vertcat(qf, pt, ca.reshape(Rt, 9, 1), xpost)
        recorder = _Recorder(nx, g.shape[0], params.shape[0])
        options: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": 1e-14,
            "ipopt.acceptable_tol": 1e-12,
            "ipopt.mu_min": 1e-16,
            "ipopt.constr_viol_tol": 1e-12,
            "ipopt.max_iter": self.max_iterations,
            # adaptive mu suits the least-squares form; on the equality-constrained form it
            # sent IPOPT into restoration (and "infeasible") from starts 0.2 rad from a solution
            "ipopt.mu_strategy": "adaptive" if self.formulation == "least_squares" else "monotone",
            "iteration_callback": recorder,
            "error_on_fail": False,
        }
        options.update({f"ipopt.{k}": v for k, v in self.ipopt_options.items()})
        solver = ca.nlpsol("ik", "ipopt", {"x": x, "p": params, "f": f, "g": g}, options)
        ng = g.shape[0]
        return solver, recorder, ng

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        pose = target.is_pose
        if pose not in self._solvers:
            self._solvers[pose] = self._build(pose)
        solver, recorder, ng = self._solvers[pose]
        R = cast(np.ndarray, target.rotation) if pose else np.eye(3)
        params = np.concatenate([q0, target.position, R.ravel(order="F"), self.posture[self._xq]])
        x0 = np.clip(q0[self._xq], self._lbx, self._ubx)
        recorder.xs = []
        if self.formulation == "least_squares" and self.wq == 0.0:
            # Zero-residual least squares: IPOPT's dual tolerance cannot be certified on a
            # redundant arm (singular Hessian along the self-motion) and it would run to its
            # cap; stop as soon as |e| <= stop_tolerance instead.
            recorder.stop_f = 0.5 * min(self.wp, self.wr) * self.stop_tolerance**2
        try:
            sol = solver(
                x0=x0, p=params, lbx=self._lbx, ubx=self._ubx, lbg=np.zeros(ng), ubg=np.zeros(ng)
            )
            x = np.array(sol["x"], dtype=float).ravel()
            stats = solver.stats()
        except RuntimeError as exc:  # pragma: no cover - IPOPT internal error
            return q0.copy(), "failed", [self.chain.errors(q0, target)], {"error": str(exc)}
        if not np.all(np.isfinite(x)):
            return (
                q0.copy(),
                "failed",
                [self.chain.errors(q0, target)],
                {"ipopt": stats.get("return_status")},
            )
        q = q0.copy()
        q[self._xq] = self._normalise(x)
        history = [self.chain.errors(q0, target)]
        for xi in recorder.xs[1:]:
            qi = q0.copy()
            qi[self._xq] = self._normalise(xi)
            history.append(self.chain.errors(qi, target))
        status = _STATUS.get(stats.get("return_status", ""), "failed")
        return (
            q,
            status,
            history,
            {"ipopt": stats.get("return_status"), "ipopt_iterations": stats.get("iter_count")},
        )

    def _normalise(self, x: np.ndarray) -> np.ndarray:
        x = x.copy()
        for s in self._unit:
            n = np.linalg.norm(x[s])
            if n > 0:
                x[s] /= n
        return np.clip(x, self._lbx, self._ubx)
