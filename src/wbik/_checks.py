"""Validation of user input, shared by every module: one definition of "a time step", "a
finite number", "a vector of size n", "a rotation matrix", each raising
:class:`~wbik.InvalidInputError` with a message that names the argument and the value.

The checks that run in control loops (:func:`check_dt` in ``Solver.step`` and
``Configuration.integrate_inplace``, :func:`check_rotation` in ``set_target``) try the common
valid case first with scalar operations and only diagnose when it fails.
"""

from __future__ import annotations

import difflib
import inspect
import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from wbik.exceptions import InvalidInputError

#: A rotation matrix ``R`` is accepted when every entry of ``R^T R - I`` is at most this and
#: ``det R > 0`` (a proper rotation; reflections and scaled rotations are rejected).
ROTATION_TOL = 1e-6


def check_dt(dt, what: str = "dt") -> float:
    """``dt`` as a float: a real number of seconds, finite and > 0.

    Any real number is accepted (``float``, ``int``, NumPy scalars such as ``np.float32(0.01)``
    or ``np.int64(1)``); ``bool`` is rejected (``True`` is not one second), as are NaN, inf and
    values <= 0. The common case (a Python float in range) costs one type test and one chained
    comparison.
    """
    if type(dt) is float and 0.0 < dt < math.inf:
        return dt
    if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real):
        raise InvalidInputError(
            f"{what} must be a real number of seconds > 0, got {type(dt).__name__} {dt!r}"
        )
    x = float(dt)
    if not 0.0 < x < math.inf:
        raise InvalidInputError(f"{what} must be finite and > 0 (seconds), got {dt!r}")
    return x


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'a', 'b'?)"``: the (at most 3) closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def range_terms(positive: bool, minimum: float | None, maximum: float | None) -> list[str]:
    """The conditions of a range, as an error message states them (``["> 0", "<= 10"]``)."""
    terms = ["> 0"] if positive else []
    if minimum is not None:
        terms.append(f">= {minimum:g}")
    if maximum is not None:
        terms.append(f"<= {maximum:g}")
    return terms


def check_number(
    value,
    what: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    positive: bool = False,
    finite: bool = True,
) -> float:
    """``value`` as a float, or raise naming ``what`` and the value.

    A real number (Python or NumPy scalar, or a 0-d array), never a ``bool``; never NaN; finite
    unless ``finite=False``; ``> 0`` with ``positive``; within ``[minimum, maximum]`` when given.
    """
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "fiu":
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidInputError(f"{what} must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    expected = " and ".join(
        (["finite"] if finite else []) + range_terms(positive, minimum, maximum)
    )
    expected = expected or "a number"
    if not math.isfinite(x) and (finite or math.isnan(x)):
        raise InvalidInputError(f"{what} is non-finite ({value!r}); it must be {expected}")
    if (
        (positive and not x > 0)
        or (minimum is not None and not x >= minimum)
        or (maximum is not None and not x <= maximum)
    ):
        raise InvalidInputError(f"{what} must be {expected}, got {value!r}")
    return x


def all_finite(arr: np.ndarray) -> bool:
    """Whether every entry of ``arr`` is finite: a finite sum decides in one reduction (most
    calls, in a control loop); otherwise the entries are looked at."""
    return math.isfinite(arr.sum()) or bool(np.isfinite(arr).all())


def check_vector(x: ArrayLike, size: int, what: str) -> np.ndarray:
    """Return ``x`` as a float vector of ``size``, or raise naming ``what``."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what} must be an array of {size} numbers, got {x!r}") from None
    if arr.shape != (size,):
        raise InvalidInputError(f"{what} must have shape ({size},), got {arr.shape}")
    if not all_finite(arr):
        bad = np.flatnonzero(~np.isfinite(arr))
        raise InvalidInputError(
            f"{what} has non-finite entries at indices {bad.tolist()}: {arr[bad].tolist()}"
        )
    return arr


def check_rotation(R: np.ndarray, what: str) -> None:
    """Raise unless ``R`` (3x3, finite) is a proper rotation matrix: ``|R^T R - I| <= 1e-6``
    entry-wise and ``det R > 0`` (a reflection, det -1, or a scaled rotation such as ``3 R``
    is not a rotation). About a microsecond for a valid ``R`` (scalar arithmetic)."""
    rows = np.asarray(R, dtype=float).tolist()
    if not math.isfinite(sum(rows[0]) + sum(rows[1]) + sum(rows[2])) and not all_finite(
        np.asarray(R, dtype=float)
    ):
        raise InvalidInputError(f"{what} has non-finite entries")
    check_rotation_rows(rows[0], rows[1], rows[2], what)


def check_rotation_rows(
    row0: Sequence[float], row1: Sequence[float], row2: Sequence[float], what: str
) -> None:
    """:func:`check_rotation` on the rows of a finite ``R`` given as Python floats (the
    caller has them already: a pose's ``homogeneous.ravel().tolist()``)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = row0[:3], row1[:3], row2[:3]
    # R^T R - I, from the column dot products
    err = max(
        abs(a0 * a0 + b0 * b0 + c0 * c0 - 1.0),
        abs(a1 * a1 + b1 * b1 + c1 * c1 - 1.0),
        abs(a2 * a2 + b2 * b2 + c2 * c2 - 1.0),
        abs(a0 * a1 + b0 * b1 + c0 * c1),
        abs(a0 * a2 + b0 * b2 + c0 * c2),
        abs(a1 * a2 + b1 * b2 + c1 * c2),
    )
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    if not err <= ROTATION_TOL:  # NaN fails this too
        raise InvalidInputError(
            f"{what} is not a rotation matrix: max |R^T R - I| = {err:.3g} > {ROTATION_TOL:g} "
            f"(det R = {det:.6g})"
        )
    if not det > 0:
        raise InvalidInputError(
            f"{what} is a reflection, not a rotation: det R = {det:.6g} (a rotation has det +1)"
        )


def split_names(values: Sequence[str] | None) -> list[str] | None:
    """Command-line names given with spaces or commas between: ``["a,b", "c"]`` -> ``["a",
    "b", "c"]``; ``None`` stays ``None``."""
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def keyword_defaults(cls: type) -> dict[str, Any]:
    """The keyword defaults of ``cls``'s constructor, through the ``**kwargs`` it passes up
    (the first class of the MRO that names a keyword gives its default)."""
    out: dict[str, Any] = {}
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.default is not inspect.Parameter.empty:
                out.setdefault(p.name, p.default)
    return out
