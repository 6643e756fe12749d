"""Read-only views of Pinocchio's and coal's ``GeometryData`` memory, and their checks.

The native rows read coal's distance results (:func:`distance_views`) and the geometry
placements (:func:`placement_view`) in place instead of one Python accessor call per pair.
Each layout is found and checked against Pinocchio's and coal's own accessors when a scene is
built; where a check fails (another layout) the view is None and the scene falls back on the
accessors (:func:`placement_rows`, one ``computeDistance`` per pair).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

#: Distances beyond this [m] are failed queries (coal's EPA returns -DBL_MAX when it gives up).
HUGE = 1e6


def placement_rows(oMg: Sequence[pin.SE3]) -> np.ndarray:
    """(n, 12) copy of the placements ``oMg``: each rotation column-major, then translation."""
    return np.array(
        [np.concatenate((M.rotation.ravel(order="F"), M.translation)) for M in oMg]
    ).reshape(len(oMg), 12)


def place_somewhere(model: pin.Model, gm: pin.GeometryModel, gd: pin.GeometryData) -> None:
    """Geometry placements at a fixed configuration with no identity rotation (view checks)."""
    data = model.createData()
    q = pin.integrate(model, pin.neutral(model), np.random.default_rng(7).uniform(-1, 1, model.nv))
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, gm, gd)


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def _in_place(items: Sequence[Any], i: int, field: str) -> bool:
    """Whether ``items[i].field`` is a view of Pinocchio's or coal's own memory (the same
    address on each read, owning no data) rather than a copy."""
    a, b = getattr(items[i], field), getattr(items[i], field)
    return not a.flags.owndata and not b.flags.owndata and _address(a) == _address(b)


def _strided(address: int, shape: tuple[int, ...], strides: tuple[int, ...]) -> np.ndarray:
    """A read-only array over memory that Pinocchio owns (valid while its GeometryData lives).

    Used only for layouts checked against Pinocchio's and coal's own accessors first.
    """
    span = (shape[0] - 1) * strides[0] + 8 * (shape[1] if len(shape) > 1 else 1)
    raw = np.frombuffer((ctypes.c_char * span).from_address(address), dtype=np.float64)  # type: ignore[call-overload]  # ctypes arrays are buffers
    view = np.lib.stride_tricks.as_strided(raw, shape=shape, strides=strides)
    view.flags.writeable = False
    return view


def placement_view(gd: pin.GeometryData) -> np.ndarray | None:
    """A read-only (n, 12) view of ``gd.oMg``'s own storage, laid out as
    :func:`placement_rows` (so the native tilt rows read the tracked bodies' poses without
    one Python call each), or None when Pinocchio's storage does not have that layout.

    ``SE3.rotation`` is a view into the vector's element (Eigen, column-major 3x3, then the
    translation): the layout is checked once against the copies, at placements with no
    identity rotation (:func:`place_somewhere`); ``gd`` never resizes the vector.
    """
    oMg = gd.oMg
    n = len(oMg)
    if n == 0:
        return None
    if not all(_in_place(oMg, i, f) for i in range(min(n, 2)) for f in ("rotation", "translation")):
        return None
    first = oMg[0].rotation
    start = _address(first)
    stride = _address(oMg[1].rotation) - start if n > 1 else 96
    if (
        not first.flags.f_contiguous or _address(oMg[0].translation) - start != 72
        or not 96 <= stride <= 4096 or stride % 8
    ):  # fmt: skip
        return None
    table = _strided(start, (n, 12), (stride, 8))
    return table if np.array_equal(table, placement_rows(oMg)) else None


def distance_views(
    gm: pin.GeometryModel, gd: pin.GeometryData, checks: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(D, N, P)``: read-only views (n,), (n, 3), (n, 3) of the distance, normal and first
    witness point in ``gd.distanceResults`` (coal's DistanceResult, one per pair), or None.

    ``DistanceResult.normal`` is a view into the vector's element; the distance and the
    witness point are found next to it, and every offset is checked against coal's accessors
    on ``checks`` queried pairs. Queries then run in one ``pinocchio.computeDistances`` over
    the active pairs, and the native rows read the results in place.
    """
    n = len(gm.collisionPairs)
    if n < 3 or checks < 1:  # the checks read interior elements only (in bounds either side)
        return None
    results = gd.distanceResults
    if not all(_in_place(results, i, "normal") for i in (0, 1)):
        return None
    base = _address(results[0].normal)
    stride = _address(results[1].normal) - base
    if not 56 <= stride <= 4096 or stride % 8:
        return None
    picks = sorted(set(np.linspace(1, n - 2, min(n - 2, checks)).astype(int).tolist()))
    queried = [(k, pin.computeDistance(gm, gd, k)) for k in picks]
    if any(not -HUGE < r.min_distance < HUGE for _, r in queried):
        return None

    def offset(read: Callable[[Any], Any]) -> int | None:
        """Offset (in doubles, from the normal) of the field that ``read`` returns."""
        width = np.atleast_1d(read(queried[0][1])).size
        for j in range(-(stride // 8) + 1, stride // 8 - width + 1):
            if all(
                np.array_equal(
                    np.frombuffer((ctypes.c_double * width).from_address(  # type: ignore[call-overload]  # ctypes arrays are buffers
                        base + k * stride + 8 * j), dtype=np.float64),
                    np.atleast_1d(read(r)),
                )
                for k, r in queried
            ):  # fmt: skip
                return j
        return None

    j_d = offset(lambda r: r.min_distance)
    j_p = offset(lambda r: r.getNearestPoint1())
    if j_d is None or j_p is None or offset(lambda r: r.normal) != 0:
        return None
    D = _strided(base + 8 * j_d, (n,), (stride,))
    N = _strided(base, (n, 3), (stride, 8))
    P = _strided(base + 8 * j_p, (n, 3), (stride, 8))
    return D, N, P
