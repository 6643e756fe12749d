"""Tasks: each gives an error e(q), a Jacobian J(q) and asks J dq = -gain e (or a band)."""

# isort: off
# The order of these imports is the order in which scenario-file errors list the task kinds
# (each class registers its toml_kind when defined): the common ones first.
from wbik.tasks.base import TargetedTask, Task
from wbik.tasks.frame_task import FrameTask, OrientationTask, PositionTask
from wbik.tasks.relative_frame_task import RelativeFrameTask
from wbik.tasks.com_task import CoMTask
from wbik.tasks.com_polygon_task import CoMPolygonTask
from wbik.tasks.posture_task import JointTask, PostureTask
from wbik.tasks.damping_task import DampingTask
from wbik.tasks.linear_task import LinearTask
from wbik.tasks.collision_task import CollisionAvoidanceTask
from wbik.tasks.manipulability_task import ManipulabilityConstraint, ManipulabilityTask
# isort: on

__all__ = [
    "CollisionAvoidanceTask",
    "ManipulabilityConstraint",
    "ManipulabilityTask",
    "CoMPolygonTask",
    "CoMTask",
    "DampingTask",
    "FrameTask",
    "JointTask",
    "LinearTask",
    "OrientationTask",
    "PositionTask",
    "PostureTask",
    "RelativeFrameTask",
    "TargetedTask",
    "Task",
]
