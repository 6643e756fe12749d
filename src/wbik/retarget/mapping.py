"""A retargeting mapping (``retarget/mappings/*.toml``): human keypoints onto robot frames.

The file names the robot and the skeleton, the scale (``robot_height`` over the subject's
height), points added to the robot (``[sites]``: a parent frame and an offset), the feet
(``[feet.left]``, ``[feet.right]``: the human toe whose contact holds the robot foot), the
contact rule, and one ``[keypoints.NAME]`` table per tracked keypoint: the robot frame or site,
its priority ``level`` (1 first), ``cost`` and an ``offset`` [m] in the subject's heading frame
(x forward, y left, z up) added after scaling. ``[[self_collision]]`` groups (``links``,
``other``: link or geometry name patterns) choose the self-collision pairs watched (default:
every pair the URDF and SRDF leave); ``base_velocity_limit = [m/s, rad/s]`` bounds a floating
base's linear and angular speed, as a human pelvis is bounded. Errors read
``file, line N: key: ...``.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wbik._checks import did_you_mean
from wbik._resources import retarget_dir
from wbik.exceptions import InvalidInputError
from wbik.retarget.skeletons import Skeleton, load_skeleton
from wbik.robot import Robot, load_robot
from wbik.scenario.reader import KeyPath, Reader, ScenarioError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Site:
    """A point on the robot: ``offset`` [m] in the axes of frame ``parent``."""

    name: str
    parent: str
    offset: np.ndarray


@dataclass(frozen=True)
class Keypoint:
    """Human keypoint ``human`` tracked by robot frame or site ``robot`` at ``level``.

    ``min_height`` [m], when set, keeps the target at least that far above the surface under
    it (a sole point: 0), so tracking never pushes into the ground rows. ``foot`` names the
    foot (``"left"``/``"right"``) whose hold also holds this keypoint's x, y. ``parent`` (a
    mapped keypoint) makes the target per-segment: the parent's target plus the human bone
    from the parent, scaled by ``segment`` (default: the robot's bone length at its reference
    posture over the human's median bone length in the clip). ``between = [A, B]`` (two
    mapped keypoints, e.g. hip and ankle for a knee) places the target where the robot's two
    bones A-K and K-B meet, on the side the human's joint bends to: reachable whenever A and
    B are.
    """

    human: str
    robot: str
    level: int
    cost: float
    offset: np.ndarray
    min_height: float | None = None
    foot: str | None = None
    parent: str | None = None
    segment: float | None = None
    between: tuple[str, str] | None = None


@dataclass(frozen=True)
class Foot:
    """A foot: contact of human keypoint ``toe`` holds the robot point ``robot_toe`` (x, y) in
    place, the point whose sliding and height are measured; ``frame`` is the foot's link."""

    side: str
    toe: str
    frame: str
    robot_toe: str


@dataclass(frozen=True)
class ContactRule:
    """A human toe is in contact while its horizontal speed is at most ``speed`` [m/s] and its
    height above the surface below it (after scaling) at most ``height`` [m]; contact and
    flight phases shorter than ``min_duration`` [s] are merged into their neighbours; a contact
    ends where the toe has moved ``radius`` [m] (horizontally) from where it began, and the
    next one begins there (a slow shuffle is a sequence of contacts, not one long slide)."""

    speed: float = 0.3
    height: float = 0.05
    min_duration: float = 0.1
    radius: float = 0.03


@dataclass(frozen=True)
class RetargetMapping:
    """A parsed mapping file; see the module docstring for its keys."""

    path: str
    robot_name: str
    skeleton: Skeleton
    human_height: float
    robot_height: float
    root: str
    heading: tuple[str, str]
    sites: tuple[Site, ...]
    feet: tuple[Foot, Foot]
    keypoints: tuple[Keypoint, ...]
    contact: ContactRule
    posture_cost: float
    self_collision: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]
    base_velocity_limit: tuple[float, float] | None
    reader: Reader = field(repr=False, compare=False)

    @property
    def scale(self) -> float:
        """Human-to-robot scale: ``robot_height / human_height``."""
        return self.robot_height / self.human_height

    @property
    def levels(self) -> int:
        """Number of tracking levels (the highest ``level`` of a keypoint)."""
        return max(k.level for k in self.keypoints)

    def human_names(self) -> list[str]:
        """Every human keypoint the mapping reads."""
        names = [self.root, *self.heading, *(f.toe for f in self.feet)]
        names += [k.human for k in self.keypoints]
        return list(dict.fromkeys(names))

    def error(self, key: KeyPath, message: str) -> ScenarioError:
        """An error naming this file, the line of ``key`` and ``key``."""
        return self.reader.error(key, message)

    def check_motion(self, joint_names: tuple[str, ...] | list[str], source: str) -> None:
        """Every human name of the mapping is a keypoint of the motion (else the mapping's
        file, line and key, and the motion file, are named)."""
        known = set(joint_names)
        keys: list[tuple[KeyPath, str]] = [(("root", "human"), self.root)]
        keys += [(("root", "heading"), n) for n in self.heading]
        keys += [(("feet", f.side, "toe"), f.toe) for f in self.feet]
        keys += [(("keypoints", k.human), k.human) for k in self.keypoints]
        for key, name in keys:
            if name not in known:
                raise self.error(
                    key,
                    f"keypoint {name!r} is not in {source or 'the motion'}"
                    + did_you_mean(name, joint_names),
                )


def mappings_dir() -> Path:
    """Folder of the shipped mapping files."""
    return retarget_dir() / "mappings"


def mapping_names() -> list[str]:
    """Names of the shipped mappings (``g1_mocap``, ...)."""
    return sorted(p.stem for p in mappings_dir().glob("*.toml"))


_TOP = ("robot", "skeleton", "robot_height", "human_height", "root", "sites", "feet", "contact",
        "keypoints", "posture", "self_collision", "base_velocity_limit")  # fmt: skip


def load_mapping(source: str | Path) -> RetargetMapping:
    """Read a mapping file, or the shipped mapping of that name (``wbik.retarget.mapping_names``).

    Checks every key, the robot's frames (sites included), the skeleton's joint names (when the
    skeleton lists them) and the levels (1, 2, ... without a gap); raises
    :class:`~wbik.ScenarioError` naming the file, line and key.
    """
    path = Path(source)
    if not path.suffix and not path.exists():
        shipped = mappings_dir() / f"{source}.toml"
        if not shipped.is_file():
            names = mapping_names()
            raise InvalidInputError(
                f"unknown mapping {str(source)!r}{did_you_mean(str(source), names)}; shipped: "
                + ", ".join(names)
            )
        path = shipped
    if not path.is_file():
        raise InvalidInputError(f"mapping file not found: {path}")
    text = path.read_text(encoding="utf-8")
    r = Reader(path, text)
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "", f"not valid TOML: {exc}") from None
    r.keys(spec, _TOP, (), "a mapping file")
    robot_name = r.string(r.get(spec, "robot", ()), ("robot",))
    try:
        robot = load_robot(robot_name)
    except InvalidInputError as exc:
        raise r.error(("robot",), str(exc)) from None
    try:
        skeleton = load_skeleton(r.string(r.get(spec, "skeleton", ()), ("skeleton",)))
    except InvalidInputError as exc:
        raise r.error(("skeleton",), str(exc)) from None
    robot_height = r.number(r.get(spec, "robot_height", ()), ("robot_height",), unit="m",
                            positive=True)  # fmt: skip
    human_height = r.number(
        spec.get("human_height", skeleton.height), ("human_height",), unit="m", positive=True
    )

    sites = []
    for name, value in r.table(spec.get("sites", {}), ("sites",)).items():
        key: KeyPath = ("sites", name)
        t = r.table(value, key)
        r.keys(t, ("parent", "offset"), key, "a site")
        parent = r.frame(r.get(t, "parent", key), key + ("parent",), robot)
        if robot.model.existFrame(name):
            raise r.error(key, f"robot {robot.name!r} already has a frame {name!r}")
        sites.append(Site(name, parent, r.vector(r.get(t, "offset", key), key + ("offset",), 3,
                                                 unit="m")))  # fmt: skip
    site_names = {s.name for s in sites}

    def point(value: Any, key: KeyPath) -> str:
        name = r.string(value, key)
        if name not in site_names and not robot.model.existFrame(name):
            frames = [f.name for f in robot.model.frames] + sorted(site_names)
            raise r.error(
                key, f"{name!r} is neither a frame of {robot.name!r} nor a site"
                + did_you_mean(name, frames),
            )  # fmt: skip
        return name

    def human(value: Any, key: KeyPath) -> str:
        name = r.string(value, key)
        if skeleton.joints and name not in skeleton.joints:
            raise r.error(
                key,
                f"keypoint {name!r} is not in skeleton {skeleton.name!r}"
                + did_you_mean(name, skeleton.joints),
            )
        return name

    root_t = r.table(r.get(spec, "root", ()), ("root",))
    r.keys(root_t, ("human", "heading"), ("root",), "[root]")
    root = human(r.get(root_t, "human", ("root",)), ("root", "human"))
    heading = r.names(r.get(root_t, "heading", ("root",)), ("root", "heading"), "keypoints")
    if len(heading) != 2:
        raise r.error(("root", "heading"), "expected [left, right] keypoints (e.g. the hips)")
    for i, n in enumerate(heading):
        human(n, ("root", "heading", i))

    feet_t = r.table(r.get(spec, "feet", ()), ("feet",))
    r.keys(feet_t, ("left", "right"), ("feet",), "[feet]")
    feet = []
    for side in ("left", "right"):
        key = ("feet", side)
        t = r.table(r.get(feet_t, side, ("feet",)), key)
        r.keys(t, ("toe", "frame", "robot_toe"), key, f"[feet.{side}]")
        feet.append(Foot(
            side,
            human(r.get(t, "toe", key), key + ("toe",)),
            r.frame(r.get(t, "frame", key), key + ("frame",), robot),
            point(r.get(t, "robot_toe", key), key + ("robot_toe",)),
        ))  # fmt: skip

    contact_t = r.table(spec.get("contact", {}), ("contact",))
    r.keys(contact_t, ("speed", "height", "min_duration", "radius"), ("contact",), "[contact]")
    rule = ContactRule(
        speed=r.number(
            contact_t.get("speed", 0.3), ("contact", "speed"), unit="m/s", positive=True
        ),  # fmt: skip
        height=r.number(
            contact_t.get("height", 0.05), ("contact", "height"), unit="m", positive=True
        ),  # fmt: skip
        min_duration=r.number(
            contact_t.get("min_duration", 0.1), ("contact", "min_duration"), unit="s", minimum=0.0
        ),
        radius=r.number(
            contact_t.get("radius", 0.03), ("contact", "radius"), unit="m", positive=True
        ),
    )

    keypoints = []
    kp_t = r.table(r.get(spec, "keypoints", ()), ("keypoints",))
    if not kp_t:
        raise r.error(("keypoints",), "no keypoint is tracked")
    for name, value in kp_t.items():
        key = ("keypoints", name)
        t = r.table(value, key)
        r.keys(t, ("robot", "level", "cost", "offset", "min_height", "foot", "parent", "segment",
                   "between"), key, "a keypoint")  # fmt: skip
        min_height = t.get("min_height")
        foot = t.get("foot")
        kp_parent = t.get("parent")
        segment = t.get("segment")
        between: list[str] | None = None
        if "between" in t:
            between = r.names(t["between"], key + ("between",), "keypoints")
            if len(between) != 2 or not all(b in kp_t and b != name for b in between):
                raise r.error(key + ("between",), "expected two other mapped keypoints [A, B]")
            if kp_parent is not None:
                raise r.error(key + ("between",), "a keypoint has a parent or is between two")
        keypoints.append(Keypoint(
            human(name, key),
            point(r.get(t, "robot", key), key + ("robot",)),
            r.integer(r.get(t, "level", key), key + ("level",), minimum=1),
            r.number(t.get("cost", 1.0), key + ("cost",), unit="1/m", positive=True),
            r.vector(t.get("offset", [0.0, 0.0, 0.0]), key + ("offset",), 3, unit="m"),
            None if min_height is None else r.number(min_height, key + ("min_height",), unit="m"),
            None if foot is None else r.string(foot, key + ("foot",), ("left", "right")),
            None if kp_parent is None else r.string(kp_parent, key + ("parent",), list(kp_t)),
            None if segment is None else r.number(segment, key + ("segment",), positive=True),
            None if between is None else (between[0], between[1]),
        ))  # fmt: skip
    by_name = {k.human: k for k in keypoints}
    for k in keypoints:  # no keypoint depends on itself
        stack, seen = [k.human], set()
        while stack:
            node = by_name[stack.pop()]
            for dep in (node.parent, *(node.between or ())):
                if dep is None:
                    continue
                if dep == k.human:
                    raise r.error(("keypoints", k.human), "its target depends on itself")
                if dep not in seen:
                    seen.add(dep)
                    stack.append(dep)
    used = sorted({k.level for k in keypoints})
    if used != list(range(1, used[-1] + 1)):
        raise r.error(("keypoints",), f"levels must be 1, 2, ... without a gap, got {used}")
    posture_t = r.table(spec.get("posture", {}), ("posture",))
    r.keys(posture_t, ("cost",), ("posture",), "[posture]")
    posture_cost = r.number(posture_t.get("cost", 0.05), ("posture", "cost"), positive=True)
    groups = []
    raw_groups = spec.get("self_collision", [])
    if not isinstance(raw_groups, list):
        raise r.error(("self_collision",), "expected [[self_collision]] tables")
    for i, value in enumerate(raw_groups):
        key = ("self_collision", i)
        t = r.table(value, key)
        r.keys(t, ("links", "other"), key, "a [[self_collision]] group")
        links = r.names(r.get(t, "links", key), key + ("links",), "link patterns")
        other = r.names(r.get(t, "other", key), key + ("other",), "link patterns")
        groups.append((tuple(links), tuple(other)))
    base_limit = None
    if "base_velocity_limit" in spec:
        lim = r.vector(spec["base_velocity_limit"], ("base_velocity_limit",), 2,
                       unit="m/s, rad/s")  # fmt: skip
        if np.any(lim <= 0):
            raise r.error(("base_velocity_limit",), "expected two positive speeds")
        base_limit = (float(lim[0]), float(lim[1]))
    return RetargetMapping(
        path=str(path),
        robot_name=robot_name,
        skeleton=skeleton,
        human_height=human_height,
        robot_height=robot_height,
        root=root,
        heading=(heading[0], heading[1]),
        sites=tuple(sites),
        feet=(feet[0], feet[1]),
        keypoints=tuple(keypoints),
        contact=rule,
        posture_cost=posture_cost,
        self_collision=tuple(groups),
        base_velocity_limit=base_limit,
        reader=r,
    )


def robot_with_sites(
    robot: Robot, sites: tuple[Site, ...], base_velocity_limit: tuple[float, float] | None = None
) -> Robot:
    """A copy of ``robot`` whose model also has the ``sites`` as operational frames (and, when
    given, a floating base's velocity limit: linear [m/s], angular [rad/s]).

    The copy shares the robot's geometry (frames are appended, so geometry parent indices are
    unchanged) and pickles as its model (see :meth:`wbik.Robot.__reduce__`).
    """
    import pinocchio as pin

    if not sites and base_velocity_limit is None:
        return robot
    # One copy per robot and set of sites: a retargeter per clip reuses it, with its convex
    # hulls and tilt vertices (built once per robot, a second or so for a humanoid).
    key = (
        id(robot),
        tuple((s.name, s.parent, tuple(float(x) for x in s.offset)) for s in sites),
        None if base_velocity_limit is None else tuple(map(float, base_velocity_limit)),
    )
    with _WITH_SITES_LOCK:
        hit = _WITH_SITES.get(key)
        if hit is not None and hit[0] is robot:
            return hit[1]
    model = robot.model.copy()
    if base_velocity_limit is not None and robot.base == "free_flyer":
        model.velocityLimit[:3] = base_velocity_limit[0]
        model.velocityLimit[3:6] = base_velocity_limit[1]
    for site in sites:
        parent = model.getFrameId(site.parent)
        frame = model.frames[parent]
        placement = frame.placement * pin.SE3(np.eye(3), np.asarray(site.offset, dtype=float))
        model.addFrame(
            pin.Frame(site.name, frame.parentJoint, parent, placement, pin.FrameType.OP_FRAME)
        )
    out = Robot(
        model,
        name=robot.name,
        base=robot.base,
        frames=robot.frames,
        q_ref=np.array(robot.q_ref),
        family=robot.family,
        description=robot.description,
        geometry_loader=_SharedGeometry(robot),
        srdf=robot.srdf,
    )
    with _WITH_SITES_LOCK:
        _WITH_SITES[key] = (robot, out)
    return out


#: :func:`robot_with_sites`' copies: (robot, sites, base limit) -> (robot, the copy).
_WITH_SITES: dict[tuple, tuple[Robot, Robot]] = {}
_WITH_SITES_LOCK = threading.Lock()


class _SharedGeometry:
    """Geometry loader of a robot with sites: the original robot's (picklable: the robot
    travels as its recipe)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def __call__(self, kind: Any) -> Any:
        return self.robot.geometry(kind).copy()
