"""The step API: ``Solver(stack, qp=...).step(configuration, dt)`` and ``solve_ik``.

Units: ``dt`` in seconds; the returned ``velocity`` (nv,) in m/s and rad/s; internally the
cascade solves for the displacement ``dq = velocity * dt``. ``dt`` is any real number, finite
and > 0 (``float``, ``int``, NumPy scalars such as ``np.float32``); ``bool``, NaN, inf and
values <= 0 raise :class:`~wbik.InvalidInputError` (:func:`wbik._checks.check_dt`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack as _lapack

from wbik import _pose_ik
from wbik._checks import check_dt, check_number
from wbik.configuration import Configuration, check_vector
from wbik.exceptions import InfeasibleError, InvalidInputError
from wbik.hqp import CascadeResult, LevelInfo, LevelRows, solve_cascade
from wbik.limits import default_pair, write_default_pair
from wbik.qp import make_backend
from wbik.refinement import ContactRefinement
from wbik.stack import Stack

_EMPTY = np.zeros(0)
#: Endings of the ``violated`` notes that describe the start state, not the step.
START_NOTES = ("(start outside, moving back)", "(violated at start, only moving back)")
#: How far (rad or m) a solve_ik answer may be outside a joint limit: rounding only.
LIMIT_TOL = 1e-9
#: A hard inequality counts as violated at the start beyond this (task units): below, rounding.
_START_TOL = 1e-12


#: wbik._kernel.DONE and .INFEASIBLE, kept here so that importing wbik does not import numba.
_KERNEL_DONE, _KERNEL_INFEASIBLE = -1, -2


@dataclass
class TaskReport:
    """One task after a step.

    ``error`` is |e(q)| before the step (the task's own units; for a band, the distance
    outside it); ``residual`` is what the step left undone in the linearised task,
    |J dq - (-gain e)| (equality) or the band excess (inequality); ``held`` says whether the
    residual is below the solver's tolerance.
    """

    name: str
    level: int
    error: float
    residual: float
    held: bool


class StepResult:
    """What :meth:`Solver.step` returns.

    Attributes
    ----------
    velocity : ndarray (nv,)
        Commanded velocity [m/s, rad/s]; ``dq = velocity * dt``.
    status : str
        ``"ok"``; ``"recovering"`` when the step holds every hard constraint but started
        outside some (a joint limit, a collision pair inside its security distance: named in
        ``violated``; the step only moves back); ``"infeasible"`` when hard constraints could
        not all hold (the motion is the least-violating one); ``"degraded"`` when a level's QP
        failed (its levels above hold).
    violated : list of str
        Names of the hard tasks and limits that could not hold.
    levels : list of LevelInfo
        How each level was solved (closed form, QP, failed) and its rank.
    solve_time : float
        Wall time of the step [s].
    tasks, active
        Per-task reports, computed from the returned ``dq`` (after the contact refinement:
        the hard equality tasks' residuals are then their errors measured at ``q + dq``),
        and the active box bounds, computed on first access.
    """

    def __init__(
        self, velocity, dq, status, violated, levels, solve_time, snapshot, bounds, robot, tol
    ):
        self.velocity = velocity
        self.dq = dq
        self.status = status
        self.violated = violated
        self.levels = levels
        self.solve_time = solve_time
        # (numbered row blocks, J dq of the cascade, lo, hi): copies taken at the step.
        self._snapshot, self._bounds, self._robot, self._tol = snapshot, bounds, robot, tol
        self._tasks = None

    @property
    def tasks(self) -> dict[str, TaskReport]:
        if self._tasks is None:
            self._tasks = {}
            numbered, Jx, lo, hi, measured = self._snapshot
            for k, block in numbered:
                # an equality block's bounds are its targets (lo) on both sides
                bounds = lo if block.equality else hi
                for task, sl in zip(block.tasks, block.rows):
                    report = _report(task, k, Jx[sl], lo[sl], bounds[sl], self._tol)
                    if measured and task.name in measured:
                        # Refined hard equality: the error measured at q + dq, not linearised.
                        residual = measured[task.name]
                        report = TaskReport(
                            report.name, k, report.error, residual, residual <= self._tol
                        )
                    self._tasks[task.name] = report
        return self._tasks

    @property
    def active(self) -> list[str]:
        """Box bounds active at the solution (``"<joint> upper bound"``)."""
        return _active_bounds(self._robot, self.dq, *self._bounds)

    def level_residual(self, level: int) -> float:
        """Euclidean norm of the residuals of the tasks at ``level``."""
        return float(np.sqrt(sum(t.residual**2 for t in self.tasks.values() if t.level == level)))

    def __repr__(self) -> str:
        return f"StepResult(status={self.status!r}, violated={self.violated}, |v|={np.linalg.norm(self.velocity):.3g})"


def _report(task, level, Jx, lo, hi, tol) -> TaskReport:
    residual = float(np.linalg.norm(np.maximum(lo - Jx, 0) + np.maximum(Jx - hi, 0)))
    g = task.gain if task.gain > 0 else 1.0
    if task.is_inequality:
        error = float(np.linalg.norm(np.maximum(lo, 0) + np.maximum(-hi, 0))) / g
    else:
        error = float(np.linalg.norm(lo)) / g
    return TaskReport(task.name, level, error, residual, residual <= tol)


class _Block:
    """Rows of some tasks (one level's equalities or inequalities), views into the solver's
    preallocated row arrays.

    ``fill`` has each task write its rows in place (:meth:`~wbik.tasks.Task.fill_rows`); the
    per-row costs are constant and written once. For an equality block ``hi is lo``.
    """

    def __init__(self, tasks: list, J: np.ndarray, lo: np.ndarray, hi: np.ndarray, cost, offset=0):
        self.tasks = tasks
        dims = [int(np.count_nonzero(t.mask)) for t in tasks]
        ends = np.cumsum([0, *dims])
        self.slices = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
        self.m = int(ends[-1])
        #: The tasks' rows in the solver's row arrays (``offset`` is the block's first row).
        self.rows = [slice(s.start + offset, s.stop + offset) for s in self.slices]
        self.equality = hi is lo
        self.J, self.lo, self.hi, self.cost = J, lo, hi, cost
        if tasks:
            cost[:] = np.concatenate([t._cost_m for t in tasks])
        self._views = [(t, J[s], lo[s], hi[s]) for t, s in zip(tasks, self.slices)]
        # Levenberg-Marquardt damping: (task, its target rows, its costs)
        self.damped = [
            (t, lo[s], cost[s]) for t, s in zip(tasks, self.slices) if t.lm_damping
        ] if self.equality else []  # fmt: skip

    def fill(self, configuration, dt) -> None:
        for task, J, lo, hi in self._views:
            task.fill_rows(configuration, dt, J, lo, hi)


class Solver:
    """Solve a :class:`~wbik.Stack` step by step with one QP backend.

    Parameters
    ----------
    stack : Stack
        The task stack.
    qp : str
        Backend name: ``"proxqp"``, ``"osqp"``, ``"qpsolvers:NAME"`` or ``"casadi:NAME"``
        (see :func:`wbik.available_backends`).
    damping : float
        Proximal Tikhonov damping of every level, ``damping/2 |dq - dq*_{k-1}|^2`` (units of
        the squared task costs), as Pink's ``damping``. Default 1e-12.
    shortcut : bool
        Skip the QP of a level whose closed-form solution is feasible (exact, faster). Turn
        off to make the backend solve every level (solver comparisons).
    strict : bool
        Raise :class:`~wbik.InfeasibleError` when hard constraints cannot hold, instead of
        returning the least-violating motion with ``status == "infeasible"``.
    tolerance : float
        Residual under which a hard task counts as held (task units), default 1e-6; finite
        and > 0.
    eps : float
        Tolerance handed to iterative backends, default 1e-9; finite and > 0.
    contact_refinement : bool
        After the cascade, evaluate the hard tasks at the integrated configuration and correct
        the step by Gauss-Newton iterations (at most three, each kept only when it leaves the
        hard tasks better off; box-constrained, never clipped: :mod:`wbik.refinement`). The
        linearised step leaves a second-order error (|dq|^2) on contacts that drifts over a
        motion; the correction removes it at the cost of a kinematics pass or two. The report
        then gives the hard equality tasks' errors *measured* at ``q + dq``, and a hard task
        still off by more than ``tolerance`` after it makes the step ``"infeasible"`` (named
        in ``violated``). On by default; it acts only when level 0 holds tasks.
    polish : bool
        Refine an iterative backend's answer on its active set (see :mod:`wbik.qp.polish`),
        which makes it exact. Whatever this setting, every answer must pass a KKT certificate
        (:mod:`wbik.qp.certify`: the level's rows and bounds hold, and it is optimal) before it
        is used; an answer that fails is asked again cold, then handed to ``fallback``. Turn
        off to see how often backends' raw answers certify.
    fallback : str or None
        Backend that solves a level again when ``qp``'s answer could not be certified: by
        default DAQP, an exact dual active-set solver (``"osqp"`` when ``qp`` is DAQP itself).
        The level's ``qp_status`` names both. ``None`` to report the failure instead (the
        level then keeps the levels above's optimum: ``"degraded"``).
    jit : bool
        Take the compiled closed-form path (:mod:`wbik._kernel`, numba) when every level's
        closed form holds, the common step: the same step as the NumPy cascade, without its
        per-operation cost. Compiled on first use and cached on disk (:func:`warm_up` does it
        up front). Needs ``shortcut``.

    Notes
    -----
    **Threads.** Give each thread its own Solver, Stack (tasks hold targets, caches and
    collision scenes) and :class:`~wbik.Configuration` (Pinocchio ``Data``): such solvers
    are independent and step exactly as they would one after another. What they share is
    read-only or built once and then read: the :class:`~wbik.Robot` (its ``pinocchio.Model``
    is never written; geometry loads once, under a lock, as :func:`~wbik.load_robot` does),
    the convex hulls of :func:`~wbik.collision.convex_collision_model`, cached identity
    matrices of :mod:`wbik.hqp` and the compiled kernels (numba compiles under its own lock).
    Obstacles shared between tasks must not be moved while a step runs. Backends never
    touch the process's file descriptors; the Python-level output some solvers print is
    dropped for the solving thread only (:class:`wbik.qp.base.QuietStdout`). A Solver,
    Stack or Configuration used from two threads at once is not safe.

    **Pickling and copies.** ``pickle`` (so ``multiprocessing``, Ray) and ``copy.deepcopy``
    carry the stack, the settings and ``v_prev``; the QP backends, row buffers and compiled
    handles are rebuilt at the next step. Pickle a solver together with its configuration,
    ``pickle.dumps((solver, configuration))``, so that both refer to one robot (a registry
    robot unpickles as the one :func:`~wbik.load_robot` gives in that process). The backends
    then start cold: the copy steps exactly as the original would once its backends are
    reset (their warm starts dropped), which for warm-started iterative backends (ProxQP,
    OSQP) may differ from the original continuing by their tolerance, while an exact
    stateless backend (``"daqp"``) continues identically. Collision tasks carry their
    per-step state, coal's GJK warm starts included (:class:`~wbik.collision.CollisionScene`).
    """

    def __init__(
        self,
        stack: Stack,
        qp: str = "proxqp",
        *,
        damping: float = 1e-12,
        shortcut: bool = True,
        strict: bool = False,
        tolerance: float = 1e-6,
        eps: float = 1e-9,
        contact_refinement: bool = True,
        polish: bool = True,
        fallback: str | None = "daqp",
        jit: bool = True,
    ):
        if not isinstance(stack, Stack):
            raise InvalidInputError(f"Solver: expected a wbik.Stack, got {type(stack).__name__}")
        damping = check_number(damping, "Solver: damping", minimum=0.0)
        tolerance = check_number(tolerance, "Solver: tolerance", positive=True)
        eps = check_number(eps, "Solver: eps", positive=True)
        self.stack = stack
        self.qp = qp
        self.eps = eps
        make_backend(qp, eps)  # fail now, with the list of available backends
        self.damping = damping
        self.shortcut = shortcut
        self.strict = strict
        self.tolerance = tolerance
        self.contact_refinement = contact_refinement
        self.polish = polish
        if fallback == qp:
            fallback = "osqp" if qp != "osqp" else None
        self.fallback = fallback
        self.jit = bool(jit) and shortcut
        if self.fallback:
            make_backend(self.fallback, eps)
        self._fallbacks: list = []
        self._kernel = None
        self._backends: list = []
        self._robot = None
        self._version = -1
        self.v_prev: np.ndarray | None = None

    def _bind(self, robot) -> None:
        for task in self.stack.tasks:
            task.bind(robot)
        self._robot = robot
        self._version = self.stack.version
        n = robot.nv
        # Which tasks are equalities and which inequalities, per level, decided once. Their
        # rows live in two preallocated arrays (all levels' equalities, all inequalities, in
        # level order: level 0's inequalities are the hard rows), which the tasks fill in
        # place every step; blocks and levels are views into them.
        plan = [
            ([t for t in level if not t.is_inequality], [t for t in level if t.is_inequality])
            for level in self.stack.levels
        ]

        def rows(tasks):
            return sum(int(np.count_nonzero(t.mask)) for t in tasks)

        eq_off = np.cumsum([0, *(rows(eq) for eq, _ in plan)])
        in_off = eq_off[-1] + np.cumsum([0, *(rows(ineq) for _, ineq in plan)])
        total = int(in_off[-1])
        # One array each for every level's rows: equalities first (target in lo), then
        # inequalities (bounds lo, hi); costs in w. The compiled path takes them as they are.
        self._rows = (np.zeros((total, n)), np.zeros(total), np.zeros(total), np.zeros(total))
        L = len(plan)
        J, lo, hi, w = self._rows
        self._blocks = []
        for k, (eq, ineq) in enumerate(plan):
            e, i = slice(eq_off[k], eq_off[k + 1]), slice(in_off[k], in_off[k + 1])
            b = lo[e]  # one view for lo and hi: an equality block
            self._blocks.append(
                (
                    _Block(eq, J[e], b, b, w[e], int(eq_off[k])),
                    _Block(ineq, J[i], lo[i], hi[i], w[i], int(in_off[k])),
                )
            )
        self._filled = [b for pair in self._blocks for b in pair if b.m]
        self._numbered = [(k, b) for k, pair in enumerate(self._blocks) for b in pair if b.m]
        no_rows = np.zeros((0, n))
        self._levels = []
        for k, (eq, ineq) in enumerate(self._blocks):
            C, lo, hi, wc = (
                (no_rows, _EMPTY, _EMPTY, _EMPTY)
                if k == 0
                else (ineq.J, ineq.lo, ineq.hi, ineq.cost)
            )
            self._levels.append(LevelRows(eq.J, eq.lo, eq.cost, C, lo, hi, wc))
        self._damped = [
            (k, eq.damped) for k, (eq, _) in enumerate(self._blocks) if eq.damped
        ]  # fmt: skip
        self._eps = np.zeros(len(self._levels))
        self._refinement = ContactRefinement(*self._blocks[0])
        # The compiled closed form (_closed_form) takes the equality rows above the last level
        # as one weighted block whose QR LAPACK computes here, in preallocated buffers.
        last = len(self._levels) - 1
        while last >= 0 and self._levels[last].empty:
            last -= 1
        self._last = last
        self._empty = [lev.empty for lev in self._levels]
        self._last_ranks: list[int] | None = None
        self._meta = np.array([L, last, *eq_off, *in_off], dtype=np.int64)
        m = int(eq_off[last]) if last >= 0 else 0
        self._m_above = m
        self._w_above = w[:m, None]
        self._WA_above = np.zeros((m, n))
        self._Qfull = np.zeros((n, n), order="F")
        self._qr_dummy = np.zeros((n, 0), order="F")
        # The limited coordinates for the compiled default limit pair.
        self._box_lim = np.vstack([robot.lower, robot.upper])
        self._box_idx = np.vstack([robot.limited_q, robot.limited_v]).astype(np.int64)
        self._box_params = np.zeros(3)
        self._lb = np.empty(n)
        self._ub = np.empty(n)
        # The default limit pair is written in one pass; the list is compared each step, so a
        # limit added to it later takes the general path.
        self._pair = default_pair(self.stack.limits)
        self._pair_key = list(self.stack.limits)
        while len(self._backends) < len(self._levels):
            self._backends.append(make_backend(self.qp, self.eps))
        while self.fallback and len(self._fallbacks) < len(self._levels):
            self._fallbacks.append(make_backend(self.fallback, self.eps))

    def reset(self) -> None:
        """Forget the previous velocity and the backends' warm starts."""
        self.v_prev = None
        for b in (*self._backends, *self._fallbacks):
            b.reset()

    def step(
        self, configuration: Configuration, dt: float, *, strict: bool | None = None
    ) -> StepResult:
        """Solve the stack at ``configuration`` for a step of ``dt`` seconds.

        Never returns NaN: when hard constraints conflict, the least-violating motion comes back
        with ``status == "infeasible"`` and their names in ``violated`` (or, with
        ``strict=True``, :class:`~wbik.InfeasibleError` is raised carrying those names).
        """
        t0 = time.perf_counter()
        if not isinstance(configuration, Configuration):
            raise InvalidInputError("step: configuration must be a wbik.Configuration")
        if type(dt) is not float or not 0.0 < dt < math.inf:  # the common case, then the rest
            dt = check_dt(dt, "step: dt")
        if configuration.robot is not self._robot or self.stack.version != self._version:
            self._bind(configuration.robot)
        notes: list[str] = []
        lb, ub = self._lb, self._ub
        limits = self.stack.limits
        pair = self._pair is not None and limits == self._pair_key
        if not (self.jit and pair):  # else the compiled path writes the box
            if pair:
                write_default_pair(configuration, dt, self._pair, lb, ub, notes)
            else:
                lb.fill(-np.inf)
                ub.fill(np.inf)
                for limit in limits:
                    limit.apply(configuration, dt, lb, ub, self.v_prev, notes)
        for block in self._filled:
            block.fill(configuration, dt)
        for k, damped in self._damped:
            mu = 0.0
            for task, r, cost in damped:
                we = cost * r
                mu += task.lm_damping * float(we @ we)
            self._levels[k].mu = mu

        result, qp_from = (
            self._closed_form(configuration, dt, lb, ub, pair, notes) if self.jit else (None, None)
        )
        # Hard inequality rows always admit dq = 0: from a violating state they only forbid
        # getting worse.
        eq0, hard = self._blocks[0]
        C_hard, lo_hard, hi_hard = hard.J, hard.lo, hard.hi
        if hard.m and (lo_hard.max() > _START_TOL or hi_hard.min() < -_START_TOL):
            for task, sl in zip(hard.tasks, hard.slices):
                if (lo_hard[sl] > _START_TOL).any() or (hi_hard[sl] < -_START_TOL).any():
                    notes.append(f"{task.name} (violated at start, only moving back)")
        if result is None:
            if hard.m:
                lo_hard = np.minimum(lo_hard, 0.0)
                hi_hard = np.maximum(hi_hard, 0.0)
            result = solve_cascade(
                self._levels, C_hard, lo_hard, hi_hard, lb, ub, self._backends,
                damping=self.damping, shortcut=self.shortcut, polish=self.polish,
                fallbacks=self._fallbacks if self.fallback else None, qp_from=qp_from,
            )  # fmt: skip
        dq = result.x
        if not math.isfinite(dq @ dq) and not np.isfinite(dq).all():
            # Never hand NaN to a control loop: name the task whose rows were not finite.
            for block in self._filled:
                for task, sl in zip(block.tasks, block.slices):
                    J, lo, hi = block.J[sl], block.lo[sl], block.hi[sl]
                    if not np.isfinite(J).all() or np.isnan(lo).any() or np.isnan(hi).any():
                        raise InvalidInputError(f"task {task.name!r} produced non-finite rows")
            dq = np.zeros(lb.shape[0])
            notes.append("non-finite solution replaced by zero motion")
        violated = notes
        status = "infeasible" if notes else "ok"
        J, lo, hi, _ = self._rows
        if eq0.m:
            res = J[: eq0.m] @ dq - eq0.lo
            if float(res @ res) > self.tolerance**2:
                for task, sl in zip(eq0.tasks, eq0.slices):
                    r = res[sl]
                    if float(r @ r) > self.tolerance**2:
                        violated.append(task.name)
                        status = "infeasible"
        if status == "infeasible" and all(v.endswith(START_NOTES) for v in violated):
            # Only the state it started from was outside (a limit, a hard inequality such as
            # a collision pair inside d_s): the step holds everything and moves back.
            status = "recovering"
        measured = None
        # Refine only a step that holds its hard tasks: an infeasible one is already the
        # least-violating motion within the bounds, which a correction would undo.
        if self.contact_refinement and status in ("ok", "recovering") and (eq0.m or hard.m):
            refined = self._refinement.apply(configuration, dq, dt, lb, ub, self.tolerance)
            dq, measured = refined.dq, refined.residuals
            # What the returned step leaves: a hard task off its target at q + dq by more than
            # the tolerance (a large step's second-order error, a pair pushed inside d_s) is
            # not held, whatever the linearised rows said.
            for name, value in (*refined.residuals.items(), *refined.excess.items()):
                if value > self.tolerance:
                    violated.append(f"{name} (off by {value:.3g} after the step)")
                    status = "infeasible"
        # The report's copy of the rows (J dq of the returned step, targets, bounds): the
        # arrays change next step.
        snapshot = (J @ dq, lo.copy(), hi.copy(), measured)
        for i, info in enumerate(result.levels):
            if info.method == "qp_failed":
                violated.append(f"level {i} QP failed ({info.qp_status})")
                if status in ("ok", "recovering"):
                    status = "degraded"
        snapshot = (self._numbered, *snapshot)
        velocity = dq / dt
        self.v_prev = velocity
        out = StepResult(
            velocity, dq, status, violated, result.levels, time.perf_counter() - t0,
            snapshot, (lb.copy(), ub.copy()), configuration.robot, self.tolerance,
        )  # fmt: skip
        if (self.strict if strict is None else strict) and status == "infeasible":
            raise InfeasibleError(
                "hard constraints could not hold: " + "; ".join(violated), violated=violated
            )
        return out

    def _closed_form(self, configuration, dt, lb, ub, pair, notes):
        """The compiled closed-form cascade (:mod:`wbik._kernel`): ``(result, None)``, or
        ``(None, k)`` when some level needs more (a QP, rank-revealing pivots) and
        :func:`~wbik.hqp.solve_cascade` must run; ``k`` is the level whose closed form was
        found infeasible (it goes straight to its QP), ``None`` if unknown.

        With ``pair`` (the default limits) it also writes the box ``lb``, ``ub``; a joint
        outside its limits is then named by the NumPy version, which writes the same box."""
        m, n = self._m_above, lb.shape[0]
        if m >= n:
            if pair:
                write_default_pair(configuration, dt, self._pair, lb, ub, notes)
            return None, None
        eps = self._eps
        eps.fill(self.damping)
        for k, _ in self._damped:
            eps[k] += self._levels[k].mu
        Q, qr = self._Qfull, self._qr_dummy
        if m:
            np.multiply(self._rows[0][:m], self._w_above, out=self._WA_above)
            # In place: the transposed C-order block is Fortran-ordered, as LAPACK wants it.
            qr, tau, _, info = _lapack.dgeqrf(self._WA_above.T, lwork=64 * n, overwrite_a=1)
            Q[:, :m] = qr
            Q, _, _ = _lapack.dorgqr(Q, tau, lwork=64 * n, overwrite_a=1)
        if self._kernel is None:
            from wbik import _kernel  # numba loads on the first step, not on `import wbik`

            self._kernel = _kernel
        params = self._box_params
        if pair:
            params[0] = 1.0
            params[1] = self._pair[1].scale * dt
            params[2] = self._pair[0].margin
        else:
            params[0] = 0.0
        robot = configuration.robot
        code, x, ranks, outside = self._kernel.closed_form(
            *self._rows, self._meta, eps, lb, ub, configuration.q, self._box_lim,
            self._box_idx, robot.velocity_limit, params, Q.T, qr.T,
        )  # fmt: skip
        if outside:
            write_default_pair(configuration, dt, self._pair, lb, ub, notes)
        if code != _KERNEL_DONE:
            return None, (_KERNEL_INFEASIBLE - code if code <= _KERNEL_INFEASIBLE else None)
        ranks = ranks.tolist()
        if ranks != self._last_ranks:  # the reports of a closed-form step, reused while equal
            self._last_ranks = ranks
            self._closed_infos = [
                LevelInfo("empty") if empty else LevelInfo("closed_form", rank=rank)
                for empty, rank in zip(self._empty, ranks)
            ]
        return CascadeResult(x, list(self._closed_infos)), None

    # ------------------------------------------------------------------ pickling and copies
    def __getstate__(self) -> dict:
        """What pickling and ``copy.deepcopy`` carry: the public attributes (the stack, the
        settings, ``v_prev``). The private ones (QP backend objects, compiled-kernel handle,
        row buffers, scratch configuration) derive from them and are rebuilt at the next step,
        which binds the solver again: the backends start cold (see the class notes)."""
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        # As after __init__: unbound, the next step binds (configuration.robot is not None).
        self._fallbacks = []
        self._kernel = None
        self._backends = []
        self._robot = None
        self._version = -1


def _active_bounds(robot, dq, lb, ub, tol: float = 1e-9) -> list[str]:
    names = []
    at_lo = np.flatnonzero(np.isfinite(lb) & (dq <= lb + tol) & (lb < 0))
    at_hi = np.flatnonzero(np.isfinite(ub) & (dq >= ub - tol) & (ub > 0))
    if at_lo.size or at_hi.size:
        owner = {}
        for jid in range(1, robot.model.njoints):
            j = robot.model.joints[jid]
            for i in range(j.idx_v, j.idx_v + j.nv):
                owner[i] = robot.model.names[jid]
        names += [f"{owner[i]} lower bound" for i in at_lo]
        names += [f"{owner[i]} upper bound" for i in at_hi]
    return names


@dataclass
class IKResult:
    """What :func:`solve_ik` returns."""

    q: np.ndarray
    success: bool
    errors: dict[str, float]
    iterations: int
    restarts: int
    time: float
    history: list[float] = field(default_factory=list)


def _limit_excess(robot, q: np.ndarray) -> float:
    """How far (rad or m) the limited coordinates of ``q`` are outside their limits, at most."""
    if not robot.limited_q.size:
        return 0.0
    qs = q[robot.limited_q]
    return float(max(np.max(robot.lower - qs), np.max(qs - robot.upper), 0.0))


def _target_error(task, configuration) -> float:
    e = task.compute_error(configuration)[task.mask]
    return float(np.max(np.abs(e))) if e.size else 0.0


def solve_ik(
    robot,
    stack: Stack,
    q0: np.ndarray | None = None,
    *,
    qp: str = "proxqp",
    tolerance: float = 1e-5,
    max_iterations: int = 200,
    time_budget: float | None = None,
    restarts: int = 0,
    rng: np.random.Generator | None = None,
    dt: float = 1.0,
    targets: list | None = None,
    damping: float = 1e-12,
) -> IKResult:
    """Iterate steps towards static targets (global IK).

    Success when every target task's error is at most ``tolerance`` on every axis (the
    TRAC-IK criterion: metres and radians) at a configuration inside the joint limits (a
    start outside them is first projected inside; ``errors["joint limits"]`` gives what is left
    outside when that failed). Raises :class:`~wbik.InvalidInputError` when there are no
    targets. ``targets`` defaults to the stack's frame, position,
    orientation, relative-frame, CoM and joint tasks. After ``max_iterations`` without success
    or on stagnation, up to ``restarts`` new starts are drawn inside the limits, while the
    ``time_budget`` (s) lasts. The best configuration found is returned either way.

    Pose targets (frame, position and orientation tasks) on a stack with no hard task and
    only posture or damping tasks besides them take a dedicated Levenberg-Marquardt loop
    with projected joint-limit steps and random restarts (:mod:`wbik._pose_ik`; ``qp``
    and ``dt`` are then unused, ``damping`` is its smallest damping and regularisers do not
    steer it). Every other stack iterates :meth:`Solver.step`. ``history`` holds the largest
    axis error of the targets at each iteration.
    """
    from wbik.tasks import CoMTask, FrameTask, JointTask

    t0 = time.perf_counter()
    dt = check_dt(dt, "solve_ik: dt")
    rng = np.random.default_rng() if rng is None else rng
    if targets is None:
        targets = [
            t
            for t in stack.tasks
            if isinstance(t, (FrameTask, CoMTask, JointTask)) and not t.is_inequality
        ]
    if not targets:
        raise InvalidInputError(
            "solve_ik: no targets (the stack has no frame, position, orientation, CoM or joint "
            "equality task, or targets=[] was given): success would mean nothing"
        )
    pose_plan = _pose_ik.plan(robot, stack, targets)
    if pose_plan is not None:
        q_start = robot.q_ref if q0 is None else np.asarray(q0, dtype=float)
        if q_start.shape != (robot.nq,) or not np.isfinite(q_start @ q_start):
            q_start = check_vector(q0, robot.nq, "q0")
        out = pose_plan.solve(
            q_start, tolerance=tolerance, max_iterations=max_iterations,
            time_budget=time_budget, restarts=restarts, rng=rng, damping=damping,
        )  # fmt: skip
        return IKResult(*out)
    solver = Solver(stack, qp, damping=damping)
    configuration = Configuration(robot, robot.q_ref if q0 is None else q0)
    if _limit_excess(robot, configuration.q) > 0.0:
        # A start outside the limits is projected inside (as the pose loop does): the steps
        # only allow motion back in, nothing would push it there.
        q = configuration.q.copy()
        q[robot.limited_q] = np.clip(q[robot.limited_q], robot.lower, robot.upper)
        configuration.update(q)
    best_q, best_err = configuration.q.copy(), np.inf
    history: list[float] = []
    iterations = 0
    attempt = 0

    def out_of_time() -> bool:
        return time_budget is not None and time.perf_counter() - t0 > time_budget

    while True:
        prev, stalled = np.inf, 0
        for _ in range(max_iterations):
            err = max((_target_error(t, configuration) for t in targets), default=0.0)
            history.append(err)
            # A configuration outside the joint limits is no solution, however near the
            # targets: its excess counts as error, and the steps move it back inside.
            excess = _limit_excess(robot, configuration.q)
            if excess > LIMIT_TOL:
                err = max(err, excess, 2.0 * tolerance)
            if err < best_err:
                best_q, best_err = configuration.q.copy(), err
            if err <= tolerance or out_of_time():
                break
            stalled = stalled + 1 if err > 0.99 * prev else 0
            if stalled >= 10:  # stagnation (local minimum, limits): a restart does better
                break
            prev = err
            res = solver.step(configuration, dt)
            configuration.integrate_inplace(res.velocity, dt)
            iterations += 1
        if best_err <= tolerance or attempt >= restarts or out_of_time():
            break
        attempt += 1
        solver.reset()
        configuration.update(robot.random_configuration(rng))
    configuration.update(best_q)
    errors = {t.name: _target_error(t, configuration) for t in targets}
    excess = _limit_excess(robot, best_q)
    if excess > LIMIT_TOL:
        errors["joint limits"] = excess
    return IKResult(
        best_q,
        best_err <= tolerance,
        errors,
        iterations,
        attempt,
        time.perf_counter() - t0,
        history,
    )


def warm_up() -> float:
    """Compile the compiled kernels (or load them from numba's disk cache); returns seconds.

    Otherwise the first step of a :class:`Solver` (``jit=True``), the first manipulability
    rows and the first collision rows pay it: a few seconds right after an install, a
    fraction of a second in later processes. Call it before a real-time loop. It steps a TALOS
    posture, computes a manipulability task's rows and the collision rows of every link
    against a wall 1.5 cm from the head camera, inside its 2 cm security distance (queries in
    one call, tilt rows, the broad phase's second step, a correction), so every kernel runs
    once.
    """
    import warnings

    from wbik.collision.geometry import convex_collision_model
    from wbik.collision.obstacles import Obstacle
    from wbik.robot import load_robot
    from wbik.tasks import CollisionAvoidanceTask, ManipulabilityTask, PostureTask

    t0 = time.perf_counter()
    robot = load_robot("talos")
    conf = Configuration(robot)
    posture = PostureTask()
    posture.set_target(robot.q_ref)
    Solver(Stack([[posture]])).step(conf, 0.01)
    ManipulabilityTask(robot.frames["end_effectors"][0]).compute_rows(conf, 0.01)
    camera = next(g for g in convex_collision_model(robot) if g.name == "rgbd_link_0")
    M = conf.data.oMi[camera.parentJoint] * camera.placement
    half = float(np.asarray(camera.geometry.halfSide)[0])
    wall_pose = pin.SE3(M.rotation, M.act(np.array([half + 0.065, 0.0, 0.0])))
    wall = Obstacle.box((0.1, 0.6, 0.6), wall_pose, name="warm-up wall")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        task = CollisionAvoidanceTask(
            self_collision=False, obstacles=[wall], links="all", security_distance=0.02
        )
        for _ in range(2):
            task.compute_rows(conf, 0.01)
        task.correction_rows(conf, 0.01)
    return time.perf_counter() - t0
