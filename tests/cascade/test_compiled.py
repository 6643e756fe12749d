"""The compiled closed-form cascade (wbik.cascade.compiled, the native core's ClosedForm) and the
native task rows against the NumPy cascade (wbik.cascade.reference) and the Python rows.

``Solver(jit=True)`` (the default) takes the compiled path when every level's closed form
holds; ``jit=False`` always runs :func:`wbik.cascade.solve_cascade`, which the strictness,
agreement and Pink-parity tests check against independent references. The two must give the
same step, the same per-level report and the same status, on the random stacks of
qp/test_backends and along the benchmark's humanoid trajectories.
"""

from __future__ import annotations

import numpy as np
import pytest
from _wbik_helpers import N_STACKS, build_case

import wbik
from wbik import native
from wbik.cascade import compiled

TOL = 1e-10


_NATIVE_CLOSED_FORM = native.ClosedForm


class _Recording:
    """A native ClosedForm that records the codes it returns."""

    def __init__(self, codes, *args, **kwargs):
        self._real = _NATIVE_CLOSED_FORM(*args, **kwargs)
        self._codes = codes
        self.rows_above_last = self._real.rows_above_last
        self.set_level_qp = self._real.set_level_qp
        self.reset_level_qp = self._real.reset_level_qp

    def solve(self, *args):
        out = self._real.solve(*args)
        self._codes.append(int(out[0]))
        return out


_NATIVE_STEP = native.StepKernel


class _RecordingStep:
    """A native StepKernel (the common step, which runs the closed form itself) on the real
    ClosedForm of a :class:`_Recording`, recording the codes it returns."""

    def __init__(self, codes, rows, closed_form, *args, **kwargs):
        self._real = _NATIVE_STEP(rows, closed_form._real, *args, **kwargs)
        self._codes = codes
        self.out_size = self._real.out_size
        self.keep_box_in = self._real.keep_box_in
        self.set_smoothing = self._real.set_smoothing
        self.set_level_qp = self._real.set_level_qp

    def step(self, *args):
        out = self._real.step(*args)
        self._codes.append(int(out[0]))
        return out


@pytest.fixture
def kernel_calls(monkeypatch):
    """Record the codes the native closed form returns (DONE: the compiled path gave the step),
    through ClosedForm.solve or the common step's StepKernel.step."""
    codes: list[int] = []
    monkeypatch.setattr(compiled.native, "ClosedForm", lambda *a, **k: _Recording(codes, *a, **k))
    monkeypatch.setattr(
        compiled.native, "StepKernel", lambda *a, **k: _RecordingStep(codes, *a, **k)
    )
    return codes


#: Where a level needs a QP, the native rows' rounding (1e-16, see
#: test_native_rows_equal_the_python_rows) reaches the velocity through the QP's conditioning:
#: a lower level's optimum is unique only up to the damping (1e-12 here), so two exact solvers
#: on rows that differ by rounding agree to about 1e-7, not 1e-10 (in velocity, and in how a
#: level's residual splits between its tasks).
QP_TOL = 1e-6


def _compare(a, b, tag):
    scale = max(1.0, float(np.abs(b.velocity).max()))
    err = float(np.abs(a.velocity - b.velocity).max())
    closed = all(i.method in ("closed_form", "empty") for i in b.levels)
    tol = TOL if closed else QP_TOL
    assert err <= tol * scale, f"{tag}: |v_jit - v_numpy| = {err:.3g}"
    assert a.status == b.status, tag
    assert [(i.method, i.rank) for i in a.levels] == [(i.method, i.rank) for i in b.levels], tag
    for name, rep in b.tasks.items():
        res_tol = 1e-9 if closed else QP_TOL * max(1.0, rep.residual)
        assert abs(a.tasks[name].residual - rep.residual) <= res_tol, (tag, name)


def _blocks(layout):
    return [block for pair in layout.blocks for block in pair]


def test_native_rows_equal_the_python_rows():
    """The built-in tasks' rows from the native core (src/native/task_rows.cpp) equal their
    Python fill_rows (Pinocchio's Python API and NumPy) to rounding, on every random stack;
    tasks the native core does not know (masked, bounded, other classes) keep their Python
    rows, so at least some stacks mix both."""
    from wbik.cascade.layout import RowLayout
    from wbik.cascade.native_rows import takes_native_rows

    native_tasks = python_tasks = 0
    for seed in range(N_STACKS):
        robot, stack, conf, dt = build_case(seed)
        for task in stack.tasks:
            task.bind(robot)
            native_tasks += takes_native_rows(task)
            python_tasks += not takes_native_rows(task)
        fast, ref = RowLayout(stack.levels, robot.nv), RowLayout(stack.levels, robot.nv)
        fast.use_native_rows(robot)
        fast.fill(conf, dt, native=True)
        ref.fill(conf, dt)
        for a, b in zip(_blocks(fast), _blocks(ref)):
            np.testing.assert_allclose(a.J, b.J, rtol=0, atol=1e-13, err_msg=f"stack {seed}")
            np.testing.assert_allclose(a.lo, b.lo, rtol=0, atol=1e-13, err_msg=f"stack {seed}")
            np.testing.assert_allclose(a.hi, b.hi, rtol=0, atol=1e-13, err_msg=f"stack {seed}")
    assert native_tasks >= 50 and python_tasks >= 10, (native_tasks, python_tasks)


@pytest.mark.parametrize("gain", [None, 1e-3], ids=["as-built", "small-gains"])
def test_random_stacks_same_step(gain, kernel_calls):
    """As built, most stacks need QPs (the kernel hands them over at the first such level);
    with every gain at 1e-3 the requested motion is small and most levels hold in closed
    form, so the compiled path gives the step."""
    taken = 0
    for seed in range(N_STACKS):
        robot, stack, conf, dt = build_case(seed)
        if gain is not None:
            for task in stack.tasks:
                task.gain = gain
        before = len(kernel_calls)
        # DAQP: an exact active-set answer. ProxQP's certified answers are optimal to its
        # tolerance, and where a damped level's optimum is flat (tiago, stack 43 with small
        # gains) two such answers to rows equal to rounding can differ by 1e-5 in velocity.
        jit = wbik.Solver(stack, "daqp").step(conf, dt)
        ref = wbik.Solver(stack, "daqp", jit=False).step(conf, dt)
        _compare(jit, ref, f"stack {seed}")
        taken += kernel_calls[before:] == [native.DONE]
    if gain is not None:  # the compiled path must actually be exercised
        assert taken >= N_STACKS // 2, taken


@pytest.mark.parametrize("layout", ["one-level", "feet-hard", "4-levels"])
def test_humanoid_trajectories_same_steps(layout, kernel_calls):
    """100 steps of the benchmark's TALOS stacks, hand on a circle, both paths side by side."""
    robot = wbik.load_robot("talos")
    confs = [wbik.Configuration(robot) for _ in range(2)]
    conf = confs[0]
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frames["end_effectors"][0])
    hand.set_target_from_configuration(conf)
    com = wbik.CoMTask()
    com.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    torso = wbik.OrientationTask(robot.frames["torso"][0])
    torso.set_target_from_configuration(conf)
    polygon = wbik.CoMPolygonTask(robot.frames["feet"], margin=0.02)
    stack = {
        "one-level": lambda: wbik.Stack([[*feet, com, hand, posture]]),
        "feet-hard": lambda: wbik.Stack(hard=feet, levels=[[com, hand, posture]]),
        "4-levels": lambda: wbik.Stack(hard=feet, levels=[[polygon, hand], [torso], [posture]]),
    }[layout]()
    solvers = [wbik.Solver(stack, "proxqp"), wbik.Solver(stack, "proxqp", jit=False)]
    p0 = hand.target.copy()
    for i in range(100):
        hand.set_target(p0 + 0.05 * np.array([0.0, np.sin(0.05 * i), np.cos(0.05 * i) - 1.0]))
        jit, ref = (s.step(c, 0.01) for s, c in zip(solvers, confs))
        _compare(jit, ref, f"{layout} step {i}")
        for c, r in zip(confs, (jit, ref)):
            c.integrate_inplace(r.velocity, 0.01)
    assert kernel_calls.count(native.DONE) >= 90, kernel_calls[:20]
