"""Property tests of common.wire.messages' decoder, for every message kind (hypothesis).

Valid messages are drawn from each kind's own schema (field types, shapes,
choices, bounds, limits), so a kind added later is covered without a line
here. The properties: a valid message survives encode/decode unchanged; and
whatever arrives (random bytes, random msgpack maps, a valid message with one
field replaced by anything or dropped), ``decode`` either returns a message
that itself round-trips or raises ``MessageError``, never anything else.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

import msgpack  # only to forge payloads; the project encodes via common.wire.messages
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from common.errors import MessageError
from common.wire import messages
from common.wire.messages import Message, decode, encode, message_kinds

# No deadline: the tests must hold on a loaded machine; hypothesis's own
# timing health check likewise says nothing about the decoder.
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow], max_examples=60)
KINDS = {k: cls for k, cls in message_kinds().items() if cls.__module__ == messages.__name__}
INT_MIN, INT_MAX = -(2**63), 2**64 - 1  # what msgpack carries
MAX_LEN = 5  # longest variable-length field drawn

# Fields whose valid values a kind's check() narrows beyond what the field spec says.
_unit = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: math.fsum(x * x for x in q) > 0.01)
OVERRIDES: dict[tuple[str, str], st.SearchStrategy[Any]] = {
    ("mp_context", "frame_quat_wxyz"): _unit.map(
        lambda q: np.array(q) / math.sqrt(math.fsum(x * x for x in q))
    ),
    ("mp_command", "trigger_zeta"): st.lists(st.sampled_from([0.0, 1.0]), max_size=3).map(np.array),
    ("cable_shape", "points_m"): st.integers(2, MAX_LEN).flatmap(
        lambda n: st.lists(st.floats(-10.0, 10.0), min_size=3 * n, max_size=3 * n).map(np.array)
    ),
}


def _float(lo: float = -math.inf, hi: float = math.inf) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _field(kind: str, f: dataclasses.Field[Any], hint: Any, n: int) -> st.SearchStrategy[Any]:
    """A valid value of one field; ``n`` is the length of every variable dimension."""
    if (kind, f.name) in OVERRIDES:
        return OVERRIDES[(kind, f.name)]
    spec = f.metadata.get(messages._SPEC)
    if isinstance(spec, messages._ArraySpec):
        shape = tuple(n if d == -1 else d for d in spec.shape)
        size = math.prod(shape)
        if spec.dtype is bool:
            elements: st.SearchStrategy[Any] = st.booleans()
        else:
            limit = math.inf if spec.limit is None else spec.limit
            elements = _float(-limit, limit)
        return st.lists(elements, min_size=size, max_size=size).map(lambda xs: np.array(xs).reshape(shape))
    choices = spec.choices if isinstance(spec, messages._ScalarSpec) else None
    bounds = spec.bounds if isinstance(spec, messages._ScalarSpec) else None
    if choices is not None:
        return st.sampled_from(choices)
    if hint is int:
        lo, hi = (INT_MIN, INT_MAX) if bounds is None else (int(bounds[0]), int(bounds[1]))
        return st.integers(lo, hi)
    if hint is float:
        return _float() if bounds is None else _float(bounds[0], bounds[1])
    if hint is bool:
        return st.booleans()
    if hint is str:
        return st.text(max_size=12)
    if hint == tuple[str, ...]:
        return st.lists(st.text(max_size=8), min_size=n, max_size=n).map(tuple)
    raise AssertionError(f"{kind}.{f.name}: no strategy for {hint}")


@st.composite
def valid_message(draw: st.DrawFn, cls: type[Message]) -> Message:
    hints = typing.get_type_hints(cls)
    n = draw(st.integers(0, MAX_LEN))
    values = {
        f.name: draw(_field(cls.KIND, f, hints[f.name], n)) for f in dataclasses.fields(typing.cast(Any, cls))
    }
    try:
        return cls(**values)
    except MessageError:
        # a cross-field rule no spec says (e.g. a trigger needs a sequence): not a valid draw
        assume(False)
        raise  # unreachable: assume(False) rejects the draw


# Anything msgpack can carry, nested.
_leaf = (
    st.none()
    | st.booleans()
    | st.integers(INT_MIN, INT_MAX)
    | st.floats()  # NaN and inf included
    | st.text(max_size=10)
    | st.binary(max_size=10)
)
anything = st.recursive(
    _leaf,
    lambda inner: (
        st.lists(inner, max_size=6)
        | st.dictionaries(st.text(max_size=6) | st.integers(INT_MIN, INT_MAX), inner, max_size=4)
    ),
    max_leaves=30,
)


def assert_decodes_or_refuses(data: bytes) -> None:
    """decode either refuses with MessageError or returns a message that round-trips."""
    try:
        msg = decode(data)
    except MessageError:
        return
    assert decode(encode(msg)) == msg


def wire_of(msg: Message) -> dict[str, Any]:
    wire: dict[str, Any] = msgpack.unpackb(encode(msg))
    return wire


@pytest.mark.parametrize("kind", sorted(KINDS))
@SETTINGS
@given(data=st.data())
def test_every_valid_message_of_every_kind_survives_encode_and_decode(kind: str, data: st.DataObject) -> None:
    msg = data.draw(valid_message(KINDS[kind]))
    back = decode(encode(msg), KINDS[kind])
    assert back == msg


@SETTINGS
@given(payload=st.binary(max_size=200))
def test_arbitrary_bytes_are_refused_with_a_message_error_or_decode(payload: bytes) -> None:
    assert_decodes_or_refuses(payload)


@SETTINGS
@given(
    kind=st.sampled_from(sorted(KINDS)), fields=st.dictionaries(st.text(max_size=12), anything, max_size=8)
)
def test_an_arbitrary_map_of_a_known_kind_is_refused_with_a_message_error(
    kind: str, fields: dict[str, Any]
) -> None:
    wire = {**fields, "v": messages.SCHEMA_VERSION, "kind": kind}
    assert_decodes_or_refuses(msgpack.packb(wire))


@SETTINGS
@given(wire=anything)
def test_arbitrary_msgpack_is_refused_with_a_message_error(wire: Any) -> None:
    assert_decodes_or_refuses(msgpack.packb(wire))


@pytest.mark.parametrize("kind", sorted(KINDS))
@SETTINGS
@given(data=st.data(), junk=anything)
def test_a_valid_message_with_one_field_replaced_by_anything_decodes_or_is_refused(
    kind: str, data: st.DataObject, junk: Any
) -> None:
    wire = wire_of(data.draw(valid_message(KINDS[kind])))
    name = data.draw(st.sampled_from(sorted(wire)))
    wire[name] = junk
    assert_decodes_or_refuses(msgpack.packb(wire))


@pytest.mark.parametrize("kind", sorted(KINDS))
@SETTINGS
@given(data=st.data())
def test_a_valid_message_with_one_field_dropped_decodes_or_is_refused(kind: str, data: st.DataObject) -> None:
    wire = wire_of(data.draw(valid_message(KINDS[kind])))
    del wire[data.draw(st.sampled_from(sorted(wire)))]
    assert_decodes_or_refuses(msgpack.packb(wire))
