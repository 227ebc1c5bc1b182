"""The sim's fault injection on its arm states, and its lock-step clock on such a lossy bus: a tick
never waits for indicators of states dropped on purpose, and forged far-future indicators or acks
end no wait."""

from __future__ import annotations

import dataclasses
import queue
import threading

from common.bus import InMemoryBus, InMemoryNetwork
from common.faults import FaultRates
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClockAck
from services.estimator.ticks import TickAssembler
from services.sim.clock import LockstepBarrier
from services.sim.server import SimServer
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import Scene
from tests.unit.test_sim_lockstep import indicators

SCENE = Scene().at_fixture("P4")
KEYS = Keys("faults")
TICKS = 300
FAULTS = FaultRates(drop=0.05, dup=0.03, reorder=0.03, seed=11)
PATIENCE_S = 0.3  # short, so a wait that should not have happened shows as a stall quickly [s]


class AssemblingEstimator:
    """Joins the arms' states with the real ``TickAssembler`` and publishes the indicators of each
    tick it emits, from a thread of its own, as the estimator process does."""

    def __init__(self, bus: InMemoryBus) -> None:
        self.ticks = TickAssembler()
        self.emitted: list[int] = []
        self.pub = bus.publisher(KEYS.estimator_indicators())
        self.todo: queue.Queue[int | None] = queue.Queue()
        self.lock = threading.Lock()
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()
        bus.subscribe(KEYS.arm_state_all(), self.on_state, expect=ArmState)
        bus.declare_alive(KEYS.alive("estimator", "estimator"))

    def on_state(self, m: ArmState) -> None:
        with self.lock:
            for t in self.ticks.add_state(m):
                self.emitted.append(t.seq)
                self.todo.put(t.seq)

    def _work(self) -> None:
        while (seq := self.todo.get()) is not None:
            self.pub.put(indicators(seq))

    def stop(self) -> None:
        self.todo.put(None)
        self.worker.join(timeout=5.0)


def run_lossy(faults: FaultRates | None) -> tuple[SimServer, AssemblingEstimator, int]:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        est = AssemblingEstimator(bus)
        server = SimServer(
            CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False, lockstep=True, faults=faults
        )
        assert server._barrier is not None
        server._barrier.parties["estimator"].patience_s = PATIENCE_S
        try:
            st = server.run(duration_s=TICKS * SCENE.control_period_s)
        finally:
            server.close()
            est.stop()
    return server, est, st.ticks


def test_a_lossy_lockstep_sim_never_waits_for_a_tick_whose_states_it_dropped() -> None:
    server, est, ticks = run_lossy(FAULTS)
    counts = server.fault_counts()
    assert ticks == TICKS and counts["dropped"] > 0 and counts["duplicated"] > 0 and counts["reordered"] > 0
    assert server.lockstep_stalls == 0  # it never waited for indicators that could not come
    a = est.ticks
    assert a.unmatched > 0 and a.duplicates > 0 and a.gaps > 0 and a.stream == 0
    assert len(est.emitted) < TICKS  # control: ticks were lost, and the sim went on past them


def test_without_faults_every_tick_is_emitted_and_nothing_is_counted_lost() -> None:
    server, est, ticks = run_lossy(None)
    assert ticks == TICKS and server.lockstep_stalls == 0
    assert est.emitted == list(range(1, TICKS + 1))
    assert est.ticks.unmatched == est.ticks.gaps == est.ticks.duplicates == 0
    assert server.fault_counts() == {"dropped": 0, "duplicated": 0, "reordered": 0}


def _barrier(bus: InMemoryBus) -> LockstepBarrier:
    return LockstepBarrier(
        bus, KEYS, estimator=True, followers=("supervisor",), estimator_patience_s=PATIENCE_S,
        follower_patience_s=PATIENCE_S,
    )  # fmt: skip


def test_forged_far_future_indicators_and_acks_are_ignored_and_the_tick_still_waits() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        barrier = _barrier(sim_bus)
        for p in barrier.parties.values():
            p.up = True
        bus.publisher(KEYS.estimator_indicators()).put(dataclasses.replace(indicators(1), seq=2**62))
        ack = ClockAck(stamp_ns=0, seq=2**62, role="supervisor", sent=0, wall_ns=0)
        bus.publisher(KEYS.clock_ack("supervisor")).put(ack)
        assert barrier.refused == 2
        barrier.wait(1, None, lambda: None, lambda: False)
        assert barrier.stalls == 2  # it waited its patience for both: the forgeries ended nothing
        # control: the real ones end the wait at once
        bus.publisher(KEYS.estimator_indicators()).put(indicators(2))
        bus.publisher(KEYS.clock_ack("supervisor")).put(
            ClockAck(stamp_ns=0, seq=2, role="supervisor", sent=0, wall_ns=0)
        )
        barrier.wait(2, None, lambda: None, lambda: False)
        assert barrier.stalls == 2 and barrier.refused == 2
        barrier.close()


def test_a_tick_told_it_has_no_indicators_due_does_not_wait_for_the_estimator() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus:
        barrier = LockstepBarrier(
            sim_bus,
            KEYS,
            estimator=True,
            followers=(),
            estimator_patience_s=PATIENCE_S,
            follower_patience_s=1.0,
        )
        barrier.parties["estimator"].up = True
        barrier.indicators_due(None)
        barrier.wait(5, None, lambda: None, lambda: False)
        assert barrier.stalls == 0
        barrier.wait(6, None, lambda: None, lambda: False)  # control: the next tick waits again
        assert barrier.stalls == 1
        barrier.close()


def test_the_sim_sends_each_state_once_twice_or_not_at_all_as_its_faults_say() -> None:
    network = InMemoryNetwork()
    got: list[tuple[int, str]] = []
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        bus.subscribe(KEYS.arm_state_all(), lambda m: got.append((m.seq, m.arm)), expect=ArmState)
        server = SimServer(CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False, faults=FAULTS)
        server.run(duration_s=100 * SCENE.control_period_s)
        server.close()
    c = server.fault_counts()
    assert c["dropped"] + c["duplicated"] + c["reordered"] > 0
    assert 200 - c["dropped"] + c["duplicated"] - len(got) in (0, 1)  # one may still be held back
    assert got[:2] == [(1, "left"), (1, "right")]  # the first tick goes out whole
