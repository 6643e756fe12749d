"""wbik: whole-body inverse kinematics as a strict task-priority QP cascade over Pinocchio.

The public API is flat::

    robot = wbik.load_robot("talos")
    configuration = wbik.Configuration(robot)
    stack = wbik.Stack(hard=[left_foot, right_foot], levels=[[com, hand], [posture]])
    solver = wbik.Solver(stack, qp="proxqp")
    result = solver.step(configuration, dt=0.01)
"""

from wbik.batch_ik import BatchIKResult, solve_ik_batch
from wbik.cascade.smoothing import Smoothing
from wbik.collision import Obstacle, PairGroup
from wbik.configuration import Configuration
from wbik.exceptions import (
    InfeasibleError,
    InvalidInputError,
    MissingDependencyError,
    SolverNotFoundError,
    WbikError,
)
from wbik.ik import IKResult, solve_ik
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.qp import available_backends
from wbik.reachability import ReachabilityMap, reachability_map
from wbik.report import StepResult
from wbik.robot import Robot, load_robot, robot_names
from wbik.scenario import (
    Scenario,
    ScenarioError,
    ScenarioResult,
    load_stack,
    save_stack,
    scenario_names,
)
from wbik.solver import Solver, warm_up
from wbik.stack import Stack
from wbik.tasks import (
    CollisionAvoidanceTask,
    CoMPolygonTask,
    CoMTask,
    DampingTask,
    FrameTask,
    JointTask,
    LinearTask,
    ManipulabilityConstraint,
    ManipulabilityTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    RelativeFrameTask,
    Task,
)
from wbik.violations import Violation, ViolationKind
from wbik.viz.live import LiveViewer, view

__version__ = "0.1.0"

__all__ = [
    "CollisionAvoidanceTask",
    "ManipulabilityConstraint",
    "ManipulabilityTask",
    "Obstacle",
    "PairGroup",
    "AccelerationLimits",
    "CoMPolygonTask",
    "CoMTask",
    "Configuration",
    "DampingTask",
    "FrameTask",
    "IKResult",
    "BatchIKResult",
    "InfeasibleError",
    "InvalidInputError",
    "MissingDependencyError",
    "JointLimits",
    "JointTask",
    "LinearTask",
    "OrientationTask",
    "PositionTask",
    "PostureTask",
    "RelativeFrameTask",
    "ReachabilityMap",
    "Robot",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "Solver",
    "Smoothing",
    "SolverNotFoundError",
    "Stack",
    "StepResult",
    "Task",
    "VelocityLimits",
    "LiveViewer",
    "Violation",
    "ViolationKind",
    "WbikError",
    "available_backends",
    "load_robot",
    "load_stack",
    "save_stack",
    "reachability_map",
    "robot_names",
    "scenario_names",
    "solve_ik",
    "solve_ik_batch",
    "view",
    "warm_up",
]
