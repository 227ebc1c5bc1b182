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
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar, dataclass_transform, overload

import msgpack
import numpy as np

from common.errors import MessageError
from common.wire.messages.fields import (
    _SCALAR_CONVERTERS,
    _SPEC,
    BoolArray,
    FloatArray,
    _array_converter,
    _ArraySpec,
    _Bad,
    _Converter,
    _ScalarSpec,
    _type_name,
    array,
    bool_array,
    scalar,
)

SCHEMA_VERSION = 1

M = TypeVar("M", bound="Message")

_KIND_RE = re.compile(r"[a-z][a-z0-9_]*")
_RESERVED = frozenset({"v", "kind", "KIND", "check", "invalid"})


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
