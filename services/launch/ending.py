"""How a run of the cell ended (exit code, error, the supervisor's result) and how it is reported."""

from __future__ import annotations

import json
import logging
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from common.cli import EXIT_BAD_INPUT, EXIT_WRITE_FAILED
from services.launch.processes import Child
from services.supervisor import format_table

logger = logging.getLogger("launch")

EXIT_OK = 0
EXIT_FIXTURE_FAILED = 1
EXIT_BAD_ARGS = 2
EXIT_CHILD_DIED = 3
EXIT_TIMEOUT = 4
# Not common.cli.EXIT_WRITE_FAILED (4): this launcher's 4 was its time-out first.
EXIT_RESULT_UNWRITTEN = 5
EXIT_INTERRUPTED = 130
LAST_LINES = 20  # log lines of a dead child shown in the report


@dataclass
class Ending:
    """How a run ended: the exit code, what went wrong, and the supervisor's result."""

    code: int
    error: str = ""
    result: dict[str, Any] | None = None
    culprit: str = ""  # the child whose last log lines explain the ending
    processes: dict[str, int] = field(default_factory=dict)


def describe_exit(code: int | None) -> str:
    """``exited with code 1`` or ``was killed by SIGKILL`` (Popen gives -N for signal N)."""
    if code is None:
        return "is still running"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def fixtures_fixed(result: dict[str, Any]) -> bool:
    """True if the result says the route succeeded and every fixture's outcome is success."""
    fixtures = result.get("fixtures")
    return (
        result.get("success") is True
        and isinstance(fixtures, list)
        and bool(fixtures)
        and all(isinstance(f, dict) and f.get("outcome") == "success" for f in fixtures)
    )


def read_result(path: Path, code: int | None, pid: int, name: str = "supervisor") -> Ending:
    """How the run ended, from the supervisor's exit ``code`` and the result file it wrote at ``path``.

    Its exit code says why a result is missing: EXIT_BAD_INPUT (2) it refused its
    arguments, EXIT_WRITE_FAILED (4) it ran the route but could not write the file
    (its last lines, shown as the culprit's, give the reason).
    """
    if code == EXIT_WRITE_FAILED:
        return Ending(
            EXIT_RESULT_UNWRITTEN,
            f"the {name} (pid {pid}) ran the route but could not write its result file {path} "
            f"(exit {code}: disk full or not writable)",
            culprit=name,
        )
    try:
        result = json.loads(path.read_text())
        if not isinstance(result, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        if code == EXIT_BAD_INPUT:
            return Ending(EXIT_BAD_ARGS, f"the {name} refused its arguments", culprit=name)
        return Ending(
            EXIT_CHILD_DIED,
            f"the {name} (pid {pid}) {describe_exit(code)} without a result ({exc})",
            culprit=name,
        )
    fixed = fixtures_fixed(result)
    if fixed != (code == 0):
        logger.warning("the %s %s but its result says success=%s", name, describe_exit(code), fixed)
    ok = fixed and code == 0
    return Ending(EXIT_OK if ok else EXIT_FIXTURE_FAILED, "" if ok else "not every fixture was fixed", result)


# --------------------------------------------------------------------------- report


def report(ending: Ending, children: list[Child], *, as_json: bool, out: TextIO) -> None:
    """Print the result on ``out``; on failure, say why on the log (with a dead child's last lines)."""
    if ending.error:
        logger.error("%s", ending.error)
    for c in children:
        if c.name == ending.culprit:
            logger.error("last %d lines of the %s:", LAST_LINES, c.name)
            for line in c.lines[-LAST_LINES:]:
                logger.error("  %s", line)
    if ending.code == EXIT_TIMEOUT:
        logger.error("the processes' exit codes: %s", ending.processes)
    if as_json:
        doc: dict[str, Any] = dict(ending.result) if ending.result is not None else {"success": False}
        if ending.error:
            doc["error"] = ending.error
        doc["processes"] = ending.processes
        print(json.dumps(doc, indent=2), file=out, flush=True)
    elif ending.result is not None:
        print(format_table(ending.result), file=out, flush=True)
    if ending.result is not None:
        fixtures = ending.result.get("fixtures", [])
        fixed = sum(1 for f in fixtures if f.get("outcome") == "success")
        logger.info("%s: %d of %d fixtures fixed", ending.result.get("mode", "route"), fixed, len(fixtures))
