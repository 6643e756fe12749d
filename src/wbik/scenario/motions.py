"""Target motions of a scenario (points over time: fixed, line, circle, waypoints) and
:class:`Target`, which moves a task's target along one."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from wbik.exceptions import InvalidInputError
from wbik.tasks import TargetedTask


def _ease(s: float, interpolation: str) -> float:
    """Time scaling on [0, 1]: ``linear`` or ``smooth`` (minimum jerk, zero end velocity)."""
    if interpolation == "smooth":
        return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    return s


class Fixed:
    """A point that does not move: ``Fixed(p)(t) == p`` [m]."""

    def __init__(self, point: ArrayLike) -> None:
        self.point = np.array(point, dtype=float)

    def __call__(self, t: float) -> np.ndarray:
        return self.point.copy()


class Line:
    """Straight segment from ``start`` to ``end`` [m] between ``start_time`` and ``end_time`` [s].

    ``interpolation`` is ``"linear"`` (constant speed) or ``"smooth"`` (minimum jerk:
    ``s(u) = 10u^3 - 15u^4 + 6u^5``, zero velocity and acceleration at both ends). The point
    rests at ``start`` before ``start_time`` and at ``end`` after ``end_time``.
    """

    def __init__(
        self,
        start: ArrayLike,
        end: ArrayLike,
        start_time: float = 0.0,
        end_time: float = 1.0,
        interpolation: str = "smooth",
    ) -> None:
        if not end_time > start_time:
            raise InvalidInputError("Line: end_time must be > start_time")
        if interpolation not in ("linear", "smooth"):
            raise InvalidInputError("Line: interpolation must be 'linear' or 'smooth'")
        self.start = np.array(start, dtype=float)
        self.end = np.array(end, dtype=float)
        self.start_time = float(start_time)
        self.end_time = float(end_time)
        self.interpolation = interpolation

    def __call__(self, t: float) -> np.ndarray:
        u = min(max((t - self.start_time) / (self.end_time - self.start_time), 0.0), 1.0)
        return self.start + _ease(u, self.interpolation) * (self.end - self.start)


_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.eye(3)[2]}


class Circle:
    r"""Circle through ``start`` [m] in an axis-aligned ``plane`` of the world.

    With ``plane = "ab"`` (two distinct letters of ``x``, ``y``, ``z``) and
    :math:`\varphi = 2\pi (t - t_0) / T` for :math:`t \ge t_0` (0 before):
    :math:`p(t) = p_0 + r\,[(\cos\varphi - 1)\,e_a + \sin\varphi\, e_b]`. The point leaves
    ``start`` along :math:`+e_b` at speed :math:`2\pi r / T`; the centre is
    :math:`p_0 - r e_a`.
    """

    def __init__(
        self,
        start: ArrayLike,
        radius: float,
        period: float,
        plane: str = "yz",
        start_time: float = 0.0,
    ) -> None:
        if not (radius > 0 and period > 0):
            raise InvalidInputError("Circle: radius and period must be > 0")
        if len(plane) != 2 or plane[0] == plane[1] or not set(plane) <= set("xyz"):
            raise InvalidInputError(f"Circle: plane must be two of 'x', 'y', 'z', got {plane!r}")
        self.start = np.array(start, dtype=float)
        self.radius = float(radius)
        self.period = float(period)
        self.plane = plane
        self.start_time = float(start_time)
        self._a, self._b = _AXES[plane[0]], _AXES[plane[1]]

    def __call__(self, t: float) -> np.ndarray:
        phi = 2.0 * np.pi * max(t - self.start_time, 0.0) / self.period
        return self.start + self.radius * ((np.cos(phi) - 1.0) * self._a + np.sin(phi) * self._b)


class Waypoints:
    """Points [m] reached at given times [s], interpolated in between.

    ``interpolation``: ``"linear"`` (straight segments at constant speed), ``"smooth"``
    (straight segments, minimum-jerk timing: the point stops at every waypoint) or ``"cubic"``
    (a C2 cubic spline through all points with zero velocity at the first and last). The point
    rests at the first point before the first time and at the last one after the last time.
    """

    def __init__(
        self,
        times: ArrayLike,
        points: ArrayLike,
        interpolation: str = "smooth",
    ) -> None:
        self.times = np.array(times, dtype=float)
        self.points = np.array(points, dtype=float)
        if self.points.ndim != 2 or self.points.shape != (self.times.size, 3):
            raise InvalidInputError("Waypoints: need one [x, y, z] point per time")
        if self.times.size < 2 or np.any(np.diff(self.times) <= 0):
            raise InvalidInputError("Waypoints: need at least 2 strictly increasing times")
        if interpolation not in ("linear", "smooth", "cubic"):
            raise InvalidInputError("Waypoints: interpolation is 'linear', 'smooth' or 'cubic'")
        self.interpolation = interpolation
        self._spline = None
        if interpolation == "cubic":
            from scipy.interpolate import CubicSpline

            self._spline = CubicSpline(self.times, self.points, bc_type="clamped")

    def __call__(self, t: float) -> np.ndarray:
        times = self.times
        if t <= times[0]:
            return self.points[0].copy()
        if t >= times[-1]:
            return self.points[-1].copy()
        if self._spline is not None:
            return np.asarray(self._spline(t), dtype=float)
        i = int(np.searchsorted(times, t, side="right")) - 1
        u = (t - times[i]) / (times[i + 1] - times[i])
        s = _ease(u, self.interpolation)
        return self.points[i] + s * (self.points[i + 1] - self.points[i])


Motion = Callable[[float], np.ndarray]


class Target:
    """A task's target over time: a motion of its point and a fixed rotation.

    ``kind`` is ``"point"`` (PositionTask, CoMTask: ``set_target(p)``) or ``"pose"``
    (FrameTask, RelativeFrameTask: ``set_target(SE3(rotation, p))``). ``world`` says whether
    the point is in world axes (False for a RelativeFrameTask, whose target is in its root).
    """

    def __init__(
        self,
        task: TargetedTask,
        kind: str,
        motion: Motion,
        rotation: ArrayLike | None = None,
        world: bool = True,
    ) -> None:
        self.task = task
        self.kind = kind
        self.motion = motion
        self.rotation = None if rotation is None else np.array(rotation, dtype=float)
        self.world = world

    @property
    def moving(self) -> bool:
        return not isinstance(self.motion, Fixed)

    def point(self, t: float) -> np.ndarray:
        return self.motion(t)

    def value(self, t: float) -> Any:
        """The target at time ``t`` [s]: a ``pinocchio.SE3`` (``"pose"``) or a point (3,)."""
        p = self.motion(t)
        return pin.SE3(self.rotation, p) if self.kind == "pose" else p

    def apply(self, t: float) -> None:
        """Set the task's target to its value at time ``t`` [s]."""
        self.task.set_target(self.value(t))
