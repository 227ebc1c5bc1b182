"""common.bus against floods and huge payloads: size caps before decoding, inboxes that drop their oldest."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import common.bus.base
from common.bus import BusConfig, InMemoryBus, InMemoryNetwork, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import (
    MAX_ANY_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    ArmState,
    CableShape,
    SimStatus,
    encode,
    max_payload_bytes,
    message_kinds,
)
from services.launch.processes import free_port
from tests.unit.test_bus import arm_state, status, wait_until

KEYS = Keys("limits")
TEN_MB = 10 * 1024 * 1024
FLOOD = 2000  # samples put into a small inbox nobody reads


def huge_arm_state() -> bytes:
    wire = msgpack.unpackb(encode(arm_state(1)))
    wire["q_rad"] = [0.0] * (TEN_MB // 9)
    return msgpack.packb(wire)


@pytest.fixture
def pair() -> Iterator[tuple[InMemoryBus, InMemoryBus]]:
    shared = InMemoryNetwork()
    with InMemoryBus(shared) as sender, InMemoryBus(shared) as receiver:
        yield sender, receiver


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[ZenohBus, ZenohBus]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ZenohBus(BusConfig(listen=(endpoint,))) as hub, ZenohBus(BusConfig(connect=(endpoint,))) as peer:
        yield hub, peer


def test_every_kind_has_a_size_cap_well_above_its_real_messages() -> None:
    # The wire's own kinds (other test modules register kinds of their own).
    wire = {k for k, cls in message_kinds().items() if cls.__module__ == "common.wire.messages"}
    assert set(MAX_PAYLOAD_BYTES) == wire
    assert len(encode(arm_state(1))) * 3 < max_payload_bytes(ArmState)
    shape = CableShape(  # a long cable: 200 points
        stamp_ns=0, seq=0, source="sim", points_m=np.zeros(600), noise_m=0.0, wall_ns=0
    )
    assert len(encode(shape)) * 20 < max_payload_bytes(CableShape)
    assert max_payload_bytes(None) == MAX_ANY_PAYLOAD_BYTES < TEN_MB


def test_a_payload_over_its_cap_is_refused_unread_and_counted(pair, monkeypatch) -> None:
    sender, receiver = pair
    decoded: list[bytes] = []
    real_decode = common.bus.base.decode

    def spy(data: bytes, *args: object) -> object:
        decoded.append(data)
        return real_decode(data, *args)

    monkeypatch.setattr(common.bus.base, "decode", spy)
    got: list[ArmState] = []
    receiver.subscribe(KEYS.arm_state("left"), got.append, expect=ArmState)

    sender.put_raw(KEYS.arm_state("left"), huge_arm_state())
    assert got == [] and decoded == []  # msgpack and numpy never saw it
    assert receiver.decode_errors == 1 and receiver.oversized == 1

    sender.publisher(KEYS.arm_state("left")).put(arm_state(2))  # control: a real one is decoded
    assert [m.seq for m in got] == [2] and len(decoded) == 1


def test_a_flood_of_bad_payloads_is_logged_a_few_times_not_once_each(pair, caplog) -> None:
    sender, receiver = pair
    receiver.subscribe(KEYS.sim_status(), lambda m: None, expect=SimStatus)
    with caplog.at_level(logging.WARNING, logger="common.bus"):
        for _ in range(1000):
            sender.put_raw(KEYS.sim_status(), b"junk")
    assert receiver.decode_errors == 1000
    lines = [r for r in caplog.records if KEYS.sim_status() in r.getMessage()]
    assert 1 <= len(lines) <= 2


def test_a_full_in_memory_ring_drops_its_oldest_and_counts_them(pair) -> None:
    sender, receiver = pair
    inbox = receiver.queue(KEYS.sim_status(), maxlen=4, keep_latest=True, expect=SimStatus)
    pub = sender.publisher(KEYS.sim_status())
    for i in range(10):
        pub.put(status(f"s{i}"))
    assert [m.code for m in inbox.drain()] == ["s6", "s7", "s8", "s9"]
    assert inbox.dropped == 6


def test_a_flooded_zenoh_ring_never_holds_up_the_link_and_counts_what_it_dropped(zenoh_pair) -> None:
    hub, peer = zenoh_pair
    flooded = peer.queue(KEYS.arm_command("left"), maxlen=4, keep_latest=True)  # nobody reads it
    other = peer.queue(KEYS.sim_status(), maxlen=4, keep_latest=True, expect=SimStatus)
    pub = hub.publisher(KEYS.arm_command("left"), drop=False)  # a sender that would block
    assert wait_until(lambda: pub.matching)
    for seq in range(FLOOD):
        pub.put(arm_state(seq))
    hub.publisher(KEYS.sim_status(), drop=False).put(status("after the flood"))

    got = other.recv(timeout_s=5.0)
    assert got is not None and got.code == "after the flood"  # the link went on
    assert wait_until(lambda: flooded.dropped == FLOOD - 4)
    assert len(flooded.drain()) == 4


def test_a_zenoh_ring_recv_wakes_on_arrival(zenoh_pair) -> None:
    hub, peer = zenoh_pair
    inbox = peer.queue(KEYS.sim_status(), maxlen=2, keep_latest=True, expect=SimStatus)
    pub = hub.publisher(KEYS.sim_status())
    assert wait_until(lambda: pub.matching)
    assert inbox.recv(timeout_s=0.01) is None
    pub.put(status("x"))
    got = inbox.recv(timeout_s=5.0)
    assert got is not None and got.code == "x" and inbox.dropped == 0


KIND_BY_NAME = message_kinds()


@settings(max_examples=30, deadline=None)
@given(
    kind=st.sampled_from(sorted(KIND_BY_NAME)),
    extra=st.integers(1, 512),
    fill=st.binary(min_size=1, max_size=16),
)
def test_any_payload_over_its_kind_s_cap_is_refused_unread(kind: str, extra: int, fill: bytes) -> None:
    cls = KIND_BY_NAME[kind]
    payload = (fill * (max_payload_bytes(cls) // len(fill) + extra))[: max_payload_bytes(cls) + extra]
    with InMemoryBus() as bus:
        got: list[object] = []
        bus.subscribe(KEYS.sim_status(), got.append, expect=cls)
        bus.put_raw(KEYS.sim_status(), payload)
        assert got == [] and bus.decode_errors == bus.oversized == 1
