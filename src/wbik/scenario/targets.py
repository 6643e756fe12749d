"""The ``target`` table of a task in a scenario file: a motion of its point (fixed, line,
circle, waypoints, ``docs/scenarios.md``), an orientation, or a posture.

A task says which kind of target it takes with its ``toml_keys["target"]``
(:meth:`wbik.tasks.keys.Key.target_of`): ``"point"`` (``set_target(p)``), ``"pose"``
(``set_target(SE3)``), ``"orientation"`` (a fixed ``rpy`` only) or ``"posture"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wbik.configuration import Configuration
from wbik.robot import Robot
from wbik.scenario.motions import Circle, Fixed, Line, Motion, Target, Waypoints
from wbik.scenario.reader import KeyPath, Reader
from wbik.tasks import TargetedTask, Task
from wbik.tasks.keys import Key

_MOTIONS = ("fixed", "line", "circle", "waypoints")
_MOTION_KEYS = {
    "fixed": ("motion", "position", "offset", "rpy", "rotation"),
    "line": (
        "motion", "position", "offset", "rpy", "rotation", "start_time", "end_time",
        "interpolation",
    ),
    "circle": ("motion", "rpy", "rotation", "radius", "period", "plane", "start_time"),
    "waypoints": ("motion", "points", "offsets", "times", "rpy", "rotation", "interpolation"),
}  # fmt: skip


class TargetReader:
    """Sets the targets of a scenario's tasks from their ``target`` tables.

    ``q0`` is the initial configuration (``target = "initial"`` of a posture task) and
    ``duration`` the default ``end_time`` of a line.
    """

    def __init__(self, reader: Reader, robot: Robot, q0: np.ndarray, duration: float) -> None:
        self.r = reader
        self.robot = robot
        self.q0 = q0
        self.duration = duration

    def read(
        self, kind: str, task: Task, spec: dict, key: KeyPath, conf: Configuration
    ) -> Target | None:
        """Set ``task``'s target from its table ``spec`` (at ``key``, a task of type ``kind``);
        the :class:`Target` that moves it, or None for a fixed target."""
        r = self.r
        target_key: Key | None = type(task).toml_keys.get("target")
        if target_key is None or target_key.target is None:
            return None
        tkind = target_key.target
        if not isinstance(task, TargetedTask):
            raise TypeError(
                f"{type(task).__qualname__}: its toml_keys declare a {tkind!r} target, but it "
                "lacks target, set_target or set_target_from_configuration "
                "(wbik.tasks.TargetedTask)"
            )
        tkey = key + ("target",)
        raw = spec.get("target")
        if tkind == "posture":
            self._posture_target(task, raw, tkey)
            return None
        if tkind == "point" and task.is_inequality and raw is None:
            task.set_target(np.zeros(3))  # bounds are then world coordinates
            return None
        task.set_target_from_configuration(conf)
        if raw is None:
            return None
        t = r.table(raw, tkey)
        motion = r.string(t.get("motion", "fixed"), tkey + ("motion",), _MOTIONS)
        r.keys(t, _MOTION_KEYS[motion], tkey, f"a {motion!r} target")
        if tkind == "orientation":
            if motion != "fixed" or set(t) - {"motion", "rpy", "rotation"}:
                raise r.error(
                    tkey,
                    "an orientation target takes only rpy = [roll, pitch, yaw] (rad) or "
                    "rotation = [[...], [...], [...]]",
                )
            R = r.rotation(t, tkey)
            if R is not None:
                task.set_target(R)
            return None
        for k in ("rpy", "rotation"):
            if k in t and tkind != "pose":
                raise r.error(tkey + (k,), f"a {kind!r} task has no orientation target")
        current = task.target
        if tkind == "pose":
            p0, rotation = current.translation.copy(), current.rotation.copy()
            R = r.rotation(t, tkey)
            if R is not None:
                rotation = R
        else:
            p0, rotation = np.array(current, dtype=float), None
        motion_obj = self._motion(motion, t, tkey, p0)
        target = Target(task, tkind, motion_obj, rotation, world=target_key.world)
        target.apply(0.0)
        return target

    def _end_point(self, t: dict, key: KeyPath, p0: np.ndarray) -> np.ndarray:
        r = self.r
        if "position" in t and "offset" in t:
            raise r.error(key + ("offset",), "give either position (absolute) or offset, not both")
        if "position" in t:
            return r.vector(t["position"], key + ("position",), 3, unit="m")
        if "offset" in t:
            return p0 + r.vector(t["offset"], key + ("offset",), 3, unit="m")
        return p0.copy()

    def _motion(self, motion: str, t: dict, key: KeyPath, p0: np.ndarray) -> Motion:
        r = self.r
        if motion == "fixed":
            return Fixed(self._end_point(t, key, p0))
        start = r.number(t.get("start_time", 0.0), key + ("start_time",), minimum=0.0, unit="s")
        if motion == "line":
            if "position" not in t and "offset" not in t:
                raise r.error(
                    key, "a line target needs position = [x, y, z] or offset = [dx, dy, dz] (m)"
                )
            end = r.number(t.get("end_time", self.duration), key + ("end_time",), unit="s")
            if not end > start:
                raise r.error(key + ("end_time",), f"expected end_time > start_time ({start:g} s)")
            interp = r.string(
                t.get("interpolation", "smooth"), key + ("interpolation",), ["linear", "smooth"]
            )
            return Line(p0, self._end_point(t, key, p0), start, end, interp)
        if motion == "circle":
            radius = r.number(r.get(t, "radius", key), key + ("radius",), positive=True, unit="m")
            period = r.number(r.get(t, "period", key), key + ("period",), positive=True, unit="s")
            plane = r.string(
                t.get("plane", "yz"), key + ("plane",), ["xy", "yx", "xz", "zx", "yz", "zy"]
            )
            return Circle(p0, radius, period, plane, start)
        # waypoints
        if ("points" in t) == ("offsets" in t):
            raise r.error(
                key, "a waypoints target needs points = [[x, y, z], ...] or offsets = [...] (m)"
            )
        pts_key = "points" if "points" in t else "offsets"
        pts = r.points(t[pts_key], key + (pts_key,))
        if pts_key == "offsets":
            pts = pts + p0
        times = r.vector(r.get(t, "times", key), key + ("times",), len(pts), unit="s")
        if np.any(np.diff(times) <= 0) or times[0] < 0:
            raise r.error(key + ("times",), "expected increasing times >= 0 (s)")
        if times[0] > 0:  # start from where the task is
            times, pts = np.concatenate([[0.0], times]), np.vstack([p0, pts])
        if len(times) < 2:
            raise r.error(key + ("times",), "expected at least two waypoints")
        interp = r.string(
            t.get("interpolation", "smooth"),
            key + ("interpolation",),
            ["linear", "smooth", "cubic"],
        )
        return Waypoints(times, pts, interp)

    def _posture_target(self, task: TargetedTask, raw: Any, key: KeyPath) -> None:
        r, robot = self.r, self.robot
        if raw is None or raw == "reference":
            task.set_target(robot.q_ref)
            return None
        if raw == "initial":
            task.set_target(self.q0)
            return None
        if isinstance(raw, str):
            raise r.error(
                key, f"expected 'reference', 'initial' or {{ joints = {{ ... }} }}, got {raw!r}"
            )
        t = r.table(raw, key)
        r.keys(t, ("joints",), key, "a posture target")
        q = robot.q_ref.copy()
        for jname, v in r.table(r.get(t, "joints", key), key + ("joints",)).items():
            r.joint(jname, key + ("joints", jname), robot)
            j = robot.model.joints[robot.joint_id(jname)]
            jkey = key + ("joints", jname)
            if isinstance(v, list):  # the joint's nq values, as in [initial]
                q[j.idx_q : j.idx_q + j.nq] = r.vector(v, jkey, j.nq, unit="rad or m")
                continue
            x = r.number(v, jkey, unit="rad or m")
            if j.nq == 1:
                q[j.idx_q] = x
            elif j.nq == 2 and j.nv == 1:
                q[j.idx_q : j.idx_q + 2] = np.cos(x), np.sin(x)
            else:
                raise r.error(jkey, f"expected an array of {j.nq} numbers for joint {jname!r}")
        task.set_target(q)
        return None
