"""``replay()``: a recording read in chunks, through the assembler and the merge, into a ``ReplayResult``."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

from common.errors import MessageError
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    ContactEvent,
    EstimatorStatus,
    Indicators,
    MPContext,
    decode,
)
from common.wire.records import open_record
from services.core.estimator import ContactEstimator, EstimatorConfig
from services.estimator.ticks import Tick, TickAssembler
from services.tools.replay.merge import NO_ATTEMPT, Merge
from services.tools.replay.result import EventSummary, ReplayResult, Throughput
from services.tools.replay.sources import KeyRouter, Kind, decode_or_none

CHUNK_RECORDS = 4096  # records decoded, then run, then compared at a time (bounds memory)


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
    router = KeyRouter(Keys(reader.header.cell))
    # Is there anything online to compare with? (stops at the first indicators)
    compared = any(router.kind(rec.key) is Kind.INDICATORS for rec in reader)

    assembler = TickAssembler()
    merge = Merge(ContactEstimator(config), compared)
    events_online: list[EventSummary] = []
    status_ticks: int | None = None
    decode_s = assembler_s = 0.0
    decoded = bad = 0
    records = iter(reader)
    done = False
    while not done:
        chunk = list(itertools.islice(records, CHUNK_RECORDS))
        done = len(chunk) < CHUNK_RECORDS
        inputs: list[tuple[Kind, bytes]] = []
        outputs: list[tuple[Kind, bytes]] = []
        for rec in chunk:
            kind = router.kind(rec.key)
            if kind is Kind.STATE or kind is Kind.CONTEXT:
                inputs.append((kind, rec.payload))
            elif kind is not Kind.OTHER:
                outputs.append((kind, rec.payload))

        t0 = time.perf_counter()
        messages: list[ArmState | MPContext] = []
        for kind, payload in inputs:
            try:
                messages.append(
                    decode(payload, ArmState) if kind is Kind.STATE else decode(payload, MPContext)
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
            if kind is Kind.INDICATORS:
                if (ind := decode_or_none(payload, Indicators)) is not None:
                    merge.add_online(ind)
            elif kind is Kind.EVENT:
                if (event := decode_or_none(payload, ContactEvent)) is not None:
                    events_online.append(EventSummary.of(event))
            elif kind is Kind.STATUS and (status := decode_or_none(payload, EstimatorStatus)) is not None:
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
