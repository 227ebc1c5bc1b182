"""The supervisor's report: each fixture's result, the route's result JSON, its table and file."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from common.cli import EXIT_WRITE_FAILED
from common.files import WriteFailed, write_text
from common.wire.vocabulary import Outcome, Seen, TruthLabel
from services.core.supervisor import Attempt


@dataclass
class FixtureResult:
    """How clip fixing at one fixture of the route ended."""

    fixture: str
    clip: str
    attempts: list[Attempt]
    outcome: str  # an Outcome, or why the fixture was not fixed ("failed after ...", "fault: ...")
    truth: str = ""  # the physics at this clip when its fixing ended
    # The physics at this clip when the route ended: a later fixture may pull the cable out.
    truth_at_end: str = ""
    faults: int = 0  # restarts of this fixture after the sim restarted (not failed attempts)
    no_path: bool = False  # shape tracking found no path here: the route stops (not in the JSON)

    def to_json(self) -> dict[str, object]:
        return {
            "fixture": self.fixture,
            "clip": self.clip,
            "iterations": len(self.attempts),
            "outcome": self.outcome,
            "faults": self.faults,
            "truth": self.truth,
            "truth_at_end": self.truth_at_end,
            "attempts": [
                {
                    "height_mm": round(a.height_m * 1e3, 2),
                    "F_push_n": round(a.F_push_n, 2),
                    "zeta": list(a.zeta),
                    "diagnosis": a.outcome.value if a.zeta else "not estimated",
                    "insertion_travel_mm": round(a.insertion_travel_m * 1e3, 2),
                    "vertical_ratio": round(a.vertical_ratio, 4),
                    "passed_clip": a.passed_clip,
                    "vision_y_mm": None if a.vision_y_m is None else round(a.vision_y_m * 1e3, 2),
                    "seen": None if a.seen is None else a.seen.value,
                    "in_undetected": a.in_undetected,
                }
                for a in self.attempts
            ],
        }


def result_json(results: list[FixtureResult], *, mode: str, scene: str, seed: int, route: list[str]) -> dict:
    """The route's result as ``clipfix-supervisor run --json`` prints it."""
    return {
        "mode": mode,
        "scene": scene,
        "seed": seed,
        "route": route,
        "success": len(results) == len(route) and all(r.outcome == Outcome.SUCCESS for r in results),
        "fixtures": [r.to_json() for r in results],
    }


def format_table(result: dict) -> str:
    """The per-fixture result table of a ``result_json`` dict."""
    rows = [
        f"mode: {result.get('mode', '?')}   scene: {result.get('scene', '?')}   "
        f"seed: {result.get('seed', '?')}",
        f"{'fixture':7s} {'clip':4s} {'iter':>4s}  {'outcome':16s} {'truth':22s} {'at the end':17s} "
        "zeta of each iteration (h, F_push)",
    ]
    for f in result.get("fixtures", []):
        per = "; ".join(
            f"{a['zeta'] or '-'} ({a['height_mm']:+.1f} mm, {a['F_push_n']:.1f} N"
            + (f", vision: {a['seen']}" if a.get("seen") not in (None, Seen.POCKET.value) else "")
            + (", in, no detachment detected)" if a.get("in_undetected") else ")")
            for a in f.get("attempts", [])
        )
        rows.append(
            f"{f['fixture']:7s} {f['clip']:4s} {f['iterations']:4d}  {f['outcome']:16s} "
            f"{f.get('truth', ''):22s} {f.get('truth_at_end', ''):17s} {per}"
        )
    n_ok = sum(1 for f in result.get("fixtures", []) if f["outcome"] == Outcome.SUCCESS)
    n = len(result.get("route", result.get("fixtures", [])))
    rows.append(f"{n_ok}/{n} fixtures succeeded")
    ends = {f["fixture"]: f.get("truth_at_end", "") for f in result.get("fixtures", [])}
    if any(ends.values()):
        out = [name for name, t in ends.items() if t and t != TruthLabel.IN_POCKET]
        kept = sum(1 for t in ends.values() if t == TruthLabel.IN_POCKET)
        rows.append(
            f"truth at the route's end: the cable in {kept}/{n} clips"
            + (f" (out of {', '.join(out)})" if out else "")
        )
    return "\n".join(rows)


def save_result(path: str, text: str) -> int:
    """Write the result JSON ``text`` to ``path`` whole; 0, or EXIT_WRITE_FAILED with why on stderr.

    A temporary file beside ``path`` is renamed over it (``common.files``): a
    reader such as clipfix-launch finds a whole result or none.
    """
    try:
        write_text(Path(path), text + "\n")
    except WriteFailed as exc:
        print(f"clipfix-supervisor: the route ran but its --result-file failed: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    return 0
