"""A lock-step follower's side of the clock: its token, and acks that carry what it counted."""

from __future__ import annotations

import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.clock import ClockFollower
from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.messages import ClockAck

KEYS = Keys("unit")


def test_acks_carry_the_tick_and_every_message_counted_before_them() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as bus, InMemoryBus(network) as sim:
        acks: list[ClockAck] = []
        sim.subscribe(KEYS.clock_ack("commander"), acks.append, expect=ClockAck)
        clock = ClockFollower(bus, KEYS, "commander")
        clock.ack(1, 1_000_000)
        clock.count()
        clock.count(2)
        clock.ack(2, 2_000_000)
        assert clock.sent == 3
        assert [(a.seq, a.stamp_ns, a.role, a.sent) for a in acks] == [
            (1, 1_000_000, "commander", 0),
            (2, 2_000_000, "commander", 3),
        ]


def test_the_token_is_up_from_construction_until_close() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as bus, InMemoryBus(network) as sim:
        token = KEYS.alive("clock", "vision")
        assert sim.alive_now(token) == set()
        clock = ClockFollower(bus, KEYS, "vision")
        assert sim.alive_now(token) == {token}
        clock.close()
        assert sim.alive_now(token) == set()


@pytest.mark.parametrize("role", ["sim", "Supervisor", ""])
def test_a_role_the_clock_does_not_know_is_refused(role: str) -> None:
    with InMemoryBus() as bus, pytest.raises(ConfigError, match="role"):
        ClockFollower(bus, KEYS, role)


@pytest.mark.parametrize("n", [-1, 1.0])
def test_a_count_that_is_not_a_whole_number_of_messages_is_refused(n: object) -> None:
    with InMemoryBus() as bus:
        clock = ClockFollower(bus, KEYS, "supervisor")
        with pytest.raises(ConfigError, match="n"):
            clock.count(n)  # type: ignore[arg-type]
