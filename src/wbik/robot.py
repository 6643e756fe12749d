"""Robots: a constant Pinocchio model with its geometry, named frames, limits and posture.

A :class:`Robot` is the *model* side of Pinocchio's model/data split: it never changes after
loading and may be shared by many :class:`wbik.Configuration` objects (the per-step data).

Robots come from the registry (``robots/*.toml``, see :func:`load_robot`), from a URDF
(:meth:`Robot.from_urdf`), an MJCF file (:meth:`Robot.from_mjcf`) or a Denavit-Hartenberg table
(:meth:`Robot.from_dh`); the files are read in :mod:`wbik.model_files` and :mod:`wbik.dh`.

Why the registry stays here (a little over 500 lines): its folder is this module's
``robots_dir``, which callers (the tests) patch to point it elsewhere, and a pickled registry
robot comes back through this module's ``_rebuild``, under the registry's lock.
"""

from __future__ import annotations

import functools
import os
import pickle
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbik._checks import did_you_mean
from wbik._resources import example_robot_data_dir, robots_dir
from wbik.exceptions import InvalidInputError
from wbik.model_files import (
    BASE_TYPES,
    INFINITE_LIMIT,
    mjcf_model,
    model_bytes,
    model_from_bytes,
    urdf_model,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FAMILIES = ("arm", "mobile_manipulator", "humanoid", "legged", "other")


class Robot:
    """A robot model: kinematic tree, collision geometry, named frames, limits, posture.

    Parameters
    ----------
    model : pinocchio.Model
        Kinematic model (already reduced: locked joints removed).
    name : str
        Short name.
    base : {"fixed", "planar", "free_flyer"}
        Type of the root joint. Planar and free-flyer coordinates are never position-limited.
    frames : mapping of str to list of str, optional
        Frames by role, e.g. ``{"end_effectors": ["tool0"], "feet": [...]}``.
    q_ref : ndarray, optional
        Reference posture (nq,), inside the joint limits. Defaults to the neutral configuration.
    family : str
        One of ``arm``, ``mobile_manipulator``, ``humanoid``, ``legged``, ``other``.
    geometry_loader : callable, optional
        ``geometry_loader(kind)`` returns a ``pinocchio.GeometryModel`` for ``pin.COLLISION``
        or ``pin.VISUAL`` on this (reduced) model. Called lazily, once per kind.
    """

    #: The registry entry (robots/*.toml) of a robot made by :func:`load_robot`; unset otherwise.
    spec: dict[str, Any]

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str = "robot",
        base: str = "fixed",
        frames: Mapping[str, Sequence[str]] | None = None,
        q_ref: np.ndarray | None = None,
        family: str = "other",
        description: str = "",
        geometry_loader: Any = None,
        srdf: str | None = None,
    ) -> None:
        if base not in BASE_TYPES:
            raise InvalidInputError(f"base must be one of {BASE_TYPES}, got {base!r}")
        self.model = model
        self.name = name
        self.base = base
        self.family = family
        self.description = description
        self.srdf = srdf
        self.frames: dict[str, list[str]] = {
            role: [names] if isinstance(names, str) else list(names)
            for role, names in (frames or {}).items()
        }
        for role, names in self.frames.items():
            for frame in names:
                if not model.existFrame(frame):
                    raise InvalidInputError(
                        f"robot {name!r}: frame {frame!r} (role {role!r}) is not in the model"
                        + did_you_mean(frame, (f.name for f in model.frames))
                    )
        self._geometry_loader = geometry_loader
        self._geometry: dict[Any, pin.GeometryModel] = {}
        self._init_limits()
        q = pin.neutral(model) if q_ref is None else np.asarray(q_ref, dtype=float).copy()
        if q.shape != (model.nq,):
            raise InvalidInputError(f"q_ref must have shape ({model.nq},), got {q.shape}")
        self.q_ref = q
        self.q_ref.setflags(write=False)
        #: How the robot was built, for pickling (see :meth:`__reduce__`); ``None``: from a model.
        self._recipe: tuple | None = None

    # ------------------------------------------------------------------ limits and indices
    def _init_limits(self) -> None:
        model = self.model
        q_idx, v_idx = [], []
        base_joints = 1 if self.base != "fixed" else 0
        for jid in range(1 + base_joints, model.njoints):
            joint = model.joints[jid]
            if joint.nq != 1 or joint.nv != 1:
                continue  # continuous (cos/sin), spherical, free-flyer: no position limit
            lo = model.lowerPositionLimit[joint.idx_q]
            hi = model.upperPositionLimit[joint.idx_q]
            if abs(lo) < INFINITE_LIMIT and abs(hi) < INFINITE_LIMIT and lo < hi:
                q_idx.append(joint.idx_q)
                v_idx.append(joint.idx_v)
        #: Indices in q and in v of the coordinates that have finite position limits.
        self.limited_q = np.array(q_idx, dtype=int)
        self.limited_v = np.array(v_idx, dtype=int)
        self.lower = model.lowerPositionLimit[self.limited_q].copy()
        self.upper = model.upperPositionLimit[self.limited_q].copy()
        # The same indices as slices where they are contiguous (views instead of copies):
        # ``q[limited_q_index]`` is ``q[limited_q]``, without a copy when it can.
        self.limited_q_index = _as_slice(self.limited_q)
        self.limited_v_index = _as_slice(self.limited_v)
        vmax = model.velocityLimit.copy()
        vmax[~np.isfinite(vmax) | (vmax <= 0) | (vmax >= INFINITE_LIMIT)] = np.inf
        #: Velocity limit per tangent coordinate (nv,); ``inf`` where there is none.
        self.velocity_limit = vmax
        self.velocity_limit.setflags(write=False)
        #: Number of leading tangent coordinates that belong to the base joint.
        self.base_nv = model.joints[1].nv if self.base != "fixed" and model.njoints > 1 else 0
        self.base_nq = model.joints[1].nq if self.base_nv else 0

    # ------------------------------------------------------------------ names
    @property
    def nq(self) -> int:
        """Size of a configuration ``q``."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Size of a velocity, the tangent space (``nq`` minus one per quaternion or (cos, sin) pair)."""
        return self.model.nv

    @property
    def joint_names(self) -> list[str]:
        """Names of the joints, universe excluded (the base joint first when there is one)."""
        return list(self.model.names)[1:]

    def frame_id(self, name: str) -> int:
        """Index of frame ``name``; raises :class:`InvalidInputError` naming it if unknown."""
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise InvalidInputError(
                f"unknown frame {name!r} on robot {self.name!r}"
                + did_you_mean(str(name), (f.name for f in self.model.frames))
            )
        try:
            return self.model.getFrameId(name)
        except ValueError:
            # Several frames share the name (a link and the fixed joint above it, which have
            # the same placement): Pinocchio refuses to choose; take the link's BODY frame.
            ids = [i for i, f in enumerate(self.model.frames) if f.name == name]
            body = [i for i in ids if self.model.frames[i].type == pin.BODY]
            return (body or ids)[0]

    def joint_id(self, name: str) -> int:
        """Index of joint ``name``; raises :class:`InvalidInputError` naming it if unknown."""
        if not isinstance(name, str) or not self.model.existJointName(name):
            raise InvalidInputError(
                f"unknown joint {name!r} on robot {self.name!r}"
                + did_you_mean(str(name), self.joint_names)
            )
        return self.model.getJointId(name)

    def frame(self, role: str, index: int = 0) -> str:
        """Name of the ``index``-th frame with ``role`` (e.g. ``robot.frame("feet", 1)``)."""
        if role not in self.frames or not self.frames[role]:
            raise InvalidInputError(
                f"robot {self.name!r} has no frame with role {role!r}; roles: {sorted(self.frames)}"
            )
        return self.frames[role][index]

    # ------------------------------------------------------------------ geometry (lazy)
    def geometry(self, kind: Any) -> pin.GeometryModel:
        """Collision (``pin.COLLISION``) or visual (``pin.VISUAL``) geometry, loaded once
        (thread-safe: concurrent first calls load it once)."""
        geometry = self._geometry.get(kind)
        if geometry is None:
            with _LOAD_LOCK:
                if kind not in self._geometry:
                    if self._geometry_loader is None:
                        self._geometry[kind] = pin.GeometryModel()
                    else:
                        self._geometry[kind] = self._geometry_loader(kind)
                geometry = self._geometry[kind]
        return geometry

    @property
    def collision_model(self) -> pin.GeometryModel:
        """Collision geometry (``pinocchio.GeometryModel``), loaded on first access."""
        return self.geometry(pin.COLLISION)

    @property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry (``pinocchio.GeometryModel``), loaded on first access."""
        return self.geometry(pin.VISUAL)

    # ------------------------------------------------------------------ checks
    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True when every limited coordinate of ``q`` lies in its limits (up to ``tol``)."""
        qs = np.asarray(q)[self.limited_q]
        return bool(np.all(qs >= self.lower - tol) and np.all(qs <= self.upper + tol))

    def random_configuration(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """A configuration drawn uniformly inside the limits (base near ``q_ref``)."""
        rng = np.random.default_rng() if rng is None else rng
        q = self.q_ref.copy()
        q[self.limited_q] = rng.uniform(self.lower, self.upper)
        v = np.zeros(self.nv)
        free = np.setdiff1d(np.arange(self.base_nv, self.nv), self.limited_v)
        v[free] = rng.uniform(-np.pi, np.pi, free.size)  # continuous joints: any angle
        if self.base_nv:
            v[: self.base_nv] = rng.uniform(-0.5, 0.5, self.base_nv)
        v[self.limited_v] = 0.0
        return pin.integrate(self.model, q, v)

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, family={self.family!r}, base={self.base!r}, "
            f"nq={self.nq}, nv={self.nv})"
        )

    # ------------------------------------------------------------------ pickling and copies
    @property
    def source(self) -> str | None:
        """What :func:`load_robot` loads this robot from again: its registry name or the
        absolute path of its robot file (``None`` for a robot built otherwise)."""
        if self._recipe is not None and self._recipe[0] == "registry":
            return str(self._recipe[1])
        return None

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickle as the recipe the robot was built from, or as its model.

        A registry robot travels as its name and a URDF or MJCF robot as its file (absolute
        path) and loading arguments: unpickling loads it again, once per process (later
        unpickles of the same recipe share that robot; a registry robot unpickled where it was
        loaded is the very same object). A robot made from a bare ``pinocchio.Model`` carries
        the model (Pinocchio's binary serialisation: exact, infinite limits included), its
        other arguments and its geometry loader when that pickles, else the geometry it loads.
        Robots are constant after loading: changes made to one afterwards do not travel.
        """
        if self._recipe is not None:
            return (_rebuild, (self._recipe,))
        loader, geometry = self._geometry_loader, dict(self._geometry)
        if loader is not None:
            try:
                pickle.dumps(loader)
            except Exception:  # a lambda or closure: carry what it loads instead
                loader = None
                for kind in (pin.COLLISION, pin.VISUAL):
                    geometry[kind] = self.geometry(kind)
        kwargs = dict(
            name=self.name, base=self.base, frames=self.frames, q_ref=np.array(self.q_ref),
            family=self.family, description=self.description, geometry_loader=loader,
            srdf=self.srdf,
        )  # fmt: skip
        return (_from_model, (type(self), model_bytes(self.model), kwargs, geometry))

    def __copy__(self) -> Robot:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> Robot:
        """The robot itself: a robot is constant (the model side of Pinocchio's model/data
        split), so copies of configurations and solvers share it, as threads may."""
        return self

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        base: str = "fixed",
        srdf: str | Path | None = None,
        package_dirs: Sequence[str | Path] | None = None,
        lock_joints: Sequence[str] = (),
        reference: str | None = None,
        joint_values: Mapping[str, float] | None = None,
        velocity_limit: float | None = None,
        velocity_limits: Mapping[str, float] | None = None,
        base_velocity_limit: Sequence[float] | None = None,
        frames: Mapping[str, Sequence[str]] | None = None,
        name: str | None = None,
        family: str = "other",
        description: str = "",
    ) -> Robot:
        """Load a robot from a URDF file.

        Parameters
        ----------
        path : path-like
            URDF file.
        base : {"fixed", "planar", "free_flyer"}
            Root joint added in front of the URDF's root link.
        srdf : path-like, optional
            SRDF file: group states (reference postures) and disabled collision pairs.
        package_dirs : list of path-like, optional
            Folders in which ``package://`` mesh names are resolved.
        lock_joints : list of str
            Joint names or glob patterns (``"*finger*"``) to remove with
            ``pinocchio.buildReducedModel``; they are frozen at the reference posture.
        reference : str, optional
            Name of an SRDF group state to use as reference posture.
        joint_values : mapping, optional
            Explicit joint values (rad or m; a continuous joint takes its angle) applied on top of
            the SRDF state, before locking.
        velocity_limit : float, optional
            Default velocity limit (rad/s or m/s) for joints whose URDF gives none.
        velocity_limits : mapping, optional
            Per-joint velocity limits overriding the URDF.
        base_velocity_limit : list of float, optional
            Velocity limits of the base's tangent coordinates (planar: 3, free-flyer: 6).
        frames : mapping, optional
            Frames by role.
        """
        path = Path(path)
        srdf = None if srdf is None else Path(srdf)
        model, q_ref, load_geometry, package_dirs = urdf_model(
            path,
            base=base,
            srdf=srdf,
            package_dirs=package_dirs,
            lock_joints=lock_joints,
            reference=reference,
            joint_values=joint_values,
            velocity_limit=velocity_limit,
            velocity_limits=velocity_limits,
            base_velocity_limit=base_velocity_limit,
            name=name or path.stem,
        )
        robot = cls(
            model,
            name=name or path.stem,
            base=base,
            frames=frames,
            q_ref=q_ref,
            family=family,
            description=description,
            geometry_loader=load_geometry,
            srdf=str(srdf) if srdf is not None else None,
        )
        robot._recipe = ("urdf", cls, str(path.resolve()), dict(
            base=base, srdf=None if srdf is None else str(srdf.resolve()),
            package_dirs=[str(Path(p).resolve()) for p in package_dirs],
            lock_joints=list(lock_joints), reference=reference,
            joint_values=None if joint_values is None else dict(joint_values),
            velocity_limit=velocity_limit,
            velocity_limits=None if velocity_limits is None else dict(velocity_limits),
            base_velocity_limit=None if base_velocity_limit is None else list(base_velocity_limit),
            frames=robot.frames, name=name, family=family, description=description,
        ))  # fmt: skip
        return robot

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        *,
        name: str | None = None,
        frames: Mapping[str, Sequence[str]] | None = None,
        family: str = "other",
    ) -> Robot:
        """Load a robot from a MuJoCo MJCF file through Pinocchio's MJCF parser.

        A ``freejoint`` at the root becomes a free-flyer base; otherwise the base is fixed.
        """
        path = Path(path)
        model, base, load_geometry = mjcf_model(path)
        robot = cls(
            model,
            name=name or path.stem,
            base=base,
            frames=frames,
            family=family,
            geometry_loader=load_geometry,
        )
        robot._recipe = (
            "mjcf", cls, str(path.resolve()), dict(name=name, frames=robot.frames, family=family)
        )  # fmt: skip
        return robot

    @classmethod
    def from_dh(cls, table: Sequence[Any], convention: str = "standard", **kwargs: Any) -> Robot:
        """Build a serial arm from a Denavit-Hartenberg table; see :func:`wbik.dh.model_from_dh`."""
        from wbik.dh import model_from_dh

        model = model_from_dh(
            table,
            convention=convention,
            base=kwargs.pop("base_transform", None),
            tool=kwargs.pop("tool_transform", None),
        )
        kwargs.setdefault("name", "dh_arm")
        kwargs.setdefault("family", "arm")
        kwargs.setdefault("frames", {"end_effectors": ["tool"]})
        return cls(model, **kwargs)


# ---------------------------------------------------------------------- registry
def robot_names() -> list[str]:
    """Names of the registry robots (one ``robots/NAME.toml`` each)."""
    return sorted(p.stem for p in robots_dir().glob("*.toml"))


def robot_spec(name: str) -> dict[str, Any]:
    """The parsed TOML description of registry robot ``name``."""
    path = robots_dir() / f"{name}.toml"
    if not path.is_file():
        raise InvalidInputError(
            f"unknown robot {name!r}; registry robots: {', '.join(robot_names())}"
            + did_you_mean(name, robot_names())
        )
    with path.open("rb") as f:
        try:
            spec = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise InvalidInputError(f"{path}: {exc}") from exc
    spec.setdefault("name", name)
    return spec


_KNOWN_KEYS = {
    "name", "family", "description", "urdf", "srdf", "base", "frames", "reference_posture",
    "lock_joints", "velocity_limit", "velocity_limits", "base_velocity_limit", "collision",
}  # fmt: skip


#: Serialises loading: threads asking for one robot at the same time get the same object.
_LOAD_LOCK = threading.RLock()


#: What :func:`load_robot` reads as a file, not a registry name: URDF, MJCF, robot TOML.
ROBOT_FILE_SUFFIXES = (".urdf", ".xml", ".mjcf", ".toml")


def is_robot_file(name: str | os.PathLike[str]) -> bool:
    """Whether :func:`load_robot` takes ``name`` as a file (a path, or a robot-file suffix)."""
    return isinstance(name, os.PathLike) or Path(name).suffix.lower() in ROBOT_FILE_SUFFIXES


def load_robot(name: str | os.PathLike[str]) -> Robot:
    """Load registry robot ``name`` (``wbik robots`` lists them), or a robot file. Loaded once,
    then shared.

    The file ``robots/NAME.toml`` names the URDF and SRDF inside example-robot-data, the base
    joint, frames by role, the reference posture, velocity limits and joints to lock; see the
    README's "Robot files" section. A path to your own robot may be given instead: a URDF
    (``.urdf``, fixed base: :meth:`Robot.from_urdf` takes more options), an MJCF (``.xml``,
    ``.mjcf``) or a robot TOML file with the registry's keys, whose ``urdf`` and ``srdf`` are
    relative to the TOML file (or else inside example-robot-data). Thread-safe: concurrent
    first calls load it once.
    """
    with _LOAD_LOCK:
        if is_robot_file(name):
            return _load_robot_file(str(Path(name).resolve()))
        return _load_robot(str(name))


@functools.cache
def _load_robot_file(path: str) -> Robot:
    file = Path(path)
    if not file.is_file():
        raise InvalidInputError(f"no such robot file: {file}")
    suffix = file.suffix.lower()
    if suffix == ".urdf":
        robot = Robot.from_urdf(file, package_dirs=[file.parent, file.parent.parent])
    elif suffix in (".xml", ".mjcf"):
        robot = Robot.from_mjcf(file)
    else:
        with file.open("rb") as f:
            try:
                spec = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise InvalidInputError(f"{file}: {exc}") from exc
        spec.setdefault("name", file.stem)
        robot = _robot_from_spec(spec, str(file), file.parent)
        robot._recipe = ("registry", path)
    return robot


@functools.cache
def _load_robot(name: str) -> Robot:
    robot = _robot_from_spec(robot_spec(name), f"robots/{name}.toml", None)
    robot._recipe = ("registry", name)
    return robot


def _robot_from_spec(spec: dict[str, Any], where: str, folder: Path | None) -> Robot:
    """The robot a registry entry describes; ``folder``: where a robot file's own URDF and
    SRDF are looked for first (``None``: example-robot-data only)."""
    unknown = set(spec) - _KNOWN_KEYS
    if unknown:
        raise InvalidInputError(f"{where}: unknown key(s) {sorted(unknown)}")
    for key in ("urdf", "base", "family"):
        if key not in spec:
            raise InvalidInputError(f"{where}: missing key {key!r}")
    if spec["family"] not in FAMILIES:
        raise InvalidInputError(f"{where}: family must be one of {FAMILIES}")
    erd = example_robot_data_dir()

    def find(key: str) -> Path:
        own = folder / spec[key] if folder is not None else None
        found = own if own is not None and own.is_file() else erd / spec[key]
        if not found.is_file():
            raise InvalidInputError(f"{where}: {key}: no such file {spec[key]!r}")
        return found

    posture = spec.get("reference_posture", {})
    dirs = [erd.parent.parent] if folder is None else [folder, folder.parent, erd.parent.parent]
    robot = Robot.from_urdf(
        find("urdf"),
        base=spec["base"],
        srdf=find("srdf") if "srdf" in spec else None,
        package_dirs=dirs,
        lock_joints=spec.get("lock_joints", []),
        reference=posture.get("srdf_state"),
        joint_values=posture.get("joints"),
        velocity_limit=spec.get("velocity_limit"),
        velocity_limits=spec.get("velocity_limits"),
        base_velocity_limit=spec.get("base_velocity_limit"),
        frames=spec.get("frames"),
        name=spec["name"],
        family=spec["family"],
        description=spec.get("description", ""),
    )
    robot.spec = spec
    return robot


# ---------------------------------------------------------------------- pickling
#: Robots rebuilt from a URDF/MJCF recipe in this process (unpickling), by recipe.
_REBUILT: dict[bytes, Robot] = {}


def _rebuild(recipe: tuple) -> Robot:
    """The robot a :meth:`Robot.__reduce__` recipe describes, loaded once per process."""
    with _LOAD_LOCK:
        if recipe[0] == "registry":
            return load_robot(recipe[1])
        key = pickle.dumps(recipe)
        robot = _REBUILT.get(key)
        if robot is None:
            kind, cls, path, kwargs = recipe
            build = cls.from_urdf if kind == "urdf" else cls.from_mjcf
            robot = _REBUILT[key] = build(path, **kwargs)
        return robot


def _from_model(cls, data: bytes, kwargs: dict, geometry: dict) -> Robot:
    robot = cls(model_from_bytes(data), **kwargs)
    robot._geometry.update(geometry)
    return robot


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous increasing run, else ``idx`` itself."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx
