"""The task interface shared by every task.

A task owns an error ``e(q)`` (its unit is stated by each task) and the Jacobian
``J(q) = de/dq`` (nv columns, tangent space). At every step it asks for a displacement
``dq = v dt`` (same units as q's tangent) such that

* equality task:    ``J dq = -gain * e``                         (first-order decay of e)
* inequality task:  ``gain (lower - e) <= J dq <= gain (upper - e)``  (one-sided: an infinite side)

and contributes ``|| cost * (J dq + gain e) ||^2`` to the objective of its priority level, where
``cost`` is a per-axis multiplier (unit: 1/[error]) as in Pink and mink: the squared cost is the
weight. ``mask`` selects axes; ``lm_damping`` adds Levenberg-Marquardt damping
``lm_damping * |cost * gain e|^2 * |dq - dq_prev_level|^2`` (Sugihara 2011), which tames steps
near singularities when the error is large.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from wbik._checks import check_number, keyword_defaults
from wbik.exceptions import InvalidInputError
from wbik.tasks.keys import ABSENT, COMMON_KEYS, Key, collapse, plain

if TYPE_CHECKING:
    from wbik.configuration import Configuration
    from wbik.robot import Robot
    from wbik.scenario.task_tables import TaskContext


def as_cost(value: float | np.ndarray, dim: int, what: str) -> np.ndarray:
    """Broadcast a scalar or per-axis cost to (dim,), checking it is finite and >= 0."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{what} must be a number or an array of numbers, got {value!r}"
        ) from None
    arr = np.broadcast_to(arr, (dim,)).copy() if arr.ndim == 0 else arr.copy()
    if arr.shape != (dim,):
        raise InvalidInputError(f"{what} must be a scalar or have shape ({dim},), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InvalidInputError(f"{what} must be finite and >= 0, got {arr}")
    return arr


#: Task classes by scenario-file kind, in the order they were defined (the order in which
#: scenario-file errors list the kinds): filled by ``Task.__init_subclass__``.
_KINDS: dict[str, type[Task]] = {}


def task_kinds() -> dict[str, type[Task]]:
    """Every task class a scenario file can name, by its ``toml_kind``."""
    return dict(_KINDS)


@runtime_checkable
class TargetedTask(Protocol):
    """A task whose goal is a target that can be set: a pose, a point, a rotation or a
    configuration (:class:`~wbik.FrameTask`, :class:`~wbik.PositionTask`,
    :class:`~wbik.CoMTask`, :class:`~wbik.PostureTask`, ...).

    What a scenario's ``target`` table needs of a task (a class whose ``toml_keys`` has a
    ``target`` key, :meth:`wbik.tasks.keys.Key.target_of`); tasks without a target (collision,
    support polygon, manipulability) have none of these members.
    """

    @property
    def target(self) -> Any:
        """The current target (``None`` until one is set)."""
        ...

    def set_target(self, target: Any) -> None:
        """Set the target (what it is depends on the task)."""
        ...

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the value the task measures at ``configuration``."""
        ...


class Task:
    """Base class: subclasses implement :meth:`compute_error_and_jacobian` and set ``dim``.

    That is the whole contract; everything else has a generic version. Two fast paths are
    optional: :meth:`fill_rows` (write the rows in place) and :meth:`placement_error` (the
    error from frame placements alone, for the solver's post-step correction). A subclass that
    redefines the error (or :meth:`compute_rows`) gets the generic ones back unless it writes
    its own. A scenario-file kind is declared with ``toml_kind`` and ``toml_keys``.

    Parameters
    ----------
    cost : float or array
        Per-axis cost (scalar broadcast to all axes).
    gain : float
        Fraction of the error corrected per step, in [0, 1] (1: dead-beat). With ``gain = 0``
        an inequality's finite bound becomes a row bound of 0 (the error may not move toward
        it) and an infinite bound stays infinite (an open side, never ``0 * inf = NaN``).
    mask : array of bool, optional
        Axes kept (default all).
    lower, upper : float or array, optional
        Make the task one-sided or a band: ``lower <= e(q) <= upper`` is kept instead of
        ``e(q) = 0``. Use ``-inf`` / ``inf`` for an open side; NaN, ``lower = +inf`` and
        ``upper = -inf`` (a band nothing satisfies) are rejected.
    lm_damping : float
        Levenberg-Marquardt damping scale (unitless), 0 by default.
    name : str, optional
        Name used in reports (default: class name and frame). It never changes once the task
        is made; a :class:`~wbik.Stack` refuses two tasks of the same name.

    Raises
    ------
    InvalidInputError
        A non-finite or out-of-range cost, gain or damping, NaN bounds, ``lower > upper``, or a
        ``mask`` that keeps no axis (the task would have no rows).

    A subclass that sets ``toml_kind`` can be named in a scenario file (``type = "KIND"``):
    ``toml_keys`` lists the other keys of its table, each a :class:`~wbik.tasks.keys.Key`, and
    :meth:`from_toml` builds it (see ``docs/scenarios.md``, "Adding a task type").
    """

    dim: int = 0
    #: Whether the Jacobian is the same at every configuration (joint-space rows: posture,
    #: joint, damping, linear): such a task has no kinematic singularity, and the solver's
    #: singular damping (:class:`~wbik.Smoothing`) does not examine it.
    constant_jacobian: ClassVar[bool] = False
    #: ``type`` of this task in a scenario file; ``None``: none. Not inherited: a subclass is
    #: registered only when it sets its own.
    toml_kind: ClassVar[str | None] = None
    #: The keys of its scenario-file table besides ``type``, in the order messages list them.
    toml_keys: ClassVar[Mapping[str, Key]] = COMMON_KEYS

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # The fast paths (fill_rows in place, placement_error) are the maths of the class that
        # wrote them: a subclass with its own error or rows gets the generic ones back, unless
        # it writes its own too.
        if "compute_error_and_jacobian" in cls.__dict__ or "compute_rows" in cls.__dict__:
            for fast in ("fill_rows", "placement_error"):
                if fast not in cls.__dict__:
                    setattr(cls, fast, getattr(Task, fast))
        kind = cls.__dict__.get("toml_kind")
        if kind is None:
            return
        old = _KINDS.get(kind)
        if old is not None and (old.__module__, old.__qualname__) != (
            cls.__module__,
            cls.__qualname__,
        ):  # the same class defined again (a reloaded module) replaces itself
            raise TypeError(
                f"{cls.__qualname__}: toml_kind {kind!r} is already the kind of "
                f"{old.__module__}.{old.__qualname__}"
            )
        _KINDS[kind] = cls

    @classmethod
    def from_toml(cls, table: Mapping[str, Any], context: TaskContext) -> Task:
        """The task of a scenario-file table ``[tasks.NAME]`` (``type = cls.toml_kind``).

        ``context`` (a :class:`wbik.scenario.task_tables.TaskContext`) reads values and
        raises errors located in the file. The default passes ``name = NAME`` and every key of
        :attr:`toml_keys` present in ``table`` (or with a default) to the constructor, each as
        read by its :class:`~wbik.tasks.keys.Key`; the ``target`` key is the loader's, after
        construction. Override it when one key depends on another (:class:`~wbik.LinearTask`).
        """
        return cls(**context.keywords(cls, table))

    def to_toml(self) -> dict[str, Any]:
        """This task's ``[tasks.NAME]`` table of a scenario file, without ``type`` and
        ``target``: what :func:`wbik.save_stack` writes, and :meth:`from_toml` reads back into
        the same task.

        Each key of :attr:`toml_keys` comes from :meth:`toml_value`; a value equal to the
        constructor's default is left out, so the table lists what differs from the defaults.

        Raises
        ------
        InvalidInputError
            The task holds something a scenario file cannot say (a collision task's sphere
            obstacle, say), named.
        """
        defaults = keyword_defaults(type(self))
        own = inspect.signature(type(self).__init__).parameters
        for key in COMMON_KEYS:  # an argument the constructor takes but the file has no key for
            if key in self.toml_keys or key not in own:
                continue
            value = self.toml_value(key)
            if value is not ABSENT and plain(value) != plain(defaults.get(key)):
                raise InvalidInputError(
                    f"{self.name}: a scenario file cannot say its {key} ({plain(value)!r}): a "
                    f"{self.toml_kind!r} table has no {key!r} key"
                )
        table: dict[str, Any] = {}
        # The task's own keys (frame, joints, ...) first, then the common ones.
        keys = sorted(self.toml_keys, key=lambda k: k in COMMON_KEYS)
        for key in keys:
            spec = self.toml_keys[key]
            if spec.target is not None:
                continue
            value = self.toml_value(key)
            if value is ABSENT or value is None:
                continue
            value = plain(value)
            arg = spec.arg or key
            if arg in defaults and value == plain(defaults[arg]):
                continue
            table[key] = value
        return table

    def toml_value(self, key: str) -> Any:
        """The value of scenario-file key ``key`` (one of :attr:`toml_keys`) for
        :meth:`to_toml`; ``ABSENT`` (:data:`wbik.tasks.keys.ABSENT`) leaves it out.

        The common keys come from the constructor's arguments (a per-axis cost or bound as one
        number when every axis has it), the others from the attribute of the constructor
        keyword they fill; a task whose keys are not its attributes overrides this.
        """
        common = ("cost", "mask", "lower", "upper")
        if key in common:
            raw = self._raw[common.index(key)]
            if raw is None:
                return ABSENT
            return plain(np.asarray(raw, dtype=bool)) if key == "mask" else collapse(raw)
        if key in ("gain", "lm_damping"):
            return getattr(self, key)
        spec = self.toml_keys[key]
        name = spec.arg or key
        try:
            return getattr(self, name)
        except AttributeError:
            raise TypeError(
                f"{type(self).__qualname__}.toml_value: scenario key {key!r} is not an "
                f"attribute {name!r}; override toml_value for it"
            ) from None

    def __init__(
        self,
        *,
        cost: float | np.ndarray = 1.0,
        gain: float = 1.0,
        mask: np.ndarray | None = None,
        lower: float | np.ndarray | None = None,
        upper: float | np.ndarray | None = None,
        lm_damping: float = 0.0,
        name: str | None = None,
    ) -> None:
        cls = type(self).__name__
        self.gain = check_number(gain, f"{cls}: gain", minimum=0.0, maximum=1.0)
        self.lm_damping = check_number(lm_damping, f"{cls}: lm_damping", minimum=0.0)
        self._raw = (cost, mask, lower, upper)
        self.name = name or self.default_name()
        if self.dim:
            self.finalize_dims()
        self.robot: Robot | None = None

    def finalize_dims(self) -> None:
        """Broadcast cost, mask and bounds to ``self.dim`` and derive the masked attributes.

        The constructor calls it when ``dim`` is a class constant; a task whose size is known
        only from the robot (posture, damping, collision, manipulability) sets ``self.dim`` in
        :meth:`bind` and calls it there. It sets ``cost``, ``mask``, ``lower``, ``upper``,
        :attr:`all_axes` and :attr:`masked_cost`.
        """
        cost, mask, lower, upper = self._raw
        self.cost = as_cost(cost, self.dim, f"{type(self).__name__} cost")
        if mask is None:
            self.mask = np.ones(self.dim, dtype=bool)
        else:
            self.mask = np.asarray(mask, dtype=bool)
            if self.mask.shape != (self.dim,):
                raise InvalidInputError(
                    f"{type(self).__name__}: mask must have shape ({self.dim},), got {self.mask.shape}"
                )
            if not self.mask.any():
                raise InvalidInputError(
                    f"{self._label()}: mask {self.mask.tolist()} keeps no axis: the task would "
                    "have no rows (leave the task out instead)"
                )
        self.lower = None if lower is None else self._bound(lower, "lower")
        self.upper = None if upper is None else self._bound(upper, "upper")
        if self.lower is not None and self.upper is not None and np.any(self.lower > self.upper):
            raise InvalidInputError(
                f"{self._label()}: lower > upper (lower {self.lower.tolist()}, "
                f"upper {self.upper.tolist()})"
            )
        # Masked indices of the open (infinite) sides: they stay infinite in the rows whatever
        # the gain (gain * (inf - e) is NaN for gain = 0).
        self._open_lo, self._open_hi = (
            None if b is None else np.flatnonzero(np.isinf(b[self.mask]))
            for b in (self.lower, self.upper)
        )
        #: Whether the mask keeps every axis (the rows are then the unmasked ones).
        self.all_axes = bool(self.mask.all())
        #: The cost of the kept axes, ``cost[mask]``: what :meth:`compute_rows` returns.
        self.masked_cost = self.cost[self.mask]
        # Every axis, equality: the tasks' in-place fill_rows applies as it stands.
        self._plain = self.all_axes and self.lower is None and self.upper is None

    def _label(self) -> str:
        """The task's name for messages (its class before the name is set)."""
        return getattr(self, "name", None) or type(self).__name__

    def _bound(self, value: float | np.ndarray, what: str) -> np.ndarray:
        try:
            arr = np.broadcast_to(np.asarray(value, dtype=float), (self.dim,)).copy()
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"{self._label()}: {what} must be a number or an array of {self.dim}, got {value!r}"
            ) from None
        if np.any(np.isnan(arr)):
            raise InvalidInputError(f"{self._label()}: {what} bound has NaN: {arr.tolist()}")
        empty = np.isposinf(arr) if what == "lower" else np.isneginf(arr)
        if empty.any():
            open_side = "-inf" if what == "lower" else "inf"
            raise InvalidInputError(
                f"{self._label()}: {what} = {arr[empty][0]} at axes "
                f"{np.flatnonzero(empty).tolist()} leaves nothing feasible (an open side is "
                f"{open_side})"
            )
        return arr

    def default_name(self) -> str:
        """The name a task gets when none is given (its class, with its frame where it has one)."""
        return type(self).__name__

    # ------------------------------------------------------------------ binding
    def bind(self, robot: Robot) -> None:
        """Resolve names (frames, joints) against ``robot``; raises naming unknown ones."""
        self.robot = robot

    def ensure_bound(self, configuration: Configuration) -> None:
        """:meth:`bind` to ``configuration.robot`` unless the task is bound to it already (what a
        method that reads frame or joint ids calls first)."""
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)

    # ------------------------------------------------------------------ maths
    @property
    def is_inequality(self) -> bool:
        """True when the task is a band or one-sided (``lower`` or ``upper`` given)."""
        return self._raw[2] is not None or self._raw[3] is not None

    def compute_error_and_jacobian(
        self, configuration: Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(e, J)``, unmasked: shapes (dim,) and (dim, nv)."""
        raise NotImplementedError

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        """Task error e(q), unmasked (dim,)."""
        self.ensure_bound(configuration)
        return self.compute_error_and_jacobian(configuration)[0]

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        """Task Jacobian de/dq, unmasked (dim, nv)."""
        self.ensure_bound(configuration)
        return self.compute_error_and_jacobian(configuration)[1]

    def compute_rows(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Masked rows ``(J, lo, hi, cost)`` such that the task asks ``lo <= J dq <= hi``.

        For an equality task ``lo == hi == -gain e``.
        """
        if self.robot is not configuration.robot:
            self.bind(configuration.robot)
        e, J = self.compute_error_and_jacobian(configuration)
        m = self.mask
        if not self.all_axes:
            e, J = e[m], J[m]
        if not self.is_inequality:
            r = -self.gain * e
            return J, r, r, self.masked_cost
        lo = _scaled(self.gain, self.lower, m, self._open_lo, e, -np.inf)
        hi = _scaled(self.gain, self.upper, m, self._open_hi, e, np.inf)
        return J, lo, hi, self.masked_cost

    def fill_rows(
        self,
        configuration: Configuration,
        dt: float,
        J: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        """Write :meth:`compute_rows`'s ``J``, ``lo`` and ``hi`` into the given arrays.

        What a :class:`~wbik.Solver` calls every step, on views of its preallocated row blocks
        (``hi is lo`` in an equality block). Tasks override it to write in place (their fast
        path; a subclass that changes the error or the rows falls back to this one, see
        ``__init_subclass__``).
        """
        Jt, low, high, _ = self.compute_rows(configuration, dt)
        J[...] = Jt
        lo[...] = low
        if hi is not lo:
            hi[...] = high

    def placement_error(self, configuration: Configuration) -> np.ndarray | None:
        """The unmasked error from the frame placements and ``q`` alone, or ``None``.

        After a step a solver corrects its hard tasks at ``q + dq`` with one Gauss-Newton
        iteration; tasks that implement this let it run forward kinematics there without
        Jacobians. ``None`` (the default) asks for the full kinematics and
        :meth:`compute_rows`.
        """
        return None

    @property
    def fills_in_place(self) -> bool:
        """Whether a class's in-place :meth:`fill_rows` applies to this task: every axis kept,
        an equality, no bounds (the other cases take the generic copy)."""
        return self._plain

    def violation(self, configuration: Configuration) -> float:
        """How far the task is from holding: ``|e|`` (equality) or the band excess (inequality)."""
        e = self.compute_error(configuration)[self.mask]
        if not self.is_inequality:
            return float(np.linalg.norm(e))
        lo = -np.inf if self.lower is None else self.lower[self.mask]
        hi = np.inf if self.upper is None else self.upper[self.mask]
        return float(np.linalg.norm(np.maximum(lo - e, 0) + np.maximum(e - hi, 0)))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, gain={self.gain})"


def _scaled(
    gain: float,
    bound: np.ndarray | None,
    mask: np.ndarray,
    open_idx: np.ndarray | None,
    e: np.ndarray,
    missing: float,
) -> np.ndarray:
    """Row bounds ``gain * (bound - e)`` of an inequality task, with the open (infinite) sides
    left infinite whatever the gain (``0 * inf`` would be NaN for ``gain = 0``); ``missing``
    fills a side without bound."""
    if bound is None:
        return np.full(e.shape, missing)
    b = bound[mask]
    if open_idx is None or not open_idx.size:  # None only without a bound (returned above)
        return gain * (b - e)
    d = b - e
    d[open_idx] = 0.0
    d *= gain
    d[open_idx] = b[open_idx]
    return d
