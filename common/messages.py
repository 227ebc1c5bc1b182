"""Typed, versioned message schemas and the project's only msgpack encode/decode pair.

Wire format (schema version 1): one msgpack map
``{"v": 1, "kind": "<kind>", <field>: <value>, ...}`` holding every field of the
kind and nothing else. Arrays travel as (nested) lists of floats, bool arrays as
lists of bools, ``tuple[str, ...]`` as a list of str, scalars as themselves. A
field declared with a default (added to a kind after version 1, e.g.
``ArmState.epoch``) may be absent: it then takes its default, so recordings made
before it still decode.

A message is checked once, when it is built (``ArmState(...)`` or ``decode``):
types, shapes, finiteness, per-field choices/bounds (``scalar(bounds=...)``,
``array(..., limit=...)``) and the kind's ``check()`` hook. Arrays are stored as
read-only float64 (or bool) copies, so a built message cannot change afterwards
and ``encode`` can never send a NaN.

Adding a kind is one dataclass::

    @message("my_kind")
    class MyKind(Message):
        stamp_ns: int  # source time [ns]
        seq: int  # per-sender sequence number
        pos_m: FloatArray = array(3)  # position [m]
"""

import dataclasses
import math
import re
import typing
from collections.abc import Callable, Collection
from typing import Any, ClassVar, TypeVar, dataclass_transform, overload

import msgpack
import numpy as np
import numpy.typing as npt

from common.errors import MessageError
from common.profiles import PROFILES  # MPCommand.profile

SCHEMA_VERSION = 1

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

STATUS_LEVELS = ("info", "warn", "error")  # SimStatus.level

M = TypeVar("M", bound="Message")

_SPEC = "clipfix.spec"  # key of our entry in dataclasses.field(metadata=...)
_KIND_RE = re.compile(r"[a-z][a-z0-9_]*")
_RESERVED = frozenset({"v", "kind", "KIND", "check", "invalid"})
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry


# --------------------------------------------------------------------------- field specs


@dataclasses.dataclass(frozen=True, slots=True)
class _ArraySpec:
    shape: tuple[int, ...]  # -1 marks a variable dimension
    dtype: type  # float or bool
    limit: float | None = None  # inclusive bound on every element's magnitude


@dataclasses.dataclass(frozen=True, slots=True)
class _ScalarSpec:
    choices: tuple[Any, ...] | None
    bounds: tuple[float, float] | None  # inclusive


def array(*shape: int, limit: float | None = None) -> Any:
    """Declare a float64 array field, e.g. ``array(7)``, ``array(-1, 3)``; -1 = any length.

    ``limit``: every element's magnitude must be at most this (inclusive), for
    the physical plausibility of a quantity (see ``scalar``).
    """
    if limit is not None and not limit > 0.0:
        raise ValueError(f"array limit must be > 0, got {limit}")
    return dataclasses.field(metadata={_SPEC: _ArraySpec(_check_shape(shape), float, limit)})


def bool_array(*shape: int) -> Any:
    """Declare a bool array field, e.g. ``bool_array(-1)``; -1 = any length."""
    return dataclasses.field(metadata={_SPEC: _ArraySpec(_check_shape(shape), bool)})


def scalar(
    *,
    choices: Collection[Any] | None = None,
    bounds: tuple[float, float] | None = None,
    default: Any = dataclasses.MISSING,
) -> Any:
    """Declare a scalar field with a value check: ``choices`` (allowed values) or
    inclusive ``bounds=(lo, hi)``; with a ``default``, the field may be absent on
    the wire (see the module docstring). Only what the schema itself defines belongs
    here; operating limits are the receiver's job. What the schema defines
    includes a quantity's physical plausibility: a bound far beyond anything a
    robot or a cell can produce (e.g. 1e6 N on a Franka's wrench) says that the
    number has no meaning, as a NaN does; how much force the cell may apply is
    an operating limit, and not here."""
    spec = _ScalarSpec(None if choices is None else tuple(choices), bounds)
    return dataclasses.field(default=default, metadata={_SPEC: spec})


def _check_shape(shape: tuple[int, ...]) -> tuple[int, ...]:
    if not shape or any(type(d) is not int or (d < 1 and d != -1) for d in shape):
        raise TypeError(f"array shape must be ints >= 1 or -1, got {shape}")
    return shape


def _shape_str(shape: tuple[int, ...]) -> str:
    dims = ["N" if d == -1 else str(d) for d in shape]
    return f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"


# --------------------------------------------------------------------------- converters
# A converter takes a field value (from a caller or from the wire), returns it in
# canonical form (same object when already canonical) or raises _Bad.


class _Bad(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


_Converter = Callable[[Any], Any]


def _type_name(value: object) -> str:
    return type(value).__name__


def _int_converter(spec: _ScalarSpec | None) -> _Converter:
    bounds = spec.bounds if spec else None
    choices = spec.choices if spec else None

    def convert(value: Any) -> int:
        if type(value) is not int:
            if not isinstance(value, np.integer):  # bool is rejected here too
                raise _Bad(f"expected int, got {_type_name(value)}")
            value = int(value)
        if not _INT_MIN <= value <= _INT_MAX:
            raise _Bad(f"{value} does not fit in 64 bits")
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise _Bad(f"must be in [{bounds[0]}, {bounds[1]}], got {value}")
        if choices is not None and value not in choices:
            raise _Bad(f"must be one of {choices}, got {value}")
        return value

    return convert


def _float_converter(spec: _ScalarSpec | None) -> _Converter:
    bounds = spec.bounds if spec else None

    def convert(value: Any) -> float:
        if type(value) is not float:
            if type(value) is not int and not isinstance(value, np.floating | np.integer):
                raise _Bad(f"expected float, got {_type_name(value)}")
            value = float(value)
        if not math.isfinite(value):
            raise _Bad(f"non-finite value {value}")
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise _Bad(f"must be in [{bounds[0]}, {bounds[1]}], got {value}")
        return value

    return convert


def _bool_converter(spec: _ScalarSpec | None) -> _Converter:
    def convert(value: Any) -> bool:
        if type(value) is not bool:
            if not isinstance(value, np.bool_):
                raise _Bad(f"expected bool, got {_type_name(value)}")
            value = bool(value)
        return value

    return convert


def _str_converter(spec: _ScalarSpec | None) -> _Converter:
    choices = spec.choices if spec else None

    def convert(value: Any) -> str:
        if type(value) is not str:
            raise _Bad(f"expected str, got {_type_name(value)}")
        if choices is not None and value not in choices:
            raise _Bad(f"must be one of {choices}, got {value!r}")
        return value

    return convert


def _str_tuple_converter(spec: _ScalarSpec | None) -> _Converter:
    def convert(value: Any) -> tuple[str, ...]:
        if type(value) is not tuple and type(value) is not list:
            raise _Bad(f"expected a sequence of str, got {_type_name(value)}")
        for i, item in enumerate(value):
            if type(item) is not str:
                raise _Bad(f"item {i}: expected str, got {_type_name(item)}")
        return value if type(value) is tuple else tuple(value)

    return convert


def _array_converter(spec: _ArraySpec) -> _Converter:
    # This runs ~6 times per ArmState at 1 kHz per arm, so it avoids numpy calls
    # where a cheaper test decides (see the finiteness check).
    shape, ndim, is_float = spec.shape, len(spec.shape), spec.dtype is float
    fixed = -1 not in shape
    empty_shape = tuple(0 if d == -1 else d for d in shape)
    dtype = np.dtype(np.float64) if is_float else np.dtype(np.bool_)
    kinds = "fiu" if is_float else "b"  # numpy kinds accepted as elements
    want = "numbers" if is_float else "bools"
    limit = spec.limit

    def convert(value: Any) -> np.ndarray:
        if type(value) is list or type(value) is tuple:
            try:
                # numpy promotes a bool among numbers to 1.0/0.0; that corner is accepted
                a = np.array(value)
            except (ValueError, TypeError, OverflowError):
                raise _Bad(f"expected a rectangular array of {want}") from None
            if a.size == 0 and a.ndim == 1 and ndim > 1 and 0 in empty_shape:
                a = a.reshape(empty_shape)  # an empty (N, 3) array is [] on the wire
        elif isinstance(value, np.ndarray):
            a = value
        else:
            raise _Bad(f"expected an array of shape {_shape_str(shape)}, got {_type_name(value)}")
        if a.dtype.kind not in kinds and a.size:  # [] has no element type: any is fine
            raise _Bad(f"expected {want}, got elements of dtype {a.dtype}")
        if (a.shape != shape) if fixed else not _shape_fits(a.shape, shape):
            raise _Bad(f"expected shape {_shape_str(shape)}, got {a.shape}")
        if a is value or a.dtype is not dtype:
            a = np.array(a, dtype=dtype)  # never alias (and then freeze) a caller's array
        # A NaN or inf anywhere makes the sum non-finite, so a finite sum proves all
        # finite; only an overflowing sum of huge values takes the exact test.
        # Python's sum of floats is cheaper here than np.isfinite and never warns.
        # A flat list off the wire is summed as it is: no second list from the array.
        flat = value if type(value) is list and a.ndim == 1 else None
        finite = not is_float or math.isfinite(sum(a.ravel().tolist() if flat is None else flat))
        if not finite and not np.isfinite(a).all():
            where = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise _Bad(f"non-finite value {a[where]} at index {where}")
        if limit is not None and a.size and not float(np.abs(a).max()) <= limit:
            where = tuple(int(i) for i in np.argwhere(np.abs(a) > limit)[0])
            raise _Bad(f"magnitude must be <= {limit:g}, got {a[where]} at index {where}")
        a.setflags(write=False)
        return a

    return convert


def _shape_fits(got: tuple[int, ...], shape: tuple[int, ...]) -> bool:
    return len(got) == len(shape) and all(d in (-1, n) for d, n in zip(shape, got, strict=True))


_SCALAR_CONVERTERS: dict[Any, Callable[[_ScalarSpec | None], _Converter]] = {
    int: _int_converter,
    float: _float_converter,
    bool: _bool_converter,
    str: _str_converter,
    tuple[str, ...]: _str_tuple_converter,
}


# --------------------------------------------------------------------------- base + registry


class Message:
    """Base of every message kind; build kinds with the :func:`message` decorator."""

    # _wire: the wire form, made by from_arrays (a message built otherwise has none)
    __slots__ = ("_wire",)

    KIND: ClassVar[str]  # wire "kind", set by @message
    _CONVERTERS: ClassVar[tuple[tuple[str, _Converter], ...]]
    _FIELDS: ClassVar[tuple[tuple[str, bool], ...]]  # (name, is_array) in order
    _NAMES: ClassVar[frozenset[str]]
    _FLAT: ClassVar[tuple[tuple[str, int], ...]]  # the fixed-length 1-D float arrays: (name, length)
    _FLAT_NAMES: ClassVar[frozenset[str]]  # their names
    _FLAT_LIMIT: ClassVar[FloatArray | None]  # their elements' limits, joined (inf: none); None if none
    _FLAT_LEAST: ClassVar[float]  # the least of those limits
    _DEFAULTS: ClassVar[dict[str, Any]]  # the fields that may be absent on the wire, and their values

    stamp_ns: int  # every kind: source time [ns]
    seq: int  # every kind: per-sender sequence number

    def __post_init__(self) -> None:
        name = ""
        try:
            for name, convert in self._CONVERTERS:
                value = getattr(self, name)
                canonical = convert(value)
                if canonical is not value:
                    object.__setattr__(self, name, canonical)  # frozen: only here
        except _Bad as bad:
            raise MessageError(self.KIND, name, bad.reason) from None
        self.check()

    @classmethod
    def from_arrays(cls: type[M], **fields: Any) -> M:
        """Build a message from a producer's own float64 arrays, checking less.

        For 1 kHz publishers whose arrays come straight out of numpy (right
        dtype and shape by construction): skips the per-field conversion but
        still proves every float finite with one sum, so a NaN from the
        physics can never go out. Scalars are not checked; use the ordinary
        constructor for anything built from outside input. The wire form is
        made here too, from the lists the sum needs, so :func:`encode` only
        packs it.

        Raises:
            MessageError: a float field or array holds a non-finite value.
        """
        if cls._DEFAULTS and len(fields) != len(cls._FIELDS):
            fields = {**cls._DEFAULTS, **fields}
        msg = object.__new__(cls)
        total = 0.0
        wire: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": cls.KIND}
        for name, is_array in cls._FIELDS:
            value = fields[name]
            if is_array:
                items = value.tolist()
                wire[name] = items
                if value.dtype.kind == "f":
                    # Python's sum of the floats: a third of what numpy's costs on arrays this small.
                    total += sum(items) if value.ndim == 1 else sum(value.ravel().tolist())
            else:
                wire[name] = value
                if isinstance(value, float):  # np.float64 is a float too
                    total += value
            object.__setattr__(msg, name, value)
        if not math.isfinite(total):
            for name, is_array in cls._FIELDS:  # slow path: name the field
                value = fields[name]
                if (is_array and value.dtype.kind == "f" and not np.isfinite(value).all()) or (
                    isinstance(value, float) and not math.isfinite(value)
                ):
                    raise MessageError(cls.KIND, name, "non-finite value")
        object.__setattr__(msg, "_wire", wire)
        return msg

    def check(self) -> None:
        """Cross-field invariants of a kind; override and ``raise self.invalid(...)``.

        Runs after every field passed its own checks, both when a message is
        built in code and when it is decoded.
        """

    def invalid(self, field: str, reason: str) -> MessageError:
        """The error to raise from :meth:`check` for ``field``."""
        return MessageError(self.KIND, field, reason)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for name, is_array in self._FIELDS:
            mine, theirs = getattr(self, name), getattr(other, name)
            if is_array:
                if mine.dtype != theirs.dtype or not np.array_equal(mine, theirs):
                    return False
            elif mine != theirs:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays: unhashable


_KINDS: dict[str, type[Message]] = {}


@dataclass_transform(frozen_default=True, field_specifiers=(array, bool_array, scalar))
def message(kind: str) -> Callable[[type[M]], type[M]]:
    """Register a :class:`Message` subclass as wire kind ``kind``.

    Makes the class a frozen, slotted dataclass whose fields are checked on
    construction. The first two fields must be ``stamp_ns: int`` and ``seq: int``.
    Field types: int, float, bool, str, tuple[str, ...], and arrays declared as
    ``FloatArray = array(*shape)`` or ``BoolArray = bool_array(*shape)``.
    """
    if not _KIND_RE.fullmatch(kind):
        raise ValueError(f"message kind must match {_KIND_RE.pattern}, got {kind!r}")

    def register(cls: type[M]) -> type[M]:
        if kind in _KINDS:
            raise ValueError(f"message kind {kind!r} is already {_KINDS[kind].__qualname__}")
        if not issubclass(cls, Message) or cls is Message:
            raise TypeError(f"@message({kind!r}) needs a subclass of Message, got {cls!r}")
        # eq=False keeps Message.__eq__, which compares arrays by value
        dc = dataclasses.dataclass(frozen=True, slots=True, eq=False)(cls)
        hints = typing.get_type_hints(dc)
        fields = dataclasses.fields(typing.cast(Any, dc))
        if [(f.name, hints[f.name]) for f in fields[:2]] != [("stamp_ns", int), ("seq", int)]:
            raise TypeError(f"{kind}: the first fields must be stamp_ns: int, seq: int")
        converters = []
        for f in fields:
            if f.name in _RESERVED:
                raise TypeError(f"{kind}.{f.name}: reserved field name")
            converters.append((f.name, _converter_for(kind, f, hints[f.name])))
        dc.KIND = kind
        dc._CONVERTERS = tuple(converters)
        dc._FIELDS = tuple((f.name, isinstance(f.metadata.get(_SPEC), _ArraySpec)) for f in fields)
        dc._NAMES = frozenset(f.name for f in fields)
        dc._FLAT = tuple(
            (f.name, spec.shape[0])
            for f in fields
            if isinstance(spec := f.metadata.get(_SPEC), _ArraySpec)
            and spec.dtype is float
            and len(spec.shape) == 1
            and spec.shape[0] != -1
        )
        dc._FLAT_NAMES = frozenset(name for name, _ in dc._FLAT)
        limit_of = {f.name: f.metadata[_SPEC].limit for f in fields if f.name in dc._FLAT_NAMES}
        limits = [
            math.inf if limit_of[name] is None else limit_of[name] for name, n in dc._FLAT for _ in range(n)
        ]
        dc._FLAT_LIMIT = np.array(limits) if any(lim < math.inf for lim in limits) else None
        dc._FLAT_LEAST = min(limits, default=math.inf)
        for f in fields:
            if f.default_factory is not dataclasses.MISSING:
                raise TypeError(f"{kind}.{f.name}: a default must be a value, not a factory")
        dc._DEFAULTS = {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}
        _KINDS[kind] = dc
        return dc

    return register


def _converter_for(kind: str, f: dataclasses.Field[Any], hint: Any) -> _Converter:
    spec = f.metadata.get(_SPEC)
    if isinstance(spec, _ArraySpec):
        want = FloatArray if spec.dtype is float else BoolArray
        if hint != want:
            raise TypeError(f"{kind}.{f.name}: annotate as {want}, got {hint}")
        return _array_converter(spec)
    if hint in (FloatArray, BoolArray):
        raise TypeError(f"{kind}.{f.name}: declare arrays with array(...) or bool_array(...)")
    make = _SCALAR_CONVERTERS.get(hint)
    if make is None:
        raise TypeError(f"{kind}.{f.name}: unsupported field type {hint}")
    if isinstance(spec, _ScalarSpec):
        if spec.choices is not None and hint not in (int, str):
            raise TypeError(f"{kind}.{f.name}: choices= needs an int or str field")
        if spec.bounds is not None and hint not in (int, float):
            raise TypeError(f"{kind}.{f.name}: bounds= needs an int or float field")
    return make(spec if isinstance(spec, _ScalarSpec) else None)


def message_kinds() -> dict[str, type[Message]]:
    """Every registered kind, wire name -> class (a copy)."""
    return dict(_KINDS)


def field_shape(f: dataclasses.Field[Any]) -> tuple[int, ...]:
    """The declared shape of an array field of a kind (-1: any length); () for a scalar field."""
    spec = f.metadata.get(_SPEC)
    return spec.shape if isinstance(spec, _ArraySpec) else ()


def field_choices(f: dataclasses.Field[Any]) -> tuple[Any, ...] | None:
    """The values a scalar field of a kind may take (``scalar(choices=...)``); None: any."""
    spec = f.metadata.get(_SPEC)
    return spec.choices if isinstance(spec, _ScalarSpec) else None


# --------------------------------------------------------------------------- encode / decode


def encode(msg: Message) -> bytes:
    """Serialize a message to its msgpack wire form.

    Raises:
        TypeError: ``msg`` is not an instance of a registered kind.
    """
    cls = type(msg)
    if _KINDS.get(getattr(cls, "KIND", "")) is not cls:
        raise TypeError(f"not a registered message kind: {cls!r}")
    wire: dict[str, Any] | None = getattr(msg, "_wire", None)
    if wire is None:
        wire = {"v": SCHEMA_VERSION, "kind": cls.KIND}
        for name, is_array in cls._FIELDS:
            value = getattr(msg, name)
            wire[name] = value.tolist() if is_array else value
    return msgpack.packb(wire, use_bin_type=True)


@overload
def decode(data: bytes) -> Message: ...
@overload
def decode(data: bytes, expect: type[M]) -> M: ...


def decode(data: bytes, expect: type[Message] | None = None) -> Message:
    """Parse and check one wire message.

    Args:
        data: msgpack bytes as produced by :func:`encode`.
        expect: if given, the kind the message must be.

    Raises:
        MessageError: naming the field, for anything that does not fit the schema.
    """
    try:
        wire = msgpack.unpackb(data, raw=False)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        detail = str(exc) or type(exc).__name__
        raise MessageError("message", "payload", f"not msgpack ({detail})") from None
    if type(wire) is not dict:
        raise MessageError("message", "payload", f"expected a map, got {_type_name(wire)}")
    version = wire.pop("v", None)
    if type(version) is not int or version != SCHEMA_VERSION:
        got = "nothing" if version is None else repr(version)
        raise MessageError("message", "v", f"expected schema version {SCHEMA_VERSION}, got {got}")
    kind = wire.pop("kind", None)
    if type(kind) is not str:
        raise MessageError("message", "kind", f"expected a kind name, got {kind!r}")
    cls = _KINDS.get(kind)
    if cls is None:
        raise MessageError(kind, "kind", f"unknown kind {kind!r}")
    if expect is not None and cls is not expect:
        raise MessageError(kind, "kind", f"expected kind {expect.KIND!r}, got {kind!r}")
    if wire.keys() != cls._NAMES:
        for name, _ in cls._FIELDS:
            if name not in wire:
                if name not in cls._DEFAULTS:
                    raise MessageError(kind, name, "missing field")
                wire[name] = cls._DEFAULTS[name]
        extra = sorted(str(k) for k in wire if k not in cls._NAMES)
        if extra:
            raise MessageError(kind, extra[0], "unknown field")
    msg = object.__new__(cls)
    flat = _flat_floats(cls, wire, msg)
    name = ""
    try:
        for name, convert in cls._CONVERTERS:
            if name not in flat:
                object.__setattr__(msg, name, convert(wire[name]))
    except _Bad as bad:
        raise MessageError(kind, name, bad.reason) from None
    msg.check()
    return msg


def _flat_floats(cls: type[Message], wire: dict[str, Any], msg: Message) -> frozenset[str]:
    """Set ``cls``'s fixed-length 1-D float arrays on ``msg`` as views of one array; their names.

    The common case of a 1 kHz message (an ``ArmState`` has seven): when every
    such list on the wire has its length and holds only floats, their sum is
    finite and every element within its field's limit, one array, one sum, one
    limit test and one freeze serve them all, which is what seven converters
    would have made. Anything else (an int, a bool, a wrong length, a NaN,
    1e308 N) leaves them all to the converters, which say what is wrong.
    """
    fields = cls._FLAT
    if len(fields) < 2:
        return frozenset()
    joined: list[Any] = []
    for name, n in fields:
        value = wire[name]
        if type(value) is not list or len(value) != n:
            return frozenset()
        joined += value
    for x in joined:
        if type(x) is not float:
            return frozenset()
    if not math.isfinite(sum(joined)):
        return frozenset()
    a = np.array(joined)
    limit = cls._FLAT_LIMIT
    if limit is not None:
        # Every element within the least limit is within its own: two builtins on the
        # list, cheaper than numpy's element-wise test, which decides only the rest.
        least = cls._FLAT_LEAST
        if not (-least <= min(joined) and max(joined) <= least) and not (np.abs(a) <= limit).all():
            return frozenset()
    a.setflags(write=False)
    i = 0
    for name, n in fields:
        object.__setattr__(msg, name, a[i : i + n])  # frozen: only here
        i += n
    return cls._FLAT_NAMES


# --------------------------------------------------------------------------- kinds


# Physical plausibility of a quantity (``array(limit=...)``, ``scalar(bounds=...)``):
# orders of magnitude beyond anything a Franka or the cell produces (joints within
# +-3 rad and 2.6 rad/s, torques 87 Nm, a reach of 0.9 m, wrenches of tens of N), so
# that no real value comes near them, yet small enough that a window of a thousand
# such samples still sums to a finite float. A value beyond one has no meaning, as a
# NaN has none; operating limits are far tighter and are the receiver's.
ANGLE_LIMIT_RAD = 100.0  # a joint angle [rad]
RATE_LIMIT = 1e4  # a joint or Cartesian velocity [rad/s, m/s]
POSITION_LIMIT_M = 1e3  # a position in the cell, and the entries of a pose [m, -]
EFFORT_LIMIT = 1e6  # a force or torque, measured or commanded [N, Nm]
NS_RANGE = (0, 2**63 - 1)  # a time stamp or a sequence number: never negative
QUAT_NORM_TOL = 1e-3  # how far a frame quaternion's norm may be from 1 [-]


@message("arm_state")
class ArmState(Message):
    """One arm's state at one sim tick; names follow libfranka ``RobotState``."""

    stamp_ns: int = scalar(bounds=NS_RANGE)  # sim time of this tick [ns]
    seq: int = scalar(bounds=NS_RANGE)  # sim tick number (restarts from 0 with each epoch)
    arm: str  # arm name, e.g. "left"
    q_rad: FloatArray = array(7, limit=ANGLE_LIMIT_RAD)  # measured joint positions [rad]
    dq_rad_s: FloatArray = array(7, limit=RATE_LIMIT)  # measured joint velocities [rad/s]
    tau_J_Nm: FloatArray = array(7, limit=EFFORT_LIMIT)  # measured joint torques [Nm]
    # end-effector pose in the base/world frame, 4x4 homogeneous, COLUMN-MAJOR as in
    # libfranka: T = O_T_EE.reshape(4, 4, order="F"), position = O_T_EE[12:15] [m]
    O_T_EE: FloatArray = array(16, limit=POSITION_LIMIT_M)
    # EE twist [vx, vy, vz, wx, wy, wz], world [m/s, rad/s]
    O_dP_EE: FloatArray = array(6, limit=RATE_LIMIT)
    # estimated external wrench [fx, fy, fz, tx, ty, tz] world [N, Nm]; libfranka sign:
    # the wrench the robot exerts on the environment
    O_F_ext_hat_K: FloatArray = array(6, limit=EFFORT_LIMIT)
    # feed-forward wrench applied this tick, world [N, Nm]
    O_F_ff_K: FloatArray = array(6, limit=EFFORT_LIMIT)
    # share of recent ticks whose command was applied [0..1]
    control_command_success_rate: float = scalar(bounds=(0.0, 1.0))
    mp_id: int  # id of the MPCommand set-point in force (0 before any)
    grasping: bool  # gripper closed on an object
    wall_ns: int  # time.monotonic_ns() at publish, for latency [ns]
    # The sim process that made this sample: drawn once per sim start, never 0. A new
    # epoch (a restarted sim, whose seq starts again from 0) restarts its readers'
    # tick streams. 0: a sender that does not say (e.g. a recording made before it).
    epoch: int = scalar(bounds=NS_RANGE, default=0)


DETECTORS = ("cci", "fc", "dfdt", "cusum")  # ours (CEI + CCI), the paper's two baselines, CUSUM
# The one the clip-fixing skill acts on (CEI establishment + CCI detachment): the
# supervisor reads it, the sim's reflexes wait on it, the estimator logs it.
SKILL_DETECTOR = "cci"


@message("mp_command")
class MPCommand(Message):
    """A manipulation-primitive set-point for one arm's Cartesian impedance controller.

    Set-point, gains, velocity and force are expressed in an object frame whose
    pose in the world is carried in the message. Operating limits are checked by
    the sim; the schema only rejects values that have no meaning.
    """

    stamp_ns: int  # sender's time when the set-point was issued [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm the set-point is for
    commander: str  # id of the sending process
    mp_id: int  # id of this set-point, echoed in ArmState.mp_id
    mp_name: str  # primitive name, for logs, e.g. "approach"
    frame_pos_m: FloatArray = array(3)  # object frame origin in world [m]
    frame_quat_wxyz: FloatArray = array(4)  # object frame orientation in world (w, x, y, z)
    target_pos_m: FloatArray = array(3)  # hand position set-point in object frame [m]
    target_quat_wxyz: FloatArray = array(4)  # hand orientation set-point in object frame
    stiffness_n_m: FloatArray = array(3)  # translational stiffness per object axis [N/m]
    rot_stiffness_nm_rad: FloatArray = array(3)  # rotational stiffness per axis [Nm/rad]
    damping_ratio: float  # critical-damping ratio of the impedance [-]
    velocity_m_s: FloatArray = array(3)  # set-point velocity, object frame; target += v*dt [m/s]
    force_n: FloatArray = array(3)  # constant feed-forward force, object frame [N]
    profile: str = scalar(choices=PROFILES)  # time profile of the extra force along profile_axis
    profile_axis: int = scalar(bounds=(0, 2))  # object axis the profile acts on (0=x, 1=y, 2=z)
    profile_f_max_n: float  # profile force reached after profile_t_rise_s [N]
    profile_t_rise_s: float  # rise time of the profile [s]
    # A trigger arms the set-point instead of applying it: the sim switches to
    # it by itself at the first tick after the estimator's ``trigger_detector``
    # reports ``trigger_zeta`` for ``trigger_attempt`` (a reflex; see sim/reflex.py).
    trigger_detector: str = scalar(choices=("", *DETECTORS))  # "": apply at once
    trigger_attempt: int  # the clip-fixing iteration whose event fires it (-1 with no trigger)
    trigger_zeta: FloatArray = array(-1)  # the contact-state sequence that fires it, e.g. [0, 1]
    wall_ns: int  # time.monotonic_ns() at publish, for latency [ns]

    def check(self) -> None:
        if not self.trigger_detector:
            if self.trigger_zeta.size:
                raise self.invalid("trigger_zeta", "must be empty without a trigger_detector")
            return
        if not self.trigger_zeta.size or not np.isin(self.trigger_zeta, (0.0, 1.0)).all():
            raise self.invalid("trigger_zeta", "a trigger needs a sequence of 0 and 1, e.g. [0, 1]")


@message("gripper_command")
class GripperCommand(Message):
    """Open or close one arm's gripper."""

    stamp_ns: int  # sender's time [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm whose gripper to drive
    commander: str  # id of the sending process
    grasp: bool  # True: close and hold, False: open


@message("setpoint_renewal")
class SetpointRenewal(Message):
    """A commander still stands by the set-points it sent to one arm (see ``sim.safety``).

    A pushing set-point whose commander is not heard from for the sim's
    validity expires into a hold; a running commander renews while it waits.
    """

    stamp_ns: int  # the newest sim time the commander has seen [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm whose set-points are renewed
    commander: str  # id of the sending process
    wall_ns: int  # time.monotonic_ns() at publish [ns]


@message("clip_truth")
class ClipTruth(Message):
    """Ground-truth contact state of the cable with every clip; evaluation only.

    The sim sends one per window of ticks (``--truth-hz``, every tick at 1000):
    a contact seen in any tick of the window counts, ``force_n`` is the
    window's largest (``resist_y_n`` too: the force the experiments' truth
    peaks on), ``in_pocket`` is the state at its last tick.
    """

    stamp_ns: int  # sim time of the window's last tick [ns]
    seq: int  # sim tick number of the window's last tick
    clips: tuple[str, ...]  # clip names; every array below has one entry per clip
    touching_opening: BoolArray = bool_array(-1)  # cable touches the clip's compliant fingers
    touching_base: BoolArray = bool_array(-1)  # cable touches the base below the opening
    in_pocket: BoolArray = bool_array(-1)  # cable is inside the clip pocket
    at_rear_wall: BoolArray = bool_array(-1)  # cable touches the pocket's rear wall
    force_n: FloatArray = array(-1, limit=EFFORT_LIMIT)  # contact force magnitude cable <-> clip [N]
    # that force on the cable along -y of the clip's frame [N]
    resist_y_n: FloatArray = array(-1, limit=EFFORT_LIMIT)

    def check(self) -> None:
        n = len(self.clips)
        for name in (
            "touching_opening",
            "touching_base",
            "in_pocket",
            "at_rear_wall",
            "force_n",
            "resist_y_n",
        ):
            length = len(getattr(self, name))
            if length != n:
                raise self.invalid(name, f"expected {n} entries (one per clip), got {length}")


@message("sim_status")
class SimStatus(Message):
    """Something the sim wants a human or the supervisor to know, e.g. a rejected command."""

    stamp_ns: int  # sim time [ns]
    seq: int  # per-sim sequence number
    level: str = scalar(choices=STATUS_LEVELS)  # severity
    code: str  # machine-readable reason, e.g. "command_rejected", "commander_lost", "holding"
    arm: str  # arm concerned ("" if none)
    field: str  # offending message field, e.g. "stiffness_n_m" ("" if none)
    message: str  # human-readable detail
    mp_id: int  # the set-point concerned, e.g. a refused or a reflex-fired one (0 if none)
    wall_ns: int  # time.monotonic_ns() when it happened, e.g. when a reflex was applied [ns]


# --------------------------------------------------------------------------- estimator

MP_PHASES = ("other", "contact", "pause", "insertion")


@message("mp_context")
class MPContext(Message):
    """What the supervisor is doing, so the estimator knows how to read the forces.

    Published before the set-points of an MP are sent; keyed by ``mp_id``, which
    the sim echoes in every ``ArmState`` while that set-point is in force.
    """

    stamp_ns: int  # supervisor time [ns]
    seq: int  # per-supervisor sequence number
    commander: str  # the supervisor's id
    mp_id: int  # set-point id the arms will report while this MP runs
    mp_name: str  # "approach", "stretch", "contact", "pause", "insertion", "fixed", ...
    attempt: int  # clip-fixing iteration id; the contact-state sequence restarts when it changes
    fixture: str  # active fixture, e.g. "P2"
    frame_pos_m: FloatArray = array(3, limit=POSITION_LIMIT_M)  # active object frame origin in world [m]
    # active object frame orientation (y: insertion axis); a unit quaternion within
    # QUAT_NORM_TOL, as the estimator reads its axis without normalising it
    frame_quat_wxyz: FloatArray = array(4)
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        norm = math.sqrt(sum(x * x for x in self.frame_quat_wxyz.tolist()))
        if not abs(norm - 1.0) <= QUAT_NORM_TOL:
            raise self.invalid("frame_quat_wxyz", f"expected a unit quaternion, got norm {norm:g}")


@message("indicators")
class Indicators(Message):
    """The estimator's per-tick output: forces, indicators and every detector's state."""

    stamp_ns: int  # sim time of the tick [ns]
    seq: int  # sim tick number
    mp_id: int  # set-point in force at this tick
    attempt: int  # clip-fixing iteration
    phase: str = scalar(choices=MP_PHASES)  # how the estimator reads this tick
    f_c_raw_n: float  # both arms' O_F_ext_hat_K along the insertion axis, summed [N]
    f_c_n: float  # the same after the causal Bartlett window [N]
    f_push_n: float  # both arms' applied feed-forward along the insertion axis [N]
    rho_e: float  # CEI f_c / f_push; in the contact MP f_c counts from its first tick (0 if f_push ~0) [-]
    rho_c: float  # CCI d f_c / d f_push over the stride (0 when not valid) [-]
    rho_c_valid: bool  # d f_push over the stride was large enough to divide by
    mu: float  # cumulative mean of rho_c up to the previous valid sample [-]
    sigma: float  # cumulative standard deviation of rho_c, likewise [-]
    dfdt_n_s: float  # d f_c / dt over the stride (the rate baseline's signal) [N/s]
    state_cci: int  # contact state by CEI + CCI (ours), 0 or 1
    state_fc: int  # by the constant force threshold F_c
    state_dfdt: int  # by d f_c / dt under the z-score test
    state_cusum: int  # by two-sided CUSUM on rho_c
    source_wall_ns: int  # ArmState.wall_ns of the later arm sample of this tick [ns]
    wall_ns: int  # time.monotonic_ns() at publish [ns]


@message("contact_event")
class ContactEvent(Message):
    """A transition of one detector's contact state, with the sequence so far."""

    stamp_ns: int  # sim time of the tick where the transition was detected [ns]
    seq: int  # per-estimator event number (the tick is in stamp_ns)
    mp_id: int  # set-point in force
    attempt: int  # clip-fixing iteration
    fixture: str  # active fixture
    detector: str = scalar(choices=DETECTORS)  # which detector changed state
    state: int = scalar(bounds=(0, 1))  # the new state
    zeta: FloatArray = array(-1)  # contact-state sequence of this attempt, e.g. [0, 1, 0]
    zeta_t_s: FloatArray = array(-1)  # sim time of each entry of zeta [s]
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        if len(self.zeta) != len(self.zeta_t_s):
            raise self.invalid("zeta_t_s", f"expected {len(self.zeta)} entries, got {len(self.zeta_t_s)}")


@message("estimator_status")
class EstimatorStatus(Message):
    """Health counters of the estimator; it keeps running through all of these."""

    stamp_ns: int  # sim time of the last processed tick [ns]
    seq: int  # per-estimator sequence number
    ticks: int  # ticks processed
    gaps: int  # ticks missing from the arms' sequence numbers
    stale: int  # ticks dropped: no MP context for their mp_id in time, or too old
    bad_samples: int  # samples skipped: non-finite, malformed or of the wrong arm/kind
    unmatched: int  # ticks for which only one arm's sample arrived
    core_p99_us: float  # core cost per sample over the last status period, 99th percentile [us]
    message: str  # human-readable summary
    # tick-stream restarts: a new sim epoch, or a seq far behind or ahead of the stream's
    restarts: int = 0
    nonfinite: int = 0  # times the core met a non-finite value and reset itself
    duplicates: int = 0  # second samples of one arm and tick, skipped
    # samples held aside as not of the stream (another epoch, or a seq past the
    # stream's bounds, e.g. forged) and never taken
    outliers: int = 0


# --------------------------------------------------------------------------- lock-step clock

# ClockAck.role: who follows the sim's lock-step clock (``clipfix-sim --follow``). A
# commander's role is also the ``commander`` field of its commands, which the sim
# counts against the ack's ``sent``. The vision stub is waited for only at the
# ticks the sim publishes a true shape at; the others at every tick.
CLOCK_ROLES = ("supervisor", "commander", "vision")
VISION_CLOCK_ROLE = "vision"


@message("clock_ack")
class ClockAck(Message):
    """A follower of the sim's lock-step clock is done with a tick: the sim may go on past it.

    The sim, after publishing a tick, waits until every follower's ack covers
    it and it has received the ``sent`` messages the ack counts, so whatever a
    follower sent while it held the tick takes effect at the next tick, on any
    machine (``common.clock``).
    """

    stamp_ns: int  # sim time of tick ``seq`` (vision: of the true shape ``seq``) [ns]
    # The newest tick the follower is done with: the one it took and acted on, or a later
    # one it has no use for (the sim need not wait for it there). Vision: a sim shape's seq.
    seq: int
    role: str = scalar(choices=CLOCK_ROLES)  # the follower
    # Messages this follower published so far that their reader must have before the next
    # tick: a commander's MPCommand and GripperCommand to the sim, the vision's frames.
    sent: int = scalar(bounds=(0, 2**63 - 1))
    wall_ns: int  # time.monotonic_ns() at publish [ns]


# --------------------------------------------------------------------------- shape and supervision

SHAPE_SOURCES = ("sim", "vision")  # CableShape.source: ground truth, or the vision stub's estimate
SUPERVISOR_STATES = ("starting", "tracking", "fixing", "done", "failed", "aborted")
SUPERVISOR_MODES = ("estimation", "baseline")  # with the contact estimator, or the paper's prior skill


@message("cable_shape")
class CableShape(Message):
    """The cable as an ordered list of points, from its free tail to the master's end."""

    stamp_ns: int  # sim time the shape was observed at [ns]
    seq: int  # per-sender sequence number
    source: str = scalar(choices=SHAPE_SOURCES)  # "sim" (truth) or "vision" (noisy, late)
    points_m: FloatArray = array(-1, limit=POSITION_LIMIT_M)  # (N * 3,) x, y, z of each point, world [m]
    noise_m: float  # standard deviation of the noise added per coordinate [m]
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        if len(self.points_m) % 3 or len(self.points_m) < 6:
            n = len(self.points_m)
            raise self.invalid("points_m", f"expected x, y, z of 2 or more points, got {n} values")

    @property
    def points(self) -> FloatArray:
        """(N, 3) view of ``points_m``."""
        return self.points_m.reshape(-1, 3)


@message("supervisor_status")
class SupervisorStatus(Message):
    """Where the supervisor is on its route: published on every change, and on request."""

    stamp_ns: int  # sim time [ns]
    seq: int  # per-supervisor sequence number
    state: str = scalar(choices=SUPERVISOR_STATES)  # what it is doing
    mode: str = scalar(choices=SUPERVISOR_MODES)  # with estimation, or the baseline skill
    fixture: str  # fixture at work ("" before the first)
    fixture_index: int  # 0-based position of that fixture on the route
    fixtures_total: int  # fixtures on the route
    mp: str  # primitive in force, e.g. "insertion"
    iteration: int  # clip-fixing iteration at this fixture (1-based; 0 while tracking)
    zeta: FloatArray = array(-1)  # contact-state sequence of this iteration so far
    height_m: float  # sampled hand height x_h^z of this iteration [m]
    F_push_n: float  # sampled final insertion push of this iteration [N]
    message: str  # human-readable detail, e.g. the last fixture's outcome
    wall_ns: int  # time.monotonic_ns() at publish [ns]


# --------------------------------------------------------------------------- size caps

# The largest payload a receiver decodes, per kind [bytes]: checked on the raw bytes
# before msgpack or numpy look at them (``common.bus``), so a 10 MB array costs a
# length test, not a conversion on a network thread. Each is a wide margin over the
# largest real message of its kind (an ArmState is 0.7 KB, a ContactEvent of a long
# attempt ~2 KB, the sim's cable shape of 33 points 1 KB, a truth window of 16 clips
# ~1 KB), and
# well under what a bug or an attacker would need to hurt.
MAX_PAYLOAD_BYTES: dict[str, int] = {
    "arm_state": 4 * 1024,
    "mp_command": 16 * 1024,
    "gripper_command": 1024,
    "setpoint_renewal": 1024,
    "clip_truth": 64 * 1024,
    "sim_status": 16 * 1024,
    "mp_context": 4 * 1024,
    "indicators": 4 * 1024,
    "contact_event": 64 * 1024,
    "estimator_status": 16 * 1024,
    "clock_ack": 1024,
    "cable_shape": 256 * 1024,
    "supervisor_status": 16 * 1024,
}
# A reader that takes any kind (``expect=None``): the largest cap of them all.
MAX_ANY_PAYLOAD_BYTES = max(MAX_PAYLOAD_BYTES.values())


def max_payload_bytes(expect: type[Message] | None = None) -> int:
    """The size cap of ``expect``'s payloads [bytes]; of any kind's with None."""
    if expect is None:
        return MAX_ANY_PAYLOAD_BYTES
    return MAX_PAYLOAD_BYTES.get(expect.KIND, MAX_ANY_PAYLOAD_BYTES)
