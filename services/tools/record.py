"""clipfix-record: work on recordings; ``export`` converts one to MCAP for Foxglove.

    clipfix-record export run.cfxrec --mcap run.mcap     # every key a JSON channel (docs/mcap.md)

The input may be either format (``common.wire.records.open_record``); a recording
cut short (a SIGKILLed recorder) is exported up to its last whole record, with
a warning. The output holds every sample's bytes exactly: ``clipfix-replay``
gives the same result on both.

Exit codes: 0 exported; 2 bad arguments, the input is missing, not a recording
or corrupt, or the output exists (``--overwrite``) or cannot be created; 4
writing failed (disk full, an I/O error).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from common.cli import EXIT_WRITE_FAILED, add_log_level, parser_from_doc, refuse, start_logging
from common.errors import ClipFixError
from common.files import WriteFailed
from common.wire.record_mcap import McapRecordWriter
from common.wire.records import open_record

logger = logging.getLogger("clipfix.record")

PROG = "clipfix-record"


@dataclass(frozen=True)
class Export:
    """What an export did."""

    records: int  # samples written
    raw_records: int  # of them, written as base64 (not reproducible as JSON)
    truncated_bytes: int  # of a cut-short input, ignored
    in_bytes: int  # the input's size [bytes]
    out_bytes: int  # the output's size [bytes]
    seconds: float  # wall time of the export [s]


def export_mcap(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, overwrite: bool = False
) -> Export:
    """Write the recording ``src`` as the MCAP file ``dst``: the same samples, in the same order.

    The MCAP's clock offset puts the first sample at the input's creation time.

    Raises:
        RecordError: ``src`` is missing, not a recording or corrupt; ``dst`` exists
            or cannot be created (a partial ``dst`` is removed).
        WriteFailed: ``dst`` could not be written (a partial ``dst`` is removed).
    """
    t0 = time.perf_counter()
    reader = open_record(src)
    first = next(iter(reader), None)
    offset = round(reader.header.created_unix_s * 1e9) - (0 if first is None else first.recv_ns)
    writer = McapRecordWriter(
        dst,
        reader.header.cell,
        reader.header.note,
        overwrite=overwrite,
        created_unix_s=reader.header.created_unix_s,
        clock_offset_ns=offset,
    )
    try:
        with writer:
            for rec in reader:
                writer.write(rec.key, rec.payload, rec.recv_ns)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(dst)
        raise
    return Export(
        writer.records,
        writer.raw_records,
        reader.truncated_bytes,
        Path(src).stat().st_size,
        Path(dst).stat().st_size,
        time.perf_counter() - t0,
    )


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc(PROG, __doc__, epilog_from=1)
    add_log_level(p)
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export", help="convert a recording to MCAP")
    e.add_argument("record", metavar="RECORD", help="a recording (.cfxrec or MCAP)")
    e.add_argument("--mcap", required=True, metavar="OUT", help="the MCAP file to create")
    e.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    try:
        done = export_mcap(args.record, args.mcap, overwrite=args.overwrite)
    except ClipFixError as exc:
        return refuse(PROG, exc)
    except WriteFailed as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    rate = done.records / done.seconds if done.seconds > 0 else 0.0
    print(
        f"{args.record} ({done.in_bytes / 1e6:.1f} MB) -> {args.mcap} ({done.out_bytes / 1e6:.1f} MB): "
        f"{done.records} records in {done.seconds:.1f} s ({rate:,.0f} records/s)"
        + (f", {done.raw_records} as base64" if done.raw_records else "")
        + (f", {done.truncated_bytes} bytes of a cut-short end ignored" if done.truncated_bytes else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
