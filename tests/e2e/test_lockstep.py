"""The lock-step clock on real processes: the estimator process takes every tick of the sim process,
and a follower's commands sent while it holds a tick take effect at the next."""

from __future__ import annotations

import functools
import threading

import numpy as np
import pytest

from common.clock import ClockFollower
from common.primitives import FixtureFrame, SkillParams, set_points
from common.wire.messages import ArmState, Indicators, MPContext, SimStatus
from services.launch.processes import python_module, spawn
from sim.scene import Scene
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, wait_for

pytestmark = pytest.mark.e2e

TICKS = 3000  # 3 s of sim time
TIMEOUT_S = 120.0


def test_a_lockstep_sim_gets_indicators_of_every_tick_from_the_estimator_process(sim_factory, bus_to) -> None:
    cell = sim_factory("--start-fixture", "P4", "--clock", "lockstep")
    bus = bus_to(cell)
    lock = threading.Lock()
    seqs: list[int] = []
    stats: list[str] = []

    def on_indicators(m: Indicators) -> None:
        with lock:
            seqs.append(m.seq)

    def on_status(m: SimStatus) -> None:
        if m.code in ("started", "stats"):
            with lock:
                stats.append(m.message)

    bus.subscribe(cell.keys.estimator_indicators(), on_indicators, expect=Indicators)
    bus.subscribe(cell.keys.sim_status(), on_status, expect=SimStatus)
    est = spawn(
        "estimator",
        python_module(
            "services.estimator", "--connect", cell.endpoint, "--cell", cell.keys.cell, "--lockstep"
        ),
        echo=None,
    )
    try:
        wait_for(lambda: len(seqs) >= TICKS and len(stats) >= 2, TIMEOUT_S, f"{TICKS} ticks of indicators")
    finally:
        assert est.stop() == 0, "\n".join(est.lines[-20:])
    with lock:
        status = list(stats)
        got = list(seqs)
    # The sim waited for the estimator before its first tick and after every tick: it counts a
    # stall for any tick whose indicators did not come, and there was none.
    assert status and "lock-step" in status[0], status
    last = [s for s in status if "lockstep_stalls=" in s]
    assert last and all(s.endswith("lockstep_stalls=0") for s in last), status
    # What this test's own session saw (a latest-value topic may drop for a slow reader, never
    # for the sim): the ticks in order, without the sim ever running ahead of them.
    assert got == sorted(got) and len(set(got)) >= 0.9 * (got[-1] - got[0] + 1)


FOLLOWED_TICKS = 200
COMMAND_TICK = 100
COMMAND_MP_ID = 77
ROLE = "commander"


def test_a_followers_commands_sent_while_it_holds_a_tick_are_in_force_from_the_next_tick(
    sim_factory, bus_to
) -> None:
    cell = sim_factory("--start-fixture", "P4", "--clock", "lockstep", "--follow", ROLE)
    bus = bus_to(cell)
    keys = cell.keys
    changed = threading.Condition()
    seen: dict[int, dict[str, int]] = {}  # tick -> arm -> mp_id in force
    acked = [0]
    ahead: list[int] = []  # states of a tick after one not acked yet

    def on_state(m: ArmState) -> None:
        with changed:
            if acked[0] < FOLLOWED_TICKS and m.seq > acked[0] + 1:
                ahead.append(m.seq)
            seen.setdefault(m.seq, {})[m.arm] = m.mp_id
            changed.notify_all()

    def both_arms(tick: int) -> bool:
        return len(seen.get(tick, {})) == 2

    bus.subscribe(keys.arm_state_all(), on_state, expect=ArmState)
    scene = Scene().at_fixture("P4")
    frame = FixtureFrame("P4", *scene.design_frame("P4"))
    params = SkillParams(half_span_m=scene.cable.span_m / 2, approach_m=scene.cable.approach_m)
    commands = set_points("approach", frame, params, commander=ROLE, mp_id=COMMAND_MP_ID)
    pubs = {c.arm: bus.publisher(keys.arm_command(c.arm), express=True, drop=False) for c in commands}
    # As every commander does: the estimator holds a tick until it knows the MP in force there.
    context = bus.publisher(keys.supervisor_context(), express=True, drop=False)
    bus.declare_alive(keys.alive("commander", ROLE))
    est = spawn(
        "estimator",
        python_module("services.estimator", "--connect", cell.endpoint, "--cell", keys.cell, "--lockstep"),
        echo=None,
    )
    clock = ClockFollower(bus, keys, ROLE)  # the sim's first tick waits for this token
    try:
        for tick in range(1, FOLLOWED_TICKS + 1):
            with changed:
                if not changed.wait_for(functools.partial(both_arms, tick), PROCESS_START_TIMEOUT_S):
                    pytest.fail(
                        f"no state of tick {tick} from both arms:\n" + "\n".join(cell.sim.lines[-30:])
                    )
                acked[0] = tick
            if tick == COMMAND_TICK:
                context.put(
                    MPContext(
                        stamp_ns=0, seq=1, commander=ROLE, mp_id=COMMAND_MP_ID, mp_name="approach",
                        attempt=0, fixture="P4", frame_pos_m=np.array(frame.pos_m),
                        frame_quat_wxyz=np.array(frame.quat_wxyz), wall_ns=0,
                    )
                )  # fmt: skip
                for c in commands:
                    pubs[c.arm].put(c)
                    clock.count()
            clock.ack(tick, 0)
    finally:
        clock.close()  # the sim no longer waits for it
        assert est.stop() == 0, "\n".join(est.lines[-20:])
    # Stalls are counted over the sim's life: one stats line after the follower left covers it.
    wait_for(lambda: any("lockstep_stalls=" in line for line in cell.sim.lines), TIMEOUT_S, "the sim's stats")
    stats = [line for line in cell.sim.lines if "lockstep_stalls=" in line]
    with changed:
        assert stats[-1].endswith("lockstep_stalls=0"), stats
        assert ahead == []
        assert seen[COMMAND_TICK] == {"left": 0, "right": 0}
        assert seen[COMMAND_TICK + 1] == {"left": COMMAND_MP_ID, "right": COMMAND_MP_ID}
