"""Fault scenarios on real processes: what the cell does when one of its parts fails.

``clipfix-bench faults --json`` runs each scenario on a fresh cell of real
processes on loopback zenoh (the real-time clock: a stopped process must not
stop the sim's clock) and prints, per scenario, the measured reaction (ms of
sim time), whether it passed, and what was lost. The e2e tests call the same
functions (``tests/e2e/test_faults.py``).

- ``estimator-kill`` / ``estimator-stop``: the estimator is SIGKILLed or
  SIGSTOPped 0.1 s into an insertion. The sim's watchdog (``sim.safety``)
  holds both arms at most ``estimator_silence_s`` (20 ms) of sim time after
  the last indicators came in; the supervisor reports the fault; no clip sees
  more than the force it had at the signal plus 2 N.
- ``supervisor-stop``: the supervisor is SIGSTOPped 0.1 s into an insertion.
  Its renewals stop, and the sim holds each arm at the set-point deadline
  (``setpoint_validity_s``, 300 ms after the last renewal or switch).
- ``sim-restart``: the sim is SIGKILLed 0.1 s into an insertion and started
  again (with the cable at the fixture, as a real cell's stays). The
  estimator restarts its tick stream on the new epoch; the supervisor starts
  the fixture over, counted as a fault, not a failed attempt, and completes.
- ``recorder-kill``: the recorder is SIGKILLed; its record reads back, with at
  most its sync period (0.5 s) of samples missing.
- ``lossy-bus``: Table I live (one trial a cell) over a clean bus and with 5 %
  of the arms' states dropped (``clipfix-sim --fault-drop``): the strict
  detection success stays within 10 points, and the estimator counts the gaps.
- ``force-limit``: a commander pushes an arm 25 N (plus a 10 N spring) down
  onto the board. The sim's force limit (30 N for 5 ms) holds it and reports it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus
from common.frames import quat_to_mat
from common.renewal import RENEW_EVERY_S, Renewer
from common.setpoints import mp_command
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    ClipTruth,
    GripperCommand,
    Indicators,
    MPCommand,
    SetpointRenewal,
    SimStatus,
    SupervisorStatus,
    decode,
)
from common.wire.record import RecordReader
from common.wire.vocabulary import ARM_NAMES as ARMS
from common.wire.vocabulary import Role
from services.launch.processes import Child, free_port, python_module, sim_cpu_args, spawn
from services.recorder.node import SYNC_PERIOD_S
from sim.safety import SafetyLimits
from sim.scene import Scene

FAULT_CELL = "faults"
FIXTURE = "P4"  # C3 at its design height: the first insertion comes within a few seconds
SIGNAL_AFTER_S = 0.1  # sim time into the insertion when the fault is injected
CLIP_FORCE_MARGIN_N = 2.0  # no clip may see more than its force at the fault plus this
START_TIMEOUT_S = 60.0
EVENT_TIMEOUT_S = 60.0  # wall time for the insertion to come, or the sim's reaction
POLL_S = 0.005  # how often a wait looks again [s of wall time]
CLEAR_XYZ_M = (0.47, -0.24, 0.08)  # over bare board, clear of P4 (the right hand starts at 0.53, -0.20)
SETTLED_S = 1.5  # sim time by which the arms rest in their start pose [s]
RESTART_RECOVERY_S = 2.0  # sim time of a restarted sim by which the supervisor commands it again [s]
LOSSY_MAX_POINTS = 10.0  # detection success may differ by this many points at 5 % loss
LOSSY_TIMEOUT_S = 1800.0  # one live Table I [s]
ROUTE_TIMEOUT_S = 300.0  # wall time for the supervisor to finish its route after a restart [s]
LIMITS = SafetyLimits()


@dataclass
class FaultResult:
    """One scenario's outcome: its reaction against its limit, and what was lost."""

    name: str
    passed: bool
    reaction_ms: float | None  # sim time from the fault's cause to the sim's hold [ms]
    limit_ms: float  # the reaction it must not exceed [ms]
    lost: str  # what the fault cost, e.g. "nothing: the arms held, the route stopped as a fault"
    detail: dict[str, Any] = field(default_factory=dict)


class Observer:
    """Everything the scenarios look at, from the bus (thread-safe).

    The 1 kHz keys wait in latest-value inboxes and are decoded only when a
    scenario looks (``pull``): decoding 3000 messages a second in callbacks
    here took a CPU from the processes under test.
    """

    def __init__(self, bus: ZenohBus, keys: Keys) -> None:
        self.lock = threading.Lock()
        self.states: dict[str, ArmState] = {}
        self.status: list[SimStatus] = []
        self.supervisor: SupervisorStatus | None = None
        self.indicator_ns = 0  # stamp of the newest indicators
        self.renewal_ns = 0  # the sim time the newest renewal came in at
        self.truth: list[tuple[int, np.ndarray]] = []  # (stamp, force per clip)
        self.clips: tuple[str, ...] = ()
        self.epoch = 0  # the sim instance of the newest state
        self.epochs: list[int] = []  # every sim instance seen, in order
        self.commanded_ns: dict[int, int] = {}  # per sim instance: when a commanded set-point first showed
        self._states_in = {
            a: bus.queue(keys.arm_state(a), maxlen=1, keep_latest=True, expect=ArmState) for a in ARMS
        }
        self._indicators_in = bus.queue(
            keys.estimator_indicators(), maxlen=1, keep_latest=True, expect=Indicators
        )
        for a in ARMS:  # 20 Hz each: a callback notes the sim time each one came in at
            bus.subscribe(keys.arm_renew(a), self._on_renewal, expect=SetpointRenewal)
        bus.subscribe(keys.sim_status(), self._on_status, expect=SimStatus)
        bus.subscribe(keys.supervisor_status(), self._on_supervisor, expect=SupervisorStatus)
        bus.subscribe(keys.sim_truth(), self._on_truth, expect=ClipTruth)

    def pull(self) -> None:
        """Take in the newest state of each arm and indicators."""
        with self.lock:
            for inbox in self._states_in.values():
                if (m := inbox.try_recv()) is not None:
                    self._take_state(m)
            if (i := self._indicators_in.try_recv()) is not None:
                self.indicator_ns = max(self.indicator_ns, i.stamp_ns)

    def _on_renewal(self, _m: SetpointRenewal) -> None:
        self.pull()
        with self.lock:
            self.renewal_ns = min((s.stamp_ns for s in self.states.values()), default=0)

    def _take_state(self, m: ArmState) -> None:
        if m.epoch != self.epoch:  # a sim (re)started: its clock starts again
            self.epoch = m.epoch
            self.states.clear()
            self.epochs.append(m.epoch)
        if m.mp_id and m.epoch not in self.commanded_ns:
            self.commanded_ns[m.epoch] = m.stamp_ns
        self.states[m.arm] = m

    def _on_status(self, m: SimStatus) -> None:
        with self.lock:
            self.status.append(m)

    def _on_supervisor(self, m: SupervisorStatus) -> None:
        with self.lock:
            self.supervisor = m

    def _on_truth(self, m: ClipTruth) -> None:
        with self.lock:
            self.clips = m.clips
            self.truth.append((m.stamp_ns, m.force_n.copy()))

    def now_s(self) -> float:
        self.pull()
        with self.lock:
            return min((s.stamp_ns for s in self.states.values()), default=0) * 1e-9

    def held(self, codes: tuple[str, ...]) -> list[SimStatus]:
        with self.lock:
            return [s for s in self.status if s.code in codes]

    def mp(self) -> str:
        with self.lock:
            return self.supervisor.mp if self.supervisor is not None else ""

    def clip_force(self, clip: str, since_ns: int = 0, until_ns: int | None = None) -> float:
        """The largest truth force on ``clip`` in [since_ns, until_ns] [N] (0 without samples)."""
        with self.lock:
            if clip not in self.clips:
                return 0.0
            i = self.clips.index(clip)
            vals = [f[i] for t, f in self.truth if t >= since_ns and (until_ns is None or t <= until_ns)]
        return float(max(vals, default=0.0))

    def last_clip_force(self, clip: str) -> float:
        with self.lock:
            if clip not in self.clips or not self.truth:
                return 0.0
            return float(self.truth[-1][1][self.clips.index(clip)])

    def pushing(self) -> dict[str, float]:
        """Each arm's feed-forward force now [N]."""
        self.pull()
        with self.lock:
            return {a: float(np.linalg.norm(s.O_F_ff_K[:3])) for a, s in self.states.items()}


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until true; raise TimeoutError naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(POLL_S)


@dataclass
class FaultCell:
    """The processes of one scenario and the observer's bus."""

    endpoint: str
    keys: Keys
    bus: ZenohBus
    seen: Observer
    children: dict[str, Child]
    argv: dict[str, list[str]]


@contextmanager
def fault_cell(*names: str) -> Iterator[FaultCell]:
    """A fresh cell at ``FIXTURE`` with the sim and ``names`` (estimator, vision, supervisor) running."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(FAULT_CELL)
    common = ["--cell", FAULT_CELL, "--log-level", "WARNING"]
    argv = {
        "sim": python_module(
            "services.sim",
            "--listen",
            endpoint,
            *common,
            "--start-fixture",
            FIXTURE,
        ),
        "estimator": python_module("services.estimator", "--connect", endpoint, *common),
        "vision": python_module("services.vision", "--connect", endpoint, *common),
        "supervisor": python_module(
            "services.supervisor",
            "run",
            "--fixture",
            FIXTURE,
            "--json",
            "--max-iterations",
            "1",
            "--connect",
            endpoint,
            *common,
        ),  # fmt: skip
    }
    # The CPUs as clipfix-launch lays them out: the sim alone on the last one, spinning,
    # everyone else (this process too) on the rest.
    mine = _affinity()
    rest: list[str] = []
    if mine is not None and len(mine) >= 2:
        argv["sim"] += sim_cpu_args(mine[-1])
        rest = ["taskset", "-c", ",".join(str(c) for c in mine[:-1])]
        for name in ("estimator", "vision", "supervisor"):
            argv[name] = rest + argv[name]
        os.sched_setaffinity(0, mine[:-1])
    children: dict[str, Child] = {}
    bus = ZenohBus(BusConfig(connect=(endpoint,)))
    try:
        children["sim"] = spawn("sim", argv["sim"], echo=None)
        if not bus.wait_alive(keys.alive(Role.SIM, Role.SIM), START_TIMEOUT_S):
            raise RuntimeError("the sim never came up:\n" + "\n".join(children["sim"].lines[-20:]))
        seen = Observer(bus, keys)
        for name in names:
            if name == "supervisor":
                continue
            children[name] = spawn(name, argv[name], echo=None)
            if not bus.wait_alive(keys.alive(name, name), START_TIMEOUT_S):
                raise RuntimeError(f"the {name} never came up:\n" + "\n".join(children[name].lines[-20:]))
        if "supervisor" in names:
            children["supervisor"] = spawn("supervisor", argv["supervisor"], echo=None)
        yield FaultCell(endpoint, keys, bus, seen, children, argv)
    finally:
        for child in children.values():
            child.signal_group(signal.SIGCONT)  # a stopped child cannot take its SIGTERM
        for child in children.values():
            child.stop()
        bus.close()
        if mine is not None:
            os.sched_setaffinity(0, mine)


def _both_held(pushing: dict[str, float]) -> bool:
    """Whether both arms report no feed-forward force (``Observer.pushing``)."""
    return len(pushing) == len(ARMS) and all(v < 1e-9 for v in pushing.values())


def _wait_sim(seen: Observer, dt_s: float, what: str) -> None:
    """Wait until ``dt_s`` of sim time has passed from now."""
    end = seen.now_s() + dt_s
    wait_until(lambda: seen.now_s() >= end, EVENT_TIMEOUT_S, what)


def _wait_hold(seen: Observer, code: str) -> SimStatus:
    """The sim's first status with ``code``; TimeoutError naming the statuses that came instead."""
    try:
        wait_until(lambda: bool(seen.held((code,))), EVENT_TIMEOUT_S, f"the sim's {code!r}")
    except TimeoutError as exc:
        with seen.lock:
            other = [f"{m.code}: {m.message}" for m in seen.status if m.level != "info"]
        raise TimeoutError(f"{exc}; the sim reported instead: {other or 'nothing'}") from None
    return seen.held((code,))[0]


def _affinity() -> list[int] | None:
    """The CPUs this process may run on (None where Linux affinity is not available)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


class FaultNotReached(TimeoutError):
    """The cell never came to the point where the fault is injected (a busy machine can starve
    the estimator past the sim's watchdog first): the scenario measured nothing about its fault."""


def _into_insertion(cell: FaultCell) -> float:
    """Wait until the supervisor's insertion has run ``SIGNAL_AFTER_S``; the sim time then [s].

    Raises:
        FaultNotReached: the insertion did not come (the message names what the cell reported).
    """
    seen = cell.seen
    try:
        wait_until(lambda: seen.mp() == "insertion", EVENT_TIMEOUT_S, "the supervisor's insertion")
    except TimeoutError as exc:
        with seen.lock:
            other = [f"{m.code}: {m.message}" for m in seen.status if m.level != "info"]
            where = "none" if seen.supervisor is None else f"{seen.supervisor.state} {seen.supervisor.mp!r}"
        raise FaultNotReached(
            f"{exc} (the supervisor's status: {where}; the sim's: {other or 'nothing'})"
        ) from None
    _wait_sim(seen, SIGNAL_AFTER_S, "time into the insertion")
    return seen.now_s()


def _supervisor_json(child: Child, timeout_s: float = EVENT_TIMEOUT_S) -> dict[str, Any] | None:
    """The supervisor's result JSON (printed over several lines) once it has exited."""
    try:
        child.popen.wait(timeout_s)
    except Exception:  # noqa: BLE001
        return None
    child.stop()  # joins the pump: every line is in
    text = "\n".join(child.lines)
    start = text.find("{")
    if start < 0:
        return None
    try:
        return dict(json.loads(text[start : text.rindex("}") + 1]))
    except (json.JSONDecodeError, ValueError):
        return None


def _fault_outcome(result: dict[str, Any] | None) -> str:
    if not result or not result.get("fixtures"):
        return "no result"
    return str(result["fixtures"][-1].get("outcome", ""))


def estimator_fault(sig: signal.Signals = signal.SIGKILL) -> FaultResult:
    """The estimator killed or stopped mid-insertion (see the module docstring)."""
    name = "estimator-kill" if sig == signal.SIGKILL else "estimator-stop"
    limit_ms = LIMITS.estimator_silence_s * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        _into_insertion(cell)
        clip_ns = int(seen.now_s() * 1e9)
        clip_at_fault = seen.last_clip_force(FIXTURE)
        cell.children["estimator"].signal_group(sig)
        wait_until(
            lambda: bool(seen.held(("estimator_lost",))), EVENT_TIMEOUT_S, "the sim's estimator watchdog"
        )
        hold = seen.held(("estimator_lost",))[0]
        seen.pull()
        with seen.lock:
            last_indicator_ns = seen.indicator_ns
        reaction_ms = (hold.stamp_ns - last_indicator_ns) * 1e-6
        wait_until(
            lambda: seen.now_s() >= hold.stamp_ns * 1e-9 + 0.5, EVENT_TIMEOUT_S, "0.5 s after the hold"
        )
        pushing = seen.pushing()
        clip_after = seen.clip_force(FIXTURE, since_ns=clip_ns)
        result = _supervisor_json(cell.children["supervisor"])
    outcome = _fault_outcome(result)
    checks = {
        "reaction within the limit (+1 tick: the hold follows the tick that found it)": reaction_ms
        <= limit_ms + 1.5,
        "both arms held, no feed-forward": _both_held(pushing),
        "clip force at most its force at the fault + 2 N": clip_after <= clip_at_fault + CLIP_FORCE_MARGIN_N,
        "the supervisor reported the fault": outcome == "fault: estimator_lost",
    }
    return FaultResult(
        name,
        all(checks.values()),
        round(reaction_ms, 2),
        limit_ms,
        "nothing: the arms held where they were; the route stopped as a fault, not a failed attempt",
        {
            "checks": checks,
            "clip_force_at_fault_n": round(clip_at_fault, 2),
            "clip_force_after_n": round(clip_after, 2),
            "supervisor_outcome": outcome,
            "hold": hold.message,
        },  # fmt: skip
    )


def supervisor_stall() -> FaultResult:
    """The supervisor stopped mid-insertion: the arms hold at the set-point deadline."""
    limit_ms = LIMITS.setpoint_validity_s * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        _into_insertion(cell)
        stop_s = seen.now_s()
        cell.children["supervisor"].signal_group(signal.SIGSTOP)
        wait_until(
            lambda: len(seen.held(("setpoint_expired",))) >= 1, EVENT_TIMEOUT_S, "the set-point deadline"
        )
        holds = seen.held(("setpoint_expired",))
        seen.pull()
        with seen.lock:
            renewal_ns = seen.renewal_ns
        # The deadline runs from the last renewal or the last switch (a reflex the estimator
        # fired meanwhile); the hold message names how long the commander was silent.
        reaction_ms = (holds[0].stamp_ns - renewal_ns) * 1e-6
        _wait_sim(seen, 0.3, "after the hold")
        pushing = seen.pushing()
        cell.children["supervisor"].signal_group(signal.SIGCONT)
        result = _supervisor_json(cell.children["supervisor"])
    outcome = _fault_outcome(result)
    checks = {
        "held at the deadline (after the last renewal, within one renewal period)": (
            limit_ms - 1.0 <= reaction_ms <= limit_ms + RENEW_EVERY_S * 1e3 + 1.5
        ),
        "both arms held, no feed-forward": _both_held(pushing),
        "the supervisor reported the fault once resumed": outcome == "fault: setpoint_expired",
    }
    return FaultResult(
        "supervisor-stop",
        all(checks.values()),
        round(reaction_ms, 2),
        limit_ms,
        "nothing: the arms held; the supervisor, resumed, stopped its route as a fault",
        {
            "checks": checks,
            "stopped_at_s": round(stop_s, 3),
            "holds": [h.message for h in holds],
            "supervisor_outcome": outcome,
        },  # fmt: skip
    )


def _hand_at(mp_id: int, name: str, xyz: Sequence[float], **kw: Any) -> MPCommand:
    """A set-point of the right hand at ``xyz`` (world) from the force-limit scenario's commander.

    In the frame of ``FIXTURE`` turned about z only, as the skill's set-points are: the hand
    then keeps the orientation it has (down, yawed with the fixture), and ``kw``'s gains
    and forces act along the world's axes turned by that yaw (z is z).
    """
    _, quat = Scene().design_frame(FIXTURE)
    rot = quat_to_mat(quat)
    return mp_command(arm="right", commander="faults", mp_id=mp_id, mp_name=name, frame_pos_m=(0.0, 0.0, 0.0),
                      frame_quat_wxyz=quat, target_pos_m=tuple(rot.T @ np.asarray(xyz, dtype=float)),
                      **kw)  # fmt: skip


def force_limit() -> FaultResult:
    """A commander pushes an arm into the board: the sim's force limit holds it."""
    limit_ms = LIMITS.sustain_s * 1e3
    with fault_cell() as cell:
        seen, bus, keys = cell.seen, cell.bus, cell.keys
        bus.declare_alive(keys.alive(Role.COMMANDER, "faults"))
        renewer = Renewer(bus, keys, "faults", ARMS).start()
        try:
            # The arms settle into their start pose in the first second.
            wait_until(lambda: seen.now_s() >= SETTLED_S, EVENT_TIMEOUT_S, "the arms to settle")
            cmd_pub = bus.publisher(keys.arm_command("right"), drop=False)
            # Free the hands and take the right one clear of every clip, over bare board.
            for arm in ARMS:
                bus.publisher(keys.gripper_command(arm), drop=False).put(
                    GripperCommand(stamp_ns=0, seq=1, arm=arm, commander="faults", grasp=False)
                )
            _wait_sim(seen, 0.3, "the grippers to open")
            seen.pull()
            with seen.lock:
                start = np.array(seen.states["right"].O_T_EE[12:15])
            # In 5 mm steps, 20 ms of sim time apart: a jump would trip the spring limit.
            steps = max(1, int(np.ceil(np.linalg.norm(np.subtract(CLEAR_XYZ_M, start)) / 0.005)))
            for i, f in enumerate(np.linspace(0.0, 1.0, steps + 1)[1:], start=1):
                cmd_pub.put(_hand_at(i, "clear of the clips", start + f * np.subtract(CLEAR_XYZ_M, start)))
                _wait_sim(seen, 0.02, "the hand's step")
            _wait_sim(seen, 1.0, "the hand over bare board")
            # The board's top is at z = 0.05 m: the target 3 cm below it, with a 500 N/m
            # spring along z (15 N there) and a 25 N feed-forward push down.
            x, y, _ = CLEAR_XYZ_M
            cmd = _hand_at(
                steps + 1, "push into the board", (x, y, 0.02),
                stiffness_n_m=(2000.0, 2000.0, 500.0), force_n=(0.0, 0.0, -25.0),
            )  # fmt: skip
            over: list[int] = []

            def watch(m: ArmState) -> None:
                if (
                    m.arm == "right"
                    and not over
                    and np.linalg.norm(m.O_F_ext_hat_K[:3]) > LIMITS.external_force_n
                ):
                    over.append(m.stamp_ns)

            bus.subscribe(keys.arm_state("right"), watch, expect=ArmState)
            cmd_pub.put(cmd)
            hold = _wait_hold(seen, "force_limit")
            _wait_sim(seen, 0.2, "after the hold")
            pushing = seen.pushing()
        finally:
            renewer.stop()
    reaction_ms = (hold.stamp_ns - over[0]) * 1e-6 if over else None
    checks = {
        "held once the force had been over the limit for the sustain time": (
            reaction_ms is not None and limit_ms - 1.5 <= reaction_ms <= limit_ms + 1.5
        ),
        "the pushing arm has no feed-forward after the hold": pushing.get("right", 1.0) < 1e-9,
        "reported on the right arm": hold.arm == "right",
    }
    return FaultResult(
        "force-limit",
        all(checks.values()),
        None if reaction_ms is None else round(reaction_ms, 2),
        limit_ms,
        "nothing: the arm held; the commander's set-point was dropped",
        {"checks": checks, "hold": hold.message},
    )


def sim_restart() -> FaultResult:
    """The sim killed mid-insertion and started again: estimator and supervisor carry on."""
    limit_ms = RESTART_RECOVERY_S * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        _into_insertion(cell)
        old_sim = cell.children["sim"]
        old_sim.signal_group(signal.SIGKILL)
        old_sim.stop()
        seen.pull()
        with seen.lock:
            first_epoch = seen.epoch
        cell.children["sim"] = spawn("sim", cell.argv["sim"], echo=None)
        wait_until(
            lambda: seen.now_s() >= 0 and seen.epoch != first_epoch,
            EVENT_TIMEOUT_S,
            "the restarted sim's states",
        )
        seen.pull()
        with seen.lock:
            new_epoch = seen.epoch
        wait_until(
            lambda: seen.now_s() >= 0 and new_epoch in seen.commanded_ns,
            EVENT_TIMEOUT_S,
            "the supervisor's set-points",
        )
        # Sim time of the new instance, from its start to the supervisor's first set-point in force.
        reaction_ms = seen.commanded_ns[new_epoch] * 1e-6
        result = _supervisor_json(cell.children["supervisor"], timeout_s=ROUTE_TIMEOUT_S)
        estimator_alive = cell.children["estimator"].alive()
        with seen.lock:
            reports = [
                f"{m.stamp_ns * 1e-9:.3f} s {m.code}: {m.message}" for m in seen.status if m.level != "info"
            ]
        sup_log = cell.children["supervisor"].lines[-8:]
    fixtures = (result or {}).get("fixtures") or [{}]
    outcome = str(fixtures[-1].get("outcome", "no result"))
    faults = int(fixtures[-1].get("faults", 0))
    checks = {
        "the supervisor commanded the new sim within the limit": reaction_ms <= limit_ms,
        "the estimator lived through it": estimator_alive,
        "the fixture started over, counted as a fault": faults >= 1,
        "the route then completed": outcome == "success",
    }
    return FaultResult(
        "sim-restart",
        all(checks.values()),
        round(reaction_ms, 2),
        limit_ms,
        "the attempt in progress (started over, counted as a fault); nothing else",
        {
            "checks": checks,
            "supervisor_outcome": outcome,
            "faults": faults,
            "sim_reports": reports,
            "supervisor_log": sup_log,
        },  # fmt: skip
    )


def recorder_kill() -> FaultResult:
    """The recorder SIGKILLed after 3 s of a running cell: the record reads back to within its sync."""
    limit_ms = SYNC_PERIOD_S * 1e3
    with tempfile.TemporaryDirectory(prefix="clipfix-faults-") as tmp, fault_cell() as cell:
        path = Path(tmp) / "run.cfxrec"
        argv = python_module(
            "services.recorder", "--connect", cell.endpoint, "--cell", FAULT_CELL, "--out", str(path)
        )
        recorder = spawn("recorder", argv, echo=None)
        try:
            if not cell.bus.wait_alive(cell.keys.alive(Role.RECORDER, Role.RECORDER), START_TIMEOUT_S):
                raise RuntimeError("the recorder never came up:\n" + "\n".join(recorder.lines[-20:]))
            _wait_sim(cell.seen, 3.0, "3 s of the cell")
            kill_ns = time.monotonic_ns()  # the clock the recorder stamps recv_ns with
            recorder.signal_group(signal.SIGKILL)
            recorder.popen.wait(START_TIMEOUT_S)
        finally:
            recorder.stop()
        reader = RecordReader(path)
        last_ns, count = 0, 0
        for r in reader:  # a record the kill cut in two is ignored
            decode(r.payload)
            last_ns, count = r.recv_ns, count + 1
    missing_ms = (kill_ns - last_ns) * 1e-6 if count else math.inf
    checks = {
        "the record reads back": count > 0,
        "at most the sync period is missing": missing_ms <= limit_ms,
    }
    return FaultResult(
        "recorder-kill",
        all(checks.values()),
        round(missing_ms, 1),
        limit_ms,
        f"the last {missing_ms:.0f} ms of samples (wall time), a cut record's {reader.truncated_bytes} bytes",
        {"checks": checks, "records": count},
    )


def lossy_bus(trials: int = 1, drop: float = 0.05) -> FaultResult:
    """Table I live, once over a clean bus and once with ``drop`` of the arms' states lost.

    The success counts must stay within ``LOSSY_MAX_POINTS`` of each other; the
    estimator reports the gaps it saw (``estimator_counted``).
    """
    rates: dict[str, float] = {}
    gaps = 0
    with tempfile.TemporaryDirectory(prefix="clipfix-lossy-") as tmp:
        for name, extra in (("clean", []), ("lossy", ["--fault-drop", str(drop), "--fault-seed", "1"])):
            out = Path(tmp) / name
            argv = ["table1", "--live", "--trials", str(trials), "--out", str(out), *extra]
            done = subprocess.run(
                python_module("services.tools.experiment.cli", *argv),
                capture_output=True,
                text=True,
                timeout=LOSSY_TIMEOUT_S,
            )
            if done.returncode != 0:
                raise RuntimeError(f"table1 --live ({name}) exited {done.returncode}: {done.stderr[-800:]}")
            report = json.loads((out / "table1_live.json").read_text())
            ok = report["summary"]["successes"]["live"]["cci"]["strict"]
            rates[name] = 100.0 * ok / max(1, len(report["trials"]))
            if name == "lossy":
                gaps = sum(int(t.get("estimator_counted", {}).get("gaps", 0)) for t in report["trials"])
    points = abs(rates["clean"] - rates["lossy"])
    checks = {
        f"strict success within {LOSSY_MAX_POINTS:g} points of the clean run": points <= LOSSY_MAX_POINTS,
        "the estimator reported the gaps": gaps > 0,
    }
    return FaultResult(
        "lossy-bus",
        all(checks.values()),
        None,
        0.0,
        f"{points:.0f} points of detection success (clean {rates['clean']:.0f} %, {drop:.0%} lost "
        f"{rates['lossy']:.0f} %); the estimator counted {gaps} gaps",
        {"checks": checks, "success_pct": rates, "gaps": gaps},
    )


SCENARIOS: dict[str, Callable[[], FaultResult]] = {
    "estimator-kill": lambda: estimator_fault(signal.SIGKILL),
    "estimator-stop": lambda: estimator_fault(signal.SIGSTOP),
    "supervisor-stop": supervisor_stall,
    "force-limit": force_limit,
    "sim-restart": sim_restart,
    "recorder-kill": recorder_kill,
    "lossy-bus": lossy_bus,
}


def run(names: list[str] | None = None) -> dict[str, Any]:
    """Every scenario of ``names`` (default: all), one fresh cell each."""
    out: list[dict[str, Any]] = []
    for name in names or list(SCENARIOS):
        t0 = time.monotonic()
        try:
            r = SCENARIOS[name]()
        except (TimeoutError, RuntimeError) as exc:
            r = FaultResult(name, False, None, 0.0, f"the scenario did not complete: {exc}")
        d = asdict(r)
        d["wall_s"] = round(time.monotonic() - t0, 1)
        out.append(d)
    return {"scenarios": out, "passed": sum(1 for d in out if d["passed"]), "total": len(out)}
