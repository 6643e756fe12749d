"""Reading a scenario file: TOML text, the line of every key, typed values whose errors say
``file, line N: key: what was expected``.

:class:`ScenarioError` is the one error a malformed file raises; :class:`Reader` gives typed
access to the parsed TOML (numbers with ranges and units, vectors, names, tables, choices) and
builds those errors from a key path (``("tasks", "hand", "frame")``) with :class:`Locator`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
import pinocchio as pin

from wbik._checks import did_you_mean, range_terms
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot

#: How far from orthonormal a ``rotation`` matrix of a file may be (seven digits typed by
#: hand; the tolerance of a task's ``set_target``).
ROTATION_TOL = 1e-6


class ScenarioError(InvalidInputError):
    """A scenario file is malformed. The message names the file, the line and the key.

    Attributes
    ----------
    path : str
        The file.
    key : str
        Dotted key path inside the file (``tasks.hand.frame``, ``levels[1][0]``), or ``""``.
    line : int or None
        1-based line of that key when it could be located.
    """

    def __init__(self, path: str | Path, key: str, message: str, line: int | None = None) -> None:
        self.path = str(path)
        self.key = key
        self.line = line
        self.reason = message
        where = self.path + (f", line {line}" if line else "") + (f": {key}" if key else "")
        super().__init__(f"{where}: {message}")


#: A key path in a scenario file: table keys (str) and array indices (int),
#: ``("tasks", "hand", "frame")`` or ``("levels", 1, 0)``.
KeyPath: TypeAlias = tuple[str | int, ...]


def format_key(key: KeyPath) -> str:
    """``("tasks", "hand", "frame")`` -> ``tasks.hand.frame``; ints become ``[i]``."""
    out = ""
    for part in key:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            bare = re.fullmatch(r"[A-Za-z0-9_-]+", part) is not None
            text = part if bare else f'"{part}"'
            out += f".{text}" if out else text
    return out


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'')
_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_KEY_LINE = re.compile(rf"^\s*({_KEY_PART}(?:\s*\.\s*{_KEY_PART})*)\s*=")
_HEADER = re.compile(r"^\s*(\[\[?)\s*(.+?)\s*(\]\]?)\s*(?:#.*)?$")


def _split_dotted(text: str) -> tuple[str, ...]:
    parts = re.findall(_KEY_PART, text)
    return tuple(p[1:-1] if p[:1] in "\"'" else p for p in parts)


def _balance(text: str) -> int:
    """Open brackets minus closed ones in a TOML value fragment (strings and comments out)."""
    text = _STRING.sub("", text).split("#", 1)[0]
    return text.count("[") + text.count("{") - text.count("]") - text.count("}")


class Locator:
    """Line numbers of the keys and tables of a TOML text (best effort, for error messages)."""

    def __init__(self, text: str) -> None:
        self.lines: dict[tuple, int] = {}
        arrays: dict[tuple, int] = {}
        current: tuple = ()
        depth = 0
        multiline: str | None = None
        for n, raw in enumerate(text.splitlines(), start=1):
            if multiline is not None:
                if raw.count(multiline) % 2 == 1:
                    multiline = None
                continue
            if depth > 0:
                depth += _balance(raw)
                continue
            header = _HEADER.match(raw)
            if header and not _KEY_LINE.match(raw):
                parts = _split_dotted(header.group(2))
                resolved: tuple = ()
                for part in parts:
                    resolved += (part,)
                    if resolved in arrays and len(resolved) < len(parts):
                        resolved += (arrays[resolved] - 1,)
                if header.group(1) == "[[":
                    index = arrays.get(resolved, 0)
                    arrays[resolved] = index + 1
                    self.lines.setdefault(resolved, n)
                    current = resolved + (index,)
                else:
                    current = resolved
                self.lines[current] = n
                continue
            match = _KEY_LINE.match(raw)
            if match:
                path = current + _split_dotted(match.group(1))
                self.lines.setdefault(path, n)
                rest = raw[match.end() :]
                for quote in ('"""', "'''"):
                    if rest.count(quote) % 2 == 1:
                        multiline = quote
                if multiline is None:
                    depth = max(_balance(rest), 0)

    def line(self, key: KeyPath) -> int | None:
        key = tuple(key)
        for k in range(len(key), 0, -1):
            if key[:k] in self.lines:
                return self.lines[key[:k]]
        return None


def describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, int):
        return f"integer {value}"
    if isinstance(value, float):
        return f"number {value:g}"
    if isinstance(value, list):
        return f"an array of {len(value)} item(s)"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


_REQUIRED = object()


class Reader:
    """Typed access to the parsed TOML with errors that name the file, line and key."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.locator = Locator(text)

    def error(self, key: KeyPath, message: str) -> ScenarioError:
        return ScenarioError(self.path, format_key(key), message, self.locator.line(key))

    def keys(self, table: Mapping, allowed: Iterable[str], key: KeyPath, what: str) -> None:
        allowed = list(allowed)
        for name in table:
            if name not in allowed:
                raise self.error(
                    key + (name,),
                    f"unknown key {name!r} in {what}{did_you_mean(name, allowed)}; "
                    f"expected one of: {', '.join(allowed)}",
                )

    def get(self, table: Mapping, name: str, key: KeyPath, default: Any = _REQUIRED) -> Any:
        if name in table:
            return table[name]
        if default is _REQUIRED:
            where = format_key(key) or "the top level"
            raise self.error(key, f"missing key {name!r} in {where}")
        return default

    # ------------------------------------------------------------------ typed values
    def table(self, value: Any, key: KeyPath) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {describe(value)}")
        return value

    def string(self, value: Any, key: KeyPath, choices: Sequence[str] | None = None) -> str:
        if not isinstance(value, str):
            expected = f"one of {', '.join(map(repr, choices))}" if choices else "a string"
            raise self.error(key, f"expected {expected}, got {describe(value)}")
        if choices is not None and value not in choices:
            raise self.error(
                key,
                f"expected one of {', '.join(map(repr, choices))}, got {value!r}"
                + did_you_mean(value, choices),
            )
        return value

    def boolean(self, value: Any, key: KeyPath) -> bool:
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {describe(value)}")
        return value

    def number(
        self,
        value: Any,
        key: KeyPath,
        *,
        unit: str = "",
        minimum: float | None = None,
        positive: bool = False,
        maximum: float | None = None,
    ) -> float:
        conds = range_terms(positive, minimum, maximum)
        expected = "a number" + (" " + " and ".join(conds) if conds else "")
        expected += f" ({unit})" if unit else ""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected {expected}, got {describe(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.error(key, f"expected a finite {expected[2:]}, got {x:g}")
        if (
            (positive and not x > 0)
            or (minimum is not None and x < minimum)
            or (maximum is not None and x > maximum)
        ):
            raise self.error(key, f"expected {expected}, got {x:g}")
        return x

    def integer(
        self, value: Any, key: KeyPath, *, minimum: int = 0, maximum: int | None = None
    ) -> int:
        expected = f"an integer >= {minimum}" + (f" and <= {maximum:,}" if maximum else "")
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or value < minimum
            or (maximum is not None and value > maximum)
        ):
            raise self.error(key, f"expected {expected}, got {describe(value)}")
        return int(value)

    def vector(
        self,
        value: Any,
        key: KeyPath,
        size: int | None = None,
        *,
        unit: str = "",
        finite: bool = True,
    ) -> np.ndarray:
        what = f"an array of {size} numbers" if size else "an array of numbers"
        what += f" ({unit})" if unit else ""
        if (
            not isinstance(value, list)
            or (size is not None and len(value) != size)
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        ):
            raise self.error(key, f"expected {what}, got {describe(value)}")
        arr = np.asarray(value, dtype=float)
        if np.isnan(arr).any() or (finite and not np.isfinite(arr).all()):
            raise self.error(key, f"expected {what} with finite entries")
        return arr

    def scalar_or_vector(
        self, value: Any, key: KeyPath, *, unit: str = "", finite: bool = True
    ) -> float | np.ndarray:
        """A number or an array of numbers (per-axis costs, bounds)."""
        if isinstance(value, list):
            return self.vector(value, key, unit=unit, finite=finite)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(
                key, f"expected a number or an array of numbers, got {describe(value)}"
            )
        if math.isnan(value) or (finite and not math.isfinite(value)):
            raise self.error(key, "expected a finite number")
        return float(value)

    def points(self, value: Any, key: KeyPath) -> np.ndarray:
        if not isinstance(value, list) or not value:
            raise self.error(
                key, f"expected a non-empty array of [x, y, z] points (m), got {describe(value)}"
            )
        return np.array([self.vector(p, key + (i,), 3, unit="m") for i, p in enumerate(value)])

    def rotation(self, table: Mapping, key: KeyPath) -> np.ndarray | None:
        """The rotation a table gives: ``rpy = [roll, pitch, yaw]`` (rad) or ``rotation``, a
        3x3 matrix by rows (what :func:`wbik.save_stack` writes when roll-pitch-yaw would not
        give the rotation back to the last bit); ``None`` when it has neither."""
        if "rpy" in table and "rotation" in table:
            raise self.error(key + ("rotation",), "give either rpy or rotation, not both")
        if "rpy" in table:
            rpy = self.vector(table["rpy"], key + ("rpy",), 3, unit="rad")
            return np.asarray(pin.rpy.rpyToMatrix(*rpy))
        if "rotation" not in table:
            return None
        rkey = key + ("rotation",)
        value = table["rotation"]
        if not isinstance(value, list) or len(value) != 3:
            raise self.error(
                rkey, f"expected a 3x3 rotation matrix (3 rows), got {describe(value)}"
            )
        R = np.array([self.vector(row, rkey + (i,), 3) for i, row in enumerate(value)])
        if not (
            np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=ROTATION_TOL) and np.linalg.det(R) > 0.0
        ):
            raise self.error(
                rkey, f"expected a rotation matrix (R R^T = I to {ROTATION_TOL:g}, det R = +1)"
            )
        return R

    def names(self, value: Any, key: KeyPath, what: str = "names") -> list[str]:
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise self.error(key, f"expected an array of {what} (strings), got {describe(value)}")
        return list(value)

    # ------------------------------------------------------------------ names on a robot
    def frame(self, value: Any, key: KeyPath, robot: Robot) -> str:
        """The name of a frame of ``robot``."""
        name = self.string(value, key)
        if not robot.model.existFrame(name):
            frames = [f.name for f in robot.model.frames]
            raise self.error(
                key, f"unknown frame {name!r} on robot {robot.name!r}{did_you_mean(name, frames)}"
            )
        return name

    def joint(self, value: Any, key: KeyPath, robot: Robot) -> str:
        """The name of a joint of ``robot``."""
        name = self.string(value, key)
        if not robot.model.existJointName(name):
            raise self.error(
                key,
                f"unknown joint {name!r} on robot {robot.name!r}"
                + did_you_mean(name, robot.joint_names),
            )
        return name
