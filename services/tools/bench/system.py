"""``clipfix-bench system``: reaction time from a contact event to the MP switch applied in the sim.

What is measured. For every contact event of the estimator's ``cci`` detector
that the skill reacts to -- the establishment (state 1, answered with "pause")
and the detachment (state 0, answered with "fixed") -- on one clock,
``time.monotonic_ns()``, which every process on one machine shares:

- t_event: ``ContactEvent.wall_ns``, when the estimator published the event;
- t_applied: when the sim's loop applied the switch, the ``wall_ns`` of its
  "reflex" ``SimStatus`` (the later arm): from there on the tick's torques
  follow the new set-point. The supervisor arms these switches in the sim
  ahead of the event (``sim.reflex``), so this is one bus hop into the sim's
  next tick;
- t_state: ``ArmState.wall_ns`` of the first state of the next MP to come into
  force after the event, the first a subscriber can see: t_applied plus the
  tick's physics and the publish. Both arms count: the later arm's first such
  state; the earlier one is reported as well.

reaction = t_applied - t_event (the target's measure), reaction_state =
t_state - t_event. A switch counts when it is the next MP to come into force
after the event, is the expected one, and comes within ``MATCH_WINDOW_MS``;
``by_reflex`` counts those the sim made by itself (a switch the supervisor
sent after the event has no t_applied and counts only in reaction_state).
Also reported: detection = t_event - the tick's ``ArmState.wall_ns`` (the
later arm of the tick named in ``ContactEvent.stamp_ns``), the estimator's own
latency, which comes before all of this; and ticks = control ticks from the
tick that showed the transition to the first tick under the new MP (1 would
be a switch in the very next tick, as in a single 1 kHz loop). The target is
reaction p99 <= ``TARGET_REACTION_P99_MS``. Events the skill does not answer
as expected are counted and listed with the reason, never dropped; an
expected reaction that comes after the window is counted as late and fails
the target.

How. Each run starts fresh processes on a free loopback port: the sim (its
default real-time 1 kHz clock, the cable in front of the run's fixture), the
estimator, and the supervisor's one-fixture clip fixing (``run --fixture P``;
a fixed clip cannot be un-fixed, hence a new cell per run). The bench's own bus
session subscribes to events, contexts, the sim's status and both arms' state
(buffered, drained in batches); of the 1 kHz states it keeps only the first
(mp_id, wall_ns) per arm per new mp_id and a short ring of tick times for the
detection latency. Runs cycle through the fixtures; each successful fixing
gives about two reactions, and fixtures that need several iterations give
more. All children are stopped when a run ends, on error and on Ctrl-C. As
``clipfix-launch`` does, the bench keeps one CPU for the sim alone (its loop
and its bus threads) and runs itself and every other process on the rest
(``--share-cpus``: not). ``--secure``: as ``clipfix-launch --secure``, a
zenoh router with access control listens instead of the sim, and every
process (this one too) is its client, logged in with fresh credentials: the
measure of what the router's extra hop and checks cost. ``--view``: the
live view (``clipfix-view``, as ``clipfix-launch --view`` starts it, saving
to a temporary .rrd) runs beside every cell, up before the supervisor
starts: the reaction with and without it, run back to back, is what the
view costs the 1 kHz path.
"""

from __future__ import annotations

import argparse
import bisect
import os
import signal
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import msgpack
import numpy as np

from common.access import Identity, write_credentials
from common.bus import BusConfig, Credentials, Inbox, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import SCHEMA_VERSION, ArmState, ContactEvent, MPContext, SimStatus
from common.wire.vocabulary import ARM_NAMES as ARMS
from common.wire.vocabulary import Role
from services.launch.cli import VIEW_STOP_TIMEOUT_S
from services.launch.processes import (
    Child,
    free_port,
    keep_cpu_for_the_sim,
    python_module,
    sim_cpu_args,
    spawn,
    stop_all,
)
from services.router.node import client_args, router_argv

CELL = "bench"
TARGET_REACTION_P99_MS = 2.0
DEFAULT_FIXTURES = ("P4", "P3")  # P4: nominal, one iteration; P3: blocked first, 2-3 iterations
MATCH_WINDOW_MS = 100.0  # a switch later than this after an event is not a reaction to it
START_TIMEOUT_S = 60.0  # sim and estimator up
RUN_TIMEOUT_S = 240.0  # one supervisor run, default
POLL_S = 0.05  # how often the run loop checks whether the supervisor has exited [s]
PERIOD_NS = 1_000_000  # the sim's control period (the scene's 1 kHz) [ns]
TICK_RING = 5000  # ticks of ArmState.wall_ns kept for the detection latency (5 s at 1 kHz)
STATE_BUFFER = 5000  # arm states held between the run loop's drains (2.5 s of both arms)
# the switch the skill answers each cci transition with: new state -> MP
REACTIONS = {1: "pause", 0: "fixed"}


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class EventRecord:
    """One cci ContactEvent as heard by the bench."""

    wall_ns: int  # estimator publish time [ns]
    stamp_ns: int  # sim time of the tick that showed the transition [ns]
    state: int  # new contact state
    mp_id: int  # set-point in force at that tick
    attempt: int
    detection_ns: int | None = None  # wall_ns minus the tick's ArmState.wall_ns (later arm)


@dataclass(frozen=True)
class Sample:
    """One matched reaction; all times [ns]."""

    reaction: str  # "pause" or "fixed"
    reaction_ns: int | None  # t_applied (later arm) - t_event; None: not a reflex
    state_ns: int  # t_state (later arm) - t_event
    state_first_arm_ns: int  # t_state (earlier arm) - t_event
    detection_ns: int | None  # t_event - tick's ArmState.wall_ns
    ticks: int  # control ticks from the event's tick to the first under the new MP


@dataclass(frozen=True)
class Switch:
    """An MP coming into force, as the arms report it."""

    mp_id: int
    first_ns: int  # ArmState.wall_ns of the earlier arm's first state under it
    last_ns: int  # the same of the later arm
    stamp_ns: int  # sim time of the later arm's first state under it


@dataclass(frozen=True)
class Unmatched:
    """A cci event without the expected reaction, and why."""

    state: int
    during: str  # mp_name in force when the event's tick ran ("?" if never heard)
    reason: str
    late: bool = False  # the expected reaction came, but after the match window

    def to_json(self) -> dict[str, object]:
        return {"state": self.state, "during": self.during, "reason": self.reason, "late": self.late}


# --------------------------------------------------------------------------- collection


FirstStates = dict[int, dict[str, tuple[int, int]]]  # mp_id -> arm -> (wall_ns, stamp_ns)
Applied = dict[int, dict[str, int]]  # mp_id -> arm -> SimStatus.wall_ns of the sim's "reflex" report
StateFields = tuple[str, int, int, int]  # what the bench reads of an ArmState: arm, mp_id, stamp_ns, wall_ns


def state_fields(data: bytes) -> StateFields | None:
    """The four fields the bench times of an ``ArmState`` payload; None if it is not one.

    The bench reads 2000 states a second on the machine it measures, so it
    unpacks them without building (and checking) whole messages: a fraction of
    the cost of ``decode``. What it reads it checks.
    """
    try:
        wire = msgpack.unpackb(data)
    except (ValueError, TypeError, msgpack.UnpackException):
        return None
    if type(wire) is not dict or wire.get("kind") != ArmState.KIND or wire.get("v") != SCHEMA_VERSION:
        return None
    arm, mp_id, stamp_ns, wall_ns = (wire.get(k) for k in ("arm", "mp_id", "stamp_ns", "wall_ns"))
    if type(arm) is str and type(mp_id) is int and type(stamp_ns) is int and type(wall_ns) is int:
        return arm, mp_id, stamp_ns, wall_ns
    return None


@dataclass
class Collector:
    """What the bench hears in one run.

    Events, contexts and sim status come in zenoh callbacks; the 1 kHz arm
    states are drained in batches from a buffer by the run loop
    (:meth:`on_state` per message), so the bench does not load the machine it
    measures with 2000 callbacks a second.
    """

    lock: threading.Lock = field(default_factory=threading.Lock)
    events: list[EventRecord] = field(default_factory=list)
    mp_names: dict[int, str] = field(default_factory=dict)  # from the supervisor's MPContext
    first_state: FirstStates = field(default_factory=dict)  # each arm's first ArmState per mp_id
    applied: Applied = field(default_factory=dict)  # when the sim applied a reflex, per arm
    _last_mp: dict[str, int] = field(default_factory=dict)
    # stamp_ns -> (latest ArmState.wall_ns of the tick, arms heard); insertion-ordered ring
    _ticks: dict[int, tuple[int, int]] = field(default_factory=dict)
    # cci events whose tick had not been heard from both arms yet: stamp_ns -> index in events
    _pending: dict[int, int] = field(default_factory=dict)

    def on_state(self, m: StateFields) -> None:
        arm, mp_id, stamp_ns, wall_ns = m
        with self.lock:
            if self._last_mp.get(arm) != mp_id:
                self._last_mp[arm] = mp_id
                self.first_state.setdefault(mp_id, {}).setdefault(arm, (wall_ns, stamp_ns))
            wall, arms = self._ticks.get(stamp_ns, (0, 0))
            tick = (max(wall, wall_ns), arms + 1)
            self._ticks[stamp_ns] = tick
            if len(self._ticks) > TICK_RING:
                del self._ticks[next(iter(self._ticks))]
            if self._pending and tick[1] >= len(ARMS) and stamp_ns in self._pending:
                self._resolve(self._pending.pop(stamp_ns), tick[0])

    def on_status(self, m: SimStatus) -> None:
        if m.code == "reflex":
            with self.lock:
                self.applied.setdefault(m.mp_id, {})[m.arm] = m.wall_ns

    def on_event(self, m: ContactEvent) -> None:
        if m.detector != "cci":
            return
        with self.lock:
            self.events.append(EventRecord(m.wall_ns, m.stamp_ns, m.state, m.mp_id, m.attempt))
            wall, arms = self._ticks.get(m.stamp_ns, (0, 0))
            if arms >= len(ARMS):
                self._resolve(len(self.events) - 1, wall)
            else:  # the estimator's path beat the direct one: finish when the tick arrives
                self._pending[m.stamp_ns] = len(self.events) - 1

    def on_context(self, m: MPContext) -> None:
        with self.lock:
            self.mp_names[m.mp_id] = m.mp_name

    def _resolve(self, i: int, tick_wall_ns: int) -> None:
        e = self.events[i]
        self.events[i] = EventRecord(
            e.wall_ns, e.stamp_ns, e.state, e.mp_id, e.attempt, detection_ns=e.wall_ns - tick_wall_ns
        )

    def snapshot(
        self,
    ) -> tuple[list[EventRecord], dict[int, str], FirstStates, Applied]:
        with self.lock:
            return (
                list(self.events),
                dict(self.mp_names),
                {k: dict(v) for k, v in self.first_state.items()},
                {k: dict(v) for k, v in self.applied.items()},
            )


# --------------------------------------------------------------------------- matching


def switches(first_state: FirstStates) -> list[Switch]:
    """The MPs that came into force on both arms, in the order they did."""
    out = []
    for mp_id, arms in first_state.items():
        if len(arms) == len(ARMS):
            last = max(arms.values())
            out.append(Switch(mp_id, min(w for w, _ in arms.values()), last[0], last[1]))
    return sorted(out, key=lambda w: w.first_ns)


def match(
    events: Sequence[EventRecord],
    mp_names: dict[int, str],
    first_state: FirstStates,
    window_ns: int = int(MATCH_WINDOW_MS * 1e6),
    period_ns: int = PERIOD_NS,
    applied: Applied | None = None,
) -> tuple[list[Sample], list[Unmatched]]:
    """Pair each cci event with the next MP switch the arms report after it.

    It counts when that MP is the expected one for the new state and comes
    within ``window_ns``. A switch answers at most one event (the earliest).
    ``mp_names``: mp_id -> MP name; ``applied``: mp_id -> arm -> when the sim
    applied it as a reflex.
    """
    applied = applied or {}
    done = switches(first_state)
    done_first = [w.first_ns for w in done]
    used: set[int] = set()
    samples: list[Sample] = []
    unmatched: list[Unmatched] = []
    for e in sorted(events, key=lambda e: e.wall_ns):
        during = mp_names.get(e.mp_id, "?")
        want = REACTIONS[e.state]

        def miss(reason: str, late: bool = False, e: EventRecord = e, during: str = during) -> None:
            unmatched.append(Unmatched(e.state, during, reason, late))

        i = bisect.bisect_left(done_first, e.wall_ns)
        if i == len(done):
            miss("no MP switch after the event")
            continue
        w = done[i]
        name = mp_names.get(w.mp_id, "?")
        gap_ms = (w.last_ns - e.wall_ns) / 1e6
        if name != want:
            miss(f"next switch to {name!r} after {gap_ms:.1f} ms, not {want!r}")
            continue
        if w.last_ns - e.wall_ns > window_ns:
            miss(f"{want!r} only after {gap_ms:.1f} ms", late=True)
            continue
        if i in used:
            miss(f"{want!r} already answered an earlier event")
            continue
        used.add(i)
        reflex = applied.get(w.mp_id, {})
        samples.append(
            Sample(
                reaction=want,
                reaction_ns=max(reflex.values()) - e.wall_ns if len(reflex) == len(ARMS) else None,
                state_ns=w.last_ns - e.wall_ns,
                state_first_arm_ns=w.first_ns - e.wall_ns,
                detection_ns=e.detection_ns,
                ticks=round((w.stamp_ns - e.stamp_ns) / period_ns),
            )
        )
    return samples, unmatched


def _ticks(samples: Sequence[Sample]) -> dict[str, int] | None:
    """p50, p99, max of the ticks from event to switch; None when empty."""
    if not samples:
        return None
    a = np.asarray([s.ticks for s in samples])
    return {"p50": int(np.percentile(a, 50)), "p99": int(np.ceil(np.percentile(a, 99))), "max": int(a.max())}


def stats_ms(values_ns: Sequence[int]) -> dict[str, float | int] | None:
    """p50, p90, p99, max [ms] and n of a list of durations [ns]; None when empty."""
    if not values_ns:
        return None
    a = np.asarray(values_ns, dtype=float) / 1e6
    out: dict[str, float | int] = {f"p{q}": round(float(np.percentile(a, q)), 4) for q in (50, 90, 99)}
    out["max"] = round(float(a.max()), 4)
    out["n"] = int(a.size)
    return out


# --------------------------------------------------------------------------- one run


@dataclass
class RunResult:
    fixture: str
    seed: int
    supervisor_exit: int | None  # None: timed out
    exit_codes: dict[str, int]
    wall_s: float
    samples: list[Sample]
    unmatched: list[Unmatched]
    events: int
    bad_states: int = 0  # arm_state payloads that were not ArmState messages
    view_rrd_bytes: int | None = None  # --view: the size of the file the view wrote (None: no view)

    def to_json(self) -> dict[str, object]:
        view = {} if self.view_rrd_bytes is None else {"view_rrd_bytes": self.view_rrd_bytes}
        return {
            "fixture": self.fixture,
            "seed": self.seed,
            "supervisor": {0: "success", None: "timed out"}.get(self.supervisor_exit, "failed"),
            "exit_codes": self.exit_codes,
            "wall_s": round(self.wall_s, 1),
            "cci_events": self.events,
            "reactions": [s.reaction for s in self.samples],
            # each reaction's own numbers, in the order above: where a tail comes from
            "reaction_ms": [_ms(s.reaction_ns) for s in self.samples],
            "detection_ms": [_ms(s.detection_ns) for s in self.samples],
            "ticks": [s.ticks for s in self.samples],
            "unmatched": [u.to_json() for u in self.unmatched],
            "bad_states": self.bad_states,
            **view,
        }


def _ms(ns: int | None) -> float | None:
    return None if ns is None else round(ns * 1e-6, 3)


def _tail(children: Sequence[Child], lines: int = 15) -> str:
    return "\n".join(f"[{c.name}] {line}" for c in children for line in c.lines[-lines:])


def run_once(
    fixture: str,
    seed: int,
    *,
    scene: str | None,
    timeout_s: float,
    window_ms: float = MATCH_WINDOW_MS,
    sim_cpu: int | None = None,
    secure: bool = False,
    view: bool = False,
) -> RunResult:
    """Fresh sim + estimator, one supervisor fixing at ``fixture``; the reactions heard.

    ``secure``: as ``clipfix-launch --secure``, a router with access control
    listens and every process is its client, logged in with fresh credentials.
    ``view``: the view process runs beside them, saving to a temporary file.
    """
    with tempfile.TemporaryDirectory(prefix="clipfix-bench-") as tmp:
        credentials = Path(tmp) / "credentials" if secure else None
        view_file = Path(tmp) / "view.rrd" if view else None
        return _run_once(fixture, seed, scene, timeout_s, window_ms, sim_cpu, credentials, view_file)


def _run_once(
    fixture: str,
    seed: int,
    scene: str | None,
    timeout_s: float,
    window_ms: float,
    sim_cpu: int | None,
    credentials_dir: Path | None,
    view_file: Path | None = None,
) -> RunResult:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    creds = write_credentials(credentials_dir) if credentials_dir is not None else None

    def bus_args(identity: Identity) -> list[str]:
        return ["--connect", endpoint] if creds is None else client_args(endpoint, creds, identity)

    keys = Keys(CELL)
    common = ["--cell", CELL, "--log-level", "WARNING", *(["--scene", scene] if scene else [])]
    children: list[Child] = []
    t0 = time.monotonic()
    sup_exit: int | None = None
    bad_states = 0
    col = Collector()
    try:
        if creds is not None:
            router = router_argv(endpoint, CELL, creds.users_file, "WARNING")
            children.append(spawn("router", router, echo=None))
        children.append(
            spawn(
                "sim",
                python_module(
                    "services.sim",
                    *(["--listen", endpoint] if creds is None else bus_args(Identity.SIM)),
                    "--start-fixture",
                    fixture,
                    *common,
                    *sim_cpu_args(sim_cpu),
                ),
                echo=None,
            )
        )
        children.append(
            spawn(
                "estimator",
                python_module("services.estimator", *bus_args(Identity.ESTIMATOR), *common),
                echo=None,
            )
        )
        config = (
            BusConfig(connect=(endpoint,))
            if creds is None
            else BusConfig(
                mode="client", connect=(endpoint,), credentials=Credentials.read(creds.file(Identity.VIEW))
            )
        )
        up = [keys.alive(Role.SIM, Role.SIM), keys.alive(Role.ESTIMATOR, Role.ESTIMATOR)]
        if view_file is not None:
            view = python_module("services.view", *bus_args(Identity.VIEW), *common, "--save", str(view_file))
            children.append(spawn("view", view, echo=None))
            if creds is None:  # the view reads only: under access control it declares no token
                up.append(keys.alive(Role.VIEW, Role.VIEW))
        with ZenohBus(config) as bus:
            if not bus.wait_alive(up, START_TIMEOUT_S):
                raise RuntimeError("the sim, the estimator or the view did not come up:\n" + _tail(children))
            states = bus.queue_raw(keys.arm_state_all(), maxlen=STATE_BUFFER, keep_latest=True)
            bus.subscribe(keys.sim_status(), col.on_status, expect=SimStatus)
            bus.subscribe(keys.estimator_events(), col.on_event, expect=ContactEvent)
            bus.subscribe(keys.supervisor_context(), col.on_context, expect=MPContext)
            sup = spawn(
                "supervisor",
                python_module(
                    "services.supervisor",
                    "run",
                    "--fixture",
                    fixture,
                    "--seed",
                    str(seed),
                    *bus_args(Identity.SUPERVISOR),
                    *common,
                ),
                echo=None,
            )
            children.append(sup)
            deadline = time.monotonic() + timeout_s
            while sup.alive() and time.monotonic() < deadline:
                time.sleep(POLL_S)
                bad_states += _take_states(states, col)
            sup_exit = sup.returncode
            bad_states += _take_states(states, col)
    finally:
        # the view last, with longer to close its file (clipfix-launch's VIEW_STOP_TIMEOUT_S)
        codes = stop_all([c for c in children if c.name != "view"])
        codes.update(stop_all([c for c in children if c.name == "view"], VIEW_STOP_TIMEOUT_S))
    events, mp_names, first_state, applied = col.snapshot()
    samples, unmatched = match(events, mp_names, first_state, int(window_ms * 1e6), applied=applied)
    result = RunResult(
        fixture, seed, sup_exit, codes, time.monotonic() - t0, samples, unmatched, len(events), bad_states
    )
    if view_file is not None:
        result.view_rrd_bytes = view_file.stat().st_size if view_file.exists() else 0
    return result


def _take_states(states: Inbox[tuple[str, bytes]], col: Collector) -> int:
    """Hand the buffered arm states to ``col``; returns how many were not ``ArmState`` payloads."""
    bad = 0
    for _, data in states.drain():
        fields = state_fields(data)
        if fields is None:
            bad += 1
        else:
            col.on_state(fields)
    return bad


# --------------------------------------------------------------------------- the benchmark


def _raise_interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``clipfix-bench system``: ``args.runs`` runs cycling through ``args.fixture``."""
    fixtures = tuple(args.fixture or DEFAULT_FIXTURES)
    if args.runs < 1:
        raise SystemExit(f"clipfix-bench system: --runs must be >= 1, got {args.runs}")
    # as clipfix-launch does: the sim alone on one CPU, this process and the others on the rest
    sim_cpu = None if args.share_cpus else keep_cpu_for_the_sim()
    # SIGTERM unwinds like Ctrl-C, so the children are stopped either way
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        results = [
            run_once(
                fixtures[i % len(fixtures)],
                i,
                scene=args.scene,
                timeout_s=args.run_timeout_s,
                window_ms=args.match_window_ms,
                sim_cpu=sim_cpu,
                secure=args.secure,
                view=getattr(args, "view", False),
            )
            for i in range(args.runs)
        ]
    except KeyboardInterrupt:
        raise SystemExit("clipfix-bench system: interrupted; the processes it started are stopped") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
    samples = [s for r in results for s in r.samples]
    unmatched = [u for r in results for u in r.unmatched]
    reflex = [s.reaction_ns for s in samples if s.reaction_ns is not None]
    reaction = stats_ms(reflex)
    detection = [s.detection_ns for s in samples if s.detection_ns is not None]
    late = sum(u.late for u in unmatched)
    # a switch the supervisor made itself (no reflex) has no applied time: it fails the target
    all_reflex = len(reflex) == len(samples)
    return {
        "bench": "system",
        "n": len(samples),
        "reaction_ms": reaction,
        # how many reflex reactions took longer than the target: the tail behind the p99
        "above_target": sum(r > TARGET_REACTION_P99_MS * 1e6 for r in reflex),
        "ticks": _ticks(samples),
        "by_reflex": len(reflex),
        "reaction_state_ms": stats_ms([s.state_ns for s in samples]),
        "reaction_state_first_arm_ms": stats_ms([s.state_first_arm_ns for s in samples]),
        "detection_ms": stats_ms(detection),
        "by_reaction": {name: sum(s.reaction == name for s in samples) for name in REACTIONS.values()},
        "unmatched_events": len(unmatched),
        # of those, the expected reaction came but after the window: slow, not absent
        "late_reactions": late,
        "runs": len(results),
        "fixtures": list(fixtures),
        "per_run": [r.to_json() for r in results],
        "cpu_count": os.cpu_count(),
        "sim_cpu": sim_cpu,
        "match_window_ms": args.match_window_ms,
        "secure": args.secure,
        "view": getattr(args, "view", False),
        "target_ms": TARGET_REACTION_P99_MS,
        # a reaction slower than the window is left out of the statistics, so it fails the target here
        "pass": reaction is not None
        and float(reaction["p99"]) <= TARGET_REACTION_P99_MS
        and late == 0
        and all_reflex,
    }


def summary(result: dict[str, Any]) -> str:
    """The human-readable report of :func:`run`'s result."""
    runs = result["per_run"]
    lines = [
        "contact event -> MP switch applied in the sim (real processes, sim real-time clock)",
        f"runs: {result['runs']} ("
        + ", ".join(f"{r['fixture']} {r['supervisor']}" for r in runs)
        + f"); cpu_count {result['cpu_count']}",
        f"reactions: {result['n']} ("
        + ", ".join(f"{k} {v}" for k, v in result["by_reaction"].items())
        + f"; {result['by_reflex']} by the sim's reflex"
        + f"); unmatched cci events: {result['unmatched_events']}"
        + f" ({result['late_reactions']} of them answered after the {result['match_window_ms']} ms window)",
    ]
    for r in runs:
        for u in r["unmatched"]:
            lines.append(
                f"  unmatched at {r['fixture']}: state {u['state']} during {u['during']}: {u['reason']}"
            )
    lines.append(f"{'[ms]':24s} {'p50':>8s} {'p90':>8s} {'p99':>8s} {'max':>8s} {'n':>4s}")
    rows = (
        ("reaction (applied)", "reaction_ms"),
        ("  first state out", "reaction_state_ms"),
        ("  ... first arm", "reaction_state_first_arm_ms"),
        ("detection (before)", "detection_ms"),
    )
    for label, key in rows:
        s = result[key]
        if s is None:
            lines.append(f"{label:24s} {'-':>8s}")
        else:
            lines.append(
                f"{label:24s} {s['p50']:8.3f} {s['p90']:8.3f} {s['p99']:8.3f} {s['max']:8.3f} {s['n']:4d}"
            )
    t = result["ticks"]
    if t is not None:
        lines.append(f"{'ticks, event tick -> switch':24s} {t['p50']:8d} {'':8s} {t['p99']:8d} {t['max']:8d}")
    verdict = "PASS" if result["pass"] else "FAIL"
    p99 = result["reaction_ms"]["p99"] if result["reaction_ms"] else float("nan")
    lines.append(
        f"target: reaction p99 <= {result['target_ms']} ms: {verdict} (p99 {p99:.3f} ms; "
        f"{result['above_target']} of {result['by_reflex']} above {result['target_ms']} ms)"
    )
    if result["n"] < 100:
        lines.append(f"note: with n = {result['n']} the p99 is about the max; more --runs for a real tail")
    return "\n".join(lines)
