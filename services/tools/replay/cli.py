"""``clipfix-replay``: the command line and the human-readable report."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Iterable

from common.errors import ClipFixError
from services.core.estimator import EstimatorConfig
from services.tools.replay.result import EventSummary, ReplayResult
from services.tools.replay.run import replay

DESCRIPTION = (
    "Offline replay: run a recording through the estimator again and check it against what it published."
)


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
    p = argparse.ArgumentParser(prog="clipfix-replay", description=DESCRIPTION)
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
