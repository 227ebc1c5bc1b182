"""The recorder process: every sample on a cell's keys, as received, into one record file.

It subscribes raw to ``clipfix/<cell>/**`` and writes each sample with its time
of receipt in the format of ``common.wire.record`` (``.cfxrec``) or, with ``--format
mcap`` or an ``--out`` ending in ``.mcap``, as an MCAP file that Foxglove opens
(``common.wire.record_mcap``; docs/mcap.md). The zenoh callback only appends to a
bounded in-memory queue; the main thread writes the queue out every 50 ms, so
a slow disk never holds up the bus. If the queue is full the sample is
dropped and counted; the counts per key are logged at exit. The file is synced
to disk (flush, fsync) so that every sample is on disk within 0.5 s of its
receipt, and at exit: a crash, even a SIGKILL or a power cut, loses at most
the last 0.5 s, and the file reads back (a record cut mid-write is reported
and ignored by either reader).

    clipfix-recorder --cell cell0 --out run.cfxrec --connect tcp/127.0.0.1:7447
    clipfix-recorder --cell cell0 --out run.mcap --connect tcp/127.0.0.1:7447   # MCAP, by the suffix

Exit codes: 0 stopped by SIGINT or SIGTERM, everything written; 2 bad
arguments, or ``--out`` cannot be created (exists, no such folder); 4 writing
failed (disk full, an I/O error): the file holds what was synced before.
"""

from __future__ import annotations

import argparse
import collections
import logging
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

from common.bus import add_bus_arguments
from common.cli import EXIT_WRITE_FAILED, add_log_level, parser_from_doc
from common.errors import ConfigError
from common.files import WriteFailed
from common.node import Exit, Node, Running, Setup, add_cell_argument, run_node
from common.wire.keys import Keys
from common.wire.record import RecordWriter
from common.wire.record_mcap import McapRecordWriter
from common.wire.records import RecordSink
from common.wire.vocabulary import Role

logger = logging.getLogger("clipfix.recorder")

ROLE = Role.RECORDER
DRAIN_PERIOD_S = 0.050  # how often the main thread writes the queue out [s]
SYNC_PERIOD_S = 0.5  # longest time from a sample's receipt to its being on disk [s]: what a crash loses
# Samples the queue holds before it drops: ~10 s of a cell at ~5000 samples/s
# (two arms' state, ground truth, indicators), a few tens of MB.
MAX_QUEUE = 50_000
FORMATS = ("cfxrec", "mcap")


class Recorder:
    """Takes raw samples on a bus thread, writes them from the main thread.

    Args:
        writer: an open record writer.
        max_queue: samples held between two :meth:`drain` calls before new ones are dropped.
        sync_period_s: longest time from a sample's receipt to its sync to disk [s].
        drain_period_s: how often the caller calls :meth:`drain` [s]; a drain syncs
            when the next one would come too late for ``sync_period_s``.
    """

    def __init__(
        self,
        writer: RecordSink,
        max_queue: int = MAX_QUEUE,
        *,
        sync_period_s: float = SYNC_PERIOD_S,
        drain_period_s: float = DRAIN_PERIOD_S,
    ) -> None:
        if type(max_queue) is not int or max_queue < 1:
            raise ConfigError("max_queue", max_queue, "must be an int >= 1")
        if not 0 < drain_period_s <= sync_period_s:
            raise ConfigError(
                "drain_period_s", drain_period_s, f"must be > 0 and <= sync_period_s ({sync_period_s})"
            )
        self.writer = writer
        self.max_queue = max_queue
        self.sync_period_s = sync_period_s
        self.drain_period_s = drain_period_s
        self.syncs = 0
        self._synced_s: float | None = None  # the first drain syncs
        self.written: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.after_close = 0  # samples that arrived after close(), not part of the recording
        self._lock = threading.Lock()
        self._queue: list[tuple[int, str, bytes]] = []
        self._closed = False

    def on_sample(self, key: str, payload: bytes) -> None:
        """Bus thread: queue one sample (or count it as dropped); never blocks for long."""
        recv_ns = time.monotonic_ns()
        with self._lock:
            if self._closed:
                # A callback still in flight while the subscription goes: the
                # recording has ended, nothing was lost from it.
                self.after_close += 1
            elif len(self._queue) >= self.max_queue:
                self.dropped[key] += 1
            else:
                self._queue.append((recv_ns, key, payload))

    def drain(self, now_s: float | None = None) -> int:
        """Main thread: write every queued sample, and sync the file if it is due; returns how many.

        The sync is due when the next drain would come more than
        ``sync_period_s`` after the last sync: a sample received since then is
        on disk by the time this one ends or the next one does, within
        ``sync_period_s`` of its receipt.

        Args:
            now_s: ``time.monotonic()`` [s]; default: now.

        Raises:
            WriteFailed: the file could not be written (disk full, an I/O error).
        """
        with self._lock:
            batch, self._queue = self._queue, []
        write = self.writer.write
        for recv_ns, key, payload in batch:
            write(key, payload, recv_ns)
            self.written[key] += 1
        now_s = time.monotonic() if now_s is None else now_s
        if self._synced_s is None or now_s - self._synced_s + self.drain_period_s > self.sync_period_s:
            self.writer.sync()
            self.syncs += 1
            self._synced_s = now_s
        return len(batch)

    def close(self) -> int:
        """Write what is queued; anything later is refused (counted in ``after_close``)."""
        with self._lock:
            self._closed = True
        return self.drain()

    def summary(self) -> str:
        """Samples written and dropped per key, one key per line."""
        lines = [
            f"{sum(self.written.values())} samples written, {sum(self.dropped.values())} dropped, "
            f"{self.after_close} after the end"
        ]
        for key in sorted(self.written.keys() | self.dropped.keys()):
            dropped = self.dropped[key]
            lines.append(f"  {key}: {self.written[key]}" + (f" ({dropped} DROPPED)" if dropped else ""))
        return "\n".join(lines)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-recorder", __doc__, epilog_from=-1)
    add_cell_argument(p)
    p.add_argument("--out", required=True, metavar="FILE", help="record file to create")
    p.add_argument(
        "--format",
        choices=FORMATS,
        help="cfxrec (common/wire/record.py) or mcap (common/wire/record_mcap/; docs/mcap.md); "
        "default: mcap if FILE ends in .mcap, else cfxrec",
    )
    p.add_argument("--note", default="", help="free text stored in the file's header")
    p.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    p.add_argument(
        "--max-queue",
        type=_positive_int,
        default=MAX_QUEUE,
        help=f"samples held for the writer before new ones are dropped (default {MAX_QUEUE})",
    )
    add_log_level(p)
    add_bus_arguments(p)
    return p


def open_writer(
    out: str, cell: str, note: str, fmt: str | None, *, overwrite: bool
) -> RecordWriter | McapRecordWriter:
    """The writer of ``fmt`` (None: by ``out``'s suffix, ``.mcap`` or else ``.cfxrec``)."""
    if fmt is None:
        fmt = "mcap" if out.lower().endswith(".mcap") else "cfxrec"
    if fmt == "mcap":
        return McapRecordWriter(out, cell, note, overwrite=overwrite)
    return RecordWriter(out, cell, note, overwrite=overwrite)


@dataclass(frozen=True)
class _Recording:
    """The open file and the recorder that fills it."""

    writer: RecordWriter | McapRecordWriter
    recorder: Recorder


def configure(args: argparse.Namespace, keys: Keys) -> _Recording:
    """Open the record file; one that cannot be created ends the process with EXIT_WRITE_FAILED."""
    try:
        writer = open_writer(args.out, args.cell, args.note, args.format, overwrite=args.overwrite)
    except WriteFailed as exc:
        print(f"clipfix-recorder: {exc}", file=sys.stderr)
        raise Exit(EXIT_WRITE_FAILED) from exc
    return _Recording(writer, Recorder(writer, args.max_queue))


@contextmanager
def _recording(setup: Setup[_Recording]) -> Iterator[None]:
    """Hold the file open around the bus; a failed write ends the process with EXIT_WRITE_FAILED."""
    args, writer, recorder = setup.args, setup.config.writer, setup.config.recorder
    logger.info(
        "recording %s to %s as %s (queue %d samples, on disk within %g s)",
        setup.keys.everything(),
        args.out,
        type(writer).__name__,
        args.max_queue,
        SYNC_PERIOD_S,
    )
    logger.info("bus %s", setup.bus_config)
    t0 = time.monotonic()
    try:
        with writer:
            yield
    except WriteFailed as exc:
        logger.error("%s; the file holds what was synced before (%d syncs)", exc, recorder.syncs)
        logger.info("%s", recorder.summary())
        raise Exit(EXIT_WRITE_FAILED) from exc
    logger.info("stopped after %.1f s, %s: %s", time.monotonic() - t0, args.out, recorder.summary())
    if recorder.dropped:
        logger.warning(
            "%d samples DROPPED: the writer fell more than %d samples behind (a slow disk?)",
            sum(recorder.dropped.values()),
            args.max_queue,
        )


def prepare(setup: Setup[_Recording], stack: ExitStack) -> None:
    """The file stays open until the bus has closed."""
    stack.enter_context(_recording(setup))


def serve(run: Running[_Recording]) -> int:
    """Write every sample of the cell until shutdown."""
    recorder = run.config.recorder
    sub = run.bus.subscribe_raw(run.keys.everything(), recorder.on_sample)
    run.alive()
    try:
        while not run.shutdown.wait(DRAIN_PERIOD_S):
            recorder.drain()
    finally:
        sub.undeclare()
        recorder.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-recorder", ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
