r"""Serial arms from Denavit-Hartenberg tables, as robot manuals publish them.

Two conventions are supported; row :math:`i` (1-based) moves from link frame :math:`i-1` to link
frame :math:`i`, and :math:`q_i` is the joint variable (rad for revolute, m for prismatic rows):

``"standard"`` (distal, Denavit-Hartenberg 1955; UR, Kuka, Fanuc manuals)
    Row :math:`i` holds :math:`(a_i, \alpha_i, d_i, \theta_i)` and

    .. math:: T_i = R_z(\theta_i + q_i)\, T_z(d_i)\, T_x(a_i)\, R_x(\alpha_i).

``"modified"`` (proximal, Craig 1986)
    Row :math:`i` holds :math:`(a_{i-1}, \alpha_{i-1}, d_i, \theta_i)` and

    .. math:: T_i = R_x(\alpha_{i-1})\, T_x(a_{i-1})\, R_z(\theta_i + q_i)\, T_z(d_i).

For a prismatic row the joint variable adds to :math:`d_i` instead
(:math:`T_z(d_i + q_i)`, :math:`R_z(\theta_i)`).  The tool pose is
:math:`{}^0T_{tool}(q) = B\, T_1 \cdots T_n\, C` with :math:`B` the base transform and :math:`C`
the tool transform.

In both conventions the joint motion (:math:`R_z(q_i)` or :math:`T_z(q_i)`) commutes with
:math:`R_z(\theta_i)` and :math:`T_z(d_i)`, so every row splits into a constant part before the
joint and one after it, and each Pinocchio joint (``JointModelRZ`` / ``JointModelPZ``) moves by
exactly the DH joint variable: ``q`` of the model *is* the DH ``q``, with no offset or sign.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from wbik.exceptions import InvalidInputError

__all__ = ["CONVENTIONS", "JOINT_TYPES", "dh_transform", "model_from_dh"]

CONVENTIONS = ("standard", "modified")
JOINT_TYPES = ("revolute", "prismatic")

#: Default position limits: rad for revolute rows, m for prismatic rows.  Manuals give the real
#: ranges; these only keep an unspecified joint bounded (a full turn of a revolute joint, a 2 m
#: stroke centred on the DH offset for a prismatic one).
DEFAULT_LIMITS = {"revolute": (-math.pi, math.pi), "prismatic": (-1.0, 1.0)}
#: Default velocity limit, rad/s or m/s.
DEFAULT_VELOCITY = 2.0
#: Placeholder link mass [kg] and radius [m] of the solid sphere whose inertia each link gets:
#: DH tables carry no dynamics, but centre-of-mass tasks need a valid (positive) inertia.
LINK_MASS = 0.1
LINK_RADIUS = 0.02

_REQUIRED = ("a", "alpha", "d", "theta")
_OPTIONAL = ("type", "lower", "upper", "velocity")


def dh_transform(
    a: float, alpha: float, d: float, theta: float, convention: str = "standard"
) -> np.ndarray:
    r"""Homogeneous transform (4, 4) of one DH row, in closed form with numpy only.

    Parameters
    ----------
    a, d : float
        Link length and link offset [m] (for ``"modified"``, ``a`` is :math:`a_{i-1}`).
    alpha, theta : float
        Link twist and joint angle [rad] (for ``"modified"``, ``alpha`` is
        :math:`\alpha_{i-1}`).  Pass the joint variable already added to ``theta`` (revolute) or
        ``d`` (prismatic).
    convention : {"standard", "modified"}
        ``"standard"``: :math:`R_z(\theta) T_z(d) T_x(a) R_x(\alpha)`;
        ``"modified"``: :math:`R_x(\alpha) T_x(a) R_z(\theta) T_z(d)`.

    Returns
    -------
    ndarray
        The (4, 4) matrix taking coordinates in frame :math:`i` to frame :math:`i-1`.
    """
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    if convention == "standard":
        return np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    if convention == "modified":
        return np.array(
            [
                [ct, -st, 0.0, a],
                [st * ca, ct * ca, -sa, -sa * d],
                [st * sa, ct * sa, ca, ca * d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    raise InvalidInputError(f"unknown DH convention {convention!r}; use one of {CONVENTIONS}")


def model_from_dh(
    table: Sequence[Mapping[str, Any] | Sequence[float]],
    convention: str = "standard",
    base: pin.SE3 | np.ndarray | None = None,
    tool: pin.SE3 | np.ndarray | None = None,
) -> pin.Model:
    r"""Build a serial arm from a Denavit-Hartenberg table.

    Parameters
    ----------
    table : sequence of mapping or of 4-tuples
        One row per joint, base to tip.  A mapping has the keys ``a`` [m], ``alpha`` [rad],
        ``d`` [m], ``theta`` [rad] (the joint's zero offset) and optionally ``type``
        (``"revolute"``, the default, or ``"prismatic"``: then ``d`` is the offset and the joint
        variable adds to it), ``lower`` and ``upper`` (position limits of the joint *variable*
        :math:`q_i`, rad or m; default :math:`\pm\pi` rad or :math:`\pm 1` m) and ``velocity``
        (rad/s or m/s, default 2.0).  A tuple ``(a, alpha, d, theta)`` is a revolute row with
        default limits.  With ``convention="modified"``, ``a`` and ``alpha`` are
        :math:`a_{i-1}, \alpha_{i-1}`.
    convention : {"standard", "modified"}
        See the module docstring.
    base : pinocchio.SE3 or ndarray (4, 4), optional
        Constant transform :math:`B` from the world to DH frame 0 (before the first joint).
    tool : pinocchio.SE3 or ndarray (4, 4), optional
        Constant transform :math:`C` from the last DH frame to the ``"tool"`` frame.

    Returns
    -------
    pinocchio.Model
        Joints ``joint1`` .. ``jointN`` (``JointModelRZ`` / ``JointModelPZ``, one coordinate
        each, equal to the DH joint variable :math:`q_i`), frames ``link0`` (DH frame 0, on the
        universe) .. ``linkN`` (DH frame :math:`i`, on ``joint{i}``) and ``tool``, so that
        ``oMf["tool"]`` is :math:`B\, T_1(q_1) \cdots T_n(q_n)\, C`.  Each link has a placeholder
        inertia (``LINK_MASS`` kg, solid sphere of ``LINK_RADIUS`` m) half way along the link.

    Raises
    ------
    InvalidInputError
        Unknown convention; empty table; a row that is neither a mapping nor a 4-tuple; a missing
        or unknown key, unknown joint type, non-numeric or non-finite value, ``lower >= upper`` or
        non-positive velocity (the message names the row and key); a base or tool transform that
        is not a rigid transform.
    """
    if convention not in CONVENTIONS:
        raise InvalidInputError(f"unknown DH convention {convention!r}; use one of {CONVENTIONS}")
    if isinstance(table, (str, bytes, Mapping)) or not isinstance(table, (Sequence, np.ndarray)):
        raise InvalidInputError(f"DH table must be a sequence of rows, got {type(table).__name__}")
    if len(table) == 0:
        raise InvalidInputError("DH table is empty: it needs one row per joint")
    rows = [_parse_row(i, row) for i, row in enumerate(table)]
    base_se3 = _as_se3(base, "base")
    tool_se3 = _as_se3(tool, "tool")

    model = pin.Model()
    model.name = "dh_arm"
    # Each row is `pre * joint(q) * post`: a joint's placement in its parent joint's frame is the
    # previous row's `post` times this row's `pre`; `post` is where DH frame i sits on the joint.
    post = base_se3
    model.addFrame(pin.Frame("link0", 0, 0, base_se3, pin.FrameType.BODY))
    parent, parent_frame = 0, model.getFrameId("link0")
    for i, row in enumerate(rows, start=1):
        pre, row_post = _split(row, convention)
        joint = pin.JointModelRZ() if row["type"] == "revolute" else pin.JointModelPZ()
        jid = model.addJoint(
            parent,
            joint,
            post * pre,
            f"joint{i}",
            np.array([np.finfo(float).max]),  # no effort limit: the table gives none
            np.array([row["velocity"]]),
            np.array([row["lower"]]),
            np.array([row["upper"]]),
        )
        joint_frame = model.addJointFrame(jid, parent_frame)
        parent_frame = model.addBodyFrame(f"link{i}", jid, row_post, joint_frame)
        # The link runs from this joint's origin to the next one's (or to DH frame n at the tip).
        if i < len(rows):
            next_pre, _ = _split(rows[i], convention)
            end = (row_post * next_pre).translation
        else:
            end = row_post.translation
        inertia = pin.Inertia.FromSphere(LINK_MASS, LINK_RADIUS)
        model.appendBodyToJoint(jid, inertia, pin.SE3(np.eye(3), 0.5 * end))
        parent, post = jid, row_post
    model.addFrame(pin.Frame("tool", parent, parent_frame, post * tool_se3, pin.FrameType.OP_FRAME))
    return model


# ---------------------------------------------------------------------- helpers
def _split(row: Mapping[str, Any], convention: str) -> tuple[pin.SE3, pin.SE3]:
    r"""Constant transforms before and after the joint motion of one parsed row.

    :math:`R_z(q)` and :math:`T_z(q)` commute with :math:`R_z(\theta)` and :math:`T_z(d)`, so
    standard: pre = Rz(theta) Tz(d), post = Tx(a) Rx(alpha);
    modified: pre = Rx(alpha) Tx(a) Rz(theta) Tz(d), post = identity (joint frame = DH frame i).
    """
    rz_tz = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, row["theta"]), np.array([0.0, 0.0, row["d"]]))
    rx = pin.SE3(pin.rpy.rpyToMatrix(row["alpha"], 0.0, 0.0), np.zeros(3))
    tx = pin.SE3(np.eye(3), np.array([row["a"], 0.0, 0.0]))
    if convention == "standard":
        return rz_tz, tx * rx
    return rx * tx * rz_tz, pin.SE3.Identity()


def _parse_row(index: int, row: Any) -> dict[str, Any]:
    """Validate one table row and return it as a dict with every key filled in."""
    where = f"DH table row {index} (joint{index + 1})"
    if isinstance(row, Mapping):
        values = dict(row)
        unknown = set(values) - set(_REQUIRED) - set(_OPTIONAL)
        if unknown:
            raise InvalidInputError(
                f"{where}: unknown key(s) {sorted(map(str, unknown))}; "
                f"allowed: {list(_REQUIRED + _OPTIONAL)}"
            )
        for key in _REQUIRED:
            if key not in values:
                raise InvalidInputError(f"{where}: missing key {key!r}")
    elif isinstance(row, (Sequence, np.ndarray)) and not isinstance(row, (str, bytes)):
        if len(row) != 4:
            raise InvalidInputError(
                f"{where}: a tuple row must be (a, alpha, d, theta), got {len(row)} value(s)"
            )
        values = dict(zip(_REQUIRED, row, strict=True))
    else:
        raise InvalidInputError(
            f"{where}: expected a mapping or an (a, alpha, d, theta) tuple, "
            f"got {type(row).__name__}"
        )

    kind = values.get("type", "revolute")
    if kind not in JOINT_TYPES:
        raise InvalidInputError(f"{where}: key 'type' must be one of {JOINT_TYPES}, got {kind!r}")
    values["type"] = kind
    lower, upper = DEFAULT_LIMITS[kind]
    values.setdefault("lower", lower)
    values.setdefault("upper", upper)
    values.setdefault("velocity", DEFAULT_VELOCITY)
    for key in (*_REQUIRED, "lower", "upper", "velocity"):
        value = values[key]
        if isinstance(value, bool):  # bool is an int: reject it, it is always a mistake here
            raise InvalidInputError(f"{where}: key {key!r} must be a number, got {value!r}")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"{where}: key {key!r} must be a number, got {value!r}"
            ) from None
        if not math.isfinite(value):
            raise InvalidInputError(f"{where}: key {key!r} must be finite, got {value!r}")
        values[key] = value
    if values["lower"] >= values["upper"]:
        raise InvalidInputError(
            f"{where}: key 'lower' ({values['lower']}) must be below 'upper' ({values['upper']})"
        )
    if values["velocity"] <= 0.0:
        raise InvalidInputError(
            f"{where}: key 'velocity' must be positive, got {values['velocity']}"
        )
    return values


def _as_se3(transform: Any, what: str) -> pin.SE3:
    """A pinocchio.SE3 from None (identity), an SE3, or a (4, 4) homogeneous matrix."""
    if transform is None:
        return pin.SE3.Identity()
    if isinstance(transform, pin.SE3):
        matrix = transform.homogeneous
    else:
        try:
            matrix = np.asarray(transform, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"{what} transform must be a pinocchio.SE3 or a 4x4 matrix"
            ) from None
    if matrix.shape != (4, 4):
        raise InvalidInputError(f"{what} transform must be 4x4, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise InvalidInputError(f"{what} transform has non-finite entries")
    rotation = matrix[:3, :3]
    # 1e-9 admits matrices typed from manuals with ~10 digits while catching scaled/sheared ones.
    if (
        not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
        or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
        or np.linalg.det(rotation) <= 0.0
    ):
        raise InvalidInputError(
            f"{what} transform is not a rigid transform (rotation + translation)"
        )
    return pin.SE3(rotation.copy(), matrix[:3, 3].copy())
