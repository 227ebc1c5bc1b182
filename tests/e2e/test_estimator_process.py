"""Sim and estimator as separate processes; the test plays the supervisor over zenoh."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from common.bus import ZenohBus
from common.primitives import FixtureFrame, SkillParams, object_coords, set_points
from common.renewal import Renewer
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClipTruth, ContactEvent, EstimatorStatus, Indicators, MPContext
from services.core.supervisor import DEFAULT_LIMITS, MP
from services.launch.processes import Child, python_module, spawn
from sim.scene import Scene
from tests.e2e.conftest import Cell, wait_for

pytestmark = pytest.mark.e2e

COMMANDER = "e2e-supervisor"
SCENE = Scene()
CONTACT_TIMEOUT_S = DEFAULT_LIMITS[MP.CONTACT].time_s  # sim time
CONTACT_TRAVEL_LIMIT_M = DEFAULT_LIMITS[MP.CONTACT].displacement_m
INSERTION_TIMEOUT_S = 4.0  # sim time
PAUSE_S = 0.3
# The bound: detachment reported within this of the true snap-in [s].
DETACH_AFTER_SNAP_S = 0.050
MESSAGE_TIMEOUT_S = 30.0
SIM_POLL_S = 0.001  # how often the scripted supervisor re-reads sim time [s]


@dataclass
class Supervisor:
    """A scripted commander: context first, then set-points; reacts to events."""

    bus: ZenohBus
    keys: Keys
    fixture: str
    lock: threading.Lock = field(default_factory=threading.Lock)
    states: dict[str, ArmState] = field(default_factory=dict)
    events: list[ContactEvent] = field(default_factory=list)
    snap_ns: int | None = None
    indicators: int = 0
    status: list[EstimatorStatus] = field(default_factory=list)
    mp_id: int = 0
    insertion_start_s: float = 0.0
    estimator_ns: int = 0  # sim time of the newest tick the estimator has processed

    def __post_init__(self) -> None:
        pos, quat = SCENE.design_frame(self.fixture)
        self.frame = FixtureFrame(self.fixture, pos, quat)
        self.clip = [f.name for f in SCENE.fixtures].index(self.fixture)
        b, k = self.bus, self.keys
        b.subscribe(k.arm_state_all(), self._state, expect=ArmState)
        b.subscribe(k.sim_truth(), self._truth, expect=ClipTruth)
        b.subscribe(k.estimator_events(), self._event, expect=ContactEvent)
        b.subscribe(k.estimator_indicators(), self._indicator, expect=Indicators)
        b.subscribe(k.estimator_status(), self._status, expect=EstimatorStatus)
        self.ctx = b.publisher(k.supervisor_context(), drop=False)
        self.cmd = {a: b.publisher(k.arm_command(a), drop=False) for a in ("left", "right")}
        b.declare_alive(k.alive("commander", COMMANDER))
        Renewer(b, k, COMMANDER, ("left", "right")).start()

    def _state(self, m: ArmState) -> None:
        with self.lock:
            self.states[m.arm] = m

    def _truth(self, m: ClipTruth) -> None:
        if self.snap_ns is None and m.in_pocket[self.clip]:
            self.snap_ns = m.stamp_ns

    def _event(self, m: ContactEvent) -> None:
        with self.lock:
            self.events.append(m)

    def _indicator(self, m: Indicators) -> None:
        with self.lock:
            self.indicators += 1
            self.estimator_ns = max(self.estimator_ns, m.stamp_ns)

    def _status(self, m: EstimatorStatus) -> None:
        with self.lock:
            self.status.append(m)

    def sim_time_s(self) -> float:
        with self.lock:
            return min((s.stamp_ns for s in self.states.values()), default=0) * 1e-9

    def zeta(self) -> tuple[int, ...]:
        with self.lock:
            cci = [e for e in self.events if e.detector == "cci"]
        return tuple(int(z) for z in cci[-1].zeta) if cci else (0,)

    def run(self, mp: str, p: SkillParams, **kw: object) -> None:
        self.mp_id += 1
        pos, quat = self.frame.pos_m, self.frame.quat_wxyz
        self.ctx.put(
            MPContext(
                stamp_ns=0,
                seq=self.mp_id,
                commander=COMMANDER,
                mp_id=self.mp_id,
                mp_name=mp,
                attempt=1,
                fixture=self.fixture,
                frame_pos_m=np.array(pos),
                frame_quat_wxyz=np.array(quat),
                wall_ns=time.monotonic_ns(),
            )
        )
        for c in set_points(mp, self.frame, p, commander=COMMANDER, mp_id=self.mp_id, **kw):  # type: ignore[arg-type]
            self.cmd[c.arm].put(c)

    def hand_y_m(self) -> float:
        """The hands' mean position along the insertion axis, object frame [m]."""
        with self.lock:
            ys = [float(object_coords(self.frame, s.O_T_EE[12:15])[1]) for s in self.states.values()]
        return sum(ys) / len(ys)

    def estimator_time_s(self) -> float:
        with self.lock:
            return self.estimator_ns * 1e-9

    def until(
        self, predicate: Callable[[], object], sim_s: float, clock: Callable[[], float] | None = None
    ) -> bool:
        """Poll ``predicate`` for ``sim_s`` of sim time on ``clock`` (default: the sim's)."""
        clock = clock or self.sim_time_s
        end = clock() + sim_s
        deadline = time.monotonic() + MESSAGE_TIMEOUT_S
        while clock() < end and time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(SIM_POLL_S)
        return bool(predicate())

    def clip_fixing(self, p: SkillParams) -> tuple[int, ...]:
        wait_for(lambda: len(self.states) == 2, MESSAGE_TIMEOUT_S, "arm state")
        self.run("stretch", p)
        self.until(lambda: False, 0.3)
        self.run("contact", p)
        y0 = self.hand_y_m()
        # The contact MP's limits are the supervisor's: its time, and its travel (the hands past the clip).
        # Its time on the estimator's clock: a free-running sim on a loaded machine ran past the
        # limit before the estimator had read the ticks in which it established contact.
        if not self.until(
            lambda: self.zeta() == (0, 1) or self.hand_y_m() - y0 > CONTACT_TRAVEL_LIMIT_M,
            CONTACT_TIMEOUT_S,
            self.estimator_time_s,
        ) or self.zeta() != (0, 1):
            return self.zeta()  # missed contact: the contact MP ran to its limit
        self.run("pause", p)
        self.until(lambda: False, PAUSE_S)
        self.run("insertion", p)
        self.insertion_start_s = self.sim_time_s()
        # On the estimator's clock: a free-running sim may be ahead of what it has read.
        self.until(lambda: len(self.zeta()) >= 3, INSERTION_TIMEOUT_S, self.estimator_time_s)
        with self.lock:
            hold = {a: float(object_coords(self.frame, s.O_T_EE[12:15])[1]) for a, s in self.states.items()}
        self.run("fixed", p, hold_y_m=hold)
        self.until(lambda: False, 0.2)
        return self.zeta()


def start_estimator(cell: Cell) -> Child:
    return spawn(
        "estimator",
        python_module("services.estimator", "--connect", cell.endpoint, "--cell", cell.keys.cell),
        echo=None,
    )


def params(height_m: float = 0.0) -> SkillParams:
    return SkillParams(
        height_m=height_m, half_span_m=SCENE.cable.span_m / 2, approach_m=SCENE.cable.approach_m
    )


@pytest.mark.parametrize("clock", ["free", "realtime"])
def test_a_scripted_insertion_gives_zeta_0_1_0_with_the_detachment_right_after_the_snap_in(
    sim_factory, bus_to, clock: str
) -> None:
    cell = sim_factory("--start-fixture", "P4", "--clock", clock)
    bus = bus_to(cell)
    est = start_estimator(cell)
    try:
        assert bus.wait_alive(cell.keys.alive("estimator", "estimator"), MESSAGE_TIMEOUT_S)
        sup = Supervisor(bus, cell.keys, "P4")
        zeta = sup.clip_fixing(params())
        wait_for(lambda: len(sup.status) > 0, MESSAGE_TIMEOUT_S, "estimator status")
    finally:
        assert est.stop() == 0, "\n".join(est.lines[-20:])
    with sup.lock:
        timeline = [(e.detector, e.state, round(e.stamp_ns * 1e-9, 3), e.mp_id) for e in sup.events]
    last = sup.status[-1].message if sup.status else "-"
    print(clock, "events", timeline, "snap", sup.snap_ns, "ins", sup.insertion_start_s, "estimator:", last)
    # [0, 1, 0]; on a loaded machine this test process may remove the forces so
    # late that the estimator rightly sees the rear wall next: [0, 1, 0, 1].
    assert zeta[:3] == (0, 1, 0) and len(zeta) <= 4
    assert sup.snap_ns is not None, "the cable never entered the pocket"
    with sup.lock:
        detach = [e for e in sup.events if e.detector == "cci" and e.state == 0][0]
    delay_s = (detach.stamp_ns - sup.snap_ns) * 1e-9
    print(f"{clock}: detachment {delay_s * 1e3:+.1f} ms after the true snap-in")
    # "Within 50 ms of the snap-in": the force may start to fall a little before
    # the cable's centre passes the pocket-flag line.
    assert abs(delay_s) <= DETACH_AFTER_SNAP_S
    assert sup.indicators > 1000
    st = sup.status[-1]
    assert st.bad_samples == 0 and st.ticks > 1000


def test_at_a_height_that_misses_the_clip_zeta_stays_0(sim_factory, bus_to) -> None:
    # P1 is U1 at dz = -10 mm: at the design height the cable passes over it.
    cell = sim_factory("--start-fixture", "P1", "--clock", "free")
    bus = bus_to(cell)
    est = start_estimator(cell)
    try:
        assert bus.wait_alive(cell.keys.alive("estimator", "estimator"), MESSAGE_TIMEOUT_S)
        sup = Supervisor(bus, cell.keys, "P1")
        zeta = sup.clip_fixing(params())
    finally:
        assert est.stop() == 0, "\n".join(est.lines[-20:])
    assert zeta == (0,)
    assert sup.snap_ns is None
