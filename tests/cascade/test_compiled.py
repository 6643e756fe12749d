"""The compiled closed-form cascade (wbik.cascade.compiled, the native core's ClosedForm) against
the NumPy cascade (wbik.cascade.reference), and the numba kernels' compilation.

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
from wbik.tasks import manipulability_kernel

TOL = 1e-10


_NATIVE_CLOSED_FORM = native.ClosedForm


class _Recording:
    """A native ClosedForm that records the codes it returns."""

    def __init__(self, codes, *args, **kwargs):
        self._real = _NATIVE_CLOSED_FORM(*args, **kwargs)
        self._codes = codes
        self.rows_above_last = self._real.rows_above_last

    def solve(self, *args):
        out = self._real.solve(*args)
        self._codes.append(int(out[0]))
        return out


@pytest.fixture
def kernel_calls(monkeypatch):
    """Record the codes the native closed form returns (DONE: the compiled path gave the step)."""
    codes: list[int] = []
    monkeypatch.setattr(compiled.native, "ClosedForm", lambda *a, **k: _Recording(codes, *a, **k))
    return codes


def _compare(a, b, tag):
    scale = max(1.0, float(np.abs(b.velocity).max()))
    err = float(np.abs(a.velocity - b.velocity).max())
    assert err <= TOL * scale, f"{tag}: |v_jit - v_numpy| = {err:.3g}"
    assert a.status == b.status, tag
    assert [(i.method, i.rank) for i in a.levels] == [(i.method, i.rank) for i in b.levels], tag
    for name, rep in b.tasks.items():
        assert abs(a.tasks[name].residual - rep.residual) <= 1e-9, (tag, name)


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
        jit = wbik.Solver(stack, "proxqp").step(conf, dt)
        ref = wbik.Solver(stack, "proxqp", jit=False).step(conf, dt)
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


def test_solver_reads_the_kernel_codes():
    """The compiled cascade keeps the native closed form's return codes as an enum: they must
    be the native core's."""
    assert (compiled.KernelCode.DONE, compiled.KernelCode.INFEASIBLE) == (
        native.DONE,
        native.INFEASIBLE,
    )


def test_warm_up_compiles_every_kernel_and_one_specialisation_serves_all_stacks():
    """After wbik.warm_up each kernel is compiled once, and the stacks of the benchmark (one
    level, feet hard, four levels, a one-row level above) reuse that machine code instead of
    compiling another specialisation (seconds, in the middle of a control loop)."""
    wbik.warm_up()
    kernels = (manipulability_kernel.manipulability_gradient,)
    before = [len(k.signatures) for k in kernels]
    assert all(n >= 1 for n in before), before
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frames["end_effectors"][0])
    hand.set_target_from_configuration(conf)
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    torso = wbik.OrientationTask(robot.frames["torso"][0])
    torso.set_target_from_configuration(conf)
    for stack in (
        wbik.Stack([[*feet, hand, posture]]),
        wbik.Stack(hard=feet, levels=[[hand, posture]]),
        wbik.Stack(hard=feet, levels=[[hand], [torso], [posture]]),
        wbik.Stack(hard=[wbik.JointTask({"arm_left_1_joint": 0.1})], levels=[[hand], [posture]]),
    ):
        wbik.Solver(stack).step(conf, 0.01)
    assert [len(k.signatures) for k in kernels] == before
