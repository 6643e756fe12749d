"""A GMR-style retargeter on mink, the baseline of ``benchmarks/retarget.py``.

GMR (General Motion Retargeting, the most used open tool) solves each frame alone with mink
and daqp in two weighted stages of at most 10 iterations each, seeded by the previous frame:
stage 1 a few bodies (pelvis, feet, hands), stage 2 every mapped body; joint limits through
``mink.ConfigurationLimit``; no velocity limits, no contact, no collision. This module follows
that design, written for wbik (no GMR code), on the same robot and with the same targets as
:class:`wbik.retarget.Retargeter`: the MuJoCo model is compiled from the very URDF Pinocchio
loads (meshes stripped, a free joint added, the mapping's sites added as MuJoCo sites), the
targets are :func:`wbik.retarget.pipeline.keypoint_targets` of the same mapping, and the
result is returned as Pinocchio configurations, to be scored by the same
:func:`wbik.retarget.metrics.evaluate`. Keypoints carry positions only, so every task is a
position task (GMR also tracks body orientations when the source has them).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from wbik.exceptions import InvalidInputError
from wbik.retarget.mapping import RetargetMapping
from wbik.retarget.motion import HumanMotion
from wbik.retarget.pipeline import Retargeter, heading_yaw, keypoint_targets
from wbik.retarget.terrain import Terrain
from wbik.robot import Robot

#: Iterations per stage and frame, and the error decrease [m] under which a stage stops.
MAX_ITERATIONS = 10
STOP_DECREASE = 1e-3
#: mink's damping as GMR sets it.
DAMPING = 0.5


@dataclass
class BaselineResult:
    """Configurations (T, nq) in Pinocchio's layout and the solve time [s]."""

    q: np.ndarray
    solve_time: float


def mujoco_model(robot: Robot, mapping: RetargetMapping) -> Any:
    """The robot's URDF compiled by MuJoCo: no meshes (kinematics only), a free joint on the
    root body when the robot floats, and the mapping's sites."""
    import mujoco

    from wbik._resources import example_robot_data_dir
    from wbik.robot import robot_spec

    spec_path = robot_spec(mapping.robot_name)["urdf"]

    text = (example_robot_data_dir() / spec_path).read_text(encoding="utf-8")
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    text = re.sub(r"<collision>.*?</collision>", "", text, flags=re.S)
    text = re.sub(
        r"(<robot[^>]*>)",
        r'\1<mujoco><compiler discardvisual="true" fusestatic="false" '
        r'balanceinertia="true"/></mujoco>',
        text,
        count=1,
    )
    spec = mujoco.MjSpec.from_string(text)
    if robot.base == "free_flyer":
        spec.worldbody.first_body().add_freejoint()
    for site in mapping.sites:
        body = spec.body(site.parent)
        if body is None:
            raise InvalidInputError(f"site {site.name!r}: no MuJoCo body {site.parent!r}")
        body.add_site(name=site.name, pos=np.asarray(site.offset, dtype=float))
    return spec.compile()


class GMRStyleRetargeter:
    """Two weighted stages per frame on mink (see the module docstring)."""

    def __init__(self, mapping: RetargetMapping, terrain: Terrain | None = None) -> None:
        import mink

        self.mink = mink
        # The robot with the mapping's sites, exactly as wbik's retargeter builds it.
        self.wbik_side = Retargeter(mapping, terrain)
        self.robot = self.wbik_side.robot
        self.mapping = mapping
        self.terrain = self.wbik_side.terrain
        self.model = mujoco_model(self.robot, mapping)
        site_names = {s.name for s in mapping.sites}
        self.stage1, self.stage2 = [], []
        self.tasks: dict[str, object] = {}
        for kp in mapping.keypoints:
            frame_type = "site" if kp.robot in site_names else "body"
            task = mink.FrameTask(kp.robot, frame_type, position_cost=kp.cost,
                                  orientation_cost=0.0)  # fmt: skip
            self.tasks[kp.human] = task
            self.stage2.append(task)
            if kp.level == 1:  # stage 1 solves a subset of the same tasks (same targets)
                self.stage1.append(task)
        self.limits = [mink.ConfigurationLimit(self.model)]
        # Pinocchio <-> MuJoCo coordinates: the free joint is [xyz, quat wxyz] in MuJoCo and
        # [xyz, quat xyzw] in Pinocchio; the hinge joints are matched by name.
        pin_model = self.robot.model
        first = 2 if self.robot.base != "fixed" else 1
        self.hinges = []
        for j in range(first, pin_model.njoints):
            name = pin_model.names[j]
            mj = self.model.joint(name)
            self.hinges.append((pin_model.joints[j].idx_q, int(mj.qposadr[0])))

    def to_mujoco(self, q: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nq)
        if self.robot.base == "free_flyer":
            out[:3] = q[:3]
            out[3:7] = [q[6], q[3], q[4], q[5]]
        for iq, mq in self.hinges:
            out[mq] = q[iq]
        return out

    def to_pinocchio(self, qm: np.ndarray) -> np.ndarray:
        out = np.zeros(self.robot.nq)
        if self.robot.base == "free_flyer":
            out[:3] = qm[:3]
            out[3:7] = [qm[4], qm[5], qm[6], qm[3]]
        for iq, mq in self.hinges:
            out[iq] = qm[mq]
        return out

    def run(self, motion: HumanMotion) -> BaselineResult:
        mink, m = self.mink, self.mapping
        targets = keypoint_targets(motion, m, self.terrain, self.robot)
        yaw = heading_yaw(motion.joint(m.heading[0]), motion.joint(m.heading[1]))
        q0 = self.wbik_side.initial_configuration(targets, float(yaw[0]))
        conf = mink.Configuration(self.model, self.to_mujoco(q0))
        dt = 1.0 / motion.fps
        out = np.zeros((motion.frames, self.robot.nq))
        start = time.perf_counter()
        for t in range(motion.frames):
            for kp in m.keypoints:
                target = mink.SE3.from_translation(targets[kp.human][t])
                self.tasks[kp.human].set_target(target)  # type: ignore[attr-defined]
            for tasks in (self.stage1, self.stage2):
                before = _error(tasks, conf)
                for _ in range(MAX_ITERATIONS):
                    vel = mink.solve_ik(conf, tasks, dt, "daqp", damping=DAMPING,
                                        limits=self.limits)  # fmt: skip
                    conf.integrate_inplace(vel, dt)
                    after = _error(tasks, conf)
                    if before - after < STOP_DECREASE:
                        break
                    before = after
            out[t] = self.to_pinocchio(conf.q)
        return BaselineResult(out, time.perf_counter() - start)


def _error(tasks: list, conf: Any) -> float:
    return float(sum(np.linalg.norm(task.compute_error(conf)) for task in tasks))


def kinematics_agree(retargeter: GMRStyleRetargeter, q: np.ndarray) -> float:
    """Largest distance [m] between the mapped points as Pinocchio and as MuJoCo place them
    at ``q`` (Pinocchio layout): 0 up to rounding when both models are the same robot."""
    import mujoco
    import pinocchio as pin

    model, data = retargeter.model, None
    data = mujoco.MjData(model)
    data.qpos[:] = retargeter.to_mujoco(q)
    mujoco.mj_kinematics(model, data)
    pm = retargeter.robot.model
    pd = pm.createData()
    pin.framesForwardKinematics(pm, pd, q)
    sites = {s.name for s in retargeter.mapping.sites}
    worst = 0.0
    for kp in retargeter.mapping.keypoints:
        mj = data.site(kp.robot).xpos if kp.robot in sites else data.body(kp.robot).xpos
        worst = max(worst, float(np.linalg.norm(mj - pd.oMf[pm.getFrameId(kp.robot)].translation)))
    return worst


__all__ = ["BaselineResult", "GMRStyleRetargeter", "kinematics_agree", "mujoco_model"]
