"""Centre of mass kept inside the support polygon of the feet in contact."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from wbik._checks import check_number, check_vector
from wbik.exceptions import InvalidInputError
from wbik.tasks.base import Task
from wbik.tasks.keys import COMMON_KEYS, Key

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot
    from wbik.scenario.reader import KeyPath
    from wbik.scenario.task_tables import TaskContext


#: A hull corner closer than this [m] to the line through its neighbours is dropped: feet side
#: by side put sole corners on one line, where round-off (or a contact's drift of 1e-8 m) would
#: otherwise decide whether a nearly parallel extra edge, a near-duplicate row, exists. Dropping
#: one shrinks the polygon by a sliver at most this thin (the native rows,
#: src/native/task_rows.cpp, use the same rule).
COLLINEAR_TOL = 1e-6


def convex_hull_2d(points: ArrayLike, tol: float = COLLINEAR_TOL) -> np.ndarray:
    """Vertices (k, 2) of the convex hull of ``points`` (n, 2), counter-clockwise (Andrew's
    monotone chain), without the corners within ``tol`` [m] of the line through their
    neighbours."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o: tuple[float, ...], a: tuple[float, ...], b: tuple[float, ...]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, ...]] = []
    upper: list[tuple[float, ...]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = lower[:-1] + upper[:-1]
    # Round-off leaves corners that lie on an edge (by 1e-16 m either way): dropped, so the
    # polygon's edges are the same whichever way the round-off went.
    i = 0
    while len(hull) > 3 and i < len(hull):
        a, b, c = hull[i - 1], hull[i], hull[(i + 1) % len(hull)]
        dx, dy = c[0] - a[0], c[1] - a[1]
        if cross(a, b, c) <= tol * math.sqrt(dx * dx + dy * dy):
            del hull[i]
            i = 0
        else:
            i += 1
    return np.array(hull)


def _foot_size(context: TaskContext, value: Any, key: KeyPath) -> tuple[float, float]:
    """``foot_size`` of a scenario file: ``[length, width] > 0`` (m)."""
    size = context.vector(value, key, 2, unit="m")
    if np.any(size <= 0):
        raise context.error(key, "expected [length, width] > 0 (m)")
    return tuple(size)


class CoMPolygonTask(Task):
    r"""Keep the horizontal CoM inside the support polygon, shrunk by ``margin``.

    The polygon is the convex hull of the sole rectangles (``foot_size`` = length, width in m,
    centred on each contact frame, in its x-y axes) of the frames in ``contacts``. Each hull edge
    gives an outward normal :math:`n_i` and offset :math:`h_i`; the error rows are
    :math:`e_i = n_i^T c_{xy} - (h_i - \text{margin})` [m], kept ``<= 0``, with Jacobian
    :math:`n_i^T J_{com,xy}`. Rows are padded to a fixed count so the QP keeps its shape.

    The polygon is a parameter of each step, not a function of the decision: the contacts are
    held by their own (hard) tasks, so the Jacobian is that of the CoM with the half-planes
    fixed. It is recomputed only when a contact frame has moved by more than
    ``recompute_tolerance`` (m) since the last time (feet held by hard tasks drift far less).

    Parameters
    ----------
    contacts : list of str
        Frames in contact (at least one).
    foot_size : (2,) array
        Sole length and width [m], finite and > 0.
    margin : float
        How far inside the polygon the CoM stays [m]; finite (negative grows the polygon).
    recompute_tolerance : float
        Contact motion [m] that triggers a new polygon, >= 0 (``inf``: the polygon is kept until
        the sole size, the contacts or the robot change).
    upper : float or array
        The rows are ``e <= upper`` (default 0: the CoM inside the shrunk polygon).
    cost, gain, mask, lower, lm_damping, name
        The arguments every task takes; see :class:`~wbik.Task`.

    Raises
    ------
    InvalidInputError
        On an empty ``contacts``, a non-finite or non-positive ``foot_size``, a non-finite
        ``margin``, a NaN or negative ``recompute_tolerance``.
    """

    toml_kind = "com_polygon"
    toml_keys = {
        "cost": COMMON_KEYS["cost"],
        "gain": COMMON_KEYS["gain"],
        "lm_damping": COMMON_KEYS["lm_damping"],
        "contacts": Key.frames(required=True),
        "foot_size": Key.custom(_foot_size),
        "margin": Key.number(unit="m"),
        "recompute_tolerance": Key.number(minimum=0.0, unit="m"),
    }

    def __init__(
        self,
        contacts: list[str],
        *,
        foot_size: tuple[float, float] = (0.20, 0.10),
        margin: float = 0.01,
        recompute_tolerance: float = 1e-6,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = 0.0,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        if not contacts or isinstance(contacts, str):
            raise InvalidInputError(
                f"CoMPolygonTask needs a list of contact frames (at least one), got {contacts!r}"
            )
        self.contacts = list(contacts)
        self._goal: np.ndarray | None = None  # native_goal's array, rebuilt after a change
        self._generation = 0  # counts the polygons forgotten: the native rows' cache follows
        self.foot_size = foot_size  # (checked by its setter)
        self.margin = margin
        self.recompute_tolerance = recompute_tolerance
        self._cache_key: np.ndarray | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        self.dim = 4 * len(self.contacts)
        super().__init__(
            cost=cost, gain=gain, mask=mask, lower=lower, upper=upper, lm_damping=lm_damping,
            name=name,
        )  # fmt: skip
        self._fids: list[int] = []

    def default_name(self) -> str:
        return f"CoMPolygonTask({', '.join(self.contacts)})"

    @property
    def foot_size(self) -> np.ndarray:
        """Sole length and width [m] (read-only array; assign a new pair to change it)."""
        return self._foot_size

    @foot_size.setter
    def foot_size(self, value: ArrayLike) -> None:
        size = check_vector(
            np.array(value, dtype=float), 2, "CoMPolygonTask: foot_size (length, width)"
        )
        if np.any(size <= 0):
            raise InvalidInputError(
                f"CoMPolygonTask: foot_size (length, width) must be > 0 (m), got {size.tolist()}"
            )
        size.flags.writeable = False
        self._foot_size = size
        self._new_polygon()

    def _new_polygon(self) -> None:
        """Forget the cached polygon (here and in the native rows): a new sole or binding."""
        self._cache_key = None
        self._generation += 1
        self._goal = None

    @property
    def margin(self) -> float:
        """How far inside the polygon the CoM stays [m]."""
        return self._margin

    @margin.setter
    def margin(self, value: float) -> None:
        # The margin may be negative (a polygon grown beyond the soles), never NaN or infinite:
        # a NaN margin would make every row NaN and drop the constraint.
        self._margin = check_number(value, "CoMPolygonTask: margin (m)")
        self._goal = None

    @property
    def recompute_tolerance(self) -> float:
        """Contact motion [m] that triggers a new polygon."""
        return self._recompute_tolerance

    @recompute_tolerance.setter
    def recompute_tolerance(self, value: float) -> None:
        # (inf: no motion makes a new polygon; NaN would never compare)
        self._recompute_tolerance = check_number(
            value, "CoMPolygonTask: recompute_tolerance (m)", minimum=0.0, finite=False
        )
        self._goal = None

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self._fids = [robot.frame_id(f) for f in self.contacts]
        self._new_polygon()

    def set_contacts(self, contacts: list[str]) -> None:
        """Change the frames in contact (same count keeps the QP shape; rows are padded)."""
        if len(contacts) != len(self.contacts):
            raise InvalidInputError("CoMPolygonTask.set_contacts: keep the number of contacts")
        self.contacts = list(contacts)
        if self.robot is not None:
            self.bind(self.robot)

    def polygon(self, configuration: Configuration) -> np.ndarray:
        """Support polygon vertices (k, 2), counter-clockwise, in world x-y [m]."""
        self.ensure_bound(configuration)
        hl, hw = self.foot_size / 2
        cx = np.array([hl, hl, -hl, -hl])
        cy = np.array([hw, -hw, -hw, hw])
        pts = []
        for fid in self._fids:
            T = configuration.data.oMf[fid]
            R, p = T.rotation, T.translation
            # Term by term, as the native rows compute them (the same rounding).
            pts.append(np.column_stack([p[0] + R[0, 0] * cx + R[0, 1] * cy,
                                        p[1] + R[1, 0] * cx + R[1, 1] * cy]))  # fmt: skip
        return convex_hull_2d(np.vstack(pts))

    def halfplanes(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """Outward normals (k, 2) and offsets (k,) with ``normals @ p <= offsets`` inside."""
        self.ensure_bound(configuration)
        oMf = configuration.data.oMf
        key = np.concatenate(
            [np.concatenate([oMf[f].translation, oMf[f].rotation[:2, 0]]) for f in self._fids]
        )
        if (
            self._cache_key is not None
            and np.abs(key - self._cache_key).max() <= self.recompute_tolerance
        ):
            assert self._cache is not None  # set with the key
            return self._cache
        V = self.polygon(configuration)
        edges = np.roll(V, -1, axis=0) - V
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        normals /= np.sqrt(normals[:, 0] * normals[:, 0] + normals[:, 1] * normals[:, 1])[:, None]
        offsets = normals[:, 0] * V[:, 0] + normals[:, 1] * V[:, 1]
        self._cache_key, self._cache = key, (normals, offsets)
        return self._cache

    def native_goal(self) -> np.ndarray:
        """What the native rows read each step (``src/native/bind_task_rows.cpp``): the sole's
        half length and width, the margin, the recompute and collinear tolerances, the polygon's
        generation (a new one: the cache is forgotten), the contact frames' ids."""
        if self._goal is None:
            if not self._fids:
                raise InvalidInputError(f"{self.name}: not bound to a robot yet")
            hl, hw = self.foot_size / 2
            self._goal = np.array(
                [hl, hw, self.margin, self.recompute_tolerance, COLLINEAR_TOL, self._generation,
                 *self._fids], float,
            )  # fmt: skip
        return self._goal

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        G, h = self.halfplanes(configuration)
        configuration.ensure_com()
        c = configuration.data.com[0][:2]
        Jc = configuration.data.Jcom[:2]
        e = np.full(self.dim, -1.0)  # padding rows: always satisfied, no Jacobian
        J = np.zeros((self.dim, configuration.model.nv))
        k = len(h)
        e[:k] = G @ c - (h - self.margin)
        J[:k] = G @ Jc
        return e, J
