"""Pinocchio models from files: a URDF (with its SRDF), an MJCF, Pinocchio's binary archive.

:meth:`Robot.from_urdf <wbik.Robot.from_urdf>` and :meth:`Robot.from_mjcf <wbik.Robot.from_mjcf>`
build their robot from what :func:`urdf_model` and :func:`mjcf_model` return: the model
(locked joints removed), its reference posture and velocity limits, and a lazy loader of its
collision and visual geometry. A pickled robot made from a bare model carries the model as
:func:`model_bytes` and comes back through :func:`model_from_bytes`. Denavit-Hartenberg tables
have their own module, :mod:`wbik.dh`.
"""

from __future__ import annotations

import fnmatch
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from wbik._checks import did_you_mean
from wbik._resources import example_robot_data_dir
from wbik.exceptions import InvalidInputError

BASE_TYPES = ("fixed", "planar", "free_flyer")
#: Limits at or beyond this magnitude mean "no limit" (Pinocchio stores +-DBL_MAX there).
INFINITE_LIMIT = 1e10

#: ``loader(kind)``: the ``pinocchio.GeometryModel`` of ``pin.COLLISION`` or ``pin.VISUAL``.
GeometryLoader = Callable[[Any], pin.GeometryModel]


class UrdfModel(NamedTuple):
    """What :func:`urdf_model` reads out of a URDF (and its SRDF)."""

    #: The model, locked joints removed, velocity limits applied.
    model: pin.Model
    #: The reference posture (nq,) of ``model``.
    q_ref: np.ndarray
    #: Loads the collision or visual geometry of ``model``.
    load_geometry: GeometryLoader
    #: The folders ``package://`` mesh names are resolved in.
    package_dirs: list[str]


class MjcfModel(NamedTuple):
    """What :func:`mjcf_model` reads out of an MJCF file."""

    model: pin.Model
    #: ``"free_flyer"``, ``"planar"`` or ``"fixed"``, from the root joint.
    base: str
    load_geometry: GeometryLoader


def urdf_model(
    path: Path,
    *,
    base: str,
    srdf: Path | None,
    package_dirs: Sequence[str | Path] | None,
    lock_joints: Sequence[str],
    reference: str | None,
    joint_values: Mapping[str, float] | None,
    velocity_limit: float | None,
    velocity_limits: Mapping[str, float] | None,
    base_velocity_limit: Sequence[float] | None,
    name: str,
) -> UrdfModel:
    """Read a URDF: the arguments are :meth:`Robot.from_urdf <wbik.Robot.from_urdf>`'s
    (``name`` is the robot's, for the messages)."""
    if not path.is_file():
        raise InvalidInputError(f"URDF file not found: {path}")
    if base not in BASE_TYPES:
        raise InvalidInputError(f"base must be one of {BASE_TYPES}, got {base!r}")
    if package_dirs is None:
        package_dirs = [example_robot_data_dir().parent.parent, path.parent]
    dirs = [str(p) for p in package_dirs]
    root = {
        "fixed": None,
        "planar": pin.JointModelPlanar(),
        "free_flyer": pin.JointModelFreeFlyer(),
    }[base]
    full = (
        pin.buildModelFromUrdf(str(path))
        if root is None
        else pin.buildModelFromUrdf(str(path), root, "root_joint")
    )
    q_full = pin.neutral(full)
    if srdf is not None:
        if not srdf.is_file():
            raise InvalidInputError(f"SRDF file not found: {srdf}")
        if reference is not None:
            pin.loadReferenceConfigurations(full, str(srdf), False)
            states = [entry.key() for entry in full.referenceConfigurations]
            if reference not in states:
                raise InvalidInputError(
                    f"SRDF {srdf.name} has no group state {reference!r}; it has {sorted(states)}"
                )
            q_full = full.referenceConfigurations[reference].copy()
    elif reference is not None:
        raise InvalidInputError(f"reference posture {reference!r} needs an SRDF file")
    for joint, value in (joint_values or {}).items():
        set_joint_value(full, q_full, joint, value, name)

    names = list(full.names)[1:]
    lock_ids = []
    for pattern in lock_joints:
        hits = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
        if not hits:
            raise InvalidInputError(
                f"lock_joints: no joint matches {pattern!r} in {path.name}"
                + did_you_mean(pattern, names)
            )
        lock_ids += [full.getJointId(n) for n in hits]
    lock_ids = sorted(set(lock_ids))
    _rename_clashing_joints(full, lock_ids)
    model = pin.buildReducedModel(full, lock_ids, q_full) if lock_ids else full.copy()
    q_ref = _restrict(full, model, q_full)
    _apply_velocity_limits(model, velocity_limit, velocity_limits, base_velocity_limit, base)

    def load_geometry(
        kind: Any, _full: pin.Model = full, _ids: list[int] = lock_ids, _q: np.ndarray = q_full
    ) -> pin.GeometryModel:
        geom = pin.buildGeomFromUrdf(_full, str(path), kind, package_dirs=dirs)
        if _ids:
            _, (geom,) = pin.buildReducedModel(_full, [geom], _ids, _q)
        return geom

    return UrdfModel(model, q_ref, load_geometry, dirs)


def mjcf_model(path: Path) -> MjcfModel:
    """Read an MJCF file through Pinocchio's MJCF parser (see
    :meth:`Robot.from_mjcf <wbik.Robot.from_mjcf>`)."""
    if not path.is_file():
        raise InvalidInputError(f"MJCF file not found: {path}")
    model = pin.buildModelFromMJCF(str(path))
    first = model.joints[1].shortname() if model.njoints > 1 else ""
    base = {"JointModelFreeFlyer": "free_flyer", "JointModelPlanar": "planar"}.get(first, "fixed")

    def load_geometry(kind: Any, _model: pin.Model = model) -> pin.GeometryModel:
        return pin.buildGeomFromMJCF(_model, str(path), kind)

    return MjcfModel(model, base, load_geometry)


def model_bytes(model: pin.Model) -> bytes:
    """Pinocchio's binary serialisation of ``model`` (its text one, which ``pickle`` uses,
    cannot read back the infinite velocity limits of a floating base)."""
    buffer = pin.serialization.StreamBuffer()
    model.saveToBinary(buffer)
    return bytes(buffer.tobytes())


def model_from_bytes(data: bytes) -> pin.Model:
    """The model :func:`model_bytes` serialised, exactly."""
    model = pin.Model()
    with tempfile.TemporaryDirectory() as folder:  # Python cannot fill a StreamBuffer
        path = os.path.join(folder, "model.bin")
        with open(path, "wb") as f:
            f.write(data)
        model.loadFromBinary(path)
    return model


# ---------------------------------------------------------------------- URDF helpers
def set_joint_value(model: pin.Model, q: np.ndarray, joint: str, value: Any, robot: str) -> None:
    if not model.existJointName(joint):
        raise InvalidInputError(
            f"robot {robot!r}: unknown joint {joint!r} in joint values"
            + did_you_mean(joint, list(model.names))
        )
    j = model.joints[model.getJointId(joint)]
    value = np.atleast_1d(np.asarray(value, dtype=float))
    if j.nq == 2 and j.nv == 1 and value.size == 1:  # continuous joint: angle -> (cos, sin)
        value = np.array([np.cos(value[0]), np.sin(value[0])])
    if value.size != j.nq:
        raise InvalidInputError(
            f"robot {robot!r}: joint {joint!r} takes {j.nq} value(s), got {value.size}"
        )
    q[j.idx_q : j.idx_q + j.nq] = value


def _rename_clashing_joints(model: pin.Model, joint_ids: Sequence[int]) -> None:
    """Rename the joints about to be locked whose name is also a link's name.

    ``buildReducedModel`` turns a locked joint into a fixed frame named after it and fails with
    "Several frames match the filter" when a link has that name too (SO-100: joint ``gripper``
    moves link ``jaw``, below link ``gripper``). Such a joint and its JOINT frame become
    ``NAME_joint``; the locked joint then survives as the fixed frame ``NAME_joint``.
    """
    frame_names = [f.name for f in model.frames]
    for jid in joint_ids:
        name = model.names[jid]
        if frame_names.count(name) < 2:
            continue
        new = f"{name}_joint"
        while new in frame_names or model.existJointName(new):
            new += "_"
        for i, frame in enumerate(model.frames):
            if frame.name == name and frame.type == pin.JOINT and frame.parentJoint == jid:
                frame.name = new
                model.frames[i] = frame
        model.names[jid] = new
        frame_names = [f.name for f in model.frames]


def _restrict(full: pin.Model, reduced: pin.Model, q_full: np.ndarray) -> np.ndarray:
    """Copy the coordinates of the joints kept in ``reduced`` out of a full-model q."""
    q = pin.neutral(reduced)
    for jid in range(1, reduced.njoints):
        name = reduced.names[jid]
        src = full.joints[full.getJointId(name)]
        dst = reduced.joints[jid]
        q[dst.idx_q : dst.idx_q + dst.nq] = q_full[src.idx_q : src.idx_q + src.nq]
    return q


def _apply_velocity_limits(
    model: pin.Model,
    default: float | None,
    per_joint: Mapping[str, float] | None,
    base_limit: Sequence[float] | None,
    base: str,
) -> None:
    vmax = model.velocityLimit.copy()
    first = 2 if base != "fixed" else 1
    if default is not None:
        for jid in range(first, model.njoints):
            j = model.joints[jid]
            seg = vmax[j.idx_v : j.idx_v + j.nv]
            bad = ~np.isfinite(seg) | (seg <= 0) | (seg >= INFINITE_LIMIT)
            seg[bad] = default
    for joint, value in (per_joint or {}).items():
        if not model.existJointName(joint):
            raise InvalidInputError(f"velocity_limits: unknown joint {joint!r}")
        j = model.joints[model.getJointId(joint)]
        vmax[j.idx_v : j.idx_v + j.nv] = value
    if base != "fixed":
        j = model.joints[1]
        if base_limit is not None:
            limit = np.asarray(base_limit, dtype=float)
            if limit.shape != (j.nv,):
                raise InvalidInputError(
                    f"base_velocity_limit needs {j.nv} values for a {base} base, got {limit.size}"
                )
            vmax[j.idx_v : j.idx_v + j.nv] = limit
        else:
            vmax[j.idx_v : j.idx_v + j.nv] = np.inf
    model.velocityLimit = vmax
