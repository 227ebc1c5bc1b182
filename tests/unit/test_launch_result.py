"""services.launch.cli.read_result and fixtures_fixed: what the launcher says from the supervisor's exit code
and result file, and when a route counts as fixed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.cli import EXIT_BAD_INPUT, EXIT_WRITE_FAILED
from services.launch.cli import (
    EXIT_BAD_ARGS,
    EXIT_CHILD_DIED,
    EXIT_FIXTURE_FAILED,
    EXIT_OK,
    EXIT_RESULT_UNWRITTEN,
    fixtures_fixed,
    read_result,
)

PID = 4242
FIXED = {"success": True, "fixtures": [{"fixture": "P4", "outcome": "success"}]}


def test_a_supervisor_that_could_not_write_its_result_is_reported_as_such_not_as_refused(
    tmp_path: Path,
) -> None:
    ending = read_result(tmp_path / "result.json", EXIT_WRITE_FAILED, PID)
    assert ending.code == EXIT_RESULT_UNWRITTEN
    assert "could not write its result file" in ending.error and str(tmp_path) in ending.error
    assert "refused" not in ending.error
    assert ending.culprit == "supervisor"  # its last lines say why (the OSError)


def test_a_supervisor_that_refused_its_arguments_is_reported_as_bad_arguments(tmp_path: Path) -> None:
    ending = read_result(tmp_path / "result.json", EXIT_BAD_INPUT, PID)
    assert (ending.code, ending.error) == (EXIT_BAD_ARGS, "the supervisor refused its arguments")


def test_a_supervisor_killed_without_a_result_is_a_dead_child(tmp_path: Path) -> None:
    ending = read_result(tmp_path / "result.json", -9, PID)
    assert ending.code == EXIT_CHILD_DIED
    assert f"(pid {PID}) was killed by SIGKILL without a result" in ending.error


def test_a_result_file_decides_between_fixed_and_failed(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(FIXED))
    assert read_result(path, 0, PID).code == EXIT_OK
    path.write_text(json.dumps({**FIXED, "success": False}))
    failed = read_result(path, 1, PID)
    assert failed.code == EXIT_FIXTURE_FAILED and failed.result is not None


def _fixture(outcome: str) -> dict[str, object]:
    return {"fixture": "P1", "clip": "U1", "iterations": 1, "outcome": outcome, "attempts": []}


@pytest.mark.parametrize(
    ("result", "fixed"),
    [
        ({"success": True, "fixtures": [_fixture("success")]}, True),
        ({"success": True, "fixtures": [_fixture("success"), _fixture("missed contact")]}, False),
        ({"success": False, "fixtures": [_fixture("success")]}, False),
        ({"success": True, "fixtures": []}, False),
        ({"success": "yes", "fixtures": [_fixture("success")]}, False),
    ],
)
def test_a_route_counts_as_fixed_only_if_the_result_and_every_fixture_say_so(
    result: dict[str, object], fixed: bool
) -> None:
    assert fixtures_fixed(result) is fixed
