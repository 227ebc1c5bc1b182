"""``clipfix-experiment`` end to end, one trial a cell: every subcommand, resume after a kill, determinism."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.core.supervisor import Outcome
from tests.e2e.conftest import wait_for

pytestmark = pytest.mark.e2e

TABLE_CELLS = 9
DETECTORS = 4


def _experiment(*args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.tools.experiment.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def _trial_files(out: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in (out / "trials").rglob("*.json")}


@pytest.fixture(scope="module")
def table1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Table I at one trial a cell, killed after its first trials, then resumed."""
    out = tmp_path_factory.mktemp("table1")
    argv = [
        sys.executable,
        "-m",
        "services.tools.experiment.cli",
        "table1",
        "--trials",
        "1",
        "--out",
        str(out),
    ]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    proc = subprocess.Popen([*argv, "--workers", "1"], start_new_session=True, **quiet)  # type: ignore[call-overload]
    try:
        wait_for(
            lambda: len(_trial_files(out)) >= 1 or proc.poll() is not None, 300.0, "a first finished trial"
        )
    finally:
        proc.send_signal(signal.SIGKILL)  # the run alone: its pool worker must die with it
        proc.wait(timeout=30)
    wait_for(lambda: _group_gone(proc.pid), 10.0, "the killed run's pool worker to exit")
    before = _trial_files(out)
    assert 1 <= len(before) < TABLE_CELLS
    done = _experiment("table1", "--trials", "1", "--out", str(out), "--resume")
    assert done.returncode == 0, done.stderr[-3000:]
    after = _trial_files(out)
    assert len(after) == TABLE_CELLS
    assert all(after[p] == t for p, t in before.items()), "a finished trial was computed again"
    return out


def test_table1_resumes_after_a_kill_and_writes_every_output(table1: Path) -> None:
    for name in ("table1.csv", "table1.md", "table1.png", "table1.json"):
        assert (table1 / name).stat().st_size > 0, name
    rows = list(csv.DictReader((table1 / "table1.csv").open()))
    assert len(rows) == TABLE_CELLS * DETECTORS
    assert {r["detector"] for r in rows} == {"cci", "fc", "dfdt", "cusum"}
    md = (table1 / "table1.md").read_text()
    assert "strict rule" in md and "lenient rule" in md and "(10)" in md  # the paper's counts beside ours
    assert not list(table1.rglob("*.tmp")) or all(p.name.startswith(".") for p in table1.rglob("*.tmp"))


def test_two_runs_with_the_same_seed_give_byte_identical_csvs(table1: Path, tmp_path: Path) -> None:
    again = _experiment("table1", "--trials", "1", "--out", str(tmp_path))
    assert again.returncode == 0, again.stderr[-3000:]
    assert (tmp_path / "table1.csv").read_bytes() == (table1 / "table1.csv").read_bytes()


def test_table2_and_fig5_run_end_to_end(tmp_path: Path) -> None:
    t2 = _experiment("table2", "--trials", "1", "--out", str(tmp_path))
    assert t2.returncode == 0, t2.stderr[-3000:]
    assert len(list(csv.DictReader((tmp_path / "table2.csv").open()))) == TABLE_CELLS * DETECTORS
    f5 = _experiment("fig5", "--out", str(tmp_path))
    assert f5.returncode == 0, f5.stderr[-3000:]
    assert (tmp_path / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = json.loads((tmp_path / "fig5.json").read_text())
    assert result["setting"]["profile"] == "exp" and set(result["detectors"]) == {
        "cci",
        "fc",
        "dfdt",
        "cusum",
    }
    assert "cci:" in f5.stdout and "truth:" in f5.stdout


def test_table3_runs_the_real_processes_with_and_without_estimation(tmp_path: Path) -> None:
    # One seed a mode, no dz sweep: four lock-step launches took ~9 min of CI; the sweep's
    # rows are the same launches with another scene file.
    args = ("table3", "--table3-seeds", "1", "--no-sweep", "--out", str(tmp_path))
    t3 = _experiment(*args, timeout_s=1800.0)
    assert t3.returncode == 0, t3.stderr[-3000:]
    rows = list(csv.DictReader((tmp_path / "table3.csv").open()))
    # One seed of each mode: each launch reports its route (how far a route gets is the
    # physics' to decide, not this test's).
    runs = {(m, "") for m in ("with", "without")}
    assert {(r["mode"], r["dz_mm"]) for r in rows} == runs
    assert {r["fixture"] for r in rows} <= {"P1", "P2", "P3", "P4"}
    assert all(r["fixture"] == "P1" for r in rows[:1])
    outcomes = {o.value for o in Outcome}
    # The supervisor's words for a fixture that ended otherwise: "failed after N iterations",
    # "no path: ...".
    other = ("failed after", "no path")
    assert all(r["outcome"] in outcomes or r["outcome"].startswith(other) for r in rows), rows
    md = (tmp_path / "table3.md").read_text()
    assert "paper, with estimation" in md and "paper, without estimation" in md


def test_bad_arguments_are_refused_with_exit_2(tmp_path: Path) -> None:
    bad = _experiment("table1", "--trials", "0", "--out", str(tmp_path))
    assert bad.returncode == 2 and "--trials" in bad.stderr
    sensor = _experiment("table1", "--sensor", "nope=1", "--out", str(tmp_path))
    assert sensor.returncode == 2 and "nope" in sensor.stderr
    scene = _experiment("table1", "--scene", str(tmp_path / "missing.toml"), "--out", str(tmp_path))
    assert scene.returncode == 2 and "missing.toml" in scene.stderr


def test_an_unwritable_output_folder_gives_its_own_exit_code(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        blocker = tmp_path / "file"
        blocker.write_text("not a folder")
        out = blocker / "sub"  # a folder below a file cannot be made, even by root
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o500)
    r = _experiment("fig5", "--out", str(out))
    assert r.returncode == 4, r.stderr[-2000:]
    assert "cannot write" in r.stderr
