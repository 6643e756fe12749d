r"""Retargeting a human motion onto a robot: one strict task-priority cascade per frame.

The stack (``docs/retargeting.md`` derives and measures it):

* **level 0, hard**: joint position limits; joint velocity limits at the clip's frame rate
  (the ``substeps`` steps of a frame together move a joint at most ``v_max / fps``); no link
  below the ground or inside a terrain solid (security distance 0, velocity dampers through
  coal); self-collision (1 cm); and for each foot whose human toe is in contact, the robot
  toe point held in x and y where it was when the contact began (the foot may roll and turn
  about it).
* **level 1, 2, ...**: keypoint tracking as the mapping assigns it (by default feet, hands and
  hips first; knees, elbows, shoulders and head below), each target the human keypoint scaled
  by ``robot_height / human_height`` about the world origin plus the keypoint's offset in the
  subject's heading frame;
* **last level**: the posture (the robot's reference posture, small cost).

Each frame warm-starts from the previous one. The first frame starts from the reference
posture placed on the human hips with the subject's heading (a 180 degree start is no special
case) and takes :data:`FIRST_FRAME_ITERATIONS` steps. A frame whose hard constraints conflict keeps the
least-violating motion and is reported in :attr:`RetargetResult.conflicts`, named; no frame
raises or returns NaN.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik.cascade.smoothing import Smoothing
from wbik.configuration import Configuration
from wbik.limits import AccelerationLimits, JointLimits, VelocityLimits
from wbik.retarget.contact import detect_contact
from wbik.retarget.foot_hold import FootHold
from wbik.retarget.mapping import RetargetMapping, load_mapping, robot_with_sites
from wbik.retarget.metrics import RetargetMetrics, evaluate
from wbik.retarget.motion import HumanMotion
from wbik.retarget.terrain import Terrain
from wbik.robot import Robot, load_robot
from wbik.solver import Solver
from wbik.stack import Stack
from wbik.tasks import CollisionAvoidanceTask, PositionTask, PostureTask, Task

#: The Tikhonov damping of every level (``Solver(damping=...)``) follows the frame rate, so that
#: a target is approached with the time constant DAMPING_TIME [s] at any rate: a level step
#: takes the share ``s^2 / (s^2 + damping)`` of a residual along a direction of gain ``s``,
#: taken as DAMPING_LEVER [m/rad] (a limb), and ``1 - exp(-1 / (fps DAMPING_TIME))`` a frame is
#: that time constant. The retargeting stack pins most directions with its levels; the nearly
#: pinned ones (a straight knee, a wrist roll a hand tip barely sees) swing between velocity
#: limits undamped. Measured in docs/retargeting.md against Smoothing and acceleration limits.
DAMPING_TIME = 0.02
DAMPING_LEVER = 0.3


def level_damping(fps: float) -> float:
    """The default level damping at ``fps`` frames per second (0.021 at 30, 0.17 at 120)."""
    share = 1.0 - math.exp(-1.0 / (fps * DAMPING_TIME))
    return DAMPING_LEVER**2 * (1.0 / share - 1.0)


#: A hard row off by more than this [m, rad] after a step is a conflict: a foot hold is a
#: nonlinear equality solved to first order each step, so micrometres remain (and are
#: corrected by the next step).
TOLERANCE = 1e-5
#: Self-collision security distance [m] of the retargeting stack.
SELF_SECURITY = 0.01
#: Influence distance [m] of the terrain and self-collision rows.
INFLUENCE = 0.05
#: Weight [m] of the previous frame's bending side in a two-bone target (a human bend of
#: this size turns the side halfway).
BEND_MEMORY = 0.02
#: How near [m] a robot toe must be to its target, in x and y, for its foot to be held.
LANDING_RADIUS = 0.02
#: Time [s] over which a released foot's target returns to the human's.
RELEASE_TIME = 0.2
#: Steps of the first frame (from the reference posture, velocity limits as every frame's).
FIRST_FRAME_ITERATIONS = 60


@dataclass
class RetargetResult:
    """A retargeted clip.

    Attributes
    ----------
    robot : Robot
        The robot, with the mapping's sites as frames.
    q : ndarray (T, nq)
        Configuration per frame: for a free-flyer base, base position [m], base quaternion
        (x, y, z, w), then the joints in ``joint_names`` order (Pinocchio's layout).
    fps : float
        Frame rate [1/s], the motion's.
    joint_names : list of str
        The actuated joints, in ``q[:, 7:]`` order.
    targets : dict of str to ndarray (T, 3)
        The scaled keypoint targets [m], by human keypoint name.
    human : dict of str to ndarray (T, 3)
        The mapped human keypoints, scaled [m].
    contact : ndarray (T, 2) of bool
        Human left and right toe contact per frame.
    status : list of str
        The worst step status of each frame (``"ok"``, ``"recovering"``, ``"degraded"``,
        ``"infeasible"``).
    conflicts : dict of int to list of str
        Frames whose hard constraints could not all hold, with the names of those that did
        not.
    solve_time : float
        Wall time [s] of the frames (the first included), without loading.
    mapping : RetargetMapping
    terrain : Terrain
    """

    robot: Robot
    q: np.ndarray
    fps: float
    joint_names: list[str]
    targets: dict[str, np.ndarray]
    contact: np.ndarray
    status: list[str]
    conflicts: dict[int, list[str]]
    solve_time: float
    mapping: RetargetMapping
    terrain: Terrain
    source: str = ""
    self_pairs: list[tuple[str, str]] = field(default_factory=list)
    human: dict[str, np.ndarray] = field(default_factory=dict)

    def metrics(self) -> RetargetMetrics:
        """The clip's metrics (:func:`wbik.retarget.metrics.evaluate`)."""
        return evaluate(
            self.robot, self.q, self.fps, self.targets, self.contact, self.mapping,
            self.terrain, self.self_pairs, self.solve_time, len(self.conflicts), self.human,
        )  # fmt: skip

    @property
    def frames(self) -> int:
        """Number of frames."""
        return int(self.q.shape[0])

    @property
    def frames_per_second(self) -> float:
        """Frames solved per wall-clock second."""
        return self.frames / self.solve_time if self.solve_time > 0 else math.inf

    def save_npz(self, path: str | Path) -> Path:
        """Write ``q``, ``fps``, ``joint_names``, ``robot``, ``contact`` and ``status``."""
        path = Path(path)
        np.savez_compressed(
            path,
            q=self.q,
            fps=np.float64(self.fps),
            joint_names=np.array(self.joint_names),
            robot=np.array(self.robot.name),
            contact=self.contact,
            status=np.array(self.status),
        )
        return path

    def save_csv(self, path: str | Path) -> Path:
        """Write the clip as the Unitree LAFAN1 retargeted release lays it out: one frame a
        line, root x y z [m], root quaternion x y z w, then the joint angles [rad], no header."""
        path = Path(path)
        np.savetxt(path, self.q, delimiter=",", fmt="%.6f")
        return path


def heading_yaw(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Yaw [rad] of a subject whose left-right axis runs from ``right`` to ``left`` (T, 3):
    the subject faces along z x (left - right)."""
    d = np.asarray(left, dtype=float) - np.asarray(right, dtype=float)
    return np.arctan2(-d[:, 0], d[:, 1])


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def keypoint_targets(
    motion: HumanMotion,
    mapping: RetargetMapping,
    terrain: Terrain,
    robot: Robot,
) -> dict[str, np.ndarray]:
    """Targets (T, 3) [m] of the mapping's keypoints.

    A keypoint without a ``parent``: its human position scaled by ``mapping.scale`` about the
    world origin (as the demo clips' terrain is) plus its offset turned with the subject's
    heading. With a ``parent``: the parent's target plus the human bone from the parent,
    scaled by the keypoint's ``segment`` (default: ``robot``'s bone length between the two
    robot points at its reference posture over the human's median bone length), so a limb
    that is longer on the robot is not asked to stretch. Then raised to ``min_height`` above
    the surface where that is set.
    """
    s = mapping.scale
    yaw = heading_yaw(motion.joint(mapping.heading[0]), motion.joint(mapping.heading[1]))
    c, si = np.cos(yaw), np.sin(yaw)
    by_name = {kp.human: kp for kp in mapping.keypoints}
    conf = Configuration(robot)  # the robot's bones, at its reference posture
    points = {kp.human: conf.frame_pose(kp.robot).translation for kp in mapping.keypoints}
    out: dict[str, np.ndarray] = {}

    def target(name: str) -> np.ndarray:
        if name in out:
            return out[name]
        kp = by_name[name]
        o = kp.offset
        turned = np.stack([c * o[0] - si * o[1], si * o[0] + c * o[1], np.full_like(c, o[2])], 1)
        human = motion.joint(kp.human)
        if kp.between is not None:
            a, b = kp.between
            t = two_bone_target(
                target(a), target(b), s * motion.joint(a), s * motion.joint(b), s * human,
                float(np.linalg.norm(points[name] - points[a])),
                float(np.linalg.norm(points[b] - points[name])),
            ) + turned  # fmt: skip
        elif kp.parent is None:
            t = s * human + turned
        else:
            bone = human - motion.joint(kp.parent)
            ratio = kp.segment
            if ratio is None:
                length = float(np.median(np.linalg.norm(bone, axis=1)))
                robot_length = float(np.linalg.norm(points[name] - points[kp.parent]))
                ratio = robot_length / length if length > 0 else s
            t = target(kp.parent) + ratio * bone + turned
        if kp.min_height is not None:
            floor = terrain.surface_height(t) + kp.min_height
            t = np.column_stack([t[:, :2], np.maximum(t[:, 2], floor)])
        out[name] = t
        return t

    for kp in mapping.keypoints:
        target(kp.human)
    return out


def two_bone_target(
    A: np.ndarray,
    B: np.ndarray,
    human_a: np.ndarray,
    human_b: np.ndarray,
    human_k: np.ndarray,
    l1: float,
    l2: float,
) -> np.ndarray:
    """Where a joint K (T, 3) goes between targets ``A`` and ``B`` (T, 3) with bones A-K of
    length ``l1`` and K-B of ``l2`` [m]: on the circle of such points about A-B (the distance
    A-B clamped to what the bones span), at the side the human's joint ``human_k`` bends to
    from the human's A-B axis, the previous frame's side counting as a bend of
    :data:`BEND_MEMORY` (so a straight limb keeps its side)."""
    d_vec = B - A
    d = np.linalg.norm(d_vec, axis=1)
    u = d_vec / np.maximum(d, 1e-12)[:, None]
    d = np.clip(d, abs(l1 - l2) + 1e-9, l1 + l2 - 1e-9)
    along = (l1**2 - l2**2 + d**2) / (2 * d)
    radius = np.sqrt(np.maximum(l1**2 - along**2, 0.0))
    h_axis = human_b - human_a
    h_axis /= np.maximum(np.linalg.norm(h_axis, axis=1), 1e-12)[:, None]
    bend = human_k - human_a
    bend -= np.sum(bend * h_axis, axis=1)[:, None] * h_axis
    bend -= np.sum(bend * u, axis=1)[:, None] * u  # into the robot's circle plane
    side = np.zeros_like(bend)
    last = np.array([1.0, 0.0, 0.0])
    for t in range(len(bend)):
        # The previous side, weighted as a bend of BEND_MEMORY: a nearly straight human limb
        # (whose bend direction is noise) keeps its side instead of spinning the joint.
        w = bend[t] + BEND_MEMORY * (last - np.dot(last, u[t]) * u[t])
        n = float(np.linalg.norm(w))
        if n > 1e-12:
            last = w / n
        side[t] = last
    return A + along[:, None] * u + radius[:, None] * side


class Retargeter:
    """The per-frame cascade of one mapping on one terrain, reusable across clips.

    Parameters
    ----------
    mapping : RetargetMapping or str
        A mapping or the name/path of its file (default ``"g1_mocap"``).
    terrain : Terrain, optional
        The scene (default: a flat floor at z = 0).
    qp : str
        QP backend of the cascade (default ProxQP, certified as in every wbik step).
    substeps : int
        Cascade steps per frame (each over ``1 / (fps substeps)`` s).
    self_collision : bool
        Keep self-collision rows at level 0.
    smoothing : bool or Smoothing
        The cascade's smoothing (:class:`wbik.Smoothing`).
    acceleration : float, optional
        A hard joint acceleration limit [rad/s^2] (:class:`wbik.AccelerationLimits`).
    damping : float, optional
        Tikhonov damping of every level (:class:`wbik.Solver`'s ``damping``); default
        :func:`level_damping` at each clip's frame rate.
    tolerance : float
        How far [m, rad] a hard row may be off after a step before the frame reports a
        conflict (:class:`wbik.Solver`'s ``tolerance``).
    solver_options : dict, optional
        Further :class:`wbik.Solver` arguments (``contact_refinement``, ``polish``, ...).
    """

    def __init__(
        self,
        mapping: RetargetMapping | str = "g1_mocap",
        terrain: Terrain | None = None,
        *,
        qp: str = "proxqp",
        substeps: int = 1,
        self_collision: bool = True,
        smoothing: bool | Smoothing = False,
        acceleration: float | None = None,
        damping: float | None = None,
        tolerance: float = TOLERANCE,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        self.mapping = mapping if isinstance(mapping, RetargetMapping) else load_mapping(mapping)
        self.terrain = terrain if terrain is not None else Terrain()
        if int(substeps) < 1:
            raise ValueError(f"substeps must be at least 1, got {substeps!r}")
        self.substeps = int(substeps)
        self.damping = damping
        self.robot = robot_with_sites(
            load_robot(self.mapping.robot_name),
            self.mapping.sites,
            self.mapping.base_velocity_limit,
        )
        m = self.mapping
        self.trackers: dict[str, PositionTask] = {
            kp.human: PositionTask(kp.robot, cost=kp.cost, name=f"{kp.human}->{kp.robot}")
            for kp in m.keypoints
        }
        self.posture = PostureTask(cost=m.posture_cost)
        self.posture.set_target(self.robot.q_ref)
        avoid = CollisionAvoidanceTask(self_collision=False, name="collision")
        for ob in self.terrain.obstacles():
            avoid.add_obstacle(ob, security_distance=0.0, influence_distance=INFLUENCE)
        self_groups = []
        if self_collision:
            for i, (links, other) in enumerate(m.self_collision or ((None, None),)):
                self_groups.append(f"self {i}")
                avoid.add_self_collision(
                    links, other, group=self_groups[-1], security_distance=SELF_SECURITY,
                    influence_distance=INFLUENCE,
                )  # fmt: skip
        self.avoid = avoid
        avoid.bind(self.robot)  # collision geometry and pairs now, not in the first frame's time
        #: The watched self-collision pairs (geometry names), for the metrics.
        self.self_pairs = [(p.first, p.second) for p in avoid.pairs if p.group in self_groups]
        self.holds = [FootHold(f.robot_toe, name=f"{f.side} foot contact") for f in m.feet]
        limits: list[object] = [JointLimits(), VelocityLimits()]
        if acceleration is not None:
            limits.append(AccelerationLimits(acceleration))
        levels: list[list[Task]] = [[] for _ in range(m.levels)]
        for kp in m.keypoints:
            levels[kp.level - 1].append(self.trackers[kp.human])
        self.solver = Solver(
            Stack(hard=[avoid, *self.holds], levels=[*levels, [self.posture]], limits=limits),
            qp=qp, smoothing=smoothing, damping=1e-12 if damping is None else damping,
            tolerance=tolerance,
            **(solver_options or {}),
        )  # fmt: skip

    def _landed(
        self, conf: Configuration, side: int, targets: dict[str, np.ndarray], t: int
    ) -> bool:
        """Whether foot ``side``'s robot toe is within :data:`LANDING_RADIUS` of the human
        toe's target in x, y and within the contact height of the surface under it: holding
        a foot that has not arrived would keep it off its mark for the whole contact."""
        foot = self.mapping.feet[side]
        toe = conf.frame_pose(foot.robot_toe).translation
        goal = targets.get(foot.toe)
        near = goal is None or float(np.linalg.norm(toe[:2] - goal[t, :2])) <= LANDING_RADIUS
        height = float(toe[2] - self.terrain.surface_height(toe)[0])
        return near and height <= self.mapping.contact.height

    def initial_configuration(self, targets: dict[str, np.ndarray], yaw: float) -> np.ndarray:
        """The reference posture turned to ``yaw`` with the root keypoint's robot point on the
        root target of frame 0."""
        robot, m = self.robot, self.mapping
        q = np.array(robot.q_ref)
        if robot.base != "free_flyer":
            return q
        q[3:7] = pin.Quaternion(_rz(yaw)).coeffs()
        root_kp = next((k for k in m.keypoints if k.human == m.root), None)
        if root_kp is not None:
            c = Configuration(robot, q)
            here = c.frame_pose(root_kp.robot).translation
            q[:3] += targets[m.root][0] - here
        return q

    def run(
        self, motion: HumanMotion, progress: Callable[[int, int], None] | None = None
    ) -> RetargetResult:
        """Retarget ``motion`` (see the module docstring); ``progress(done, total)`` is called
        after each frame."""
        m, robot = self.mapping, self.robot
        m.check_motion(motion.joint_names, motion.source)
        targets = keypoint_targets(motion, m, self.terrain, robot)
        s = m.scale
        contact = np.stack(
            [detect_contact(s * motion.joint(f.toe), motion.fps, self.terrain, m.contact)
             for f in m.feet], axis=1,
        )  # fmt: skip
        yaw = heading_yaw(motion.joint(m.heading[0]), motion.joint(m.heading[1]))
        T = motion.frames
        dt = 1.0 / (motion.fps * self.substeps)
        q_out = np.zeros((T, robot.nq))
        status: list[str] = []
        conflicts: dict[int, list[str]] = {}
        start = time.perf_counter()
        conf = Configuration(robot, self.initial_configuration(targets, float(yaw[0])))
        # Nothing from a clip before (previous velocity, smoothing state, QP and collision
        # warm starts): a clip's answer is the same whichever clips this retargeter ran.
        self.solver.reset()
        self.avoid.reset()
        self.solver.damping = level_damping(motion.fps) if self.damping is None else self.damping
        for hold in self.holds:
            hold.release()
        sides = {f.side: i for i, f in enumerate(m.feet)}
        feet_kps: list[list[str]] = [[], []]
        for kp in m.keypoints:
            if kp.foot is not None:
                feet_kps[sides[kp.foot]].append(kp.human)
        held_xy: dict[str, np.ndarray] = {}
        released: dict[str, tuple[np.ndarray, int]] = {}
        for t in range(T):
            state = (bool(contact[t, 0]), bool(contact[t, 1])) if t else (False, False)
            for side, hold in enumerate(self.holds):
                # A foot is held where the previous frame left it once its contact began and
                # the robot foot has landed there (see _landed); its keypoints then aim at
                # their own held x, y (only their height moves).
                if state[side] and not hold.held and self._landed(conf, side, targets, t):
                    hold.hold(conf)
                    for foot_kp in feet_kps[side]:
                        point = self.trackers[foot_kp].frame
                        held_xy[foot_kp] = conf.frame_pose(point).translation[:2]
                elif not state[side] and hold.held:
                    hold.release()
                    for foot_kp in feet_kps[side]:
                        released[foot_kp] = (held_xy.pop(foot_kp), t)
            for name, task in self.trackers.items():
                target = targets[name][t]
                if name in held_xy:
                    target = np.array([*held_xy[name], target[2]])
                elif name in released:
                    # After a release the x, y target moves from where the foot was held to
                    # the human's over RELEASE_TIME, not in one frame.
                    xy, since = released[name]
                    w = (t - since + 1) / max(1.0, RELEASE_TIME * motion.fps)
                    if w >= 1.0:
                        del released[name]
                    else:
                        target = np.array([*((1 - w) * xy + w * target[:2]), target[2]])
                task.set_target(target)
            worst, names = "ok", []
            for _ in range(FIRST_FRAME_ITERATIONS if t == 0 else self.substeps):
                result = self.solver.step(conf, dt)
                conf.integrate_inplace(result.velocity, dt)
                worst = _worse(worst, result.status)
                if result.status == "infeasible":
                    names += [v for v in result.violated if v not in names]
            status.append(worst)
            if names:
                conflicts[t] = names
            q_out[t] = conf.q
            if progress is not None:
                progress(t + 1, T)
        elapsed = time.perf_counter() - start
        model = robot.model
        first_joint = 2 if robot.base != "fixed" else 1
        return RetargetResult(
            robot=robot,
            q=q_out,
            fps=motion.fps,
            joint_names=[model.names[j] for j in range(first_joint, model.njoints)],
            targets=targets,
            contact=contact,
            status=status,
            conflicts=conflicts,
            solve_time=elapsed,
            mapping=m,
            terrain=self.terrain,
            source=motion.source,
            self_pairs=list(self.self_pairs),
            human={k.human: m.scale * motion.joint(k.human) for k in m.keypoints},
        )


_ORDER = {"ok": 0, "recovering": 1, "degraded": 2, "infeasible": 3}


def _worse(a: str, b: str) -> str:
    return a if _ORDER.get(a, 3) >= _ORDER.get(b, 3) else b


def retarget(
    motion: HumanMotion,
    mapping: RetargetMapping | str = "g1_mocap",
    terrain: Terrain | None = None,
    **kwargs: object,
) -> RetargetResult:
    """Retarget ``motion`` with ``mapping`` on ``terrain``: :class:`Retargeter` then
    :meth:`Retargeter.run` (keyword arguments go to :class:`Retargeter`)."""
    progress = kwargs.pop("progress", None)
    return Retargeter(mapping, terrain, **kwargs).run(motion, progress)  # type: ignore[arg-type]
