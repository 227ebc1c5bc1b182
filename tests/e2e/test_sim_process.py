"""The simulator as its own process, commanded over zenoh like a real robot cell."""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from collections.abc import Callable

import msgpack
import numpy as np
import pytest

from common.bus import ZenohBus
from common.primitives import FixtureFrame, SkillParams, set_points
from common.setpoints import armed
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClipTruth, ContactEvent, GripperCommand, SimStatus, encode
from services.launch.processes import python_module, spawn
from services.tools.demo import run_demo
from sim.scene import Scene
from tests.e2e.conftest import Cell, wait_for

pytestmark = pytest.mark.e2e

TICK_NS = 1_000_000
TRUTH_EVERY_TICKS = 10  # the sim's default truth rate, 100 Hz, in 1 ms ticks
STATE_WINDOW_S = 1.0
MIN_DELIVERED_FRACTION = 0.9  # of consecutive state samples, on a loaded 2-core VM
MESSAGE_TIMEOUT_S = 10.0
# Generous bounds: the VM stalls now and then; the numbers are benchmarks.
HOLD_BOUND_S = 1.0
COMMANDER = "e2e-test"
SCENE = Scene()


class Collector:
    """Thread-safe lists of decoded messages, per kind."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: list[ArmState] = []
        self.truth: list[ClipTruth] = []
        self.status: list[SimStatus] = []

    def __call__(self, msg: object) -> None:
        with self.lock:
            if isinstance(msg, ArmState):
                self.states.append(msg)
            elif isinstance(msg, ClipTruth):
                self.truth.append(msg)
            elif isinstance(msg, SimStatus):
                self.status.append(msg)

    def codes(self) -> list[str]:
        with self.lock:
            return [s.code for s in self.status]

    def latest(self, arm: str) -> ArmState | None:
        with self.lock:
            for s in reversed(self.states):
                if s.arm == arm:
                    return s
        return None

    def newest(self, arm: str) -> ArmState:
        """The newest state of ``arm``, which must have been heard (a wait came first)."""
        s = self.latest(arm)
        assert s is not None, f"no state of the {arm} arm heard"
        return s


def listen(bus: ZenohBus, keys: Keys) -> Collector:
    c = Collector()
    bus.subscribe(keys.arm_state_all(), c)
    bus.subscribe(keys.sim_truth(), c)
    bus.subscribe(keys.sim_status(), c)
    return c


def commanded_cell(
    sim_factory: Callable[..., Cell], bus_to: Callable[[Cell], ZenohBus]
) -> tuple[Cell, ZenohBus, Collector]:
    """A free-running sim, a bus to it that listens to it, and this test alive as its commander.

    The sim's set-point deadline and estimator watchdog are off: there is no
    estimator here, and these tests are about commands and reflexes, not about
    a silent commander (tests/e2e/test_faults.py is).
    """
    cell = sim_factory("--clock", "free", "--setpoint-validity-ms", "inf", "--estimator-timeout-ms", "inf")
    bus = bus_to(cell)
    c = listen(bus, cell.keys)
    bus.declare_alive(cell.keys.alive("commander", COMMANDER))
    return cell, bus, c


def frame_of(name: str) -> FixtureFrame:
    pos, quat = SCENE.design_frame(name)
    return FixtureFrame(name, pos, quat)


def params() -> SkillParams:
    return SkillParams(half_span_m=SCENE.cable.span_m / 2, approach_m=SCENE.cable.approach_m)


def test_the_sim_publishes_both_arms_libfranka_state_every_millisecond(sim_factory, bus_to) -> None:
    cell = sim_factory()
    bus = bus_to(cell)
    c = listen(bus, cell.keys)
    wait_for(lambda: len(c.states) > 2 * 1000 * STATE_WINDOW_S, MESSAGE_TIMEOUT_S, "a second of state")
    with c.lock:
        left = [s for s in c.states if s.arm == "left"]
        truth = list(c.truth)
    seqs = np.array([s.seq for s in left])
    stamps = np.array([s.stamp_ns for s in left])
    # Sim time advances one control period per tick, and ticks are numbered.
    assert np.all(np.diff(stamps) == TICK_NS * np.diff(seqs))
    # A latest-value topic drops under congestion by design (the estimator counts gaps).
    assert np.mean(np.diff(seqs) == 1) > MIN_DELIVERED_FRACTION
    s = left[-1]
    pose = s.O_T_EE.reshape(4, 4, order="F")
    assert np.allclose(pose[3], [0, 0, 0, 1]) and np.allclose(
        pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9
    )
    assert pose[2, 2] < -0.99  # TCP z points down at the board
    assert s.grasping and s.control_command_success_rate == 1.0 and s.mp_id == 0
    assert truth and truth[-1].clips == ("P1", "P2", "P3", "P4")
    # The truth comes as windows of ticks at the default 100 Hz of sim time.
    assert np.median(np.diff([t.seq for t in truth])) == TRUTH_EVERY_TICKS


def test_a_push_commanded_over_zenoh_snaps_the_cable_into_the_clip(sim_factory, bus_to) -> None:
    # This test is the commander and renews nothing: the set-point deadline is off.
    cell = sim_factory("--start-fixture", "P4", "--clock", "free", "--setpoint-validity-ms", "inf")
    bus = bus_to(cell)
    lines: list[str] = []
    obs = run_demo(bus, cell.keys, frame_of("P4"), params(), lines)
    what = [e[1] for e in obs.events]
    assert "cable enters the pocket" in what, "\n".join(lines)
    # The arms felt the clip: the estimated force before the snap exceeded the contact push.
    # The estimate carries an offset of its own (a real Panda's does: sim.sensor), so it is the
    # rise from the reading before contact that matches the clip's force.
    rise = obs.f_peak_meas - obs.f_meas_before_contact
    assert rise > params().f_push_contact_n
    assert abs(rise - obs.f_peak_true) < 0.2 * obs.f_peak_true


def test_an_out_of_limit_command_is_refused_with_a_reason_and_the_last_set_point_stays(
    sim_factory, bus_to
) -> None:
    cell, bus, c = commanded_cell(sim_factory, bus_to)
    pub = bus.publisher(cell.keys.arm_command("left"), drop=False)
    good = set_points("contact", frame_of("P1"), params(), commander=COMMANDER, mp_id=5)[0]
    pub.put(good)
    wait_for(lambda: (s := c.latest("left")) is not None and s.mp_id == 5, MESSAGE_TIMEOUT_S, "mp 5")
    bad = set_points("approach", frame_of("P1"), params(), commander=COMMANDER, mp_id=6)[0]
    bad = dataclasses.replace(bad, stiffness_n_m=np.full(3, 1e5))
    pub.put(bad)
    wait_for(lambda: "command_rejected" in c.codes(), MESSAGE_TIMEOUT_S, "the rejection")
    with c.lock:
        rej = next(s for s in c.status if s.code == "command_rejected")
    assert rej.arm == "left" and rej.field == "stiffness_n_m" and "mp_id=6" in rej.message
    seq_after = c.newest("left").seq
    wait_for(lambda: c.newest("left").seq > seq_after + 50, MESSAGE_TIMEOUT_S, "more state")
    assert c.newest("left").mp_id == 5


def contact_event(attempt: int, zeta: list[int], detector: str = "cci") -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=0, mp_id=0, attempt=attempt, fixture="P1", detector=detector, state=zeta[-1],
        zeta=np.array(zeta, float), zeta_t_s=np.zeros(len(zeta)), wall_ns=time.monotonic_ns(),
    )  # fmt: skip


def test_an_armed_set_point_waits_for_its_event_and_the_sim_switches_by_itself(sim_factory, bus_to) -> None:
    cell, bus, c = commanded_cell(sim_factory, bus_to)
    cmd = {a: bus.publisher(cell.keys.arm_command(a), drop=False) for a in ("left", "right")}
    events = bus.publisher(cell.keys.estimator_reflex("cci"), drop=False)
    for sp in set_points("contact", frame_of("P1"), params(), commander=COMMANDER, mp_id=5):
        cmd[sp.arm].put(sp)
    for sp in set_points("pause", frame_of("P1"), params(), commander=COMMANDER, mp_id=6):
        cmd[sp.arm].put(armed(sp, "cci", 2, (0, 1)))
    in_force = lambda mp: all((s := c.latest(a)) is not None and s.mp_id == mp for a in ("left", "right"))  # noqa: E731
    wait_for(lambda: in_force(5), MESSAGE_TIMEOUT_S, "mp 5 on both arms")
    # Events that name another detector, attempt or sequence fire nothing.
    for e in (contact_event(2, [0, 1], "fc"), contact_event(1, [0, 1]), contact_event(2, [0, 1, 0])):
        events.put(e)
    seq_after = c.newest("left").seq
    wait_for(lambda: c.newest("left").seq > seq_after + 100, MESSAGE_TIMEOUT_S, "more state")
    assert in_force(5) and "reflex" not in c.codes()
    sent = contact_event(2, [0, 1])
    events.put(sent)
    wait_for(lambda: in_force(6), MESSAGE_TIMEOUT_S, "the reflex's mp 6 on both arms")
    wait_for(lambda: c.codes().count("reflex") == 2, MESSAGE_TIMEOUT_S, "both arms' reflex reports")
    with c.lock:
        fired = [s for s in c.status if s.code == "reflex"]
    assert sorted(s.arm for s in fired) == ["left", "right"]
    assert all(s.mp_id == 6 and s.wall_ns > sent.wall_ns for s in fired)


def test_a_set_point_without_trigger_disarms_and_a_bad_armed_one_is_refused_at_once(
    sim_factory, bus_to
) -> None:
    cell, bus, c = commanded_cell(sim_factory, bus_to)
    pub = bus.publisher(cell.keys.arm_command("left"), drop=False)
    contact, pause = (
        set_points(mp, frame_of("P1"), params(), commander=COMMANDER, mp_id=i)[0]
        for mp, i in (("contact", 5), ("pause", 6))
    )
    bad = dataclasses.replace(pause, stiffness_n_m=np.full(3, 1e5))
    pub.put(armed(bad, "cci", 1, (0, 1)))
    wait_for(lambda: "command_rejected" in c.codes(), MESSAGE_TIMEOUT_S, "the armed command's refusal")
    with c.lock:
        rej = next(s for s in c.status if s.code == "command_rejected")
    assert rej.field == "stiffness_n_m" and rej.mp_id == 6
    pub.put(armed(pause, "cci", 1, (0, 1)))
    pub.put(contact)  # no trigger: applied, and the MP the reflex guarded is over
    wait_for(lambda: (s := c.latest("left")) is not None and s.mp_id == 5, MESSAGE_TIMEOUT_S, "mp 5")
    bus.publisher(cell.keys.estimator_reflex("cci"), drop=False).put(contact_event(1, [0, 1]))
    seq_after = c.newest("left").seq
    wait_for(lambda: c.newest("left").seq > seq_after + 100, MESSAGE_TIMEOUT_S, "more state")
    assert c.newest("left").mp_id == 5
    assert "reflex" not in c.codes()


def test_malformed_commands_are_skipped_and_the_sim_keeps_taking_good_ones(sim_factory, bus_to) -> None:
    cell, bus, c = commanded_cell(sim_factory, bus_to)
    key = cell.keys.arm_command("right")
    good = set_points("approach", frame_of("P1"), params(), commander=COMMANDER, mp_id=9)[1]
    wire = msgpack.unpackb(encode(good))
    bus.put_raw(key, b"\xc1 not msgpack")
    bus.put_raw(key, msgpack.packb({**wire, "stiffness_n_m": [float("nan")] * 3}))
    bus.put_raw(key, msgpack.packb({**wire, "kind": "no_such_kind"}))
    bus.put_raw(key, encode(GripperCommand(stamp_ns=0, seq=0, arm="right", commander=COMMANDER, grasp=True)))
    bus.publisher(key, drop=False).put(good)
    wait_for(lambda: (s := c.latest("right")) is not None and s.mp_id == 9, MESSAGE_TIMEOUT_S, "mp 9")
    assert cell.sim.alive()
    s = c.latest("right")
    assert s is not None and np.isfinite(s.O_F_ext_hat_K).all()


def test_a_commander_that_dies_makes_the_arms_stop_pushing_and_hold(sim_factory, bus_to) -> None:
    cell = sim_factory()
    bus = bus_to(cell)
    c = listen(bus, cell.keys)
    stub = spawn(
        "stub",
        # At the fixture the cable starts at: a set-point far from the hands is refused (target_jump).
        python_module(
            "tests.e2e.commander_stub",
            "--connect",
            cell.endpoint,
            "--cell",
            cell.keys.cell,
            "--fixture",
            "P1",
        ),
        echo=None,
    )
    try:
        wait_for(lambda: "sent" in stub.lines, MESSAGE_TIMEOUT_S * 3, "the stub's push")

        def pushing() -> bool:
            s = c.latest("left")
            return s is not None and s.mp_id == 41 and float(np.linalg.norm(s.O_F_ff_K[:3])) > 1.0

        wait_for(pushing, MESSAGE_TIMEOUT_S, "the arms to push for the stub")
        t_kill = time.monotonic_ns()
        stub.signal_group(signal.SIGKILL)
    finally:
        stub.stop()

    def held() -> bool:
        return all(
            (s := c.latest(a)) is not None and s.mp_id == 0 and s.wall_ns > t_kill for a in ("left", "right")
        )

    wait_for(held, HOLD_BOUND_S + MESSAGE_TIMEOUT_S, "both arms to hold")

    def both_reported() -> bool:
        with c.lock:
            return {s.arm for s in c.status if s.code == "commander_lost"} == {"left", "right"}

    # The status topic is reliable but not express: it may land after the state.
    wait_for(both_reported, MESSAGE_TIMEOUT_S, "the commander_lost status of both arms")
    with c.lock:
        first_hold = min(s.wall_ns for s in c.states if s.mp_id == 0 and s.wall_ns > t_kill)
        lost = [s for s in c.status if s.code == "commander_lost"]
    latency_s = (first_hold - t_kill) * 1e-9
    print(f"kill -> hold: {latency_s * 1e3:.1f} ms; sim says: {lost[0].message if lost else '?'}")
    assert latency_s < HOLD_BOUND_S
    assert {s.arm for s in lost} == {"left", "right"}
    s = c.latest("left")
    assert s is not None and np.allclose(s.O_F_ff_K, 0.0)
