"""The harness of a fault scenario: a fresh cell of real processes and what it sees on the bus.

``fault_cell`` starts the sim and the chosen processes on loopback zenoh, laid out on the
CPUs as ``clipfix-launch`` does; ``Observer`` watches the bus for the scenarios
(``services.tools.bench.faults_scenarios``), and the waits here bring a cell to the point
where a scenario injects its fault.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    ClipTruth,
    Indicators,
    SetpointRenewal,
    SimStatus,
    SupervisorStatus,
)
from common.wire.vocabulary import ARM_NAMES as ARMS
from common.wire.vocabulary import Role
from services.launch.processes import Child, free_port, python_module, sim_cpu_args, spawn

FAULT_CELL = "faults"
FIXTURE = "P4"  # C3 at its design height: the first insertion comes within a few seconds
SIGNAL_AFTER_S = 0.1  # sim time into the insertion when the fault is injected
START_TIMEOUT_S = 60.0
EVENT_TIMEOUT_S = 60.0  # wall time for the insertion to come, or the sim's reaction
POLL_S = 0.005  # how often a wait looks again [s of wall time]


class Observer:
    """Everything the scenarios look at, from the bus (thread-safe).

    The 1 kHz keys wait in latest-value inboxes and are decoded only when a
    scenario looks (``pull``), so that this process does not decode 3000
    messages a second in callbacks on the CPUs the processes under test run on.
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


def both_held(pushing: dict[str, float]) -> bool:
    """Whether both arms report no feed-forward force (``Observer.pushing``)."""
    return len(pushing) == len(ARMS) and all(v < 1e-9 for v in pushing.values())


def wait_sim(seen: Observer, dt_s: float, what: str) -> None:
    """Wait until ``dt_s`` of sim time has passed from now."""
    end = seen.now_s() + dt_s
    wait_until(lambda: seen.now_s() >= end, EVENT_TIMEOUT_S, what)


def wait_hold(seen: Observer, code: str) -> SimStatus:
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


def into_insertion(cell: FaultCell) -> float:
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
    wait_sim(seen, SIGNAL_AFTER_S, "time into the insertion")
    return seen.now_s()


def supervisor_json(child: Child, timeout_s: float = EVENT_TIMEOUT_S) -> dict[str, Any] | None:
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


def fault_outcome(result: dict[str, Any] | None) -> str:
    if not result or not result.get("fixtures"):
        return "no result"
    return str(result["fixtures"][-1].get("outcome", ""))
