"""The supervisor's lock-step intake: a step acks the tick in hand with the commands counted, then
waits for the next tick's states, the estimator's indicators of it and the vision's ack of every
true shape up to it with the frames that ack counts, and hands on all that came before."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.clock import ClockFollower
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    CableShape,
    ClipTruth,
    ClockAck,
    ContactEvent,
    Indicators,
    SimStatus,
)
from services.supervisor import clock as supervisor_clock
from services.supervisor.clock import LockstepIntake

KEYS = Keys("unit")
ARMS = ("left", "right")
PERIOD_S = 0.001
STEP = 2
STILL_WAITING_S = 0.1  # a step that must not end yet is given this long to show it does not [s]
DONE_S = 10.0  # a step that may end is given this long [s]


def state(arm: str, tick: int) -> ArmState:
    z = np.zeros
    return ArmState(
        stamp_ns=tick * 1_000_000, seq=tick, arm=arm, q_rad=z(7), dq_rad_s=z(7), tau_J_Nm=z(7),
        O_T_EE=np.eye(4).ravel(), O_dP_EE=z(6), O_F_ext_hat_K=z(6), O_F_ff_K=z(6),
        control_command_success_rate=1.0, mp_id=tick, grasping=False, wall_ns=0,
    )  # fmt: skip


def indicators(tick: int) -> Indicators:
    return Indicators(
        stamp_ns=tick * 1_000_000, seq=tick, mp_id=0, attempt=0, phase="other", f_c_raw_n=0.0, f_c_n=0.0,
        f_push_n=0.0, rho_e=0.0, rho_c=0.0, rho_c_valid=False, mu=0.0, sigma=0.0, dfdt_n_s=0.0,
        state_cci=0, state_fc=0, state_dfdt=0, state_cusum=0, source_wall_ns=0, wall_ns=0,
    )  # fmt: skip


def shape(seq: int, source: str, tick: int) -> CableShape:
    return CableShape(
        stamp_ns=tick * 1_000_000, seq=seq, source=source, points_m=np.zeros(6), noise_m=0.0, wall_ns=0
    )


def event(tick: int) -> ContactEvent:
    return ContactEvent(
        stamp_ns=tick * 1_000_000, seq=1, mp_id=0, attempt=1, fixture="P1", detector="cci", state=1,
        zeta=np.array([0.0, 1.0]), zeta_t_s=np.zeros(2), wall_ns=0,
    )  # fmt: skip


def truth(tick: int) -> ClipTruth:
    f = np.array([False])
    return ClipTruth(
        stamp_ns=tick * 1_000_000, seq=tick, clips=("P1",), touching_opening=f, touching_base=f,
        in_pocket=f, at_rear_wall=f, force_n=np.zeros(1), resist_y_n=np.zeros(1),
    )  # fmt: skip


def status(tick: int) -> SimStatus:
    return SimStatus(
        stamp_ns=tick * 1_000_000, seq=tick, level="warn", code="grasp_failed", arm="left", field="",
        message="", mp_id=0, wall_ns=0,
    )  # fmt: skip


@dataclass
class Recorder:
    """A Feed that keeps what each step handed on, in order."""

    got: list[tuple[str, int]] = field(default_factory=list)

    def on_state(self, m: ArmState) -> None:
        self.got.append((f"state {m.arm}", m.seq))

    def on_truth(self, m: ClipTruth) -> None:
        self.got.append(("truth", m.seq))

    def on_status(self, m: SimStatus) -> None:
        self.got.append(("status", m.seq))

    def on_event(self, m: ContactEvent) -> None:
        self.got.append(("event", m.stamp_ns // 1_000_000))

    def on_shape(self, m: CableShape) -> None:
        self.got.append(("frame", m.seq))


class Cell:
    """The sim, the estimator and the vision stub, each on a bus of its own, as a test drives them."""

    def __init__(self, network: InMemoryNetwork, stack: list[InMemoryBus]) -> None:
        def bus() -> InMemoryBus:
            b = InMemoryBus(network)
            stack.append(b)
            return b

        self.sim, self.est, self.vis = bus(), bus(), bus()
        self.states = {a: self.sim.publisher(KEYS.arm_state(a)) for a in ARMS}
        self.truth = self.sim.publisher(KEYS.sim_truth())
        self.status = self.sim.publisher(KEYS.sim_status())
        self.shape = self.sim.publisher(KEYS.sim_shape())
        self.indicators = self.est.publisher(KEYS.estimator_indicators())
        self.event = self.est.publisher(KEYS.estimator_event("cci"))
        self.est_token = self.est.declare_alive(KEYS.alive("estimator", "estimator"))
        self.frames = self.vis.publisher(KEYS.vision_shape())
        self.vision = ClockFollower(self.vis, KEYS, "vision")
        self.acks: list[ClockAck] = []
        self.sim.subscribe(KEYS.clock_ack("supervisor"), self.acks.append, expect=ClockAck)

    def tick(self, n: int, *, estimator: bool = True) -> None:
        """The sim's tick ``n``: its states, then the estimator's indicators of it."""
        for a in ARMS:
            self.states[a].put(state(a, n))
        if estimator:
            self.indicators.put(indicators(n))


Fixture = tuple[Cell, InMemoryBus]  # the cell's buses, and the supervisor's


@pytest.fixture
def cell() -> Iterator[Fixture]:
    network = InMemoryNetwork()
    stack: list[InMemoryBus] = []
    try:
        c = Cell(network, stack)
        sup_bus = InMemoryBus(network)
        stack.append(sup_bus)
        yield c, sup_bus
    finally:
        for b in reversed(stack):
            b.close()


def intake(
    bus: InMemoryBus, *, vision: bool = True, now: Callable[[], float] | None = None
) -> LockstepIntake:
    kw = {} if now is None else {"now": now}
    return LockstepIntake(
        bus, KEYS, ARMS, role="supervisor", detector="cci", estimation=True, vision=vision,
        period_s=PERIOD_S, step_ticks=STEP, **kw,
    )  # fmt: skip


def step_in_thread(clock: LockstepIntake, feed: Recorder, **kw: float) -> tuple[threading.Thread, list[bool]]:
    out: list[bool] = []
    t = threading.Thread(target=lambda: out.append(clock.advance(feed, lambda: False, **kw)), daemon=True)
    t.start()
    return t, out


def test_a_step_acks_the_tick_in_hand_with_the_commands_and_hands_on_all_up_to_the_next(
    cell: Fixture,
) -> None:
    c, bus = cell
    clock = intake(bus)
    feed = Recorder()
    c.truth.put(truth(1))
    c.status.put(status(1))
    c.tick(1)
    c.event.put(event(2))
    c.shape.put(shape(1, "sim", 2))
    c.tick(2)
    for seq in (1, 2):
        c.frames.put(shape(seq, "vision", 1))
        c.vision.count()
    c.vision.ack(1, 2_000_000)

    assert clock.advance(feed, lambda: False)

    assert [(a.seq, a.sent) for a in c.acks] == [(STEP - 1, 0)]  # done with every tick before the step's
    assert clock.tick == 2
    assert feed.got == [
        ("state left", 2), ("state right", 2), ("truth", 1), ("status", 1), ("event", 2),
        ("frame", 1), ("frame", 2),
    ]  # fmt: skip
    clock.count(3)  # the commands sent while it held tick 2
    c.tick(3)
    c.tick(4)
    assert clock.advance(feed, lambda: False)
    assert [(a.seq, a.sent) for a in c.acks] == [(1, 0), (3, 3)]
    assert clock.tick == 4 and clock.stalls == 0


def test_a_step_waits_for_the_estimators_indicators_of_its_tick(cell: Fixture) -> None:
    c, bus = cell
    clock = intake(bus, vision=False)
    c.tick(1)
    c.tick(2, estimator=False)
    t, out = step_in_thread(clock, Recorder())
    t.join(STILL_WAITING_S)
    assert t.is_alive()
    c.indicators.put(indicators(2))
    t.join(DONE_S)
    assert out == [True] and clock.tick == 2 and clock.stalls == 0


def test_a_step_waits_for_the_vision_ack_of_each_shape_so_far_and_the_frames_it_counts(cell: Fixture) -> None:
    c, bus = cell
    clock = intake(bus)
    feed = Recorder()
    c.tick(1)
    c.shape.put(shape(7, "sim", 2))
    c.tick(2)
    t, out = step_in_thread(clock, feed)
    t.join(STILL_WAITING_S)
    assert t.is_alive()  # no ack of shape 7 yet
    c.vision.count()
    c.vision.ack(7, 2_000_000)  # counts a frame that is not in yet
    t.join(STILL_WAITING_S)
    assert t.is_alive()
    c.frames.put(shape(1, "vision", 1))
    t.join(DONE_S)
    assert out == [True] and ("frame", 1) in feed.got and clock.stalls == 0


def test_a_wait_with_nothing_to_look_at_is_one_step_to_its_end(cell: Fixture) -> None:
    c, bus = cell
    clock = intake(bus, vision=False)
    t, out = step_in_thread(clock, Recorder(), until_s=0.010)
    for n in range(1, 11):
        c.tick(n)
    t.join(DONE_S)
    assert out == [True] and clock.tick == 10
    assert [a.seq for a in c.acks] == [9]  # the sim need not wait for it before tick 10


def test_a_step_stopped_takes_nothing_and_the_next_call_waits_for_the_same_tick_unacked(
    cell: Fixture,
) -> None:
    c, bus = cell
    clock = intake(bus, vision=False)
    feed = Recorder()
    assert not clock.advance(feed, lambda: True)
    assert feed.got == [] and clock.tick == 0
    c.tick(1)
    c.tick(2)
    assert clock.advance(feed, lambda: False)
    assert [a.seq for a in c.acks] == [1] and clock.tick == 2


def test_a_vanished_estimator_is_no_longer_waited_for(cell: Fixture) -> None:
    c, bus = cell
    clock = intake(bus, vision=False)
    c.est_token.undeclare()
    c.tick(1, estimator=False)
    c.tick(2, estimator=False)
    assert clock.advance(Recorder(), lambda: False)
    assert clock.tick == 2 and clock.stalls == 0


def test_a_silent_estimator_costs_a_counted_stall_after_its_patience(
    cell: Fixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(supervisor_clock, "ESTIMATOR_PATIENCE_S", 0.01)
    c, bus = cell
    clock = intake(bus, vision=False)
    c.tick(1, estimator=False)
    c.tick(2, estimator=False)
    t, out = step_in_thread(clock, Recorder())
    t.join(DONE_S)
    assert out == [True] and clock.tick == 2 and clock.stalls == 1


def test_a_long_steps_patience_runs_from_when_its_tick_came_in_not_from_the_ack(cell: Fixture) -> None:
    c, bus = cell
    clock_s = [0.0]  # the intake's wall clock, moved by the test alone
    clock = intake(bus, vision=False, now=lambda: clock_s[0])
    t, out = step_in_thread(clock, Recorder(), until_s=0.010)
    for n in range(1, 10):
        c.tick(n)
    clock_s[0] = 10 * supervisor_clock.ESTIMATOR_PATIENCE_S  # the step took long to come in
    c.tick(10, estimator=False)
    t.join(STILL_WAITING_S)
    assert t.is_alive() and clock.stalls == 0  # its indicators are due from now on, not late
    c.indicators.put(indicators(10))
    t.join(DONE_S)
    assert out == [True] and clock.tick == 10 and clock.stalls == 0


def test_forged_far_future_states_and_indicators_neither_end_a_step_nor_hold_it_up(cell: Fixture) -> None:
    c, bus = cell
    clock = intake(bus, vision=False)
    c.tick(1)
    forger = c.est  # any session: a forged sample looks like the sim's but for its seq
    for a in ARMS:
        forger.publisher(KEYS.arm_state(a)).put(dataclasses.replace(state(a, 1), seq=2**62))
    forger.publisher(KEYS.estimator_indicators()).put(dataclasses.replace(indicators(1), seq=2**62))
    t, out = step_in_thread(clock, Recorder())
    t.join(STILL_WAITING_S)
    assert t.is_alive()  # the forgeries did not end the step
    c.tick(2)  # control: the real tick does, at once
    t.join(DONE_S)
    assert out == [True] and clock.tick == 2 and clock.stalls == 0
    assert clock.ignored == 3
