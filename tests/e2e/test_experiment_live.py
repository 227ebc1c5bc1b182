"""`clipfix-experiment table1 --live`: a trial run by the real processes, judged as in-process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

CELL = "I-linear-P1"
RUN_TIMEOUT_S = 600.0  # a whole run on a loaded 2-core machine, never a measure of speed [s]


def _experiment(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.tools.experiment.cli", *args],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )


def test_the_estimator_process_judges_a_table1_trial_exactly_as_the_in_process_estimator(
    tmp_path: Path,
) -> None:
    argv = ["table1", "--live", "--trials", "1", "--cells", CELL, "--workers", "1", "--out", str(tmp_path)]
    done = _experiment(*argv)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "table1_live.json").read_text())
    assert report["summary"]["trials"] == 1 and report["summary"]["identical_events"] == 1
    (row,) = report["trials"]
    assert row["setting"] == CELL and "error" not in row
    # The headline is identity, not closeness: the same (detector, state, tick) events, the
    # contact's establishment and the insertion's detachment among them, and the same doubles
    # of every indicator at every tick.
    live, in_process = row["events"]["live"], row["events"]["in_process"]
    assert live == in_process
    assert ["cci", 1] in [e[:2] for e in live] and ["cci", 0] in [e[:2] for e in live]
    assert row["identical"] == {"events": True, "truth": True, "verdicts": True, "indicators": True}
    assert row["ticks"]["live"] == row["ticks"]["in_process"] == row["indicators"]["received"]
    assert row["truth"]["live"]["pocket_s"] is not None
    md = (tmp_path / "table1_live.md").read_text()
    assert "Events identical (detector, state, tick): 1 / 1 trials." in md
    # A kept comparison is not run again.
    trial = tmp_path / "live" / "trials" / CELL / "000.json"
    before = trial.stat().st_mtime_ns
    again = _experiment(*argv, "--resume")
    assert again.returncode == 0, again.stderr[-3000:]
    assert trial.stat().st_mtime_ns == before


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["table3", "--live"], "table1 or table2"),
        (["table1", "--cells", CELL], "--live"),
        (["table1", "--live", "--cells", "I-linear-P9"], "I-linear-P9"),
    ],
)
def test_live_arguments_that_do_not_fit_are_refused_with_exit_2(
    args: list[str], says: str, tmp_path: Path
) -> None:
    bad = _experiment(*args, "--out", str(tmp_path))
    assert bad.returncode == 2 and says in bad.stderr, bad.stderr
