"""PlaCo as a peer: a scenario's stack as a PlaCo KinematicsSolver on the robot's URDF (its
registry file), joint values copied in and out by name."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from wbik.bench.peers.mapping import NotExpressible, two_levels, uniform_cost
from wbik.limits import VelocityLimits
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


class PlacoSide:
    """A scenario's stack as a PlaCo KinematicsSolver on the robot's URDF."""

    name = "placo"

    def __init__(self, scenario: Scenario) -> None:
        import placo

        from wbik._resources import example_robot_data_dir

        self.scenario = scenario
        robot = scenario.robot
        hard, weighted, self.mapping = two_levels(scenario, "PlaCo")
        if robot.base == "planar":
            raise NotExpressible("planar base: PlaCo's floating base is 6-D")
        model = robot.model
        first = 2 if robot.base == "free_flyer" else 1
        self.joints = []
        for jid in range(first, model.njoints):
            j = model.joints[jid]
            if j.nq != 1:
                raise NotExpressible(f"joint {model.names[jid]}: PlaCo reads 1-DoF joint values")
            self.joints.append((model.names[jid], j.idx_q))
        spec = robot.spec
        if "urdf" not in spec:
            raise NotExpressible("the robot has no URDF file for PlaCo")
        erd = example_robot_data_dir()
        urdf = erd / spec["urdf"]
        # PlaCo does not resolve package:// mesh names: hand it the text with absolute paths.
        text = urdf.read_text().replace("package://", f"{erd.parent.parent}/")
        self.robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions, text)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.enable_joint_limits(True)
        self.solver.enable_velocity_limits(
            any(isinstance(lim, VelocityLimits) for lim in scenario.stack.limits)
        )
        if robot.base != "free_flyer":
            self.solver.mask_fbase(True)
        names = {n for n, _ in self.joints}
        for jname in self.robot.joint_names():
            if jname not in names:  # locked in wbik's model: keep it still in PlaCo's
                self.solver.mask_dof(jname)
        for jname, _ in self.joints:
            jid = model.getJointId(jname)
            vmax = float(robot.velocity_limit[model.joints[jid].idx_v])
            if np.isfinite(vmax):
                self.robot.set_velocity_limit(jname, vmax)
        self.set_q(scenario.q0)
        self.mirrors: list[tuple[Any, Any]] = []
        for names_, priority in ((hard, "hard"), (weighted, "soft")):
            for n in names_:
                self.mirrors.append((scenario.tasks[n], self._make(n, priority)))
        self.sync()

    def _make(self, name: str, priority: str) -> Any:  # a PlaCo task
        task: Any = self.scenario.tasks[name]  # dispatched on type(task) below
        task.bind(self.scenario.robot)
        kind = type(task)
        if not np.all(task.mask) and kind is not DampingTask:
            raise NotExpressible(f"{name}: masked axes (PlaCo tasks take whole frames)")
        s = self.solver
        if kind is FrameTask:
            p = s.add_frame_task(task.frame, np.eye(4))
            wp = uniform_cost(task.cost[:3], name, "PlaCo")
            wo = uniform_cost(task.cost[3:], name, "PlaCo")
            p.configure(name, priority, wp**2, wo**2)
        elif kind is PositionTask:
            p = s.add_position_task(task.frame, np.zeros(3))
            p.configure(name, priority, uniform_cost(task.cost, name, "PlaCo") ** 2)
        elif kind is OrientationTask:
            p = s.add_orientation_task(task.frame, np.eye(3))
            p.configure(name, priority, uniform_cost(task.cost, name, "PlaCo") ** 2)
        elif kind is RelativeFrameTask:
            p = s.add_relative_frame_task(task.root, task.frame, np.eye(4))
            wp = uniform_cost(task.cost[:3], name, "PlaCo")
            wo = uniform_cost(task.cost[3:], name, "PlaCo")
            p.configure(name, priority, wp**2, wo**2)
        elif kind is CoMTask:
            p = s.add_com_task(np.zeros(3))
            p.configure(name, priority, uniform_cost(task.cost, name, "PlaCo") ** 2)
        elif kind is PostureTask:
            if task.joints is not None:
                raise NotExpressible(f"{name}: a posture over some joints")
            p = s.add_joints_task()
            p.configure(name, priority, uniform_cost(task.cost, name, "PlaCo") ** 2)
        elif kind is DampingTask and priority == "soft":
            p = s.add_regularization_task(uniform_cost(task.cost, name, "PlaCo") ** 2)
        else:
            raise NotExpressible(f"{name}: PlaCo has no {kind.__name__} at this level")
        return p

    def set_q(self, q: np.ndarray) -> None:
        """Put wbik configuration ``q`` into PlaCo's state."""
        for jname, iq in self.joints:
            self.robot.set_joint(jname, float(q[iq]))
        if self.scenario.robot.base == "free_flyer":
            self.robot.set_T_world_fbase(pin.XYZQUATToSE3(q[:7]).homogeneous)
        self.robot.update_kinematics()

    def sync(self) -> None:
        """Copy the wbik tasks' current targets into the PlaCo tasks."""
        for task, p in self.mirrors:
            kind = type(task)
            if kind in (FrameTask,):
                p.T_world_frame = task.target.homogeneous
            elif kind is RelativeFrameTask:
                p.T_a_b = task.target.homogeneous
            elif kind is PositionTask:
                p.target_world = np.asarray(task.target, dtype=float)
            elif kind is OrientationTask:
                p.R_world_frame = np.asarray(task.target, dtype=float)
            elif kind is CoMTask:
                p.target_world = np.asarray(task.target, dtype=float)
            elif kind is PostureTask:
                p.set_joints({n: float(task.target[iq]) for n, iq in self.joints})

    def step(self, dt: float) -> None:
        self.solver.dt = dt
        self.solver.solve(True)
        self.robot.update_kinematics()

    @property
    def q(self) -> np.ndarray:
        sc = self.scenario
        q = sc.robot.q_ref.copy()
        for jname, iq in self.joints:
            q[iq] = self.robot.get_joint(jname)
        if sc.robot.base == "free_flyer":
            q[:7] = pin.SE3ToXYZQUAT(pin.SE3(self.robot.get_T_world_fbase()))
        return q
