"""Tasks: each gives an error e(q), a Jacobian J(q) and asks J dq = -gain e (or a band)."""

from wbik.tasks.base import Task
from wbik.tasks.collision_task import CollisionAvoidanceTask
from wbik.tasks.com_polygon_task import CoMPolygonTask
from wbik.tasks.com_task import CoMTask
from wbik.tasks.damping_task import DampingTask
from wbik.tasks.frame_task import FrameTask, OrientationTask, PositionTask
from wbik.tasks.linear_task import LinearTask
from wbik.tasks.manipulability_task import ManipulabilityConstraint, ManipulabilityTask
from wbik.tasks.posture_task import JointTask, PostureTask
from wbik.tasks.relative_frame_task import RelativeFrameTask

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
    "Task",
]
