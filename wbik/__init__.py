"""wbik: whole-body inverse kinematics as a strict task-priority QP cascade over Pinocchio.

The public API is flat: ``wbik.load_robot``, ``wbik.Configuration``, the tasks, ``wbik.Stack``,
``wbik.Solver`` and ``wbik.solve_ik``.
"""

from wbik.configuration import Configuration
from wbik.exceptions import InfeasibleError, InvalidInputError, SolverNotFoundError, WbikError
from wbik.robot import Robot, load_robot, robot_names

__version__ = "0.1.0"

__all__ = [
    "Configuration",
    "InfeasibleError",
    "InvalidInputError",
    "Robot",
    "SolverNotFoundError",
    "WbikError",
    "load_robot",
    "robot_names",
]
