"""``clipfix-bench sweep``: the route with every fixture at one unseen δz, for several δz.

The requirement: success with estimation for any δz in [-10, +10] mm on any
fixture, within 4 iterations per fixture on average. Each run writes a scene
(the default Table III board with every fixture's ``dz_m`` set to one value),
runs ``clipfix-launch --json --scene <it>`` as real processes (real-time sim
clock unless ``--fast``: the lock-step clock, the same result on any machine), and
collects each fixture's outcome and iterations; ``--logs DIR`` keeps each run's
log (every process's, as the launcher prints them) as ``DIR/dz<+N>mm.log``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from services.core.supervisor import Seen
from services.launch.processes import python_module
from sim.scene import DEFAULT_SCENE_FILE

DEFAULT_DZ_MM = (-10.0, -5.0, 0.0, 5.0, 10.0)
TARGET_MEAN_ITERATIONS = 4.0
RUN_TIMEOUT_S = 1500.0


def launch_json(*args: str, timeout_s: float = RUN_TIMEOUT_S) -> tuple[int, dict[str, Any], str]:
    """Run ``clipfix-launch --json *args`` as a child: its exit code, its result (or, if it
    printed none, no fixtures and the end of its log as the error) and its log."""
    argv = python_module("services.launch", "--json", *args)
    p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)
    try:
        result = json.loads(p.stdout)
    except json.JSONDecodeError:
        result = {"fixtures": [], "error": p.stderr[-2000:]}
    return p.returncode, result, p.stderr


def scene_with_dz(dz_m: float) -> str:
    """The shipped Table III file with every fixture's dz_m replaced."""
    out = []
    for line in DEFAULT_SCENE_FILE.read_text().splitlines():
        out.append(f"dz_m = {dz_m:.4f}" if line.startswith("dz_m") else line)
    return "\n".join(out) + "\n"


def _attempt(a: dict[str, Any]) -> list[Any]:
    """One iteration, short: zeta, height [mm], F_push [N], |f_z / f_c|, vision's cable y at the
    clip [mm] and where that is: "in front", "in the pocket", "behind" (None without a check),
    and the supervisor's diagnosis (the zeta, checked by the hands and vision)."""
    keys = ("zeta", "height_mm", "F_push_n", "vertical_ratio")
    return [a[k] for k in keys] + [a.get("vision_y_mm"), a.get("seen"), a.get("diagnosis")]


def _kept(f: dict[str, Any]) -> bool:
    """Whether the clip still held the cable when the route ended (unknown counts as held)."""
    return f.get("truth_at_end") in (None, "", "in pocket")


def tally(fixtures: list[dict[str, Any]]) -> dict[str, int]:
    """Successes the physics denies (truth not "in pocket"), and detachments vision saw out of the pocket."""
    return {
        "lost_later": sum(1 for f in fixtures if f["truth"] == "in pocket" and not _kept(f)),
        "false_successes": sum(
            1 for f in fixtures if f["outcome"] == "success" and f["truth"] != "in pocket"
        ),
        "vetoed_by_vision": sum(
            1
            for f in fixtures
            for a in f["attempts"]
            if a[0] == [0, 1, 0] and len(a) > 5 and a[5] in (Seen.FRONT, Seen.BEHIND)
        ),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    runs: list[dict[str, Any]] = []
    logs = Path(args.logs) if args.logs else None
    if logs is not None:
        logs.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="clipfix-sweep-") as tmp:
        for dz_mm in args.dz_mm or DEFAULT_DZ_MM:
            path = Path(tmp) / f"dz{dz_mm:+.0f}mm.toml"
            path.write_text(scene_with_dz(dz_mm / 1e3))
            fast = ("--fast",) if args.fast else ()
            code, result, stderr = launch_json(*fast, "--scene", str(path), "--seed", str(args.seed))
            if logs is not None:
                (logs / f"dz{dz_mm:+.0f}mm.log").write_text(stderr)
            keep = ("fixture", "clip", "iterations", "outcome", "truth", "truth_at_end")
            fixtures = [
                {**{k: f.get(k) for k in keep}, "attempts": [_attempt(a) for a in f.get("attempts", [])]}
                for f in result.get("fixtures", [])
            ]
            runs.append({"dz_mm": dz_mm, "exit_code": code, "fixtures": fixtures})
            print(f"dz {dz_mm:+.0f} mm: exit {code}", file=sys.stderr, flush=True)
    fixtures = [f for r in runs for f in r["fixtures"]]
    # A success counts only where the physics agrees (ground truth: in the pocket),
    # then and when the route ended (a later fixture can pull the cable out).
    ok = [f for f in fixtures if f["outcome"] == "success" and f["truth"] == "in pocket" and _kept(f)]
    mean_iter = sum(f["iterations"] for f in fixtures) / len(fixtures) if fixtures else float("nan")
    expected = sum(4 for _ in runs)
    return {
        "bench": "sweep",
        "runs": runs,
        "fixtures": len(fixtures),
        "expected_fixtures": expected,
        "successes": len(ok),
        "mean_iterations": round(mean_iter, 2),
        **tally(fixtures),
        "target_mean_iterations": TARGET_MEAN_ITERATIONS,
        "pass": len(ok) == expected and mean_iter <= TARGET_MEAN_ITERATIONS,
    }
