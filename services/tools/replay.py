"""Offline replay: run a recording through the estimator again and check it against what it published.

``clipfix-replay FILE`` reads a recording (``.cfxrec`` or MCAP, through
``common.wire.records.open_record``: the same samples, byte for byte), feeds every
``arm_state`` and ``mp_context`` sample, in recorded order, through a fresh ``TickAssembler``,
runs a fresh ``ContactEstimator`` over the resulting ticks with the very
functions the estimator process uses (``services.estimator.node.step``,
``indicators_of``, ``contact_event_of``) and compares with the ``indicators``
and ``contact_event`` samples the online estimator published in the same
recording:

- for every tick with recorded indicators, every field but ``wall_ns`` must be
  equal -- floats bit for bit (``==`` and the same sign), detector states,
  phase, ids;
- the contact events must be equal and in the same order (detector, state,
  stamp_ns, zeta, zeta_t_s, mp_id, attempt, fixture; not the estimator's own
  event counter or publish time).

Which ticks the core is fed: the ones the online estimator processed, in seq
order. The recorder is a third party on the bus and sees the cell from its own
seat: state, truth and indicators are best-effort (droppable) topics, so under
load each subscriber loses a few samples of its own, and samples from
different publishers may arrive in another order. The core keeps running sums
from its first tick on, so one tick fed that the estimator did not process (or
the other way round) changes every later bit. Hence:

- a tick with recorded indicators was processed online: it is fed. Its input is
  the assembler's tick from the recorded samples. Where the recording cannot
  give the tick the estimator saw -- one of its arm samples is missing from the
  recording, or the tick was read in another MP context because the context
  reached the two processes at different times -- the input is taken from the
  indicators themselves (``f_c_raw_n``, ``f_push_n``, ``phase``, ``mp_id``,
  ``attempt``, ``stamp_ns``: exactly the core's inputs) and counted in
  ``inputs_from_online`` by cause; its outputs are still checked. An input that
  differs in anything else (the same context, other forces) is a real
  difference: the assembler's tick is fed and the mismatch reported.
- a tick without recorded indicators, between ticks that have them, was either
  not processed online (the estimator missed a sample) or processed and its
  indicators lost on the way to the recorder. Both are tried on the next tick
  that has indicators, and the one that reproduces it bit for bit is kept
  (``ticks_unpublished`` counts ticks found processed, ``ticks_skipped`` the
  others). Before the first and after the last recorded indicators nothing
  was processed.
- without any recorded indicators every tick is fed and only the replayed
  events are reported.

So the recorder must run before the estimator's first tick, and should be
connected to the estimator directly (``clipfix-recorder --listen EP`` and
``clipfix-estimator --connect EP``) so that it has the estimator's first
indicators. The estimator's last recorded status (its tick count) tells
whether the replay accounted for every tick it processed.

Decoding the payloads and running assembler + core are timed separately.

    clipfix-replay run.cfxrec [--json]
"""

from __future__ import annotations

import argparse
import collections
import copy
import dataclasses
import itertools
import json
import logging
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import zenoh

from common.errors import ClipFixError, MessageError
from common.wire.keys import Keys
from common.wire.messages import (
    MP_PHASES,
    ArmState,
    ContactEvent,
    EstimatorStatus,
    Indicators,
    Message,
    MPContext,
    decode,
)
from common.wire.records import open_record
from services.core.estimator import DETECTORS, ContactEstimator, EstimatorConfig, Output, Phase
from services.estimator.node import contact_event_of, indicators_of, step
from services.estimator.ticks import CONTEXTS_KEPT, Tick, TickAssembler

logger = logging.getLogger("clipfix.replay")

CHUNK_RECORDS = 4096  # records decoded, then run, then compared at a time (bounds memory)
MAX_MISMATCHES = 10  # mismatches kept in the report (all are counted)
NO_ATTEMPT = -1  # the assembler's attempt of a tick read without an MP context
# A tick is settled (fed or skipped for good) once both the replayed ticks and the
# online indicators have passed it; when the indicators stop (the estimator
# stopped before the recorder) replayed ticks this far ahead settle anyway.
TAIL_TICKS = 5000
MAX_GAP_TICKS = 5000  # ticks without indicators held for the two-way test; older ones are skipped
# Indicator fields compared: all but the publish time.
COMPARED_FIELDS = tuple(f.name for f in dataclasses.fields(Indicators) if f.name != "wall_ns")
# Why a tick's input was taken from the online indicators (keys of inputs_from_online).
MISSING_SAMPLE = "missing_sample"  # the recording lacks one of its arm samples
CONTEXT_ORDER = "context_order"  # read in another MP context online (arrival order differed)


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class Mismatch:
    """One field of one tick that differs (field "tick": a tick out of order)."""

    seq: int  # the tick
    field: str  # an Indicators field, or "tick"
    online: Any  # what the online estimator published
    replayed: Any  # what the replay computed

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "seq": self.seq,
            "field": self.field,
            "online": self.online,
            "replayed": self.replayed,
        }
        if type(self.online) is float and type(self.replayed) is float:
            out["online_hex"] = self.online.hex()
            out["replayed_hex"] = self.replayed.hex()
        return out


@dataclass(frozen=True)
class EventSummary:
    """The compared part of a ``ContactEvent``."""

    stamp_ns: int  # sim time of the tick [ns]
    mp_id: int
    attempt: int
    fixture: str
    detector: str
    state: int
    zeta: tuple[int, ...]  # contact-state sequence so far
    zeta_t_s: tuple[float, ...]  # sim time of each entry [s]

    @classmethod
    def of(cls, e: ContactEvent) -> EventSummary:
        return cls(
            e.stamp_ns,
            e.mp_id,
            e.attempt,
            e.fixture,
            e.detector,
            e.state,
            tuple(int(z) for z in e.zeta.tolist()),
            tuple(e.zeta_t_s.tolist()),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "detector": self.detector,
            "state": self.state,
            "stamp_ns": self.stamp_ns,
            "t_s": self.stamp_ns * 1e-9,
            "zeta": list(self.zeta),
            "attempt": self.attempt,
            "mp_id": self.mp_id,
            "fixture": self.fixture,
        }


@dataclass(frozen=True)
class Throughput:
    """How fast the replay went; decoding and assembler + core timed apart."""

    samples_decoded: int  # arm_state and mp_context payloads decoded
    samples_fed: int  # of them, fed to the assembler (the rest failed to decode)
    ticks: int  # ticks the core processed
    decode_s: float  # decoding them [s]
    core_s: float  # assembler over the fed samples + core over the ticks [s]

    @property
    def core_samples_per_s(self) -> float:
        return self.samples_fed / self.core_s if self.core_s > 0 else 0.0

    @property
    def decode_samples_per_s(self) -> float:
        return self.samples_decoded / self.decode_s if self.decode_s > 0 else 0.0

    @property
    def with_decode_samples_per_s(self) -> float:
        """Fed samples per second of decoding + assembler + core."""
        total = self.decode_s + self.core_s
        return self.samples_fed / total if total > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "samples_decoded": self.samples_decoded,
            "samples_fed": self.samples_fed,
            "ticks": self.ticks,
            "decode_s": round(self.decode_s, 6),
            "core_assembler_s": round(self.core_s, 6),
            "core_assembler_samples_per_s": round(self.core_samples_per_s),
            "decode_samples_per_s": round(self.decode_samples_per_s),
            "with_decode_samples_per_s": round(self.with_decode_samples_per_s),
        }


@dataclass(frozen=True)
class ReplayResult:
    """What a replay found; ``identical`` is the verdict."""

    path: str
    cell: str
    records: int  # records in the file
    truncated_bytes: int  # of a partial last record, ignored
    compared: bool  # the recording held online indicators to compare with
    identical: bool  # compared, every tick with indicators reproduced and the same events
    ticks_replayed: int  # ticks the core processed
    ticks_online: int  # ticks with recorded indicators
    ticks_compared: int  # of them, compared field by field
    ticks_unpublished: int  # ticks fed without recorded indicators: found processed online
    ticks_skipped: int  # assembled ticks not fed: not processed online
    inputs_from_online: dict[str, int]  # ticks whose core input came from their indicators, by cause
    online_status_ticks: int | None  # ticks processed online, from the estimator's last recorded status
    bad_samples: int  # input payloads that failed to decode (skipped, as online)
    mismatch_count: int  # differing fields over all ticks
    mismatches: tuple[Mismatch, ...]  # the first MAX_MISMATCHES
    events_online: tuple[EventSummary, ...]
    events_replayed: tuple[EventSummary, ...]
    zeta_per_attempt: dict[int, dict[str, tuple[int, ...]]]  # replayed, at the end of each attempt
    throughput: Throughput
    wall_s: float  # the whole replay [s]

    @property
    def events_equal(self) -> bool:
        return self.events_online == self.events_replayed

    @property
    def accounts_for_every_online_tick(self) -> bool:
        """The estimator's own tick count equals the ticks the replay found it processed."""
        return self.online_status_ticks == self.ticks_compared + self.ticks_unpublished

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "cell": self.cell,
            "records": self.records,
            "truncated_bytes": self.truncated_bytes,
            "compared": self.compared,
            "identical": self.identical,
            "ticks_replayed": self.ticks_replayed,
            "ticks_online": self.ticks_online,
            "ticks_compared": self.ticks_compared,
            "ticks_unpublished": self.ticks_unpublished,
            "ticks_skipped": self.ticks_skipped,
            "inputs_from_online": dict(self.inputs_from_online),
            "online_status_ticks": self.online_status_ticks,
            "accounts_for_every_online_tick": self.accounts_for_every_online_tick,
            "bad_samples": self.bad_samples,
            "mismatch_count": self.mismatch_count,
            "mismatches": [m.to_json() for m in self.mismatches],
            "events_equal": self.events_equal,
            "events_online": [e.to_json() for e in self.events_online],
            "events_replayed": [e.to_json() for e in self.events_replayed],
            "zeta_per_attempt": {
                str(a): {d: list(z) for d, z in by_detector.items()}
                for a, by_detector in self.zeta_per_attempt.items()
            },
            "throughput": self.throughput.to_json(),
            "wall_s": round(self.wall_s, 3),
        }


# --------------------------------------------------------------------------- helpers


class _Kind(Enum):
    OTHER = 0
    STATE = 1
    CONTEXT = 2
    INDICATORS = 3
    EVENT = 4
    STATUS = 5


class _Router:
    """Which of the estimator's inputs or outputs a recorded key is, matched as zenoh matches."""

    def __init__(self, keys: Keys) -> None:
        # The estimator subscribes to the first two and publishes the others.
        self._routes = [
            (zenoh.KeyExpr(keys.arm_state_all()), _Kind.STATE),
            (zenoh.KeyExpr(keys.supervisor_context()), _Kind.CONTEXT),
            (zenoh.KeyExpr(keys.estimator_indicators()), _Kind.INDICATORS),
            (zenoh.KeyExpr(keys.estimator_events()), _Kind.EVENT),
            (zenoh.KeyExpr(keys.estimator_status()), _Kind.STATUS),
        ]
        self._known: dict[str, _Kind] = {}

    def kind(self, key: str) -> _Kind:
        kind = self._known.get(key)
        if kind is None:
            kind = _Kind.OTHER
            try:
                expr = zenoh.KeyExpr(key)
            except zenoh.ZError:  # not a valid key expression: nothing the estimator reads
                expr = None
            if expr is not None:
                for pattern, k in self._routes:
                    if pattern.intersects(expr):
                        kind = k
                        break
            self._known[key] = kind
        return kind


def _same(a: Any, b: Any) -> bool:
    """Equal, and for floats bit-identical (finite by the schema; 0.0 and -0.0 differ)."""
    if a != b:
        return False
    if isinstance(a, float) or isinstance(b, float):
        return math.copysign(1.0, a) == math.copysign(1.0, b)
    return True


def _decode_or_none(payload: bytes, kind: type[Message]) -> Any:
    try:
        return decode(payload, kind)
    except MessageError:
        return None


_Run = list[tuple[Tick, Output, Sequence[ContactEvent]]]
_NO_EVENTS: tuple[ContactEvent, ...] = ()


class _Merge:
    """Feeds the core the ticks the online estimator processed, in seq order, and compares.

    Takes the assembler's ticks and the recorded indicators in any interleaving;
    settles a tick once both streams have passed it (see the module docstring).
    """

    def __init__(self, core: ContactEstimator, compared: bool) -> None:
        self.core = core
        self.compared = compared
        self._replayed: dict[int, Tick] = {}
        self._online: dict[int, Indicators] = {}
        self._replayed_max = -1
        self._online_max = -1
        self._settled = -1  # every seq up to this one is settled
        self._started = False  # the first tick with indicators was settled
        self._gap: collections.deque[Tick] = collections.deque()
        self._fixtures: collections.OrderedDict[int, str] = collections.OrderedDict()
        self._fixture = ""  # the fixture of the last tick read in a context, as the assembler keeps it
        self._attempt: int | None = None
        self.core_s = 0.0
        self.ticks = 0
        self.online = 0
        self.compared_ticks = 0
        self.unpublished = 0
        self.skipped = 0
        self.from_online: collections.Counter[str] = collections.Counter()
        self.mismatch_count = 0
        self.mismatches: list[Mismatch] = []
        self.events: list[EventSummary] = []
        self.zeta_per_attempt: dict[int, dict[str, tuple[int, ...]]] = {}

    # ------------------------------------------------------------- inputs
    def add_context(self, ctx: MPContext) -> None:
        self._fixtures[ctx.mp_id] = ctx.fixture
        while len(self._fixtures) > CONTEXTS_KEPT:
            self._fixtures.popitem(last=False)

    def add_replayed(self, t: Tick) -> None:
        if t.seq <= self._settled:  # settled by TAIL_TICKS already: indicators far behind
            self.skipped += 1
            return
        self._replayed[t.seq] = t
        self._replayed_max = max(self._replayed_max, t.seq)

    def add_online(self, m: Indicators) -> None:
        self.online += 1
        if m.seq <= self._settled or m.seq in self._online:
            self._mismatch(Mismatch(m.seq, "tick", "published out of order", "already settled"))
            return
        self._online[m.seq] = m
        self._online_max = max(self._online_max, m.seq)

    def advance(self, *, end: bool = False) -> None:
        """Settle every tick both streams have passed (all of them at the end)."""
        if end:
            bound = max(self._replayed_max, self._online_max)
        elif not self.compared:
            bound = self._replayed_max - 1
        else:
            bound = max(min(self._replayed_max, self._online_max) - 1, self._replayed_max - TAIL_TICKS)
        if bound <= self._settled:
            return
        for seq in sorted({s for s in itertools.chain(self._replayed, self._online) if s <= bound}):
            self._settle(seq)
        self._settled = bound
        if end:
            self.skipped += len(self._gap)  # after the last indicators: not processed
            self._gap.clear()

    # ------------------------------------------------------------- private
    def _settle(self, seq: int) -> None:
        r = self._replayed.pop(seq, None)
        o = self._online.pop(seq, None)
        if o is None:
            assert r is not None
            if not self.compared:
                self._commit(self._run([r]), None)
            elif not self._started:
                self.skipped += 1  # before the estimator's first tick
            else:
                self._gap.append(r)
                if len(self._gap) > MAX_GAP_TICKS:
                    self._gap.popleft()
                    self.skipped += 1
            return
        self._started = True
        t = self._input(r, o)
        if not self._gap:
            self._commit(self._run([t]), o)
            return
        # Ticks without indicators before this one: processed online or not?
        # Try both; the core's state then tells them apart at this tick.
        gap = list(self._gap)
        self._gap.clear()
        before = copy.deepcopy(self.core)
        run = self._run([*gap, t])
        if self._matches(run[-1], o):
            self.unpublished += len(gap)
            self._commit(run, o)
            return
        self.core = before
        self.skipped += len(gap)
        self._commit(self._run([t]), o)

    def _input(self, r: Tick | None, o: Indicators) -> Tick:
        """The tick to feed for online indicators ``o`` (``r``: the assembler's, if any)."""
        phase = Phase(MP_PHASES.index(o.phase))
        if r is not None and r.phase == phase and r.attempt == o.attempt:
            return r
        self.from_online[MISSING_SAMPLE if r is None else CONTEXT_ORDER] += 1
        if o.attempt == NO_ATTEMPT:
            fixture = self._fixture
        else:
            fixture = self._fixtures.get(o.mp_id, r.fixture if r is not None else self._fixture)
        return Tick(
            o.seq, o.stamp_ns, o.f_c_raw_n, o.f_push_n, phase, o.mp_id, o.attempt, fixture, o.source_wall_ns
        )

    def _run(self, ticks: list[Tick]) -> _Run:
        out: _Run = []
        core = self.core
        t0 = time.perf_counter()
        for t in ticks:
            result = step(core, t)
            if result.events:
                # the event counter (ContactEvent.seq) is the estimator's own and not compared
                events: Sequence[ContactEvent] = [
                    contact_event_of(core, t, d, s, 0, 0) for d, s in result.events
                ]
            else:
                events = _NO_EVENTS
            out.append((t, result, events))
        self.core_s += time.perf_counter() - t0
        return out

    def _matches(self, item: tuple[Tick, Output, Sequence[ContactEvent]], o: Indicators) -> bool:
        mine = indicators_of(item[0], item[1], 0)
        return all(_same(getattr(o, name), getattr(mine, name)) for name in COMPARED_FIELDS)

    def _commit(self, run: _Run, o: Indicators | None) -> None:
        """Account for ticks the core processed; compare the last with ``o``."""
        for t, _, events in run:
            self.ticks += 1
            if t.attempt != NO_ATTEMPT:
                self._fixture = t.fixture
            if t.attempt != self._attempt:  # the core restarts every zeta on a new attempt
                self._attempt = t.attempt
                self.zeta_per_attempt[t.attempt] = {name: (0,) for name in DETECTORS}
            for e in events:
                summary = EventSummary.of(e)
                self.events.append(summary)
                self.zeta_per_attempt[t.attempt][summary.detector] = summary.zeta
        if o is not None:
            t, out, _ = run[-1]
            self.compared_ticks += 1
            mine = indicators_of(t, out, 0)
            for name in COMPARED_FIELDS:
                a, b = getattr(o, name), getattr(mine, name)
                if not _same(a, b):
                    self._mismatch(Mismatch(o.seq, name, a, b))

    def _mismatch(self, m: Mismatch) -> None:
        self.mismatch_count += 1
        if len(self.mismatches) < MAX_MISMATCHES:
            self.mismatches.append(m)


# --------------------------------------------------------------------------- replay


def replay(path: str | Path, config: EstimatorConfig | None = None) -> ReplayResult:
    """Replay a recording through the estimator and compare with what it published online.

    Args:
        path: a recording, ``.cfxrec`` or MCAP (``common.wire.records.open_record``).
        config: the estimator's parameters; must be those of the online run
            (default: ``EstimatorConfig()``, the estimator's defaults).

    Raises:
        RecordError: the file is missing, not a recording, or corrupt.
        ConfigError: the header's cell is not a valid key segment.
    """
    wall0 = time.perf_counter()
    reader = open_record(path)
    router = _Router(Keys(reader.header.cell))
    # Is there anything online to compare with? (stops at the first indicators)
    compared = any(router.kind(rec.key) is _Kind.INDICATORS for rec in reader)

    assembler = TickAssembler()
    merge = _Merge(ContactEstimator(config), compared)
    events_online: list[EventSummary] = []
    status_ticks: int | None = None
    decode_s = assembler_s = 0.0
    decoded = bad = 0
    records = iter(reader)
    done = False
    while not done:
        chunk = list(itertools.islice(records, CHUNK_RECORDS))
        done = len(chunk) < CHUNK_RECORDS
        inputs: list[tuple[_Kind, bytes]] = []
        outputs: list[tuple[_Kind, bytes]] = []
        for rec in chunk:
            kind = router.kind(rec.key)
            if kind is _Kind.STATE or kind is _Kind.CONTEXT:
                inputs.append((kind, rec.payload))
            elif kind is not _Kind.OTHER:
                outputs.append((kind, rec.payload))

        t0 = time.perf_counter()
        messages: list[ArmState | MPContext] = []
        for kind, payload in inputs:
            try:
                messages.append(
                    decode(payload, ArmState) if kind is _Kind.STATE else decode(payload, MPContext)
                )
            except MessageError:
                bad += 1
        t1 = time.perf_counter()
        ticks: list[Tick] = []
        for msg in messages:
            if isinstance(msg, ArmState):
                ticks.extend(assembler.add_state(msg))
            else:
                ticks.extend(assembler.add_context(msg))
        if done:  # the end: every complete tick still held
            ticks.extend(assembler.flush())
        t2 = time.perf_counter()
        decode_s += t1 - t0
        assembler_s += t2 - t1
        decoded += len(inputs)

        for msg in messages:
            if isinstance(msg, MPContext):
                merge.add_context(msg)
        for t in ticks:
            merge.add_replayed(t)
        for kind, payload in outputs:
            if kind is _Kind.INDICATORS:
                if (ind := _decode_or_none(payload, Indicators)) is not None:
                    merge.add_online(ind)
            elif kind is _Kind.EVENT:
                if (event := _decode_or_none(payload, ContactEvent)) is not None:
                    events_online.append(EventSummary.of(event))
            elif kind is _Kind.STATUS and (status := _decode_or_none(payload, EstimatorStatus)) is not None:
                status_ticks = status.ticks
        merge.advance(end=done)

    events_online_t = tuple(events_online)
    events_replayed_t = tuple(merge.events)
    identical = (
        compared
        and merge.mismatch_count == 0
        and merge.compared_ticks == merge.online
        and events_online_t == events_replayed_t
    )
    zeta_per_attempt = {a: z for a, z in merge.zeta_per_attempt.items() if a != NO_ATTEMPT}
    return ReplayResult(
        path=str(path),
        cell=reader.header.cell,
        records=reader.records,
        truncated_bytes=reader.truncated_bytes,
        compared=compared,
        identical=identical,
        ticks_replayed=merge.ticks,
        ticks_online=merge.online,
        ticks_compared=merge.compared_ticks,
        ticks_unpublished=merge.unpublished,
        ticks_skipped=merge.skipped,
        inputs_from_online=dict(merge.from_online),
        online_status_ticks=status_ticks,
        bad_samples=bad,
        mismatch_count=merge.mismatch_count,
        mismatches=tuple(merge.mismatches),
        events_online=events_online_t,
        events_replayed=events_replayed_t,
        zeta_per_attempt=zeta_per_attempt,
        throughput=Throughput(decoded, decoded - bad, merge.ticks, decode_s, assembler_s + merge.core_s),
        wall_s=time.perf_counter() - wall0,
    )


# --------------------------------------------------------------------------- process


def _events_text(events: Iterable[EventSummary]) -> list[str]:
    return [
        f"  t={e.stamp_ns * 1e-9:8.3f} s  attempt {e.attempt} {e.fixture}  {e.detector:5s} -> {e.state}"
        f"  zeta {list(e.zeta)}"
        for e in events
    ]


def report_text(r: ReplayResult) -> str:
    """A human-readable summary of a replay."""
    tp = r.throughput
    lines = [
        f"{r.path}: cell {r.cell}, {r.records} records"
        + (f", {r.truncated_bytes} bytes of a truncated last record ignored" if r.truncated_bytes else ""),
        f"replayed {r.ticks_replayed} ticks from {tp.samples_fed} samples: assembler + core "
        f"{tp.core_samples_per_s:,.0f} samples/s, with decoding {tp.with_decode_samples_per_s:,.0f} "
        f"samples/s (decoding alone {tp.decode_samples_per_s:,.0f} samples/s)",
    ]
    if not r.compared:
        lines.append("nothing online to compare: the recording holds no estimator indicators")
        lines.append(f"replayed events ({len(r.events_replayed)}):")
        lines.extend(_events_text(r.events_replayed))
    else:
        status = (
            "" if r.online_status_ticks is None else f", the estimator's last status: {r.online_status_ticks}"
        )
        lines.append(
            f"online ticks: {r.ticks_online} with indicators{status}; compared {r.ticks_compared}, "
            f"{r.ticks_unpublished} found processed without recorded indicators, "
            f"{r.ticks_skipped} assembled but not processed online"
        )
        if r.inputs_from_online:
            causes = ", ".join(f"{n} {cause}" for cause, n in sorted(r.inputs_from_online.items()))
            lines.append(
                f"inputs taken from the online indicators (the recording could not give them): {causes}"
            )
        if r.online_status_ticks is not None and not r.accounts_for_every_online_tick:
            lines.append(
                "warning: the estimator reports another tick count than the replay found: the recording "
                "does not cover its whole run (recorder started late or stopped early?)"
            )
        lines.append(
            f"events: {len(r.events_online)} online, {len(r.events_replayed)} replayed, "
            f"{'equal' if r.events_equal else 'DIFFERENT'}"
        )
        lines.extend(_events_text(r.events_replayed))
        if not r.events_equal:
            lines.append("online events:")
            lines.extend(_events_text(r.events_online))
        for m in r.mismatches:
            lines.append(f"  mismatch at tick {m.seq}: {m.field} online {m.online!r} replayed {m.replayed!r}")
        if r.mismatch_count > len(r.mismatches):
            lines.append(f"  ... {r.mismatch_count - len(r.mismatches)} more mismatches")
        lines.append("IDENTICAL" if r.identical else f"NOT IDENTICAL ({r.mismatch_count} mismatches)")
    for attempt, by_detector in r.zeta_per_attempt.items():
        zetas = "  ".join(f"{d} {list(z)}" for d, z in by_detector.items())
        lines.append(f"attempt {attempt}: {zetas}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clipfix-replay", description=__doc__.split("\n\n")[0])
    p.add_argument("file", metavar="FILE", help="a recording made by clipfix-recorder (.cfxrec or MCAP)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON document")
    d = EstimatorConfig()
    g = p.add_argument_group("estimator parameters (must be those of the online run)")
    g.add_argument("--config-window-ms", type=float, default=d.window_s * 1e3, help="Bartlett window [ms]")
    g.add_argument("--config-E", type=float, default=d.E, help="CEI establishment threshold")
    g.add_argument("--config-Z", type=float, default=d.Z, help="z-score of the change tests")
    g.add_argument("--config-F-c", type=float, default=d.F_c_n, help="F_c baseline threshold [N]")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
    try:
        # built as clipfix-estimator builds it from its flags
        config = EstimatorConfig(
            window_s=args.config_window_ms * 1e-3, E=args.config_E, Z=args.config_Z, F_c_n=args.config_F_c
        )
        result = replay(args.file, config)
    except ClipFixError as exc:
        print(f"clipfix-replay: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result.to_json(), indent=2) if args.json else report_text(result))
    return 0 if result.identical or not result.compared else 1


if __name__ == "__main__":
    sys.exit(main())
