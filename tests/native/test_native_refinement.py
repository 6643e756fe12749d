"""The native contact refinement (TaskRows.refine, src/native/task_rows.cpp) against the Python
one (src/wbik/refinement.py, what Solver(jit=False) runs), on steps large enough that the
feet need correcting."""

from __future__ import annotations

import numpy as np
import pytest
from _wbik_helpers import cached_robot

import wbik


def _stack(robot, conf, *, posture_hard: bool = False):
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    hand = wbik.PositionTask(robot.frames["end_effectors"][0])
    hand.set_target(conf.frame_pose(hand.frame).translation + np.array([0.25, 0.2, 0.3]))
    posture = wbik.PostureTask(cost=0.1)
    posture.set_target(robot.q_ref)
    hard = [*feet]
    if posture_hard:
        hard.append(wbik.JointTask({"head_1_joint": 0.2}, gain=0.5))
    return wbik.Stack(hard=hard, levels=[[hand], [posture]]), hand


@pytest.mark.parametrize("posture_hard", [False, True], ids=["feet", "feet+joint"])
def test_native_refinement_equals_the_python_one(posture_hard):
    """30 large steps (dt = 0.1 s: second-order foot errors of about 1e-4): both solvers return
    the same step and the same measured residuals, and the residuals are below the tolerance
    where the unrefined step leaves the feet off by more (measured with Pinocchio here)."""
    robot = cached_robot("talos")
    confs = [wbik.Configuration(robot) for _ in range(3)]
    stack, hand = _stack(robot, confs[0], posture_hard=posture_hard)
    solvers = [
        wbik.Solver(stack, "daqp"),
        wbik.Solver(stack, "daqp", jit=False),
        wbik.Solver(stack, "daqp", contact_refinement=False),
    ]
    unrefined_worst = 0.0
    for i in range(30):
        a, b, plain = (s.step(c, 0.1) for s, c in zip(solvers, confs))
        np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-9, err_msg=f"step {i}")
        for name in [t.name for t in stack.levels[0]]:
            assert abs(a.tasks[name].residual - b.tasks[name].residual) <= 1e-12, (i, name)
            assert a.tasks[name].residual <= solvers[0].tolerance, (i, name)
        after = wbik.Configuration(robot, confs[2].q)
        after.integrate_inplace(plain.velocity, 0.1)
        for foot in stack.levels[0][:2]:  # gain 1: the one-step target is e = 0
            unrefined_worst = max(unrefined_worst, float(np.linalg.norm(foot.compute_error(after))))
        assert a.status == b.status
        for c, r in zip(confs[:2], (a, b)):
            c.integrate_inplace(r.velocity, 0.1)
        confs[2].update(confs[0].q)
    assert unrefined_worst > 10 * solvers[0].tolerance, unrefined_worst
