"""``clipfix-bench system``: reaction time from a contact event to the MP switch applied in the sim.

What is measured. For every contact event of the estimator's ``cci`` detector
that the supervisor reacts to -- the establishment (state 1, answered with
"pause") and the detachment (state 0, answered with "fixed") -- three times on
one clock, ``time.monotonic_ns()``, which every process on one machine shares:

- t_event: ``ContactEvent.wall_ns``, when the estimator published the event;
- t_context: ``MPContext.wall_ns`` of the supervisor's first context published
  after the event, when it is the expected reaction and follows within
  ``MATCH_WINDOW_MS``; the supervisor publishes it just before the MP's set-points;
- t_applied: ``ArmState.wall_ns`` of the first state whose ``mp_id`` is that
  context's: the sim's first tick with the new set-point in force. Both arms
  count: the later arm's first such state ("both arms"); the earlier one is
  reported as well.

reaction = t_applied - t_event, split into decision = t_context - t_event (the
supervisor) and delivery = t_applied - t_context (set-points over the bus into
the sim's next tick). Optional part before all of these, detection =
t_event - the tick's ``ArmState.wall_ns`` (the later arm of the tick named in
``ContactEvent.stamp_ns``): the estimator's own latency. The target is
reaction p99 <= ``TARGET_REACTION_P99_MS``. Events the supervisor does not
answer as expected are counted and listed with the reason, never dropped; an
expected reaction that comes after the window is counted as late and fails the
target.

How. Each run starts fresh processes on a free loopback port: the sim (its
default real-time 1 kHz clock, the cable in front of the run's fixture), the
estimator, and the supervisor's one-fixture clip fixing (``run --fixture P``;
a fixed clip cannot be un-fixed, hence a new cell per run). The bench's own bus
session subscribes to events, contexts and both arms' state; of the 1 kHz
states it keeps only the first (mp_id, wall_ns) per arm per new mp_id and a
short ring of tick times for the detection latency. Runs cycle through the
fixtures; each successful fixing gives about two reactions, and fixtures that
need several iterations give more. All children are stopped when a run ends,
on error and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import bisect
import os
import signal
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus
from common.keys import Keys
from common.messages import ArmState, ContactEvent, MPContext
from services.processes import Child, free_port, python_module, spawn, stop_all

CELL = "bench"
ARMS = ("left", "right")
TARGET_REACTION_P99_MS = 2.0
DEFAULT_FIXTURES = ("P4", "P3")  # P4: nominal, one iteration; P3: blocked first, 2-3 iterations
MATCH_WINDOW_MS = 100.0  # a context later than this after an event is not a reaction to it
START_TIMEOUT_S = 60.0  # sim and estimator up
RUN_TIMEOUT_S = 240.0  # one supervisor run, default
POLL_S = 0.05  # how often the run loop checks whether the supervisor has exited [s]
TICK_RING = 5000  # ticks of ArmState.wall_ns kept for the detection latency (5 s at 1 kHz)
# the reaction the supervisor answers each cci transition with: new state -> MP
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
class ContextRecord:
    """One MPContext as heard by the bench."""

    wall_ns: int  # supervisor publish time [ns]
    mp_id: int
    mp_name: str


@dataclass(frozen=True)
class Sample:
    """One matched reaction; all times [ns]."""

    reaction: str  # "pause" or "fixed"
    reaction_ns: int  # t_applied (later arm) - t_event
    reaction_first_arm_ns: int  # t_applied (earlier arm) - t_event
    decision_ns: int  # t_context - t_event
    delivery_ns: int  # t_applied (later arm) - t_context
    detection_ns: int | None  # t_event - tick's ArmState.wall_ns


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


@dataclass
class Collector:
    """What the bench hears in one run; callbacks run on zenoh threads."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    events: list[EventRecord] = field(default_factory=list)
    contexts: list[ContextRecord] = field(default_factory=list)
    # mp_id -> arm -> wall_ns of that arm's first ArmState with this mp_id
    first_state: dict[int, dict[str, int]] = field(default_factory=dict)
    _last_mp: dict[str, int] = field(default_factory=dict)
    # stamp_ns -> (latest ArmState.wall_ns of the tick, arms heard); insertion-ordered ring
    _ticks: dict[int, tuple[int, int]] = field(default_factory=dict)
    # cci events whose tick had not been heard from both arms yet: stamp_ns -> index in events
    _pending: dict[int, int] = field(default_factory=dict)

    def on_state(self, m: ArmState) -> None:
        with self.lock:
            if self._last_mp.get(m.arm) != m.mp_id:
                self._last_mp[m.arm] = m.mp_id
                self.first_state.setdefault(m.mp_id, {}).setdefault(m.arm, m.wall_ns)
            wall, arms = self._ticks.get(m.stamp_ns, (0, 0))
            tick = (max(wall, m.wall_ns), arms + 1)
            self._ticks[m.stamp_ns] = tick
            if len(self._ticks) > TICK_RING:
                del self._ticks[next(iter(self._ticks))]
            if self._pending and tick[1] >= len(ARMS) and m.stamp_ns in self._pending:
                self._resolve(self._pending.pop(m.stamp_ns), tick[0])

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
            self.contexts.append(ContextRecord(m.wall_ns, m.mp_id, m.mp_name))

    def _resolve(self, i: int, tick_wall_ns: int) -> None:
        e = self.events[i]
        self.events[i] = EventRecord(
            e.wall_ns, e.stamp_ns, e.state, e.mp_id, e.attempt, detection_ns=e.wall_ns - tick_wall_ns
        )

    def snapshot(self) -> tuple[list[EventRecord], list[ContextRecord], dict[int, dict[str, int]]]:
        with self.lock:
            return list(self.events), list(self.contexts), {k: dict(v) for k, v in self.first_state.items()}


# --------------------------------------------------------------------------- matching


def match(
    events: Sequence[EventRecord],
    contexts: Sequence[ContextRecord],
    first_state: dict[int, dict[str, int]],
    window_ns: int = int(MATCH_WINDOW_MS * 1e6),
) -> tuple[list[Sample], list[Unmatched]]:
    """Pair each cci event with the supervisor's reaction and the sim's first tick under it.

    The reaction is the first context published after the event; it counts when
    it is the expected MP for the new state and follows within ``window_ns``.
    A context answers at most one event (the earliest that claims it).
    """
    ctx = sorted(contexts, key=lambda c: c.wall_ns)
    ctx_wall = [c.wall_ns for c in ctx]
    name_of = {c.mp_id: c.mp_name for c in ctx}
    used: set[int] = set()
    samples: list[Sample] = []
    unmatched: list[Unmatched] = []
    for e in sorted(events, key=lambda e: e.wall_ns):
        during = name_of.get(e.mp_id, "?")
        want = REACTIONS[e.state]

        def miss(reason: str, late: bool = False, e: EventRecord = e, during: str = during) -> None:
            unmatched.append(Unmatched(e.state, during, reason, late))

        i = bisect.bisect_left(ctx_wall, e.wall_ns)
        if i == len(ctx):
            miss("no context after the event")
            continue
        c = ctx[i]
        gap_ms = (c.wall_ns - e.wall_ns) / 1e6
        if c.mp_name != want:
            miss(f"next context {c.mp_name!r} after {gap_ms:.1f} ms, not {want!r}")
            continue
        if c.wall_ns - e.wall_ns > window_ns:
            miss(f"{want!r} only after {gap_ms:.1f} ms", late=True)
            continue
        if i in used:
            miss(f"{want!r} already answered an earlier event")
            continue
        applied = first_state.get(c.mp_id, {})
        if len(applied) < len(ARMS):
            miss(f"mp_id {c.mp_id} never seen in force on {sorted(set(ARMS) - set(applied))}")
            continue
        used.add(i)
        last, first = max(applied.values()), min(applied.values())
        samples.append(
            Sample(
                reaction=want,
                reaction_ns=last - e.wall_ns,
                reaction_first_arm_ns=first - e.wall_ns,
                decision_ns=c.wall_ns - e.wall_ns,
                delivery_ns=last - c.wall_ns,
                detection_ns=e.detection_ns,
            )
        )
    return samples, unmatched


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

    def to_json(self) -> dict[str, object]:
        return {
            "fixture": self.fixture,
            "seed": self.seed,
            "supervisor": {0: "success", None: "timed out"}.get(self.supervisor_exit, "failed"),
            "exit_codes": self.exit_codes,
            "wall_s": round(self.wall_s, 1),
            "cci_events": self.events,
            "reactions": [s.reaction for s in self.samples],
            "unmatched": [u.to_json() for u in self.unmatched],
        }


def _tail(children: Sequence[Child], lines: int = 15) -> str:
    return "\n".join(f"[{c.name}] {line}" for c in children for line in c.lines[-lines:])


def run_once(
    fixture: str, seed: int, *, scene: str | None, timeout_s: float, window_ms: float = MATCH_WINDOW_MS
) -> RunResult:
    """Fresh sim + estimator, one supervisor fixing at ``fixture``; the reactions heard."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(CELL)
    common = ["--cell", CELL, "--log-level", "WARNING", *(["--scene", scene] if scene else [])]
    children: list[Child] = []
    t0 = time.monotonic()
    sup_exit: int | None = None
    col = Collector()
    try:
        children.append(
            spawn(
                "sim",
                python_module(
                    "services.sim_server", "--listen", endpoint, "--start-fixture", fixture, *common
                ),
                echo=None,
            )
        )
        children.append(
            spawn("estimator", python_module("services.estimator", "--connect", endpoint, *common), echo=None)
        )
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            if not bus.wait_alive(
                [keys.alive("sim", "sim"), keys.alive("estimator", "estimator")], START_TIMEOUT_S
            ):
                raise RuntimeError("the sim or the estimator did not come up:\n" + _tail(children))
            bus.subscribe(keys.arm_state_all(), col.on_state, expect=ArmState)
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
                    "--connect",
                    endpoint,
                    *common,
                ),
                echo=None,
            )
            children.append(sup)
            deadline = time.monotonic() + timeout_s
            while sup.alive() and time.monotonic() < deadline:
                time.sleep(POLL_S)
            sup_exit = sup.returncode
    finally:
        codes = stop_all(children)
    events, contexts, first_state = col.snapshot()
    samples, unmatched = match(events, contexts, first_state, int(window_ms * 1e6))
    return RunResult(fixture, seed, sup_exit, codes, time.monotonic() - t0, samples, unmatched, len(events))


# --------------------------------------------------------------------------- the benchmark


def _raise_interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``clipfix-bench system``: ``args.runs`` runs cycling through ``args.fixture``."""
    fixtures = tuple(args.fixture or DEFAULT_FIXTURES)
    if args.runs < 1:
        raise SystemExit(f"clipfix-bench system: --runs must be >= 1, got {args.runs}")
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
            )
            for i in range(args.runs)
        ]
    except KeyboardInterrupt:
        raise SystemExit("clipfix-bench system: interrupted; the processes it started are stopped") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
    samples = [s for r in results for s in r.samples]
    unmatched = [u for r in results for u in r.unmatched]
    reaction = stats_ms([s.reaction_ns for s in samples])
    detection = [s.detection_ns for s in samples if s.detection_ns is not None]
    late = sum(u.late for u in unmatched)
    return {
        "bench": "system",
        "n": len(samples),
        "reaction_ms": reaction,
        "decision_ms": stats_ms([s.decision_ns for s in samples]),
        "delivery_ms": stats_ms([s.delivery_ns for s in samples]),
        "reaction_first_arm_ms": stats_ms([s.reaction_first_arm_ns for s in samples]),
        "detection_ms": stats_ms(detection),
        "by_reaction": {name: sum(s.reaction == name for s in samples) for name in REACTIONS.values()},
        "unmatched_events": len(unmatched),
        # of those, the expected reaction came but after the window: slow, not absent
        "late_reactions": late,
        "runs": len(results),
        "fixtures": list(fixtures),
        "per_run": [r.to_json() for r in results],
        "cpu_count": os.cpu_count(),
        "match_window_ms": args.match_window_ms,
        "target_ms": TARGET_REACTION_P99_MS,
        # a reaction slower than the window is left out of the statistics, so it fails the target here
        "pass": reaction is not None and float(reaction["p99"]) <= TARGET_REACTION_P99_MS and late == 0,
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
        ("reaction (both arms)", "reaction_ms"),
        ("  decision", "decision_ms"),
        ("  delivery", "delivery_ms"),
        ("reaction (first arm)", "reaction_first_arm_ms"),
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
    verdict = "PASS" if result["pass"] else "FAIL"
    p99 = result["reaction_ms"]["p99"] if result["reaction_ms"] else float("nan")
    lines.append(f"target: reaction p99 <= {result['target_ms']} ms: {verdict} (p99 {p99:.3f} ms)")
    if result["n"] < 100:
        lines.append(f"note: with n = {result['n']} the p99 is about the max; more --runs for a real tail")
    return "\n".join(lines)
