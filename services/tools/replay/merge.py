"""The merge of replayed ticks and recorded indicators: which ticks the core is fed, and the comparison.

The rules it follows are the package's (``services.tools.replay``).
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import itertools
import math
import time
from collections.abc import Sequence
from typing import Any

from common.wire.messages import (
    MP_PHASES,
    ContactEvent,
    Indicators,
    MPContext,
)
from services.core.estimator import DETECTORS, ContactEstimator, Output, Phase
from services.estimator.node import contact_event_of, indicators_of, step
from services.estimator.ticks import CONTEXTS_KEPT, Tick
from services.tools.replay.result import EventSummary, Mismatch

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


def _same(a: Any, b: Any) -> bool:
    """Equal, and for floats bit-identical (finite by the schema; 0.0 and -0.0 differ)."""
    if a != b:
        return False
    if isinstance(a, float) or isinstance(b, float):
        return math.copysign(1.0, a) == math.copysign(1.0, b)
    return True


_Run = list[tuple[Tick, Output, Sequence[ContactEvent]]]
_NO_EVENTS: tuple[ContactEvent, ...] = ()


class Merge:
    """Feeds the core the ticks the online estimator processed, in seq order, and compares.

    Takes the assembler's ticks and the recorded indicators in any interleaving;
    settles a tick once both streams have passed it (the rules are in the package docstring).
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
