"""IK targets: a ``pinocchio.SE3`` or a (4, 4) homogeneous matrix is a *pose*, a (3,) vector a
*position*; :func:`parse_target` validates one (finite, a rotation matrix) into a :class:`Target`.

A method that only solves positions (CCD, FABRIK, the planar 2-link arm) uses the translation of
a pose target and says so in ``result.mode``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from wbik.exceptions import InvalidInputError


@dataclass
class Target:
    """A parsed IK target: a position (3,) [m] and, for a pose, a rotation (3, 3)."""

    position: np.ndarray
    rotation: np.ndarray | None = None

    @property
    def is_pose(self) -> bool:
        return self.rotation is not None

    @property
    def se3(self) -> pin.SE3:
        """The target as an SE3 (identity rotation for a position target)."""
        R = np.eye(3) if self.rotation is None else self.rotation
        return pin.SE3(R, self.position)

    def position_only(self) -> Target:
        return Target(self.position)


def parse_target(target: Any, mode: str | None = None) -> Target:
    """Validate ``target`` (SE3, 4x4 matrix or 3-vector) and return a :class:`Target`.

    ``mode`` ``"pose"`` or ``"position"`` forces the kind; ``None`` infers it from the shape.
    """
    if isinstance(target, Target):
        out = target
    elif isinstance(target, pin.SE3):
        out = Target(np.array(target.translation, dtype=float), np.array(target.rotation))
    else:
        try:
            arr = np.asarray(target, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(
                "target must be a pinocchio.SE3, a 4x4 matrix or a 3-vector, got "
                f"{type(target).__name__}"
            ) from None
        if arr.shape == (3,):
            out = Target(arr.copy())
        elif arr.shape == (4, 4):
            if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
                raise InvalidInputError("target: last row of a 4x4 pose must be (0, 0, 0, 1)")
            out = Target(arr[:3, 3].copy(), arr[:3, :3].copy())
        else:
            raise InvalidInputError(
                f"target must be a pinocchio.SE3, a 4x4 matrix or a 3-vector, got shape {arr.shape}"
            )
    if not np.all(np.isfinite(out.position)) or (
        out.rotation is not None and not np.all(np.isfinite(out.rotation))
    ):
        raise InvalidInputError("target has non-finite entries")
    if out.rotation is not None:
        R = out.rotation
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise InvalidInputError("target rotation is not a rotation matrix (R^T R != I)")
    if mode is None:
        return out
    if mode == "position":
        return out.position_only()
    if mode == "pose":
        if not out.is_pose:
            raise InvalidInputError("mode='pose' needs an SE3 or 4x4 target, got a 3-vector")
        return out
    raise InvalidInputError(f"mode must be 'pose', 'position' or None, got {mode!r}")
