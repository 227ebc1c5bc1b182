"""``clipfix-experiment table1|table2 --live``: a table's trials through the real processes on zenoh.

Per trial, a fresh ``clipfix-sim`` builds the trial's cell as built (its
varied scene written as a scene file, its noise and robot seeds, truth at
1 kHz) on the lock-step clock, with this process's ``BusCommander`` as its
follower (``--follow commander``), and a fresh ``clipfix-estimator`` judges
its ticks. The commander drives the script the in-process harness drives
(``sim.script.TrialScript``): it takes each tick's arm states and truth,
sends what the script says (the MP's context to the estimator, as the
supervisor does, then both arms' set-points) and acks the tick, so the sim
applies every set-point at the tick the in-process run does. What the
estimator process publishes (its events, its indicators) is recorded and
scored with the rule the in-process trials are scored with
(``services.tools.experiment.trials.result_of``), then compared with the in-process
run of the same trial (``services.tools.experiment.compare``).

One sim and one estimator per trial: the sim has no way to start a trial
over, and a fresh estimator is what the in-process run feeds.

With fault rates (``--fault-drop`` etc., ``common.faults``) the sim drops,
duplicates and reorders that share of the arm states it publishes, for the
estimator and this commander alike. The commander replays the same faults
(same rates, same seed, the same samples fed) to know which states of a tick
come, waits for exactly those, and acts on the newest state of each arm it
has: a lossy link as a commander sees it, never a wait for a dropped sample.

The first MP (stretch) applies at the first tick, before anything is seen:
its set-points go to the sim before the estimator (whose liveliness the sim's
first tick waits for) is started, and the first tick's state proves that they
made it (its ``mp_id``); a trial where they did not is an error, never a
silent difference.
"""

from __future__ import annotations

import itertools
import os
import queue
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus
from common.clock import ClockFollower
from common.errors import ClipFixError, ConfigError
from common.faults import FaultInjector, FaultRates
from common.primitives import ARMS, FixtureFrame, object_coords
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    ClipTruth,
    ContactEvent,
    EstimatorStatus,
    Indicators,
    Message,
    MPContext,
)
from services.core.estimator import ContactEstimator, EstimatorConfig
from services.estimator.node import ROLE as ESTIMATOR_ROLE
from services.launch.processes import Child, free_port, python_module, spawn, stop_all
from services.sim.server import COMMANDER_ROLE, SIM_ROLE
from services.tools.experiment import compare
from services.tools.experiment.trials import (
    ATTEMPT,
    Job,
    Protocol,
    TrialPlan,
    _feed,
    plan_of,
    run_in_process,
)
from sim.scene import scene_to_toml
from sim.script import Order, Seen, TrialScript, resolved_params
from sim.trials import TrialRecord

# The commander's name: also its clock role (``--follow commander``), which the sim
# counts its set-points for by their ``commander`` field.
COMMANDER = COMMANDER_ROLE
TRUTH_HZ = 1000.0  # the truth of every tick, as the in-process record has it
START_TIMEOUT_S = 120.0  # a process's start (imports, the cell's build) on a loaded machine [s]
# The longest wait for one tick's messages (or the estimator's last ones); the sim waits 10 s
# for a follower's ack before it goes on without it, which this commander would see [s].
TICK_TIMEOUT_S = 60.0
POLL_S = 0.05  # how often a wait looks at its children [s]


class LiveError(ClipFixError, RuntimeError):
    """A live trial that could not be run as the in-process one: a process died, or the clock slipped."""


@dataclass
class LiveRun:
    """What one live trial showed: its record (the sim's states and truth, the script's phases),
    the estimator process's judgement, and its wall time [s]."""

    record: TrialRecord
    judgement: compare.Judgement
    wall_s: float
    estimator_status: EstimatorStatus | None = None  # its last: the arm states it counted lost


class BusCommander:
    """The trial's script over the bus, as a follower of the sim's lock-step clock.

    Args:
        bus: a bus connected to the trial's sim.
        keys: the trial's cell.
        plan: the trial.
        faults: the faults the sim injects into its arm states (replayed here).
    """

    def __init__(self, bus: ZenohBus, keys: Keys, plan: TrialPlan, faults: FaultRates | None = None) -> None:
        self.bus = bus
        self._faults: FaultInjector[tuple[str, int]] | None = (
            FaultInjector(faults) if faults is not None and faults.active else None
        )
        self._held: dict[str, ArmState] = {}  # with faults: the newest state of each arm so far
        self.estimator_status: EstimatorStatus | None = None  # its newest: what it counted lost
        self.keys = keys
        sc = plan.scene.at_fixture(plan.spec.fixture)
        fx = sc.fixture(plan.spec.fixture)
        self.fixture = plan.spec.fixture
        self.frame = FixtureFrame(fx.name, *sc.design_frame(fx.name))
        params = resolved_params(plan.spec, fx.dz_m, sc.cable.span_m, sc.cable.approach_m)
        self.script = TrialScript(plan.spec, self.frame, params, sc.control_period_s, commander=COMMANDER)
        self._ticks: queue.Queue[Message] = queue.Queue()
        self._lock = threading.Lock()
        self.events: list[ContactEvent] = []
        self.indicators: list[Indicators] = []
        self._newest_indicators = 0
        self._decls = [
            bus.subscribe(keys.arm_state_all(), self._ticks.put, expect=ArmState),
            bus.subscribe(keys.sim_truth(), self._ticks.put, expect=ClipTruth),
            bus.subscribe(keys.estimator_events(), self._on_event, expect=ContactEvent),
            bus.subscribe(keys.estimator_indicators(), self._on_indicators, expect=Indicators),
            bus.subscribe(keys.estimator_status(), self._on_estimator_status, expect=EstimatorStatus),
        ]
        self._ctx = bus.publisher(keys.supervisor_context(), express=True, drop=False)
        self._cmd = {a: bus.publisher(keys.arm_command(a), express=True, drop=False) for a in ARMS}
        self._alive = bus.declare_alive(keys.alive(COMMANDER_ROLE, COMMANDER))
        self.clock: ClockFollower | None = None
        self._first: list[Order] = []
        self.rows: list[tuple[float, ...]] = []
        self.tick_of_stamp: dict[int, int] = {}

    # ------------------------------------------------------------ bus threads
    def _on_event(self, m: ContactEvent) -> None:
        with self._lock:
            self.events.append(m)

    def _on_estimator_status(self, m: EstimatorStatus) -> None:
        with self._lock:
            if self.estimator_status is None or m.seq > self.estimator_status.seq:
                self.estimator_status = m

    def _on_indicators(self, m: Indicators) -> None:
        with self._lock:
            self.indicators.append(m)
            self._newest_indicators = max(self._newest_indicators, m.seq)

    # ---------------------------------------------------------------- phases
    def send_first(self, children: list[Child]) -> None:
        """Before the first tick: the first MP's set-points to the sim, then the clock token.

        The contexts wait for the estimator (:meth:`start_judging`); the set-points
        go now, once the sim's inboxes are matched, so the sim has them before its
        first tick (which waits for the estimator the caller starts next).
        """
        self._wait(lambda: all(p.matching for p in self._cmd.values()), "the sim's command inboxes", children)
        self._first = self.script.start()
        sent = self._put_set_points(self._first)
        self.clock = ClockFollower(self.bus, self.keys, COMMANDER)
        self.clock.count(sent)

    def start_judging(self, children: list[Child]) -> None:
        """Once the estimator is up: the first MP's context, which its first tick waits for."""
        self._wait(
            lambda: self.bus.wait_alive(self.keys.alive(ESTIMATOR_ROLE, ESTIMATOR_ROLE), POLL_S),
            "the estimator's liveliness",
            children,
        )
        self._wait(lambda: self._ctx.matching, "the estimator's context subscription", children)
        for order in self._first:
            self._put_context(order, 0)

    def run(self, children: list[Child]) -> int:
        """Tick by tick until the script is done; returns the trial's last tick (left unacked:
        the sim holds there until it is stopped)."""
        assert self.clock is not None, "send_first() first"
        script = self.script
        n = 0
        while True:
            n += 1
            states, truth = self._take_tick(n, children)
            mp_ids = {s.mp_id for s in states.values()}
            if n == 1 and mp_ids != {o.mp_id for o in self._first[-1:]}:
                raise LiveError(f"the first tick ran under mp_id {sorted(mp_ids)}, not the first MP's")
            stamp = truth.stamp_ns  # tick n's (a state may be older on a lossy bus)
            self.tick_of_stamp[stamp] = n
            self._record(script.phase, states, truth)
            ci = truth.clips.index(self.fixture)
            seen = Seen(
                {a: s.O_T_EE[12:15] for a, s in states.items()},  # column-major: the translation
                max(float(np.linalg.norm(s.O_dP_EE[:3])) for s in states.values()),
                bool(truth.in_pocket[ci]),
            )
            orders = script.step(seen)
            if script.done:
                return n
            for order in orders:
                self._put_context(order, stamp)
            self.clock.count(self._put_set_points(orders))
            self.clock.ack(n, stamp)

    def wait_judged(self, last: int, children: list[Child]) -> None:
        """Until the estimator has published its indicators of tick ``last`` (its events of it came first)."""

        def judged() -> bool:
            with self._lock:
                return self._newest_indicators >= last

        self._wait(judged, f"the estimator's indicators of tick {last}", children, TICK_TIMEOUT_S)

    def close(self) -> None:
        if self.clock is not None:
            self.clock.close()
        for d in self._decls:
            d.undeclare()
        self._alive.undeclare()

    # ---------------------------------------------------------------- private
    def _put_context(self, order: Order, stamp_ns: int) -> None:
        """The MP's context for the estimator, as the supervisor sends it (``_next_context``)."""
        self._ctx.put(
            MPContext(
                stamp_ns=stamp_ns,
                seq=order.mp_id,
                commander=COMMANDER,
                mp_id=order.mp_id,
                mp_name=order.mp,
                attempt=ATTEMPT,
                fixture=self.fixture,
                frame_pos_m=np.array(self.frame.pos_m),
                frame_quat_wxyz=np.array(self.frame.quat_wxyz),
                wall_ns=time.monotonic_ns(),
            )
        )

    def _put_set_points(self, orders: list[Order]) -> int:
        sent = 0
        for order in orders:
            for cmd in order.set_points:
                self._cmd[cmd.arm].put(cmd)
                sent += 1
        return sent

    def _take_tick(self, n: int, children: list[Child]) -> tuple[dict[str, ArmState], ClipTruth]:
        """Tick ``n``'s arm states and truth; the sim sends nothing newer before this commander acks.

        With faults: the states of tick ``n`` the sim sends (the replayed faults
        say which, a late one of ``n - 1`` among them), and per arm the newest
        state so far.
        """
        if self._faults is not None and n > 1:
            return self._take_lossy_tick(n, children)
        states: dict[str, ArmState] = {}
        truth: ClipTruth | None = None
        deadline = time.monotonic() + TICK_TIMEOUT_S
        while len(states) < len(ARMS) or truth is None:
            m = self._next_of_tick(n, children, deadline, "no arm states and truth")
            if m.seq < n:
                raise LiveError(f"tick {m.seq} came again at tick {n}")
            if isinstance(m, ArmState):
                states[m.arm] = m
            elif isinstance(m, ClipTruth):
                truth = m
        self._held = dict(states)
        return states, truth

    def _take_lossy_tick(self, n: int, children: list[Child]) -> tuple[dict[str, ArmState], ClipTruth]:
        assert self._faults is not None
        due = len(self._faults.feed([(arm, n) for arm in sorted(ARMS)]))
        truth: ClipTruth | None = None
        deadline = time.monotonic() + TICK_TIMEOUT_S
        while due > 0 or truth is None:
            m = self._next_of_tick(n, children, deadline, f"no truth and {due} more arm states")
            if isinstance(m, ArmState):
                due -= 1
                old = self._held.get(m.arm)
                if old is None or m.seq > old.seq:
                    self._held[m.arm] = m
            elif isinstance(m, ClipTruth):
                truth = m
        return dict(self._held), truth

    def _next_of_tick(self, n: int, children: list[Child], deadline: float, missing: str) -> Message:
        """The next arm state or truth the sim sends while this commander waits at tick ``n``.

        Raises:
            LiveError: nothing came by ``deadline`` (the message says what was ``missing``), or the
                sim went on past ``n`` without this commander's ack.
        """
        while True:
            try:
                m = self._ticks.get(timeout=POLL_S)
            except queue.Empty:
                _check(children)
                if time.monotonic() > deadline:
                    raise LiveError(f"{missing} of tick {n} within {TICK_TIMEOUT_S:g} s") from None
                continue
            if m.seq > n:
                raise LiveError(f"the sim went on to tick {m.seq} without the commander's ack of {n}")
            return m

    def _record(self, phase: int, states: dict[str, ArmState], truth: ClipTruth) -> None:
        ci = truth.clips.index(self.fixture)
        hands = [object_coords(self.frame, s.O_T_EE[12:15]) for s in states.values()]
        self.rows.append(
            (
                truth.stamp_ns * 1e-9,
                phase,
                float(truth.resist_y_n[ci]),
                float(truth.touching_opening[ci]),
                float(truth.touching_base[ci]),
                float(truth.in_pocket[ci]),
                float(truth.at_rear_wall[ci]),
                float(np.mean([h[1] for h in hands])),
                float(np.mean([h[2] for h in hands])),
                states[ARMS[0]].mp_id,
            )
        )

    def _wait(
        self, done: Callable[[], bool], what: str, children: list[Child], timeout_s: float = START_TIMEOUT_S
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            _check(children)
            if time.monotonic() > deadline:
                raise LiveError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(POLL_S)

    def published(self) -> tuple[list[ContactEvent], list[Indicators]]:
        """The estimator's events and indicators received so far."""
        with self._lock:
            return list(self.events), list(self.indicators)

    def record(self) -> TrialRecord:
        """The trial as the sim ran it; its forces are the estimator's reading (NaN where none came)."""
        a = np.array(self.rows, dtype=float).reshape(-1, 10)
        n = len(a)
        f_meas, f_push = np.full(n, np.nan), np.full(n, np.nan)
        with self._lock:
            for m in self.indicators:
                if 1 <= m.seq <= n:
                    f_meas[m.seq - 1], f_push[m.seq - 1] = m.f_c_raw_n, m.f_push_n
        return TrialRecord(
            t_s=a[:, 0],
            phase=a[:, 1].astype(int),
            f_push_n=f_push,
            f_meas_n=f_meas,
            f_true_n=a[:, 2],
            touching_opening=a[:, 3] > 0.5,
            touching_base=a[:, 4] > 0.5,
            in_pocket=a[:, 5] > 0.5,
            at_rear_wall=a[:, 6] > 0.5,
            hand_y_m=a[:, 7],
            hand_z_m=a[:, 8],
            mp_id=a[:, 9].astype(int),
        )


def _check(children: list[Child]) -> None:
    for c in children:
        if not c.alive():
            tail = "\n".join(c.lines[-20:])
            raise LiveError(f"the {c.name} process exited with {c.returncode}:\n{tail}")


_cells = itertools.count()  # each trial of this process on a cell of its own


def run_live(plan: TrialPlan, workdir: Path, faults: FaultRates | None = None) -> LiveRun:
    """Run ``plan`` through a fresh sim and estimator process (see the module docstring),
    with ``faults`` injected into the sim's arm states.

    Raises:
        LiveError: a process died or never came up, or the lock-step clock slipped.
    """
    t0 = time.perf_counter()
    scene = workdir / "scene.toml"
    scene.write_text(scene_to_toml(plan.actual))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(f"live-{os.getpid()}-{next(_cells)}")
    sim_argv = python_module(
        "services.sim", "--listen", endpoint, "--cell", keys.cell, "--scene", str(scene),
        "--start-fixture", plan.spec.fixture, "--seed", str(plan.spec.seed),
        "--robot-seed", str(plan.spec.seed if plan.spec.robot_seed is None else plan.spec.robot_seed),
        "--clock", "lockstep", "--follow", COMMANDER, "--truth-hz", f"{TRUTH_HZ:g}", "--shape-hz", "0",
        "--log-level", "warning", *(faults.argv() if faults is not None else []),
    )  # fmt: skip
    children = [spawn("sim", sim_argv, echo=None)]
    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            sim_alive = keys.alive(SIM_ROLE, "sim")
            if not bus.wait_alive(sim_alive, START_TIMEOUT_S, until=lambda: not children[0].alive()):
                _check(children)
                raise LiveError(f"the sim never declared {sim_alive}")
            commander = BusCommander(bus, keys, plan, faults)
            try:
                commander.send_first(children)
                est_argv = python_module(
                    "services.estimator",
                    *("--connect", endpoint, "--cell", keys.cell, "--log-level", "warning", "--lockstep"),
                )
                children.append(spawn("estimator", est_argv, echo=None))
                commander.start_judging(children)
                last = commander.run(children)
                commander.wait_judged(last, children)
                stop_all(children)  # the sim first stops waiting for this commander's ack
            finally:
                commander.close()
    finally:
        stop_all(children)
    record = commander.record()
    events, indicators = commander.published()
    judgement = compare.of_messages(events, indicators, commander.tick_of_stamp, len(record.t_s))
    return LiveRun(record, judgement, time.perf_counter() - t0, commander.estimator_status)


def run_compared(job: Job, faults: FaultRates | None = None) -> dict[str, Any]:
    """One trial in-process and live (with ``faults`` on its arm states), and how they compare (JSON-able)."""
    plan = plan_of(job)
    t0 = time.perf_counter()
    in_result, _cols, r = run_in_process(job)
    in_process = compare.of_outputs(_feed(ContactEstimator(plan.protocol.estimator), r))
    in_wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    head = {
        "setting": plan.setting.key,
        "trial": plan.k,
        "trial_seed": plan.trial_seed,
        "protocol_id": in_result["protocol_id"],
        "faults": faults_of(faults),
    }
    try:
        with tempfile.TemporaryDirectory(prefix="clipfix-live-") as tmp:
            run = run_live(plan, Path(tmp), faults)
    except LiveError as exc:
        wall = {"in_process": round(in_wall, 2), "live": round(time.perf_counter() - t1, 2)}
        return {**head, **compare.failed(in_process, in_result, str(exc)), "wall_s": wall}
    live = compare.scored(plan, run.record, run.judgement)
    return {
        **head,
        **compare.compare(in_process, run.judgement, in_result, live),
        "wall_s": {"in_process": round(in_wall, 2), "live": round(run.wall_s, 2)},
        "live_result": live,
        "estimator_counted": counted(run.estimator_status),
    }


def counted(st: EstimatorStatus | None) -> dict[str, int] | None:
    """What the estimator process counted lost or off the stream, from its last status."""
    if st is None:
        return None
    names = ("ticks", "gaps", "unmatched", "duplicates", "stale", "outliers", "bad_samples", "restarts")
    return {n: int(getattr(st, n)) for n in names}


def faults_of(faults: FaultRates | None) -> dict[str, Any] | None:
    """The fault rates as a trial's row keeps them (None: no faults)."""
    return asdict(faults) if faults is not None and faults.active else None


def check_protocol(p: Protocol) -> None:
    """Refuse a protocol the processes cannot run as the in-process trials do.

    Raises:
        ConfigError: the estimator's parameters are not the estimator process's defaults
            (it is started with its defaults).
    """
    if p.estimator != EstimatorConfig():
        raise ConfigError("estimator", p.estimator, "must be the defaults for --live (clipfix-estimator's)")
