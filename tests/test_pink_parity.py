"""One weighted level reproduces Pink's step.

Pink (``pink.solve_ik``, run in the same test through quadprog or daqp) and a one-level wbik
stack get the same tasks (FrameTask, PostureTask, CoMTask; same costs, gains, lm_damping and
Tikhonov damping) at random configurations, with limits off on both sides, on ur5, panda and
talos (the humanoid with weighted foot tasks, which fix its floating base in the same level).
The random configurations may be near singularities, where wbik's default damps its levels
(:class:`wbik.Smoothing`): the comparison is with ``smoothing=False``, the undamped cascade;
``tests/cascade/test_smoothing.py`` shows the default equal to it away from singularities.
"""

from __future__ import annotations

import zlib

import numpy as np
import pink
import pytest
from _wbik_helpers import random_se3_near

import wbik

#: wbik backends for shortcut=False (the closed form is checked with the default solver).
WBIK_QP = ("qpsolvers:quadprog", "qpsolvers:daqp", "proxqp", "osqp")
TOL = 1e-6


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, keys)).encode()))


def _task_specs(robot, conf, rng, gain, lm):
    """(kind, args) of the tasks: identical specifications for Pink and wbik."""
    ee = robot.frame("end_effectors")
    specs = [
        (
            "frame",
            dict(
                frame=ee,
                position_cost=1.0,
                orientation_cost=0.5,
                target=random_se3_near(conf.frame_pose(ee), rng, 0.1, 0.4),
            ),
        ),
        ("posture", dict(cost=1e-2, target=robot.random_configuration(rng))),
    ]
    if robot.name == "talos":
        for foot in robot.frames["feet"]:
            specs.append(
                (
                    "frame",
                    dict(
                        frame=foot,
                        position_cost=10.0,
                        orientation_cost=10.0,
                        target=random_se3_near(conf.frame_pose(foot), rng, 0.01, 0.02),
                    ),
                )
            )
        specs.append(("com", dict(cost=2.0, target=conf.com + rng.normal(scale=0.05, size=3))))
    elif robot.name == "panda":
        specs.append(("com", dict(cost=0.5, target=conf.com + rng.normal(scale=0.05, size=3))))
    return [(kind, dict(args, gain=gain, lm_damping=lm)) for kind, args in specs]


def _pink_tasks(specs):
    tasks = []
    for kind, a in specs:
        if kind == "frame":
            t = pink.tasks.FrameTask(
                a["frame"],
                position_cost=a["position_cost"],
                orientation_cost=a["orientation_cost"],
                lm_damping=a["lm_damping"],
                gain=a["gain"],
            )
        elif kind == "posture":
            t = pink.tasks.PostureTask(cost=a["cost"], lm_damping=a["lm_damping"], gain=a["gain"])
        else:
            t = pink.tasks.ComTask(cost=a["cost"], lm_damping=a["lm_damping"], gain=a["gain"])
        t.set_target(a["target"])
        tasks.append(t)
    return tasks


def _wbik_tasks(specs):
    tasks = []
    for kind, a in specs:
        if kind == "frame":
            t = wbik.FrameTask(
                a["frame"],
                position_cost=a["position_cost"],
                orientation_cost=a["orientation_cost"],
                lm_damping=a["lm_damping"],
                gain=a["gain"],
            )
        elif kind == "posture":
            t = wbik.PostureTask(cost=a["cost"], lm_damping=a["lm_damping"], gain=a["gain"])
        else:
            t = wbik.CoMTask(cost=a["cost"], lm_damping=a["lm_damping"], gain=a["gain"])
        t.set_target(a["target"])
        tasks.append(t)
    return tasks


CASES = [
    (name, gain, lm, damping)
    for name in ("ur5", "panda", "talos")
    for gain, lm in ((1.0, 0.0), (0.5, 1.0))
    for damping in (1e-12, 1e-3)
]


@pytest.mark.parametrize("name,gain,lm,damping", CASES)
def test_one_level_matches_pink(name, gain, lm, damping):
    robot = wbik.load_robot(name)
    rng = _rng("pink", name, gain, lm, damping)
    dt = 0.05
    for _ in range(2):
        q = robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        specs = _task_specs(robot, conf, rng, gain, lm)
        pconf = pink.Configuration(robot.model, robot.model.createData(), q)
        v_pink = {
            s: pink.solve_ik(pconf, _pink_tasks(specs), dt, solver=s, damping=damping, limits=[])
            for s in ("quadprog", "daqp")
        }
        scale = max(1.0, float(np.abs(v_pink["quadprog"]).max()))
        # Pink against itself: the two QP solvers agree, so the reference is well posed
        assert np.abs(v_pink["quadprog"] - v_pink["daqp"]).max() <= TOL * scale
        runs = [("default", True)] + [(b, False) for b in WBIK_QP]
        for backend, shortcut in runs:
            solver = wbik.Solver(
                wbik.Stack(levels=[_wbik_tasks(specs)], limits=[]),
                **({} if backend == "default" else {"qp": backend}),
                damping=damping,
                shortcut=shortcut,
                smoothing=False,  # random configurations may be near singular: Pink's own step
            )
            v = solver.step(conf, dt).velocity
            err = float(np.abs(v - v_pink["quadprog"]).max())
            assert err <= TOL * scale, (
                f"{name} ({backend}, shortcut={shortcut}): |v_wbik - v_pink| = {err:.3g} "
                f"(|v| = {scale:.3g})"
            )
