"""Pink as a peer: a scenario's stack as Pink tasks on the same Pinocchio model, solved through
qpsolvers with the solver nearest wbik's backend (:func:`pink_solver`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from wbik.bench.peers.mapping import NotExpressible, axes_cost, two_levels, uniform_cost
from wbik.scenario import Scenario
from wbik.tasks import (
    CoMTask,
    DampingTask,
    FrameTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    RelativeFrameTask,
)


class PinkSide:
    """A scenario's stack as Pink tasks on the same Pinocchio model."""

    name = "pink"

    def __init__(self, scenario: Scenario, solver: str) -> None:
        import pink
        from pink import tasks as pt

        self.pink = pink
        self.scenario = scenario
        self.solver = solver
        hard, weighted, self.mapping = two_levels(scenario, "Pink")
        robot = scenario.robot
        self.configuration = pink.Configuration(
            robot.model, robot.model.createData(), scenario.q0.copy()
        )
        self.mirrors: list[tuple[Any, Any]] = []

        def make(name: str, hard: bool = False) -> Any:  # a Pink task
            task: Any = scenario.tasks[name]  # dispatched on type(task) below
            task.bind(robot)
            kind = type(task)
            if hard and (kind in (PositionTask, OrientationTask) or not np.all(task.mask)):
                # Pink's constraints take a task's whole error (6 rows for a frame): costs
                # and axes that select part of it do not apply there.
                raise NotExpressible(
                    f"{name}: a hard {kind.__name__} on some axes (Pink's constraints take "
                    "whole frame errors)"
                )
            common = {"lm_damping": task.lm_damping, "gain": task.gain}
            if kind is FrameTask:
                c = axes_cost(task)
                p = pt.FrameTask(task.frame, position_cost=c[:3], orientation_cost=c[3:], **common)
            elif kind is PositionTask:
                p = pt.FrameTask(task.frame, axes_cost(task), 0.0, **common)
            elif kind is OrientationTask:
                p = pt.FrameTask(task.frame, 0.0, axes_cost(task), **common)
            elif kind is RelativeFrameTask:
                c = axes_cost(task)
                p = pt.RelativeFrameTask(task.frame, task.root, c[:3], c[3:], **common)
            elif kind is CoMTask:
                p = pt.ComTask(axes_cost(task), **common)
            elif kind is PostureTask:
                if task.joints is not None:
                    raise NotExpressible(f"{name}: a posture over some joints (Pink: all joints)")
                p = pt.PostureTask(uniform_cost(axes_cost(task), name, "Pink"), **common)
            elif kind is DampingTask:
                p = pt.DampingTask(uniform_cost(task.cost, name, "Pink"))
            else:
                raise NotExpressible(f"{name}: Pink has no {kind.__name__}")
            self.mirrors.append((task, p))
            return p

        self.hard = [make(n, hard=True) for n in hard]
        self.weighted = [make(n) for n in weighted]
        self.sync()

    def sync(self) -> None:
        """Copy the wbik tasks' current targets into the Pink tasks."""
        for task, p in self.mirrors:
            kind = type(task)
            if kind in (FrameTask, RelativeFrameTask):
                p.set_target(task.target)
            elif kind is PositionTask:
                p.set_target(pin.SE3(np.eye(3), np.asarray(task.target, dtype=float)))
            elif kind is OrientationTask:
                p.set_target(pin.SE3(np.asarray(task.target, dtype=float), np.zeros(3)))
            elif kind in (CoMTask, PostureTask):
                p.set_target(np.asarray(task.target, dtype=float))

    def step(self, dt: float) -> None:
        v = self.pink.solve_ik(
            self.configuration, self.weighted, dt, solver=self.solver,
            constraints=self.hard or None, safety_break=False,
        )  # fmt: skip
        self.configuration.integrate_inplace(v, dt)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q


def pink_solver(qp: str) -> str:
    """The qpsolvers name Pink should use to match wbik backend ``qp``."""
    import qpsolvers

    name = qp.partition(":")[2] if qp.startswith("qpsolvers:") else qp
    if name in qpsolvers.available_solvers:
        return name
    for fallback in ("daqp", "quadprog", "proxqp", "osqp"):
        if fallback in qpsolvers.available_solvers:
            return fallback
    raise NotExpressible("qpsolvers has no solver Pink could use")
