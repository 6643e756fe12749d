"""Named human joint sets (``retarget/skeletons/*.toml``): joint order, frame rate, height, toes."""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path

from wbik._checks import did_you_mean
from wbik._resources import retarget_dir
from wbik.exceptions import InvalidInputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Skeleton:
    """A human joint set.

    Attributes
    ----------
    name : str
    joints : tuple of str
        Joint order of its ``.npy`` files; empty when each file names its joints (BVH).
    fps : float
        Frame rate [1/s] of its files when they don't say.
    height : float
        Height [m] of its subjects: the default of a mapping's scale.
    toes : tuple of str
        Left and right toe keypoints (contact detection).
    """

    name: str
    joints: tuple[str, ...]
    fps: float
    height: float
    toes: tuple[str, str]


def skeletons_dir() -> Path:
    """Folder of the shipped skeleton files."""
    return retarget_dir() / "skeletons"


def skeleton_names() -> list[str]:
    """Names of the shipped skeletons."""
    return sorted(p.stem for p in skeletons_dir().glob("*.toml"))


@functools.cache
def load_skeleton(name: str) -> Skeleton:
    """The shipped skeleton ``name`` (:class:`~wbik.InvalidInputError` listing them)."""
    path = skeletons_dir() / f"{name}.toml"
    if not path.is_file():
        names = skeleton_names()
        raise InvalidInputError(
            f"unknown skeleton {name!r}{did_you_mean(name, names)}; shipped: {', '.join(names)}"
        )
    spec = tomllib.loads(path.read_text(encoding="utf-8"))
    toes = tuple(spec["toes"])
    if len(toes) != 2:
        raise InvalidInputError(f"{path}: toes: expected [left, right]")
    return Skeleton(
        name=spec["name"],
        joints=tuple(spec.get("joints", ())),
        fps=float(spec["fps"]),
        height=float(spec["height"]),
        toes=(toes[0], toes[1]),
    )
