"""common.wire.vocabulary on the wire: a member is its string, in msgpack and in every message kind."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np

from common.wire import messages
from common.wire.messages import ContactEvent, decode, encode
from common.wire.vocabulary import ARMS, DETECTORS, Arm, Detector, Role, RunState, StatusLevel, TickPhase


def test_msgpack_packs_a_member_as_its_plain_string() -> None:
    for member in (Arm.LEFT, Detector.CUSUM, StatusLevel.WARN, Role.SIM, TickPhase.INSERTION):
        assert msgpack.packb(member) == msgpack.packb(member.value)
        assert type(msgpack.unpackb(msgpack.packb(member))) is str


def test_the_wire_constants_are_the_vocabularys_in_its_order() -> None:
    assert messages.DETECTORS == DETECTORS == ("cci", "fc", "dfdt", "cusum")
    assert messages.MP_PHASES == tuple(TickPhase) == ("other", "contact", "pause", "insertion")
    assert messages.STATUS_LEVELS == tuple(StatusLevel) == ("info", "warn", "error")
    states = ("starting", "tracking", "fixing", "done", "failed", "aborted")
    assert messages.SUPERVISOR_STATES == tuple(RunState) == states
    assert messages.CLOCK_ROLES == ("supervisor", "commander", "vision")
    assert messages.SKILL_DETECTOR == "cci" and ARMS == ("left", "right")


def test_the_wire_constants_are_plain_strings_so_what_quotes_them_reads_as_before() -> None:
    wire_words = (messages.DETECTORS, messages.MP_PHASES, messages.STATUS_LEVELS, messages.SUPERVISOR_STATES)
    for words in (*wire_words, messages.CLOCK_ROLES):
        assert all(type(w) is str for w in words)
        assert "<" not in repr(words)
    assert type(messages.SKILL_DETECTOR) is str and type(messages.VISION_CLOCK_ROLE) is str


def test_a_kinds_choices_are_plain_strings_so_its_errors_read_as_before() -> None:
    field = {f.name: f for f in dataclasses.fields(ContactEvent)}["detector"]
    choices = messages.field_choices(field)
    assert choices == DETECTORS
    assert choices is not None and all(type(c) is str for c in choices)


def test_a_member_given_to_a_kind_is_stored_and_sent_as_its_string() -> None:
    def event(detector: str) -> ContactEvent:
        return ContactEvent(
            stamp_ns=5_000_000,
            seq=5,
            mp_id=3,
            attempt=1,
            fixture="c1",
            detector=detector,
            state=1,
            zeta=np.array([0.0, 1.0]),
            zeta_t_s=np.array([0.1, 0.2]),
            wall_ns=7,
        )

    with_member, with_string = event(Detector.DFDT), event("dfdt")
    assert type(with_member.detector) is str
    assert with_member == with_string and encode(with_member) == encode(with_string)
    assert decode(encode(with_member), ContactEvent) == with_string
