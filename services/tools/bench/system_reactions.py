"""What ``clipfix-bench system`` hears of a run and how it pairs events with reactions.

``Collector`` takes in the estimator's cci events, the supervisor's contexts, the
sim's reflex reports and the arms' 1 kHz states (``state_fields``); ``match`` pairs
each event with the next MP switch the arms report (``services.tools.bench.system``
says what is measured).
"""

from __future__ import annotations

import bisect
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgpack

from common.wire.messages import SCHEMA_VERSION, ArmState, ContactEvent, MPContext, SimStatus
from common.wire.vocabulary import ARM_NAMES as ARMS

MATCH_WINDOW_MS = 100.0  # a switch later than this after an event is not a reaction to it
PERIOD_NS = 1_000_000  # the sim's control period (the scene's 1 kHz) [ns]
TICK_RING = 5000  # ticks of ArmState.wall_ns kept for the detection latency (5 s at 1 kHz)
STATE_BUFFER = 5000  # arm states held between the run loop's drains (2.5 s of both arms)
# the switch the skill answers each cci transition with: new state -> MP
REACTIONS = {1: "pause", 0: "fixed"}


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
