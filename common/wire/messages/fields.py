"""Field declarations of a message kind (``array``, ``bool_array``, ``scalar``) and their converters."""

import dataclasses
import math
from collections.abc import Callable, Collection
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_SPEC = "clipfix.spec"  # key of our entry in dataclasses.field(metadata=...)
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry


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
    # A vocabulary member is its string: kept as that plain string, as the wire spells it
    spec = _ScalarSpec(None if choices is None else tuple(_plain(c) for c in choices), bounds)
    return dataclasses.field(default=default, metadata={_SPEC: spec})


def _plain(value: Any) -> Any:
    """A ``StrEnum`` member as its plain ``str`` value; anything else unchanged."""
    return value.value if isinstance(value, StrEnum) else value


def _check_shape(shape: tuple[int, ...]) -> tuple[int, ...]:
    if not shape or any(type(d) is not int or (d < 1 and d != -1) for d in shape):
        raise TypeError(f"array shape must be ints >= 1 or -1, got {shape}")
    return shape


def _shape_str(shape: tuple[int, ...]) -> str:
    dims = ["N" if d == -1 else str(d) for d in shape]
    return f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"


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
            if not isinstance(value, StrEnum):  # a vocabulary member travels as its value
                raise _Bad(f"expected str, got {_type_name(value)}")
            value = value.value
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
