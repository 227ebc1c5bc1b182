"""What a replay found: its mismatches, the compared events, the throughput, the result and its JSON."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common.wire.messages import (
    ContactEvent,
)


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
