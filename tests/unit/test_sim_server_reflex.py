"""The sim loop's order within a tick: a contact event fires its reflex before the tick's
commands are taken, and a commander's own switch in the same tick still wins. The sim takes
the events of the detectors a reflex waits on, and no others."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from common.bus import InMemoryBus, InMemoryNetwork, Publisher
from common.primitives import FixtureFrame, SkillParams, set_points
from common.setpoints import armed
from common.wire.keys import Keys
from common.wire.messages import ContactEvent, SimStatus
from services.sim.server import SimServer
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import Scene

SCENE = Scene().at_fixture("P1")
KEYS = Keys("unit")
COMMANDER = "unit-test"
ARMS = ("left", "right")
# (server, commander bus, its command publishers by arm, frame, skill parameters, status heard)
ReflexCell = tuple[SimServer, InMemoryBus, dict[str, Publisher], FixtureFrame, SkillParams, list[SimStatus]]


def contact_event(attempt: int, zeta: list[int], detector: str = "cci") -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=0, mp_id=0, attempt=attempt, fixture="P1", detector=detector, state=zeta[-1],
        zeta=np.array(zeta, float), zeta_t_s=np.zeros(len(zeta)), wall_ns=time.monotonic_ns(),
    )  # fmt: skip


@pytest.fixture
def cell() -> Iterator[ReflexCell]:
    """A sim server on an in-memory bus, a commander's bus beside it, the contact MP in force
    and the pause armed on cci attempt 2, ζ = [0, 1]."""
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        server = SimServer(CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False)
        status: list[SimStatus] = []
        bus.subscribe(KEYS.sim_status(), status.append, expect=SimStatus)
        pos, quat = SCENE.design_frame("P1")
        frame = FixtureFrame("P1", pos, quat)
        params = SkillParams(half_span_m=SCENE.cable.span_m / 2, approach_m=SCENE.cable.approach_m)
        cmd = {a: bus.publisher(KEYS.arm_command(a), drop=False) for a in ARMS}
        for sp in set_points("contact", frame, params, commander=COMMANDER, mp_id=5):
            cmd[sp.arm].put(sp)
        for sp in set_points("pause", frame, params, commander=COMMANDER, mp_id=6):
            cmd[sp.arm].put(armed(sp, "cci", 2, (0, 1)))
        server._take_commands()
        yield server, bus, cmd, frame, params, status
        server.close()


def mp_ids(server: SimServer) -> list[int]:
    return [server.runner.controllers[a].mp_id for a in ARMS]


def test_an_event_alone_fires_the_armed_reflex_of_both_arms(cell: ReflexCell) -> None:
    server, bus, _, _, _, _ = cell
    assert mp_ids(server) == [5, 5]
    bus.publisher(KEYS.estimator_reflex("cci"), drop=False).put(contact_event(2, [0, 1]))

    fired, _ = server._take_commands()

    assert sorted(c.arm for c in fired) == ["left", "right"] and {c.mp_id for c in fired} == {6}
    assert mp_ids(server) == [6, 6]


def test_a_commanders_switch_in_the_same_tick_as_the_event_wins(cell: ReflexCell) -> None:
    server, bus, cmd, frame, params, _ = cell
    bus.publisher(KEYS.estimator_reflex("cci"), drop=False).put(contact_event(2, [0, 1]))
    for sp in set_points("stretch", frame, params, commander=COMMANDER, mp_id=7):
        if sp.arm == "left":
            cmd["left"].put(sp)  # the left arm's MP ends on its own as the event comes

    fired, _ = server._take_commands()

    assert [c.arm for c in fired] == ["right"]  # the left reflex was replaced before any torque
    assert mp_ids(server) == [7, 6]
    assert server.reflexes.armed("left") is None and server.reflexes.armed("right") is None


def test_an_event_taken_between_ticks_switches_then_and_the_next_tick_reports_it_once(
    cell: ReflexCell,
) -> None:
    server, bus, _, _, _, _ = cell
    bus.publisher(KEYS.estimator_reflex("cci"), drop=False).put(contact_event(2, [0, 1]))
    ticks_before = server.runner.tick_count

    server._fire_events()  # what a spinning loop does while it waits for the tick
    assert mp_ids(server) == [6, 6] and server.runner.tick_count == ticks_before  # no physics ran
    switched_ns = time.monotonic_ns()
    fired, applied_ns = server._take_commands()
    again, _ = server._take_commands()

    assert {c.mp_id for c in fired} == {6} and mp_ids(server) == [6, 6]
    assert applied_ns > switched_ns  # counted from the tick its torques first follow, not the switch
    assert again == []


def test_a_commanders_switch_at_the_tick_still_wins_over_a_reflex_fired_in_the_wait(cell: ReflexCell) -> None:
    server, bus, cmd, frame, params, _ = cell
    bus.publisher(KEYS.estimator_reflex("cci"), drop=False).put(contact_event(2, [0, 1]))
    server._fire_events()
    for sp in set_points("stretch", frame, params, commander=COMMANDER, mp_id=7):
        if sp.arm == "left":
            cmd["left"].put(sp)  # came in while the loop waited, taken by the tick

    fired, _ = server._take_commands()

    assert [c.arm for c in fired] == ["right"] and mp_ids(server) == [7, 6]


def test_an_event_taken_early_is_not_lost_to_those_in_the_inbox_at_the_tick(cell: ReflexCell) -> None:
    server, bus, cmd, frame, params, _ = cell
    events = bus.publisher(KEYS.estimator_reflex("cci"), drop=False)
    events.put(contact_event(2, [0, 1]))  # the one the reflex waits for, taken early
    server._fire_events()
    events.put(contact_event(3, [0, 1]))  # another attempt's, in the inbox at the tick

    fired, _ = server._take_commands()

    assert {c.mp_id for c in fired} == {6} and mp_ids(server) == [6, 6]


def test_another_detectors_event_is_not_even_taken(cell: ReflexCell) -> None:
    server, bus, _, _, _, _ = cell
    bus.publisher(KEYS.estimator_reflex("fc"), drop=False).put(contact_event(2, [0, 1], detector="fc"))

    server._fire_events()
    fired, _ = server._take_commands()

    assert fired == [] and mp_ids(server) == [5, 5]
    assert sorted(server._intake.events_in) == ["cci"]  # nothing armed on fc: no fc subscription


def test_a_reflex_armed_on_another_detector_is_fired_by_that_ones_event(cell: ReflexCell) -> None:
    server, bus, cmd, frame, params, _ = cell
    for sp in set_points("pause", frame, params, commander=COMMANDER, mp_id=8):
        cmd[sp.arm].put(armed(sp, "cusum", 2, (0, 1)))  # replaces the cci reflex
    server._take_commands()
    bus.publisher(KEYS.estimator_reflex("cci"), drop=False).put(contact_event(2, [0, 1]))
    assert server._take_commands()[0] == []  # cci no longer fires anything

    bus.publisher(KEYS.estimator_reflex("cusum"), drop=False).put(contact_event(2, [0, 1], "cusum"))
    fired, _ = server._take_commands()

    assert {c.mp_id for c in fired} == {8} and mp_ids(server) == [8, 8]
