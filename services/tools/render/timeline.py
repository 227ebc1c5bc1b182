"""What a recorded run shows, picture by picture: the arms' joints and the true cable at each frame time.

A record is read twice. :func:`scan` goes over it once without decoding the
1 kHz arm states and finds what it holds (which kinds, how many true shapes,
each fixture's stretch of the route); :func:`frames` goes over it again and
yields one :class:`Frame` per picture, decoding an arm state only when a
picture needs it. Both stream: memory stays constant whatever the run's length.

The pictures follow the sim's true cable (``sim/shape``, ``CableShape``): a
picture is made at the first true shape at or after each frame time, and the
arms are posed from the latest state each arm had published by then (the sim
publishes a tick's states and its shape together, so they are at most a tick
apart).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.messages import ArmState, CableShape, ClipTruth, MPContext, decode
from common.wire.record import Record, RecordReader
from common.wire.vocabulary import ARM_NAMES as ARMS

M = TypeVar("M", ArmState, CableShape, ClipTruth, MPContext)
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class RecordedRun:
    """A record opened for reading: its cell and a way to go over its samples again."""

    path: Path
    cell: str  # the cell namespace its keys are under

    def records(self) -> Iterator[Record]:
        """Every sample, in the order recorded (a new pass each call)."""
        return iter(RecordReader(self.path))


def open_run(path: str | Path) -> RecordedRun:
    """The one place a record is opened: every pass of the renderer reads through it.

    Raises:
        RecordError: a missing file, not a recording, or a corrupt one.
    """
    reader = RecordReader(path)
    return RecordedRun(Path(path), reader.header.cell)


@dataclass(frozen=True)
class FixtureSpan:
    """Where one fixture's part of the route lies in the record, by record index."""

    fixture: str
    first: int  # index of the first MP context naming it
    end: int  # index of the first context naming another fixture after its last one (or the record's end)


@dataclass
class RecordIndex:
    """What :func:`scan` found in a record."""

    records: int = 0
    arm_states: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ARMS, 0))
    shapes: int = 0
    shape_points: int = 0  # points of the first true shape
    first_shape_s: float = math.nan  # sim time of the first and the last true shape [s]
    last_shape_s: float = math.nan
    contexts: int = 0
    spans: list[FixtureSpan] = field(default_factory=list)  # in route order

    def span(self, fixture: str) -> FixtureSpan:
        """The record's stretch of ``fixture``.

        Raises:
            ConfigError: the record never names ``fixture`` in an MP context.
        """
        for s in self.spans:
            if s.fixture == fixture:
                return s
        seen = [s.fixture for s in self.spans]
        why = (
            f"must be a fixture the record's MP contexts name: {seen}"
            if seen
            else (
                "cannot be found: the record holds no MP context (supervisor/context), so no fixture's part "
                "of the route is known; cut with --start-s/--end-s instead"
            )
        )
        raise ConfigError("fixture", fixture, why)


def scan(run: RecordedRun) -> RecordIndex:
    """One pass over ``run``: counts, the true shapes' time span, each fixture's stretch.

    Arm states are counted, not decoded. A sample that does not decode is
    skipped, as every reader on the bus skips it.
    """
    keys = Keys(run.cell)
    arm_keys = {keys.arm_state(a): a for a in ARMS}
    shape_key, context_key = keys.sim_shape(), keys.supervisor_context()
    index = RecordIndex()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    order: list[str] = []
    contexts: list[tuple[int, str]] = []
    for i, rec in enumerate(run.records()):
        index.records = i + 1
        arm = arm_keys.get(rec.key)
        if arm is not None:
            index.arm_states[arm] += 1
        elif rec.key == shape_key:
            shape = _decode(rec, CableShape)
            if shape is None or shape.source != "sim":
                continue
            t = shape.stamp_ns / NS_PER_S
            if not index.shapes:
                index.shape_points = len(shape.points)
                index.first_shape_s = t
            index.last_shape_s = t
            index.shapes += 1
        elif rec.key == context_key:
            ctx = _decode(rec, MPContext)
            if ctx is None or not ctx.fixture:
                continue
            index.contexts += 1
            contexts.append((i, ctx.fixture))
            if ctx.fixture not in first:
                first[ctx.fixture] = i
                order.append(ctx.fixture)
            last[ctx.fixture] = i
    for name in order:
        after = (i for i, f in contexts if i > last[name] and f != name)
        index.spans.append(FixtureSpan(name, first[name], next(after, index.records)))
    return index


@dataclass(frozen=True)
class Window:
    """The part of a record to render: record indices [first, end) and sim time [start_s, end_s]."""

    first: int = 0
    end: int = 2**63 - 1
    start_s: float = -math.inf
    end_s: float = math.inf


def window(index: RecordIndex, fixture: str | None, start_s: float | None, end_s: float | None) -> Window:
    """The window a command line asks for, checked against what the record holds.

    Raises:
        ConfigError: a record without arm states or true shapes, an unknown
            fixture, or a cut that holds no true shape.
    """
    missing = [a for a in ARMS if not index.arm_states[a]]
    if missing:
        raise ConfigError(
            "record", "arm states", f"must hold both arms' states (arm/<arm>/state); none of {missing}"
        )
    if not index.shapes:
        raise ConfigError(
            "record",
            "cable shape",
            "must hold the sim's true cable shape (sim/shape); was the sim run with --shape-hz 0?",
        )
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise ConfigError("end_s", end_s, f"must be after --start-s {start_s:g} s")
    span = index.span(fixture) if fixture is not None else None
    w = Window(
        first=span.first if span else 0,
        end=span.end if span else index.records,
        start_s=-math.inf if start_s is None else start_s,
        end_s=math.inf if end_s is None else end_s,
    )
    if w.start_s > index.last_shape_s or w.end_s < index.first_shape_s:
        raise ConfigError(
            "start_s/end_s",
            (start_s, end_s),
            f"must overlap the record's true shapes, sim time {index.first_shape_s:.3f} to "
            f"{index.last_shape_s:.3f} s",
        )
    return w


@dataclass(frozen=True)
class Frame:
    """One picture of the run."""

    t_s: float  # sim time of the true shape shown [s]
    repeat: int  # frames of the output this picture fills (1 unless fps is above the shape rate)
    q_rad: dict[str, np.ndarray]  # arm -> (7,) joint positions [rad]
    cable_m: np.ndarray  # (N, 3) the true cable's points, world [m]
    fixture: str  # the active fixture of the latest MP context ("" before any)
    mp: str  # the MP in force by that context ("" before any)
    in_pocket: tuple[str, ...]  # fixtures whose pocket holds the cable, by the latest truth


def frames(run: RecordedRun, w: Window, fps: float) -> Iterator[Frame]:
    """The pictures of window ``w`` at ``fps`` frames per second of sim time.

    A picture is made at the first true shape at or after each frame time; when
    ``fps`` is above the shape rate one picture fills several frames
    (``Frame.repeat``), so the output keeps the run's timing.

    Args:
        run: the record.
        w: the part of it to show (:func:`window`).
        fps: frames per second of sim time [Hz], > 0.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ConfigError("fps", fps, "must be a number > 0")
    keys = Keys(run.cell)
    arm_keys = {keys.arm_state(a): a for a in ARMS}
    shape_key, context_key, truth_key = keys.sim_shape(), keys.supervisor_context(), keys.sim_truth()
    latest_arm: dict[str, bytes] = {}  # undecoded: a picture decodes the two it needs
    latest_truth: bytes | None = None
    ctx: MPContext | None = None
    t0_ns: int | None = None
    last_ns = 0  # sim time of the last true shape seen [ns]
    next_frame = 0  # index of the next frame to fill
    for i, rec in enumerate(run.records()):
        if i >= w.end:
            return
        arm = arm_keys.get(rec.key)
        if arm is not None:
            latest_arm[arm] = rec.payload
            continue
        if rec.key == truth_key:
            latest_truth = rec.payload
            continue
        if rec.key == context_key:
            ctx = _decode(rec, MPContext) or ctx
            continue
        if rec.key != shape_key or i < w.first or len(latest_arm) < len(ARMS):
            continue
        shape = _decode(rec, CableShape)
        if shape is None or shape.source != "sim":
            continue
        t_s = shape.stamp_ns / NS_PER_S
        if t_s < w.start_s:
            continue
        if t_s > w.end_s:
            return
        if t0_ns is None or shape.stamp_ns < last_ns:
            # The first picture, or a sim started again (a new epoch, its time from 0):
            # the next frame is at this shape's time.
            t0_ns = shape.stamp_ns - _frame_ns(next_frame, fps)
        last_ns = shape.stamp_ns
        repeat = 0
        while t0_ns + _frame_ns(next_frame, fps) <= shape.stamp_ns:
            repeat += 1
            next_frame += 1
        if not repeat:
            continue
        states = {a: _decode_payload(latest_arm[a], ArmState) for a in ARMS}
        if any(s is None for s in states.values()):
            continue
        yield Frame(
            t_s=t_s,
            repeat=repeat,
            q_rad={a: s.q_rad for a, s in states.items() if s is not None},
            cable_m=shape.points.copy(),
            fixture=ctx.fixture if ctx else "",
            mp=ctx.mp_name if ctx else "",
            in_pocket=_in_pocket(latest_truth),
        )


def _frame_ns(k: int, fps: float) -> int:
    """Sim time of frame ``k`` after the first [ns]."""
    return round(k * NS_PER_S / fps)


def _in_pocket(payload: bytes | None) -> tuple[str, ...]:
    truth = _decode_payload(payload, ClipTruth) if payload is not None else None
    if truth is None:
        return ()
    return tuple(c for c, inside in zip(truth.clips, truth.in_pocket, strict=True) if inside)


def _decode(rec: Record, kind: type[M]) -> M | None:
    return _decode_payload(rec.payload, kind)


def _decode_payload(payload: bytes, kind: type[M]) -> M | None:
    """The message, or None for a sample that does not decode (skipped, as on the bus)."""
    try:
        return decode(payload, kind)
    except ValueError:
        return None
