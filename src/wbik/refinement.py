"""Contact refinement: one checked Gauss-Newton correction of the hard tasks after a step.

The cascade solves the linearised tasks, so a hard equality task held exactly at ``q`` (a foot
on the ground) is off by O(|dq|^2) at ``q ⊕ dq``, and the error drifts over a motion. After the
cascade, each hard equality task is evaluated at ``q ⊕ dq`` against its one-step target
``(1 - gain) e(q)`` (what its rows ``J dq = -gain e`` ask for), hard inequality rows that the
step left outside their band give their excess, and the correction ``delta`` solves

    min |J delta - r|^2 + mu |delta|^2     s.t.  lb - dq <= delta <= ub - dq

(repeated, at most three times, while a hard task is off by more than the solver's
tolerance; the least-norm Gauss-Newton step when it fits in the joint box, else a box-constrained least
squares solved by DAQP and certified). The corrected step is evaluated again and kept only
when it leaves the hard tasks no worse than the uncorrected one: a correction can never make
a contact or a collision pair worse than the plain step. The report's residuals of the hard
equality tasks are the errors measured at the returned configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack as _lapack

from wbik.configuration import Configuration
from wbik.qp import make_backend
from wbik.qp.certify import certify

#: Tikhonov term of the box-constrained correction (relative to the largest diagonal entry of
#: J^T J): makes the QP definite and picks the smallest correction among equal fits.
CORRECTION_REGULARISATION = 1e-10
_ALL = np.logical_and.reduce  # .all() without the Python wrapper
#: Gauss-Newton corrections at most per step (one suffices for control-rate steps).
MAX_ITERATIONS = 3
#: Band (task units) below which a hard inequality row counts as inside: rounding.
_BAND_TOL = 1e-12


@dataclass
class Refined:
    """What :meth:`ContactRefinement.apply` returns.

    ``dq`` is the step to return; ``residuals`` the measured error of each hard equality task
    at ``q ⊕ dq`` against its one-step target, and ``excess`` the largest distance of each hard
    inequality task's rows outside their band at ``q ⊕ dq`` (task units; only tasks outside);
    ``corrected`` whether the correction was kept.
    """

    dq: np.ndarray
    residuals: dict[str, float]
    excess: dict[str, float]
    corrected: bool

    @property
    def worst(self) -> float:
        """The largest residual or excess."""
        return max(
            max(self.residuals.values(), default=0.0), max(self.excess.values(), default=0.0)
        )


@dataclass
class _Measured:
    """The hard tasks at one point: equality misses (and their rows when Jacobians were
    computed), inequality excesses and rows."""

    residuals: dict[str, float] = field(default_factory=dict)
    excess: dict[str, float] = field(default_factory=dict)
    eq_r: list = field(default_factory=list)
    eq_J: list = field(default_factory=list)
    in_J: list = field(default_factory=list)
    in_r: list = field(default_factory=list)


class ContactRefinement:
    """The post-step correction of one solver's hard tasks (level 0).

    Parameters
    ----------
    eq_block, ineq_block
        The solver's level-0 row blocks (their tasks, rows at ``q`` and row slices).
    """

    def __init__(self, eq_block, ineq_block, native_rows=None):
        self.eq, self.ineq = eq_block, ineq_block
        # The native refinement applies when every hard task is an equality whose native rows
        # have a placement error (frame, position, orientation, posture): same maths, in C++.
        self._native = None
        if native_rows is not None and not ineq_block.tasks and eq_block.tasks:
            found = [native_rows.index(t) for t in eq_block.tasks]
            if all(f is not None and f[1] <= 3 for f in found):
                self._native = native_rows
                self._native_index = [f[0] for f in found if f is not None]
        self._scratch: Configuration | None = None
        self._qp = None
        # Frame placements suffice (no Jacobians at q ⊕ dq) when every equality task's error
        # reads only placements (``placement_error`` not None) and every inequality task has
        # its own correction rows; the first step that finds otherwise turns it off.
        self._placements = all(hasattr(t, "correction_rows") for t in ineq_block.tasks)

    @property
    def native_tasks(self) -> list[int] | None:
        """The native rows' indices of the hard equality tasks when the native refinement
        applies to them all (else ``None``): what a native step refines itself
        (:mod:`wbik.cascade.native_step`)."""
        return list(self._native_index) if self._native is not None else None

    def apply(
        self, configuration: Configuration, dq, dt, lb, ub, tolerance: float, native: bool = False
    ) -> Refined:
        """The checked correction of ``dq`` (the cascade's step at ``configuration``): one
        correction when a hard task is off at all, up to :data:`MAX_ITERATIONS` while one is
        off by more than ``tolerance``, each kept only when it leaves the hard tasks better
        off. With ``native`` (and native rows for every hard task), the native core runs it;
        a correction that needs the bounded least squares is handed back to this code."""
        if native and self._native is not None:
            tasks = [t for t in self.eq.tasks if t.gain > 0]
            if tasks:
                hard = [k for t, k in zip(self.eq.tasks, self._native_index) if t.gain > 0]
                handed_over, corrected, dq_new, residuals = self._native.refine(
                    configuration, dq, lb, ub, tolerance, hard, MAX_ITERATIONS
                )
                if not handed_over:
                    names = {t.name: r for t, r in zip(tasks, residuals)}
                    return Refined(dq_new, names, {}, corrected)
        if self._scratch is None or self._scratch.robot is not configuration.robot:
            self._scratch = Configuration(configuration.robot, configuration.q)
        eq = self.eq
        # The one-step targets (1 - gain) e(q), from the rows J dq = -gain e at q.
        targets = []
        for task, sl in zip(eq.tasks, eq.slices):
            if task.gain > 0:
                targets.append((task, sl, (task.gain - 1.0) / task.gain * eq.lo[sl]))
        measured = self._measure(configuration, dq, dt, targets)
        best = Refined(dq, measured.residuals, measured.excess, False)
        for i in range(MAX_ITERATIONS):
            # One correction whenever a hard task is off at all (a next step that starts
            # outside a band only moves back); more only while one is off beyond tolerance.
            if best.worst <= (tolerance if i else 0.0):
                break
            # The first correction uses the step's own rows at q (the error left is
            # O(|dq|^3)); later ones the rows at the corrected point, Jacobians there (the
            # step's rows converge only linearly, at a rate of about |dq|).
            J, r = self._rows(measured, targets, dt, exact=i > 0)
            if not r.size:
                break
            delta = self._correction(J, r, lb - best.dq, ub - best.dq)
            if delta is None:
                break
            # The correction is a motion from q + dq (where its rows were taken): compose it
            # on the configuration manifold, then express the whole step from q again (on a
            # floating base, dq + delta would be off by O(|dq| |delta|)).
            model = configuration.model
            q_new = pin.integrate(model, self._scratch.q, delta)
            dq_new = np.minimum(np.maximum(pin.difference(model, configuration.q, q_new), lb), ub)
            candidate = self._measure(configuration, dq_new, dt, targets)
            refined = Refined(dq_new, candidate.residuals, candidate.excess, True)
            if not refined.worst < best.worst:  # strictly better, NaN-safe
                break
            best, measured = refined, candidate
        return best

    def _measure(self, configuration, dq, dt, targets) -> _Measured:
        """The hard tasks at ``q ⊕ dq`` (the scratch configuration is left there): each
        equality task's miss of its one-step target, each inequality task's excess and the
        rows that bring it back. Frame placements only, where the tasks allow."""
        s = self._scratch
        assert s is not None  # made by apply
        q = pin.integrate(configuration.model, configuration.q, dq)
        out = _Measured()
        errors: list = []
        s.q[:] = q  # from pin.integrate: a valid configuration, no check needed
        if self._placements:
            s.update_placements()
            errors = [task.placement_error(s) for task, _, _ in targets]
            if any(e is None for e in errors):
                self._placements = False
                s.ensure_jacobians()
        else:
            s.update()
        for i, (task, _, target) in enumerate(targets):
            if self._placements:
                e = errors[i][task.mask]
            else:
                J_t, lo, _, _ = task.compute_rows(s, dt)
                e = -lo / task.gain
                out.eq_J.append(J_t)
            d = target - e
            out.residuals[task.name] = math.sqrt(float(d @ d))
            out.eq_r.append(d)
        for task in self.ineq.tasks:
            if hasattr(task, "correction_rows"):
                # Collision avoidance re-queries only the pairs that had rows: J delta = r.
                J_t, r_t = task.correction_rows(s, dt)
                if r_t.size:
                    out.excess[task.name] = float(r_t.max())
                    out.in_J.append(J_t)
                    out.in_r.append(r_t)
            elif task.gain > 0:
                J_t, lo, hi, _ = task.compute_rows(s, dt)
                low, high = lo > _BAND_TOL, hi < -_BAND_TOL
                if low.any() or high.any():
                    bad = low | high
                    r_t = np.where(low, lo, hi)[bad] / task.gain
                    out.excess[task.name] = float(np.abs(r_t).max())
                    out.in_J.append(J_t[bad])
                    out.in_r.append(r_t)
        return out

    def _rows(self, measured: _Measured, targets, dt, exact: bool):
        """The correction's rows ``J delta = r`` from a measurement (the scratch configuration
        still at its point): the equality tasks' rows at q (the step's own) or, ``exact``, at
        that point."""
        eq_J = measured.eq_J
        if not eq_J:  # measured from placements only
            if exact:
                s = self._scratch
                assert s is not None  # made by apply
                s.ensure_jacobians()
                eq_J = [task.compute_rows(s, dt)[0] for task, _, _ in targets]
            else:
                eq_J = [self.eq.J[sl] for _, sl, _ in targets]
        blocks_J, blocks_r = [*eq_J, *measured.in_J], [*measured.eq_r, *measured.in_r]
        if not blocks_J:
            return None, np.zeros(0)
        return np.vstack(blocks_J), np.concatenate(blocks_r)

    def _correction(self, J, r, lo, hi) -> np.ndarray | None:
        """``argmin |J d - r|^2 + mu |d|^2`` over ``lo <= d <= hi`` (``lo <= 0 <= hi``)."""
        G = J @ J.T
        G.flat[:: G.shape[0] + 1] += 1e-12 * max(float(G.diagonal().max()), 1.0)
        _, y, info = _lapack.dposv(G, r)  # Cholesky: G is symmetric positive definite
        delta = J.T @ y if info == 0 else np.linalg.lstsq(J, r, rcond=None)[0]
        if _ALL(delta >= lo) and _ALL(delta <= hi):  # False on NaN
            return delta
        # The least-norm correction leaves the box: clipping it would break the rows it
        # corrects (a foot pushed off its target), so solve the bounded least squares.
        if self._qp is None:
            self._qp = make_backend("daqp")
        n = J.shape[1]
        H = J.T @ J
        H.flat[:: n + 1] += CORRECTION_REGULARISATION * max(float(H.diagonal().max()), 1.0)
        g = -J.T @ r
        qp = (H, g, np.zeros((0, n)), np.zeros(0), np.zeros((0, n)), np.zeros(0), np.zeros(0),
              np.minimum(lo, 0.0), np.maximum(hi, 0.0))  # fmt: skip
        sol = self._qp.solve(*qp)
        if sol.x is None or not certify(qp, sol.x, sol.duals).ok:
            return None
        return np.minimum(np.maximum(sol.x, lo), hi)
