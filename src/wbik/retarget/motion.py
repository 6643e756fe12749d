"""Human motion: global keypoint positions over time, and the files they come from.

A :class:`HumanMotion` is ``T x J x 3`` global positions [m, z up] with ``J`` joint names and a
frame rate. :func:`load_motion` reads ``.npy`` (positions only: the joint set comes from a named
skeleton), ``.npz`` (``positions``, ``joint_names``, ``fps``) and BVH (through ``bvhio``, the
forward kinematics here in NumPy). Errors name the file and the field.

Missing samples (NaN) are bridged by linear interpolation per joint when a gap is at most
``max_gap`` frames (held at the clip's ends), and rejected otherwise: a retargeted frame is never
built on a guess longer than that.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from wbik.exceptions import InvalidInputError
from wbik.retarget.skeletons import Skeleton, load_skeleton

#: Longest run of NaN frames of one joint that :func:`bridge_gaps` fills (default).
MAX_GAP = 10


class MotionFileError(InvalidInputError):
    """A motion file is malformed: the message names the file and the field."""

    def __init__(self, path: str | Path, field: str, message: str) -> None:
        self.path, self.field = str(path), field
        super().__init__(f"{path}: {field}: {message}")


@dataclass(frozen=True)
class HumanMotion:
    """Global keypoint positions of a human over time.

    Attributes
    ----------
    positions : ndarray (T, J, 3)
        Positions [m] in a z-up world frame, finite.
    joint_names : tuple of str
        The J keypoint names, unique.
    fps : float
        Frame rate [1/s], positive.
    source : str
        Where it came from (a file), for messages.
    bridged : int
        Samples (frame, joint) that were NaN in the file and were interpolated.
    """

    positions: np.ndarray
    joint_names: tuple[str, ...]
    fps: float
    source: str = ""
    bridged: int = 0
    _index: dict[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = self.source or "motion"
        P = np.asarray(self.positions, dtype=float)
        if P.ndim != 3 or P.shape[2] != 3:
            raise MotionFileError(where, "positions", f"expected shape (T, J, 3), got {P.shape}")
        if P.shape[0] == 0:
            raise MotionFileError(where, "positions", "the clip has no frames")
        names = tuple(str(n) for n in self.joint_names)
        if len(names) != P.shape[1]:
            raise MotionFileError(
                where, "joint_names", f"{len(names)} names for {P.shape[1]} joints in positions"
            )
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise MotionFileError(where, "joint_names", f"repeated names {dup}")
        if not np.isfinite(P).all():
            raise MotionFileError(where, "positions", "non-finite values (bridge_gaps first)")
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise MotionFileError(where, "fps", f"expected a positive frame rate, got {self.fps!r}")
        P.setflags(write=False)
        object.__setattr__(self, "positions", P)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    @property
    def frames(self) -> int:
        """Number of frames T."""
        return int(self.positions.shape[0])

    def index(self, name: str) -> int:
        """Column of keypoint ``name`` (:class:`~wbik.InvalidInputError` naming the set)."""
        try:
            return self._index[name]
        except KeyError:
            from wbik._checks import did_you_mean

            raise InvalidInputError(
                f"{self.source or 'motion'}: no keypoint {name!r}"
                + did_you_mean(name, self.joint_names)
            ) from None

    def joint(self, name: str) -> np.ndarray:
        """Trajectory (T, 3) [m] of keypoint ``name``."""
        return self.positions[:, self.index(name)]

    def every(self, k: int) -> HumanMotion:
        """Every ``k``-th frame, at ``fps / k``."""
        if int(k) < 1:
            raise InvalidInputError(f"every: expected a positive frame step, got {k!r}")
        return HumanMotion(
            np.array(self.positions[:: int(k)]), self.joint_names, self.fps / int(k), self.source
        )

    def slice(self, start: int, stop: int) -> HumanMotion:
        """Frames ``start:stop`` as a new motion."""
        return HumanMotion(
            np.array(self.positions[start:stop]), self.joint_names, self.fps, self.source
        )


def bridge_gaps(
    positions: np.ndarray, names: Sequence[str], where: str, max_gap: int = MAX_GAP
) -> tuple[np.ndarray, int]:
    """Fill NaN runs of at most ``max_gap`` frames by linear interpolation, per joint.

    A run at the start or end of the clip holds the nearest valid sample. Returns the filled
    array and the number of filled (frame, joint) samples; raises :class:`MotionFileError`
    naming the joint and frames of a longer run, or of a joint with no valid sample.
    """
    P = np.array(positions, dtype=float)
    bad = ~np.isfinite(P).all(axis=2)  # (T, J)
    if not bad.any():
        return P, 0
    T = P.shape[0]
    frames = np.arange(T)
    for j in np.flatnonzero(bad.any(axis=0)):
        miss = bad[:, j]
        if miss.all():
            raise MotionFileError(where, "positions", f"joint {names[j]!r} has no valid frame")
        edges = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        longest = int(np.argmax(stops - starts))
        if stops[longest] - starts[longest] > max_gap:
            raise MotionFileError(
                where,
                "positions",
                f"joint {names[j]!r} is missing in frames {starts[longest]}.."
                f"{stops[longest] - 1} ({stops[longest] - starts[longest]} frames; at most "
                f"{max_gap} are bridged)",
            )
        ok = ~miss
        for axis in range(3):
            P[miss, j, axis] = np.interp(frames[miss], frames[ok], P[ok, j, axis])
    return P, int(bad.sum())


def load_motion(
    path: str | Path,
    *,
    skeleton: str | Skeleton | None = None,
    fps: float | None = None,
    max_gap: int = MAX_GAP,
    bvh_scale: float | None = None,
) -> HumanMotion:
    """Read a human motion file.

    Parameters
    ----------
    path : str or Path
        ``.npy``: an array (T, J, 3) of global positions [m, z up], joint names from
        ``skeleton`` (default: ``"mocap"`` when J = 53, the layout of holosoma-retargeting's
        demo data). ``.npz``: arrays ``positions`` (T, J, 3) and ``joint_names`` (J,), and
        ``fps`` (scalar). ``.bvh``: a BVH file (LAFAN1 and most captures: y up, centimetres).
    skeleton : str or Skeleton, optional
        The joint set of a ``.npy`` file (``wbik.retarget.skeleton_names()``).
    fps : float, optional
        Frame rate; overrides the file's. Default for ``.npy``: the skeleton's.
    max_gap : int
        Longest NaN run bridged per joint (see :func:`bridge_gaps`).
    bvh_scale : float, optional
        Metres per BVH unit (default 0.01: centimetres, as LAFAN1).

    Returns
    -------
    HumanMotion
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"motion file not found: {path}")
    suffix = path.suffix.lower()
    file_fps: float | None
    if suffix == ".bvh":
        P, names, file_fps = read_bvh(path, scale=0.01 if bvh_scale is None else bvh_scale)
    elif suffix == ".npy":
        P = _array(np.load(path, allow_pickle=False), path, "positions")
        sk = skeleton if isinstance(skeleton, Skeleton) else None
        if sk is None:
            name = skeleton or ("mocap" if P.shape[1] == 53 else None)
            if name is None:
                raise MotionFileError(
                    path,
                    "joint_names",
                    f"a .npy file holds positions only: pass skeleton= for its {P.shape[1]} "
                    "joints (or write an .npz with joint_names)",
                )
            sk = load_skeleton(name)
        if len(sk.joints) != P.shape[1]:
            raise MotionFileError(
                path,
                "positions",
                f"skeleton {sk.name!r} has {len(sk.joints)} joints, the file {P.shape[1]}",
            )
        names, file_fps = list(sk.joints), sk.fps
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            for key in ("positions", "joint_names"):
                if key not in z:
                    raise MotionFileError(path, key, f"missing (the file has {sorted(z.files)})")
            P = _array(z["positions"], path, "positions")
            names = [str(n) for n in np.atleast_1d(z["joint_names"])]
            file_fps = float(np.asarray(z["fps"]).reshape(-1)[0]) if "fps" in z else None
    else:
        raise InvalidInputError(f"{path}: unknown motion format {suffix!r} (.npy, .npz, .bvh)")
    rate = fps if fps is not None else file_fps
    if rate is None:
        raise MotionFileError(path, "fps", "missing: pass fps=")
    if not np.isfinite(rate) or rate <= 0:
        raise MotionFileError(path, "fps", f"expected a positive frame rate, got {rate!r}")
    if P.shape[0] == 0:
        raise MotionFileError(path, "positions", "the clip has no frames")
    P, bridged = bridge_gaps(P, names, str(path), max_gap)
    return HumanMotion(P, tuple(names), float(rate), str(path), bridged)


def _array(value: np.ndarray, path: Path, field: str) -> np.ndarray:
    if value.dtype.kind not in "fiu":
        raise MotionFileError(path, field, f"expected numbers, got dtype {value.dtype}")
    P = np.asarray(value, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3:
        raise MotionFileError(path, field, f"expected shape (T, J, 3), got {P.shape}")
    return P


# ---------------------------------------------------------------------- BVH
#: BVH files are y up; wbik is z up: a rotation of +90 deg about x (a proper rotation, so the
#: skeleton's left stays left).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def read_bvh(path: str | Path, scale: float = 0.01) -> tuple[np.ndarray, list[str], float]:
    """Global joint positions (T, J, 3) [m, z up], joint names and frame rate of a BVH file.

    Parsed with ``bvhio`` (channels, offsets, Euler orders as the file declares them); the
    forward kinematics along the hierarchy runs here, vectorised over frames. End sites are
    not keypoints.
    """
    try:
        import bvhio
    except ImportError as exc:  # pragma: no cover - bvhio is a dependency
        raise InvalidInputError("reading BVH needs bvhio: pip install bvhio") from exc
    try:
        bvh = bvhio.readAsBvh(str(path))
    except (SyntaxError, ValueError, IndexError) as exc:
        raise MotionFileError(path, "BVH", str(exc)) from None
    if bvh.FrameTime <= 0:
        raise MotionFileError(path, "Frame Time", f"expected a positive time, got {bvh.FrameTime}")
    names: list[str] = []
    positions: list[np.ndarray] = []
    rotations: list[Rotation] = []

    def walk(joint: object, parent_p: np.ndarray | None, parent_r: Rotation | None) -> None:
        keys = joint.Keyframes  # type: ignore[attr-defined]
        if len(keys) != bvh.FrameCount:
            raise MotionFileError(
                path, "MOTION", f"{len(keys)} frames, header says {bvh.FrameCount}"
            )
        local_p = np.array([[k.Position.x, k.Position.y, k.Position.z] for k in keys]) * scale
        local_q = np.array([[k.Rotation.x, k.Rotation.y, k.Rotation.z, k.Rotation.w] for k in keys])
        local_r = Rotation.from_quat(local_q)
        if parent_p is None or parent_r is None:
            p, r = local_p, local_r
        else:
            p, r = parent_p + parent_r.apply(local_p), parent_r * local_r
        names.append(joint.Name)  # type: ignore[attr-defined]
        positions.append(p)
        rotations.append(r)
        for child in joint.Children:  # type: ignore[attr-defined]
            walk(child, p, r)

    if bvh.FrameCount == 0:
        raise MotionFileError(path, "Frames", "the clip has no frames")
    walk(bvh.Root, None, None)
    P = np.stack(positions, axis=1) @ Y_UP_TO_Z_UP.T
    return P, names, 1.0 / bvh.FrameTime
