"""Table III: launches of the real processes on the lock-step clock, with and without estimation.

Over several seeds and a δz sweep of the board; each launch's result is kept under
``--out``/table3 (``--resume`` runs only those missing or timed out), then written
as CSV, Markdown and JSON beside the paper's outcomes.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import tempfile
from pathlib import Path
from typing import Any

from common.files import write_json, write_text
from services.launch.cli import EXIT_TIMEOUT
from services.tools.experiment.pool import progress

TABLE3_DZ_MM = (-10.0, -5.0, 0.0, 5.0, 10.0)


# A launch's wall-clock limit (its --timeout-s). On the lock-step clock its result depends on its
# seed alone, and only its duration on the machine: a long route on a loaded machine takes
# many times its idle wall time (docs/performance.md) [s].
LAUNCH_TIMEOUT_S = 3600.0


LAUNCHER_STOP_S = 60.0  # for the launcher to stop its children once its own limit passed [s]


def _launch(argv_extra: list[str], seed: int) -> dict[str, Any]:
    from services.tools.bench.sweep import launch_json

    code, result, _log = launch_json(
        "--seed", str(seed), "--timeout-s", f"{LAUNCH_TIMEOUT_S:g}", *argv_extra,
        timeout_s=LAUNCH_TIMEOUT_S + LAUNCHER_STOP_S,
    )  # fmt: skip
    if code == EXIT_TIMEOUT:
        # The machine's, not the cell's: reported, and run again by --resume.
        result["error"] = f"{result.get('error')} (run again with --resume)"
    fixtures = [
        {k: f.get(k) for k in ("fixture", "clip", "iterations", "outcome", "truth")}
        for f in result.get("fixtures", [])
    ]
    return {"exit_code": code, "fixtures": fixtures, "error": result.get("error")}


def kept_launch(path: Path) -> dict[str, Any] | None:
    """A Table III launch that ``--resume`` keeps: its stored result, unless there is none or
    it timed out (the machine was slow: that says nothing about the cell, so it runs again)."""
    if not path.exists():
        return None
    kept: dict[str, Any] = json.loads(path.read_text())
    return None if kept.get("exit_code") == EXIT_TIMEOUT else kept


def cmd_table3(args: argparse.Namespace) -> None:
    from services.tools.bench.sweep import scene_with_dz

    out = Path(args.out) / "table3"
    runs: list[dict[str, Any]] = []
    plan: list[tuple[str, str, int, float | None]] = []
    for mode in ("with", "without"):
        plan += [(mode, f"{mode}-seed{s}", s, None) for s in range(args.table3_seeds)]
        if not args.no_sweep:
            plan += [(mode, f"{mode}-dz{dz:+.0f}mm", args.seed, dz) for dz in args.dz_mm or TABLE3_DZ_MM]
    bar = progress(len(plan), 0, "table III", unit="launch")
    try:
        with tempfile.TemporaryDirectory(prefix="clipfix-table3-") as tmp:
            for mode, name, seed, dz in plan:
                path = out / f"{name}.json"
                kept = kept_launch(path) if args.resume else None
                if kept is None:
                    # The lock-step clock: a launch's result depends on its seed alone.
                    extra = ["--fast", *(["--no-estimation"] if mode == "without" else [])]
                    if dz is not None:
                        scene = Path(tmp) / f"dz{dz:+.0f}.toml"
                        scene.write_text(scene_with_dz(dz / 1e3))
                        extra += ["--scene", str(scene)]
                    elif args.scene:
                        extra += ["--scene", args.scene]
                    kept = {"mode": mode, "seed": seed, "dz_mm": dz, **_launch(extra, seed)}
                    write_json(path, kept)
                runs.append(kept)
                bar.update(1)
    finally:
        bar.close()
    # The csv module quotes what needs it: an outcome may hold commas ("no path: ... at [x, y, z]").
    text = io.StringIO()
    rows = csv.writer(text, lineterminator="\n")
    rows.writerow(("mode", "seed", "dz_mm", "fixture", "clip", "outcome", "iterations", "truth"))
    for r in runs:
        dz_text = "" if r["dz_mm"] is None else f"{r['dz_mm']:g}"
        for f in r["fixtures"]:
            rows.writerow(
                (
                    r["mode"],
                    r["seed"],
                    dz_text,
                    f["fixture"],
                    f["clip"],
                    f["outcome"],
                    f["iterations"],
                    f["truth"],
                )
            )
    write_text(Path(args.out) / "table3.csv", text.getvalue())
    md = _table3_markdown(runs)
    write_text(Path(args.out) / "table3.md", md)
    write_json(Path(args.out) / "table3.json", {"runs": runs})
    print(md)


PAPER_TABLE3 = {
    "with": ("success",) * 4,
    "without": ("missed contact", "entry blockage", "entry blockage", "success"),
}


def _table3_markdown(runs: list[dict[str, Any]]) -> str:
    lines = [
        "# Table III",
        "",
        "Outcome per fixture of the default board, one row per launch (paper's row first).",
        "",
    ]
    lines += [
        "| launch | P1 (U1, dz -10) | P2 (C1, dz +5) | P3 (C3, dz +5) | P4 (C3, dz 0) |",
        "|---|---|---|---|---|",
    ]
    for mode in ("with", "without"):
        lines.append(f"| paper, {mode} estimation | " + " | ".join(PAPER_TABLE3[mode]) + " |")
        for r in runs:
            if r["mode"] != mode or r["dz_mm"] is not None:
                continue
            cells = [f"{f['outcome']} ({f['iterations']} it., {f['truth']})" for f in r["fixtures"]]
            # A baseline that leaves fixtures unfixed ends with an error too; only a launch with
            # no result at all is flagged.
            err = f" error: {r['error'][:80]}" if r.get("error") and not r["fixtures"] else ""
            lines.append(f"| {mode}, seed {r['seed']}{err} | " + " | ".join(cells) + " |")
    sweep = [r for r in runs if r["dz_mm"] is not None]
    if sweep:
        lines += [
            "",
            "## Every fixture at one unseen dz: successes (physics agrees) / 4 and mean iterations",
            "",
        ]
        lines += ["| dz [mm] | with estimation | without |", "|---|---|---|"]
        for dz in sorted({r["dz_mm"] for r in sweep}):
            cells = []
            for mode in ("with", "without"):
                run = next((x for x in sweep if x["dz_mm"] == dz and x["mode"] == mode), None)
                if run is None:
                    cells.append("")
                    continue
                fx = run["fixtures"]
                ok = sum(1 for f in fx if f["outcome"] == "success" and f["truth"] == "in pocket")
                it = sum(f["iterations"] for f in fx) / len(fx) if fx else float("nan")
                cells.append(f"{ok}/4, {it:.1f}")
            lines.append(f"| {dz:+g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
