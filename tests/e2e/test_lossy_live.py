"""A lossy bus on purpose: a live Table I trial whose sim drops, duplicates and reorders its arm
states still runs to its end on the lock-step clock, and the estimator process counts the gaps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

CELL = "I-linear-P1"
RUN_TIMEOUT_S = 600.0  # a whole run on a loaded 2-core machine, never a measure of speed [s]
DROP = 0.05


def test_a_live_trial_over_a_lossy_bus_runs_through_and_the_estimator_reports_the_gaps(
    tmp_path: Path,
) -> None:
    argv = [
        "table1", "--live", "--trials", "1", "--cells", CELL, "--workers", "1", "--out", str(tmp_path),
        "--fault-drop", str(DROP), "--fault-dup", "0.01", "--fault-reorder", "0.01", "--fault-seed", "1",
    ]  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-m", "services.tools.experiment.cli", *argv],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "table1_live.json").read_text())
    (row,) = report["trials"]
    assert "error" not in row and row["faults"]["drop"] == DROP
    counted = row["estimator_counted"]
    ticks = row["ticks"]["live"]
    # about 1 - (1 - DROP)^2 of the ticks lose a sample; the estimator counts each such tick
    assert counted["gaps"] > 0 and counted["unmatched"] > 0 and counted["duplicates"] > 0, counted
    assert counted["gaps"] < 0.25 * ticks and counted["restarts"] == 0, counted
    assert row["indicators"]["missing"] > 0  # the ticks it could not judge
    # the trial was still judged: the contact's establishment among the live events
    assert ["cci", 1] in [e[:2] for e in row["events"]["live"]]
    assert report["summary"]["successes"]["live"]["cci"]["strict"] in (0, 1)
