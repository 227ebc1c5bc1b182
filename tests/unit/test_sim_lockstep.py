"""The sim's lock-step clock: a tick starts only once the estimator and every follower have
taken the tick before (the vision follower: the true shape before), and what a follower sent
while it held a tick takes effect at the next."""

from __future__ import annotations

import queue
import threading
import time

import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.clock import ClockFollower
from common.errors import ConfigError
from common.primitives import FixtureFrame, SkillParams, set_points
from common.wire.keys import Keys
from common.wire.messages import ArmState, CableShape, Indicators
from services.sim import loop as sim_loop
from services.sim import server as sim_server
from services.sim.server import SimServer, check_clock
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import Scene

SCENE = Scene().at_fixture("P4")
KEYS = Keys("unit")
TICKS = 40
ESTIMATOR_DELAY_S = 0.02  # the fake estimator's lag behind each tick, longer than any tick takes [s]


def indicators(seq: int) -> Indicators:
    return Indicators(
        stamp_ns=seq * 1_000_000, seq=seq, mp_id=0, attempt=0, phase="other", f_c_raw_n=0.0, f_c_n=0.0,
        f_push_n=0.0, rho_e=0.0, rho_c=0.0, rho_c_valid=False, mu=0.0, sigma=0.0, dfdt_n_s=0.0,
        state_cci=0, state_fc=0, state_dfdt=0, state_cusum=0, source_wall_ns=0, wall_ns=0,
    )  # fmt: skip


class FakeEstimator:
    """Takes both arms' state of a tick and publishes its indicators a little later, from a
    thread of its own, as a real estimator does; notes every state the sim sent before the
    indicators of the tick before it were out."""

    def __init__(self, bus: InMemoryBus, *, silent: bool = False) -> None:
        self.silent = silent
        self.seen: dict[int, set[str]] = {}
        self.published = 0
        self.ahead: list[int] = []
        self.pub = bus.publisher(KEYS.estimator_indicators())
        self.todo: queue.Queue[int | None] = queue.Queue()
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()
        bus.subscribe(KEYS.arm_state_all(), self.on_state, expect=ArmState)
        bus.declare_alive(KEYS.alive("estimator", "estimator"))

    def on_state(self, m: ArmState) -> None:
        if m.seq > self.published + 1:
            self.ahead.append(m.seq)
        arms = self.seen.setdefault(m.seq, set())
        arms.add(m.arm)
        if len(arms) == 2 and not self.silent:
            self.todo.put(m.seq)

    def _work(self) -> None:
        while (seq := self.todo.get()) is not None:
            time.sleep(ESTIMATOR_DELAY_S)
            self.published = seq
            self.pub.put(indicators(seq))

    def stop(self) -> None:
        self.todo.put(None)
        self.worker.join(timeout=5.0)


def run_cell(ticks: int, *, lockstep: bool, silent: bool = False) -> tuple[SimServer, FakeEstimator, int]:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        est = FakeEstimator(bus, silent=silent)
        server = SimServer(CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False, lockstep=lockstep)
        try:
            st = server.run(duration_s=ticks * SCENE.control_period_s)
        finally:
            server.close()
            est.stop()
    return server, est, st.ticks


def test_a_lockstep_sim_never_starts_a_tick_before_the_estimator_took_the_last() -> None:
    server, est, ticks = run_cell(TICKS, lockstep=True)
    assert ticks == TICKS and server.lockstep_stalls == 0
    assert sorted(est.seen) == list(range(1, TICKS + 1))
    assert all(arms == {"left", "right"} for arms in est.seen.values())
    assert est.ahead == []


def test_a_free_running_sim_does_run_ahead_of_a_slower_estimator() -> None:
    # The check above has teeth: without the lock-step the same estimator falls behind.
    _, est, _ = run_cell(TICKS, lockstep=False)
    assert est.ahead


def test_a_silent_estimator_stalls_each_tick_for_the_patience_then_the_sim_goes_on(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(sim_loop, "LOCKSTEP_PATIENCE_S", 0.01)
    server, _, ticks = run_cell(5, lockstep=True, silent=True)
    assert ticks == 5 and server.lockstep_stalls == 5


def test_lockstep_and_real_time_pacing_are_refused_together() -> None:
    with InMemoryBus(InMemoryNetwork()) as bus, pytest.raises(ConfigError, match="clock"):
        SimServer(CellRunner(Cell(SCENE)), bus, KEYS, realtime=True, lockstep=True)


# --------------------------------------------------------------------------- followers

COMMAND_TICK = 10  # the fake supervisor sends its set-points while it holds this tick
COMMAND_MP_ID = 77
FOLLOWER_DELAY_S = 0.02  # a follower's lag behind each tick, and its commands' behind its ack [s]
SHAPE_EVERY = 5  # ticks between two true shapes in the vision tests (200 Hz)


class FakeSupervisor:
    """A per-tick follower: acks each tick a little later, from a thread of its own. While it
    holds COMMAND_TICK it acks first and sends the set-points the ack counts only after a
    while, so a sim that took the ack alone would go on without them. Notes every state the
    sim sent before the tick before it was acked. ``leave_at``: at that tick it closes its
    clock (its token vanishes) instead of acking; ``silent``: it never acks."""

    def __init__(self, bus: InMemoryBus, *, leave_at: int | None = None, silent: bool = False) -> None:
        self.leave_at = leave_at
        self.silent = silent
        self.seen: dict[int, dict[str, int]] = {}  # tick -> arm -> mp_id
        self.acked = 0
        self.ahead: list[int] = []
        pos, quat = SCENE.design_frame("P4")
        params = SkillParams(half_span_m=SCENE.cable.span_m / 2, approach_m=SCENE.cable.approach_m)
        self.set_points = set_points(
            "approach", FixtureFrame("P4", pos, quat), params, commander="supervisor", mp_id=COMMAND_MP_ID
        )
        self.cmd = {a: bus.publisher(KEYS.arm_command(a), express=True, drop=False) for a in ARMS}
        self.todo: queue.Queue[int | None] = queue.Queue()
        bus.subscribe(KEYS.arm_state_all(), self.on_state, expect=ArmState)
        self.clock = ClockFollower(bus, KEYS, "supervisor")  # last: its token starts the clock
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()

    def on_state(self, m: ArmState) -> None:
        if m.seq > self.acked + 1:
            self.ahead.append(m.seq)
        arms = self.seen.setdefault(m.seq, {})
        arms[m.arm] = m.mp_id
        if len(arms) == 2 and not self.silent:
            self.todo.put(m.seq)

    def _work(self) -> None:
        while (seq := self.todo.get()) is not None:
            time.sleep(FOLLOWER_DELAY_S)
            if seq == self.leave_at:
                self.clock.close()
                return
            if seq == COMMAND_TICK:
                self.clock.count(len(self.set_points))
            self.acked = seq
            self.clock.ack(seq, seq * 1_000_000)
            if seq == COMMAND_TICK:
                time.sleep(FOLLOWER_DELAY_S)
                for c in self.set_points:
                    self.cmd[c.arm].put(c)

    def stop(self) -> None:
        self.todo.put(None)
        self.worker.join(timeout=5.0)


class FakeVision:
    """The vision follower: acks each true shape a little later; notes every state the sim
    sent past a shape's tick before that shape was acked."""

    def __init__(self, bus: InMemoryBus) -> None:
        self.acked_tick = 0  # the tick of the newest shape acked
        self.pending_tick = 0  # the tick of the newest shape taken, not yet acked
        self.ahead: list[int] = []
        self.shapes: list[int] = []
        self.todo: queue.Queue[CableShape | None] = queue.Queue()
        bus.subscribe(KEYS.sim_shape(), self.on_shape, expect=CableShape)
        bus.subscribe(KEYS.arm_state_all(), self.on_state, expect=ArmState)
        self.clock = ClockFollower(bus, KEYS, "vision")
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()

    def on_shape(self, m: CableShape) -> None:
        self.shapes.append(m.seq)
        self.pending_tick = m.seq * SHAPE_EVERY
        self.todo.put(m)

    def on_state(self, m: ArmState) -> None:
        if m.seq > self.pending_tick > self.acked_tick:
            self.ahead.append(m.seq)

    def _work(self) -> None:
        while (m := self.todo.get()) is not None:
            time.sleep(FOLLOWER_DELAY_S)
            self.acked_tick = m.seq * SHAPE_EVERY
            self.clock.ack(m.seq, m.stamp_ns)

    def stop(self) -> None:
        self.todo.put(None)
        self.worker.join(timeout=5.0)


ARMS = ("left", "right")


def run_followed(
    ticks: int, followers: tuple[str, ...], *, estimator: bool = False, **supervisor: object
) -> tuple[SimServer, dict[str, object], int]:
    """Run a lock-step sim with fake followers of ``followers`` (and a fake estimator)."""
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        fakes: dict[str, object] = {}
        if estimator:
            fakes["estimator"] = FakeEstimator(bus)
        if "supervisor" in followers:
            fakes["supervisor"] = FakeSupervisor(bus, **supervisor)  # type: ignore[arg-type]
        if "vision" in followers:
            fakes["vision"] = FakeVision(bus)
        server = SimServer(
            CellRunner(Cell(SCENE)),
            sim_bus,
            KEYS,
            realtime=False,
            lockstep=True,
            followers=followers,
            estimator=estimator,
            shape_hz=1000.0 / SHAPE_EVERY,
            truth_hz=0.0,
        )
        try:
            st = server.run(duration_s=ticks * SCENE.control_period_s)
        finally:
            server.close()
            for fake in fakes.values():
                fake.stop()  # type: ignore[attr-defined]
    return server, fakes, st.ticks


def test_a_tick_waits_for_the_followers_ack_and_the_commands_it_counts() -> None:
    server, fakes, ticks = run_followed(TICKS, ("supervisor",), estimator=True)
    sup = fakes["supervisor"]
    assert isinstance(sup, FakeSupervisor)
    assert ticks == TICKS and server.lockstep_stalls == 0
    assert sup.ahead == [] and fakes["estimator"].ahead == []  # type: ignore[attr-defined]
    # Sent while it held COMMAND_TICK (after its ack): in force from the next tick on, exactly.
    assert sup.seen[COMMAND_TICK] == {"left": 0, "right": 0}
    assert sup.seen[COMMAND_TICK + 1] == {"left": COMMAND_MP_ID, "right": COMMAND_MP_ID}


def test_a_follower_whose_token_vanishes_is_no_longer_waited_for(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # Every tick still waiting for it would count a stall after this patience.
    monkeypatch.setattr(sim_loop, "LOCKSTEP_FOLLOWER_PATIENCE_S", 10 * FOLLOWER_DELAY_S)
    server, fakes, ticks = run_followed(TICKS, ("supervisor",), leave_at=5)
    assert ticks == TICKS and server.lockstep_stalls == 0
    assert sorted(fakes["supervisor"].seen) == list(range(1, TICKS + 1))  # type: ignore[attr-defined]
    assert "the supervisor is gone" in caplog.text


def test_a_silent_follower_stalls_each_tick_for_its_patience_then_the_sim_goes_on(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(sim_loop, "LOCKSTEP_FOLLOWER_PATIENCE_S", 0.01)
    server, _, ticks = run_followed(5, ("supervisor",), silent=True)
    assert ticks == 5 and server.lockstep_stalls == 5


def test_vision_is_waited_for_at_the_ticks_with_a_true_shape_only(monkeypatch: pytest.MonkeyPatch) -> None:
    # Vision acks shapes only: had a tick without a shape waited for it, it would stall.
    monkeypatch.setattr(sim_loop, "LOCKSTEP_FOLLOWER_PATIENCE_S", 10 * FOLLOWER_DELAY_S)
    server, fakes, ticks = run_followed(TICKS, ("vision",), estimator=True)
    vision = fakes["vision"]
    assert isinstance(vision, FakeVision)
    assert ticks == TICKS and server.lockstep_stalls == 0
    assert vision.shapes == list(range(1, TICKS // SHAPE_EVERY + 1))
    assert vision.ahead == []  # no tick after a shape's began before vision had taken it


def test_the_first_tick_waits_for_every_followers_token() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        states: list[int] = []
        first = threading.Event()

        def on_state(m: ArmState) -> None:
            states.append(m.seq)
            first.set()

        bus.subscribe(KEYS.arm_state_all(), on_state, expect=ArmState)
        server = SimServer(
            CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False, lockstep=True,
            followers=("supervisor", "vision"), estimator=False, shape_hz=0.0,
        )  # fmt: skip
        shutdown = sim_server.Shutdown(signals=())
        loop = threading.Thread(target=server.run, args=(shutdown,), daemon=True)
        loop.start()
        vision = ClockFollower(bus, KEYS, "vision")
        loop.join(timeout=0.2)  # the supervisor's token is not up: no tick may start
        assert loop.is_alive() and states == []
        sup = ClockFollower(bus, KEYS, "supervisor")
        first.wait(30.0)  # the first tick's states
        shutdown.request()
        sup.ack(10**6, 0)  # release the tick it waits at
        loop.join(timeout=30.0)
        server.close()
        vision.close()
        assert states[:2] == [1, 1] and not loop.is_alive()


def test_in_lockstep_a_ticks_truth_and_shape_go_out_before_its_states() -> None:
    network = InMemoryNetwork()
    with InMemoryBus(network) as sim_bus, InMemoryBus(network) as bus:
        order: list[tuple[str, int]] = []
        for key, kind in ((KEYS.arm_state_all(), ArmState), (KEYS.sim_shape(), CableShape)):
            bus.subscribe(key, lambda m: order.append((type(m).__name__, m.seq)), expect=kind)
        bus.subscribe(KEYS.sim_truth(), lambda m: order.append(("ClipTruth", m.seq)))
        est = FakeEstimator(bus)
        server = SimServer(
            CellRunner(Cell(SCENE)), sim_bus, KEYS, realtime=False, lockstep=True,
            shape_hz=1000.0 / SHAPE_EVERY, truth_hz=1000.0 / SHAPE_EVERY,
        )  # fmt: skip
        try:
            server.run(duration_s=2 * SHAPE_EVERY * SCENE.control_period_s)
        finally:
            server.close()
            est.stop()
    tick = [
        ("ClipTruth", SHAPE_EVERY),
        ("CableShape", 1),
        ("ArmState", SHAPE_EVERY),
        ("ArmState", SHAPE_EVERY),
    ]
    assert order[2 * (SHAPE_EVERY - 1) : 2 * (SHAPE_EVERY - 1) + 4] == tick, order


@pytest.mark.parametrize(
    ("clock", "followers", "estimator", "field"),
    [
        ("free", ("supervisor",), True, "follow"),
        ("realtime", (), False, "no-estimator"),
        ("lockstep", ("pilot",), True, "follow"),
        ("lockstep", ("vision", "vision"), True, "follow"),
        ("lockstep", (), False, "follow"),
        ("tick-tock", (), True, "clock"),
    ],
)
def test_clock_options_that_do_not_fit_are_refused_by_name(
    clock: str, followers: tuple[str, ...], estimator: bool, field: str
) -> None:
    with pytest.raises(ConfigError, match=field):
        check_clock(clock, followers, estimator)
