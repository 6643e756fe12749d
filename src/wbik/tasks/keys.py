"""How a task type reads its ``[tasks.NAME]`` table of a scenario file.

A task class declares ``toml_kind`` (its ``type = "..."`` in the file) and ``toml_keys``, the
other keys of its table, each a :class:`Key`: how the value is read, whether it is required,
and which constructor keyword it fills. The scenario loader reads the keys with its typed
readers (errors say ``file, line N: tasks.NAME.KEY: expected ...``) and calls
``cls.from_toml(table, context)``; see :meth:`wbik.Task.from_toml` and ``docs/scenarios.md``
("Adding a task type").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from wbik.scenario.reader import KeyPath
    from wbik.scenario.task_tables import TaskContext

#: A :class:`Key` without a default: an absent key fills no keyword.
ABSENT: Any = object()

#: How a point or pose target is set (``Key.target``).
TARGET_KINDS = ("point", "pose", "orientation", "posture")


class Key:
    """One key of a task table of a scenario file.

    Build keys with the constructors (``Key.number(unit="m")``, ``Key.frame(required=True)``,
    ...), which name the loader's readers; :meth:`custom` takes a function for a value no
    reader covers.

    Attributes
    ----------
    reader : str or callable
        A reader of the loader's context (``"number"``, ``"frame"``, ...), called as
        ``context.<reader>(value, key, **options)``, or a function
        ``reader(context, value, key) -> value``; ``key`` is the full key path
        (``("tasks", "hand", "frame")``) for error messages.
    options : dict
        Keyword arguments of a named reader (``unit``, ``minimum``, ...).
    required : bool
        A missing key is an error (``missing key 'frame' in tasks.hand``).
    default : optional
        Read through ``reader`` when the key is absent (default: an absent key fills nothing).
    arg : str or None
        The constructor keyword it fills (default: the key's name).
    target : str or None
        Set on the ``target`` key only: how the loader sets the task's target after
        construction (one of :data:`TARGET_KINDS`); it fills no constructor keyword.
    world : bool
        For a ``"point"`` or ``"pose"`` target: in world axes (False: in the task's root).
    """

    __slots__ = ("reader", "options", "required", "default", "arg", "target", "world")

    def __init__(
        self,
        reader: str | Callable[..., Any] | None,
        options: dict | None = None,
        *,
        required: bool = False,
        default: Any = ABSENT,
        arg: str | None = None,
        target: str | None = None,
        world: bool = True,
    ) -> None:
        if target is not None and target not in TARGET_KINDS:
            raise ValueError(f"Key: target must be one of {TARGET_KINDS}, got {target!r}")
        self.reader = reader
        self.options = dict(options or {})
        self.required = required
        self.default = default
        self.arg = arg
        self.target = target
        self.world = world

    def read(self, context: TaskContext, value: Any, key: KeyPath) -> Any:
        """The value of this key, read by ``context`` (errors name ``key``)."""
        if callable(self.reader):
            return self.reader(context, value, key)
        if self.reader is None:
            return value
        return getattr(context, self.reader)(value, key, **self.options)

    def __repr__(self) -> str:
        name = getattr(self.reader, "__name__", self.reader)
        extra = "".join(f", {k}={v!r}" for k, v in self.options.items())
        return f"Key({name!r}{extra}{', required' if self.required else ''})"

    # ------------------------------------------------------------------ constructors
    @classmethod
    def number(
        cls,
        *,
        unit: str = "",
        minimum: float | None = None,
        positive: bool = False,
        maximum: float | None = None,
        **kw: Any,
    ) -> Key:
        """A finite number in a range (``unit`` is shown in messages)."""
        options = dict(unit=unit, minimum=minimum, positive=positive, maximum=maximum)
        return cls("number", options, **kw)

    @classmethod
    def integer(cls, *, minimum: int = 0, maximum: int | None = None, **kw: Any) -> Key:
        """An integer in ``[minimum, maximum]``."""
        return cls("integer", dict(minimum=minimum, maximum=maximum), **kw)

    @classmethod
    def boolean(cls, **kw: Any) -> Key:
        """``true`` or ``false``."""
        return cls("boolean", **kw)

    @classmethod
    def choice(cls, choices: Sequence[str], **kw: Any) -> Key:
        """One of the strings ``choices``."""
        return cls("string", dict(choices=list(choices)), **kw)

    @classmethod
    def vector(cls, size: int | None = None, *, unit: str = "", **kw: Any) -> Key:
        """An array of ``size`` finite numbers."""
        return cls("vector", dict(size=size, unit=unit), **kw)

    @classmethod
    def cost(cls, **kw: Any) -> Key:
        """A cost: a number or a per-axis array."""
        return cls("scalar_or_vector", **kw)

    @classmethod
    def bound(cls, side: str, **kw: Any) -> Key:
        """``lower`` or ``upper``: a number or an array, an infinite side open."""
        return cls("bound", dict(side=side), **kw)

    @classmethod
    def mask(cls, **kw: Any) -> Key:
        """An array of booleans (the axes kept)."""
        return cls("mask", **kw)

    @classmethod
    def frame(cls, **kw: Any) -> Key:
        """The name of a frame of the robot."""
        return cls("frame", **kw)

    @classmethod
    def frames(cls, **kw: Any) -> Key:
        """An array of frame names of the robot."""
        return cls("frames", **kw)

    @classmethod
    def joints(cls, **kw: Any) -> Key:
        """An array of joint names of the robot."""
        return cls("joints", **kw)

    @classmethod
    def obstacles(cls, **kw: Any) -> Key:
        """Names of the scenario's ``[[obstacles]]``, as collision obstacles (default all)."""
        kw.setdefault("default", None)
        return cls("obstacles", **kw)

    @classmethod
    def custom(cls, reader: Callable[..., Any], **kw: Any) -> Key:
        """A value read by ``reader(context, value, key)``."""
        return cls(reader, **kw)

    @classmethod
    def target_of(cls, kind: str, *, world: bool = True) -> Key:
        """The ``target`` key: a ``"point"``, ``"pose"``, ``"orientation"`` or ``"posture"``
        target (a table with a motion, ``docs/scenarios.md``); absent, the target is the
        initial configuration's value."""
        return cls(None, target=kind, world=world)


#: The keys every :class:`~wbik.Task` constructor takes (``cost``, ``gain``, ``mask``,
#: ``lower``, ``upper``, ``lm_damping``), in the order error messages list them.
COMMON_KEYS: dict[str, Key] = {
    "cost": Key.cost(),
    "gain": Key.number(minimum=0.0, maximum=1.0),
    "mask": Key.mask(),
    "lower": Key.bound("lower"),
    "upper": Key.bound("upper"),
    "lm_damping": Key.number(minimum=0.0),
}


def plain(value: Any) -> Any:
    """``value`` as TOML writes it: NumPy arrays and scalars as lists and Python numbers, tuples
    as lists, mappings with plain values (what :meth:`wbik.Task.to_toml` returns)."""
    if isinstance(value, np.ndarray):
        return [plain(x) for x in value]
    if isinstance(value, (list, tuple)):
        return [plain(x) for x in value]
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def collapse(value: Any) -> Any:
    """A per-axis cost or bound as written: one number when every axis has the same one (what
    the loader broadcasts back), else the array."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return float(arr)
    if arr.size and np.all(arr == arr.flat[0]):
        return float(arr.flat[0])
    return plain(arr)
