"""The step API: ``Solver(stack, qp=...).step(configuration, dt)``, and :func:`warm_up`.

Units: ``dt`` in seconds; the returned ``velocity`` (nv,) in m/s and rad/s; internally the
cascade solves for the displacement ``dq = velocity * dt``. ``dt`` is any real number, finite
and > 0 (``float``, ``int``, NumPy scalars such as ``np.float32``); ``bool``, NaN, inf and
values <= 0 raise :class:`~wbik.InvalidInputError` (:func:`wbik._checks.check_dt`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from wbik import native
from wbik._checks import check_dt, check_number
from wbik.cascade import native_step, solve_cascade
from wbik.cascade.compiled import CompiledCascade, handed_over
from wbik.cascade.layout import RowLayout
from wbik.cascade.native_step import NOT_PLAIN, NativeStep
from wbik.cascade.records import START_TOL, CascadeResult
from wbik.cascade.smoothing import REVERSAL_SWING, Smoothing
from wbik.configuration import Configuration
from wbik.exceptions import InfeasibleError, InvalidInputError
from wbik.limits import default_pair, write_default_pair
from wbik.qp import make_backend
from wbik.refinement import ContactRefinement, Refined
from wbik.report import StepResult
from wbik.stack import Stack
from wbik.violations import Violation, ViolationKind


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
        Take the native path (:mod:`wbik.cascade.native_step`, C++): the rows, the closed forms
        and, with ProxQP, the level QPs in one call when they hold (the common step), the
        same step as the NumPy cascade without its per-operation cost; the NumPy cascade takes
        over from the first level they do not settle. ``False`` runs the NumPy cascade and the
        tasks' Python rows only (the reference). Needs ``shortcut``.
    smoothing : Smoothing or bool
        How the task levels are damped so that strict priorities move smoothly
        (:class:`~wbik.Smoothing`, default ``Smoothing()``): near a singularity, below a
        near-singular level, and when a level's step would leave the joint box (instead of
        the box QP hopping between its vertices from one step to the next). Each rule is zero
        where it is not needed, so far from singularities and limits the step is the
        undamped one; each level's report gives ``sigma_min`` and the ``damping`` added.
        ``False`` is ``Smoothing.off()``: every saturated level's exact box QP, as before
        (and as Pink and mink solve a weighted level with limits). See ``docs/smoothing.md``.

    Notes
    -----
    **Threads.** Give each thread its own Solver, Stack (tasks hold targets, caches and
    collision scenes) and :class:`~wbik.Configuration` (Pinocchio ``Data``): such solvers
    are independent and step exactly as they would one after another. What they share is
    read-only or built once and then read: the :class:`~wbik.Robot` (its ``pinocchio.Model``
    is never written; geometry loads once, under a lock, as :func:`~wbik.load_robot` does),
    the convex hulls of :func:`~wbik.collision.convex_collision_model`, cached identity
    matrices of :mod:`wbik.cascade`; the native core's objects belong to one solver (or task)
    each, and release the GIL while they compute.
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
    backend_factory : callable or None
        ``backend_factory(level) -> QPBackend`` makes each level's backend instead of
        ``qp`` (to instrument or wrap them: :func:`wbik.qp.recording.instrument`); not carried
        by pickling (a copy makes its backends from ``qp``).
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
        backend_factory=None,
        smoothing: Smoothing | bool = True,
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
        if backend_factory is not None and not callable(backend_factory):
            raise InvalidInputError("Solver: backend_factory must be callable (level -> backend)")
        self.backend_factory = backend_factory
        if smoothing is True:
            smoothing = Smoothing()
        elif smoothing is False or smoothing is None:
            smoothing = Smoothing.off()
        elif not isinstance(smoothing, Smoothing):
            raise InvalidInputError(
                f"Solver: smoothing must be True, False or a wbik.Smoothing, got {smoothing!r}"
            )
        self.smoothing = smoothing
        # Rule 3's state: steps it stays on (after_reversal), 1 (always) or 0 (off).
        self._trust_region = int(smoothing.trust_region == "always")
        self._last_box: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self.fallback:
            make_backend(self.fallback, eps)
        self._fallbacks: list = []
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
        self._layout = RowLayout(self.stack.levels, n)
        self._layout.use_native_rows(robot)
        self._compiled = CompiledCascade(self._layout, robot)
        self._compiled_applies = self._compiled.applies  # (the layout's shape decides)
        # With ProxQP polished (the default), the level QPs are solved natively too; any other
        # backend, or an instrumented one, keeps its Python QPs.
        self._native_proxqp = self.qp == "proxqp" and self.backend_factory is None
        self._refinement = ContactRefinement(*self._layout.hard, self._layout.native_rows)
        self._lb = np.empty(n)
        self._ub = np.empty(n)
        self._native_step = self._make_native_step()
        # Whether the contact refinement has hard tasks to correct.
        eq0, hard = self._layout.hard
        self._has_hard = bool(eq0.m or hard.m)
        # The default limit pair is written in one pass; the list is compared each step, so a
        # limit added to it later takes the general path.
        self._pair = default_pair(self.stack.limits)
        self._pair_key = list(self.stack.limits)
        make = self.backend_factory or (lambda level: make_backend(self.qp, self.eps))
        while len(self._backends) < len(self._layout.levels):
            self._backends.append(make(len(self._backends)))
        while self.fallback and len(self._fallbacks) < len(self._layout.levels):
            self._fallbacks.append(make_backend(self.fallback, self.eps))

    def reset(self) -> None:
        """Forget the previous velocity, the smoothing's state and the backends' warm starts."""
        self.v_prev = None
        self._trust_region = int(self.smoothing.trust_region == "always")
        self._last_box = None
        self.reset_warm_starts()

    def reset_warm_starts(self) -> None:
        """Forget the QP backends' (and fallbacks') warm starts; keep the previous velocity."""
        for b in (*self._backends, *self._fallbacks):
            b.reset()
        if self._robot is not None:  # bound: the native level QP's warm start too
            self._compiled.reset_level_qp()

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
        notes: list[Violation] = []
        lb, ub = self._lb, self._ub
        # the default limit pair, while the stack's limits are still that pair
        pair = self._pair if self.stack.limits == self._pair_key else None
        on = self._trust_region > 0
        compiled = self.jit and self._compiled_applies
        # (polish and eps are read each step, as the NumPy cascade reads them)
        qp_eps = self.eps if self._native_proxqp and self.polish else None
        self._compiled.use_level_qp(qp_eps)
        tested = False  # rule 3's trigger tested (and acted on) by the native step
        pre_refined = None  # the native step's contact refinement: residuals at q + dq
        handed_over_refinement = False
        ns = self._native_step
        if compiled and pair and ns is not None:
            if self.smoothing is not ns.smoothing:  # a smoothing set since: its own kernel
                ns = self._native_step = self._make_native_step()
                assert ns is not None  # (the layout has no damped levels)
            refines = bool(self.contact_refinement and self._has_hard)
            code, flags, out, self._last_box = ns.run(
                configuration, dt, pair[1].scale * dt, pair[0].margin, on, self.damping,
                self.tolerance, self._last_box, refines,
            )  # fmt: skip
            plain = code == native_step.DONE and not flags & NOT_PLAIN
            if plain and (ns.refines or not refines):
                return self._plain_result(configuration, ns, flags, out, on, t0)
            if flags & native_step.REFINED:
                pre_refined = ns.residuals(out)
            # (a refinement the native step handed over goes straight to Python's)
            handed_over_refinement = bool(flags & native_step.HANDED_OVER)
            if flags & native_step.OUTSIDE:  # name the joint
                write_default_pair(configuration, dt, pair, lb, ub, notes)
            resolved = bool(flags & native_step.RESOLVED)
            if code == native_step.DONE:
                n = ns.n
                result = CascadeResult(out[n : 2 * n], ns.levels(out, on or resolved))
                reversed_, tested = bool(flags & native_step.REVERSED), True
            else:
                result = self._numpy_from(handed_over(code), True, lb, ub, on or resolved)
                reversed_, tested = resolved, resolved
        else:
            if not (compiled and pair):  # else the compiled path writes the box
                self._write_box(configuration, dt, pair, lb, ub, notes)
            self._layout.fill(configuration, dt, native=self.jit)
            result = self._cascade(configuration, dt, lb, ub, pair, notes, on, compiled)
        if not tested:
            reversed_ = self._reversed(result.x, lb, ub)
            if reversed_ and not on:
                # Rule 3 takes a step that would reverse a joint at once, not only the next.
                result = self._cascade(configuration, dt, lb, ub, pair, [], True, compiled)
        notes += self._hard_rows_outside()
        dq = result.x
        finite = math.isfinite(dq.dot(dq)) or bool(np.isfinite(dq).all())
        if not finite or any(info.method == "qp_failed" for info in result.levels):
            # Never hand NaN to a control loop, nor a step whose QP failed on NaN rows: name
            # the task whose rows were not finite (whichever path found it first).
            task = self._layout.nonfinite_task()
            if task is not None:
                raise InvalidInputError(f"task {task.name!r} produced non-finite rows")
        if not finite:
            dq = np.zeros(lb.shape[0])
            notes.append(Violation(ViolationKind.NON_FINITE, "solution"))
        # (a step the native step refined held its linearised hard rows: it checked them)
        violated = notes + (self._hard_equalities_not_held(dq) if pre_refined is None else [])
        status = "ok"
        if violated:
            # Only the state it started from was outside (a limit, a hard inequality such as
            # a collision pair inside d_s): the step holds everything and moves back.
            about_start = all(v.kind.about_start for v in violated)
            status = "recovering" if about_start else "infeasible"
        measured = None
        eq0, hard = self._layout.hard
        # Refine only a step that holds its hard tasks: an infeasible one is already the
        # least-violating motion within the bounds, which a correction would undo.
        if self.contact_refinement and status in ("ok", "recovering") and (eq0.m or hard.m):
            refined = (
                Refined(dq, pre_refined, {}, True)
                if pre_refined is not None
                else self._refinement.apply(
                    configuration,
                    dq,
                    dt,
                    lb,
                    ub,
                    self.tolerance,
                    native=self.jit and not handed_over_refinement,
                )  # fmt: skip
            )
            dq, measured = refined.dq, refined.residuals
            # What the returned step leaves: a hard task off its target at q + dq by more than
            # the tolerance (a large step's second-order error, a pair pushed inside d_s) is
            # not held, whatever the linearised rows said.
            for name, value in (*refined.residuals.items(), *refined.excess.items()):
                if value > self.tolerance:
                    violated.append(Violation(ViolationKind.OFF_AFTER_STEP, name, value))
                    status = "infeasible"
        for i, info in enumerate(result.levels):
            if info.method == "qp_failed":
                violated.append(
                    Violation(ViolationKind.QP_FAILED, f"level {i}", detail=info.qp_status)
                )
                if status in ("ok", "recovering"):
                    status = "degraded"
        # The report's copy of the rows (J dq of the returned step, targets, bounds): the
        # arrays change next step.
        J, lo, hi, _ = self._layout.arrays
        snapshot = (self._layout.numbered, J @ dq, lo.copy(), hi.copy(), measured)
        self._update_trust_region(dq, lb, ub, reversed_, result.levels)
        velocity = dq / dt
        self.v_prev = velocity
        report = StepResult(
            velocity, dq, status, violated, result.levels, time.perf_counter() - t0,
            snapshot, (lb.copy(), ub.copy()), configuration.robot, self.tolerance,
            configuration.q.copy(),
        )  # fmt: skip
        if (self.strict if strict is None else strict) and status == "infeasible":
            messages = [str(v) for v in violated]
            raise InfeasibleError(
                "hard constraints could not hold: " + "; ".join(messages), violated=messages
            )
        return report

    def _cascade(
        self, configuration, dt, lb, ub, pair, notes, trust_region: bool, compiled: bool
    ) -> CascadeResult:
        """The cascade's answer on the filled rows: the native closed form (``compiled``),
        then the NumPy cascade from the level it hands over (``trust_region``: smoothing rule
        3 on)."""
        result, qp_from = None, None
        if compiled:
            box = (pair[1].scale * dt, pair[0].margin) if pair else None
            result, qp_from, outside = self._compiled.solve(
                configuration,
                dt,
                lb,
                ub,
                self.damping,
                box,
                self.smoothing,
                trust_region,
            )
            if outside and pair:  # the compiled box found a joint outside: name it
                write_default_pair(configuration, dt, pair, lb, ub, notes)
        if result is None:
            result = self._numpy_from(qp_from, compiled, lb, ub, trust_region)
        return result

    def _numpy_from(self, qp_from, compiled: bool, lb, ub, trust_region: bool) -> CascadeResult:
        """The NumPy cascade from level ``qp_from`` on (``None``: from the first), after the
        compiled closed form (``compiled``) found it infeasible there."""
        # The last level handed to its QP comes with the smoothing the native code applied.
        hint = None
        if compiled and qp_from is not None and qp_from == self._layout.last:
            hint = self._compiled.smoothing_of(qp_from)
        return self._numpy_cascade(lb, ub, qp_from, hint, trust_region)

    def _plain_result(self, configuration, ns, flags, out, on, t0) -> StepResult:
        """The report of a native step that holds everything (status ``"ok"``), from its
        ``out`` (:class:`~wbik.cascade.native_step.NativeStep`); rule 3's state updated."""
        if ns.reversal:  # (the kernel kept dq and the box)
            self._count_trust_region(
                bool(flags & native_step.REVERSED), bool(flags & native_step.TRUSTED)
            )
        else:
            self._trust_region = int(self.smoothing.trust_region == "always")
        n = ns.n
        velocity = out[:n]
        self.v_prev = velocity
        trust = on or bool(flags & native_step.RESOLVED)
        numbered = self._layout.numbered
        # the refined tasks' names now: their gains may change before the report is read
        measured = ns.residuals(out) if flags & native_step.REFINED else None
        return StepResult(
            velocity, out[n : 2 * n], "ok", [], lambda: ns.levels(out, trust),
            time.perf_counter() - t0, lambda: ns.copies(out, measured, numbered), None,
            configuration.robot, self.tolerance,
        )  # fmt: skip

    def _make_native_step(self) -> NativeStep | None:
        """The native step of this binding (:mod:`wbik.cascade.native_step`), or ``None``
        where it does not apply: damped levels (their ``mu`` comes from the filled rows)."""
        if self._layout.damped_levels:
            return None
        return NativeStep(
            self._layout, self._compiled, self._robot, self._lb, self._ub, self.smoothing,
            self._refinement,
        )  # fmt: skip

    def _reversed(self, dq, lb, ub) -> bool:
        """Whether ``dq`` reverses a joint against the previous step (rule 3's trigger,
        :func:`~wbik.cascade.smoothing.reversed_between_bounds`); keeps this step's box."""
        if self.smoothing.trust_region != "after_reversal" or not math.isfinite(dq.dot(dq)):
            return False  # (a non-finite step is replaced or refused: it keeps no box)
        if self._keep_first_box(dq, lb, ub):
            return False
        assert self._last_box is not None  # kept above
        # the test, and the box kept for the next step, in one native pass
        return native.reversal_and_keep(dq, lb, ub, *self._last_box, REVERSAL_SWING)

    def _keep_first_box(self, dq, lb, ub) -> bool:
        """Keep ``dq`` and its box as the previous step's when there is none (first step,
        or another robot's shape); whether it did."""
        if self._last_box is not None and self._last_box[0].shape == dq.shape:
            return False
        self._last_box = (dq.copy(), lb.copy(), ub.copy())
        return True

    def _update_trust_region(self, dq, lb, ub, reversed_: bool, levels) -> None:
        """Rule 3's state for the next step (:class:`~wbik.Smoothing`, ``trust_region``)."""
        mode = self.smoothing.trust_region
        if mode == "after_reversal":
            # A first step kept here when _reversed did not (it was not finite); else lb, ub
            # were kept by _reversed and dq is the step returned (re-solved, refined).
            if not self._keep_first_box(dq, lb, ub):
                assert self._last_box is not None  # kept by _reversed
                self._last_box[0][:] = dq
            self._count_trust_region(reversed_, any(info.trust_region for info in levels))
        else:
            self._trust_region = int(mode == "always")

    def _count_trust_region(self, reversed_: bool, needed: bool) -> None:
        """Rule 3's countdown (``trust_region="after_reversal"``): on for ``release`` steps
        after a reversal, and again each time a level still needed it."""
        if reversed_:
            self._trust_region = self.smoothing.release
        elif self._trust_region:  # on until `release` steps in a row without it
            self._trust_region = self.smoothing.release if needed else self._trust_region - 1

    def _write_box(self, configuration, dt, pair, lb, ub, notes) -> None:
        """The joint box ``lb <= dq <= ub`` from the stack's limits (the default pair in one
        pass)."""
        if pair:
            write_default_pair(configuration, dt, pair, lb, ub, notes)
            return
        lb.fill(-np.inf)
        ub.fill(np.inf)
        for limit in self.stack.limits:
            limit.apply(configuration, dt, lb, ub, self.v_prev, notes)

    def _hard_rows_outside(self) -> list[Violation]:
        """Hard inequality tasks violated at the start (their rows then admit dq = 0: from a
        violating state they only forbid getting worse)."""
        _, hard = self._layout.hard
        if not hard.m or (hard.lo.max() <= START_TOL and hard.hi.min() >= -START_TOL):
            return []
        return [
            Violation(ViolationKind.VIOLATED_AT_START, task.name)
            for task, sl in zip(hard.tasks, hard.slices)
            if (hard.lo[sl] > START_TOL).any() or (hard.hi[sl] < -START_TOL).any()
        ]

    def _numpy_cascade(self, lb, ub, qp_from, last_smoothing, trust_region: bool):
        """The NumPy cascade (:func:`~wbik.cascade.solve_cascade`), hard rows clipped to admit
        dq = 0."""
        _, hard = self._layout.hard
        lo_hard, hi_hard = hard.lo, hard.hi
        if hard.m:
            lo_hard = np.minimum(lo_hard, 0.0)
            hi_hard = np.maximum(hi_hard, 0.0)
        return solve_cascade(
            self._layout.levels, hard.J, lo_hard, hi_hard, lb, ub, self._backends,
            damping=self.damping, shortcut=self.shortcut, polish=self.polish,
            fallbacks=self._fallbacks if self.fallback else None, qp_from=qp_from,
            last_smoothing=last_smoothing,
            smoothing=self.smoothing, trust_region=trust_region,
        )  # fmt: skip

    def _hard_equalities_not_held(self, dq) -> list[Violation]:
        """Hard equality tasks whose linearised rows ``dq`` does not hold to ``tolerance``."""
        eq0, _ = self._layout.hard
        if not eq0.m:
            return []
        res = self._layout.arrays[0][: eq0.m] @ dq - eq0.lo
        if float(res @ res) <= self.tolerance**2:
            return []
        return [
            Violation(ViolationKind.NOT_HELD, task.name)
            for task, sl in zip(eq0.tasks, eq0.slices)
            if float(res[sl] @ res[sl]) > self.tolerance**2
        ]

    # ------------------------------------------------------------------ pickling and copies
    def __getstate__(self) -> dict:
        """What pickling and ``copy.deepcopy`` carry: the public attributes (the stack, the
        settings, ``v_prev``) and the smoothing's state. The private ones (QP backend objects, the native closed form,
        row buffers, scratch configuration) derive from them and are rebuilt at the next step,
        which binds the solver again: the backends start cold (see the class notes)."""
        state = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        state["backend_factory"] = None
        # The smoothing's state, like v_prev, is part of the motion so far.
        state["_trust_region"], state["_last_box"] = self._trust_region, self._last_box
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        # As after __init__: unbound, the next step binds (configuration.robot is not None).
        self._fallbacks = []
        self._backends = []
        self._robot = None
        self._version = -1


def warm_up() -> float:
    """Step a TALOS posture once; returns seconds.

    Nothing compiles at run time any more (the kernels are in the native core, built with the
    package): it steps a TALOS posture once, which loads the native core and the model files,
    and is kept for code that calls it before a real-time loop.
    """
    from wbik.robot import load_robot
    from wbik.tasks import PostureTask

    t0 = time.perf_counter()
    robot = load_robot("talos")
    conf = Configuration(robot)
    posture = PostureTask()
    posture.set_target(robot.q_ref)
    Solver(Stack([[posture]])).step(conf, 0.01)
    return time.perf_counter() - t0
