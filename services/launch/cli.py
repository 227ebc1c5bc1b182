"""clipfix-launch: the whole cell as separate processes on one zenoh endpoint, one route, one report.

It starts the simulator (listening on the endpoint), the contact estimator, the
vision stub and, once all of them have declared their liveliness, the
supervisor, which runs the scene's route. While the route runs it shows where
the supervisor is (from ``SupervisorStatus``); when the supervisor exits it
prints the per-fixture result table (or, with ``--json``, the result) on stdout
and stops everything. Human logs go to stderr, so ``clipfix-launch --json | jq``
works.

    clipfix-launch                          # the Table III board, with estimation
    clipfix-launch --no-estimation          # the paper's prior skill, no estimator
    clipfix-launch --fast --json | jq .     # lock-step clock (same seed, same result), JSON result
    clipfix-launch --secure                 # every process a client of a router with access control
    clipfix-launch --view [--save run.rrd]  # and a live view of it (clipfix-view), saved to a file
    clipfix-launch --record run.mcap        # every bus sample recorded (clipfix-recorder; or run.cfxrec)

With ``--secure`` a zenoh router (``clipfix-router``) listens on the endpoint
instead of the sim; every process connects to it as a zenoh client and logs
in with its own user and password, fresh for the run (in a private temporary
folder, removed at exit), and the router lets each write only its own keys
(``common.access``; docs/security.md).

Exit codes: 0 every fixture fixed; 1 a fixture failed; 2 bad arguments; 3 a
process died before the route ended; 4 timed out (``--timeout-s``); 5 the
supervisor ran the route but could not write its result file (disk full in
the temporary folder); 130 interrupted (SIGINT or SIGTERM). In every case no
child process is left behind. The view (``--view``) never decides any of
these: a view that fails is reported and the route goes on without it.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from pathlib import Path

from common.access import write_credentials
from common.bus import Shutdown
from common.cli import parser_from_doc
from common.errors import ClipFixError
from services.launch.arguments import (
    CLOCKS,
    DEFAULT_TIMEOUT_S,
    add_arguments,
    check_arguments,
    check_faults,
    check_record_path,
    clock_of,
)
from services.launch.console import Console, configure_logging, progress_text
from services.launch.cpus import sim_cpu_for
from services.launch.ending import (
    EXIT_BAD_ARGS,
    EXIT_CHILD_DIED,
    EXIT_FIXTURE_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RESULT_UNWRITTEN,
    EXIT_TIMEOUT,
    Ending,
    describe_exit,
    fixtures_fixed,
    read_result,
    report,
)
from services.launch.launcher import VIEW_STOP_TIMEOUT_S, Launcher
from services.launch.processes import stop_all

# The command's names, some defined in the modules beside it, that its callers and tests import from here.
__all__ = [
    "CLOCKS",
    "DEFAULT_TIMEOUT_S",
    "EXIT_BAD_ARGS",
    "EXIT_CHILD_DIED",
    "EXIT_FIXTURE_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_RESULT_UNWRITTEN",
    "EXIT_TIMEOUT",
    "VIEW_STOP_TIMEOUT_S",
    "Console",
    "Ending",
    "Launcher",
    "build_parser",
    "check_faults",
    "check_record_path",
    "clock_of",
    "describe_exit",
    "fixtures_fixed",
    "main",
    "progress_text",
    "read_result",
    "report",
    "stop_all",
]

logger = logging.getLogger("launch")


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-launch", __doc__, epilog_from=2)
    add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        endpoint, clock = check_arguments(args)
    except ClipFixError as exc:
        print(f"clipfix-launch: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGS
    console = Console(sys.stderr)
    configure_logging(args.log_level, console)
    args.sim_cpu = sim_cpu_for(args.share_cpus, clock)
    if args.sim_cpu is not None:
        logger.info("CPU %d is the sim's alone; the other processes share the rest", args.sim_cpu)
    mode = "baseline (no estimation)" if args.no_estimation else "estimation"
    logger.info(
        "scene %s, seed %d, %s, clock %s, cell %s, endpoint %s%s",
        args.scene or "table3 (built in)",
        args.seed,
        mode,
        clock,
        args.cell,
        endpoint,
        " (router with access control)" if args.secure else "",
    )
    # mkdtemp makes the folder 0700: the credentials in it are this user's alone, and go with it
    with Shutdown() as shutdown, tempfile.TemporaryDirectory(prefix="clipfix-launch-") as tmp:
        credentials = None
        if args.secure:
            try:
                credentials = write_credentials(Path(tmp) / "credentials")
            except ClipFixError as exc:
                print(f"clipfix-launch: {exc}", file=sys.stderr)
                return EXIT_BAD_ARGS
            logger.info("credentials of this run in %s", credentials.directory)
        launcher = Launcher(args, endpoint, console, shutdown, Path(tmp) / "result.json", credentials)
        try:
            ending = launcher.run()
        except KeyboardInterrupt:  # a second Ctrl-C while the route ran
            ending = Ending(EXIT_INTERRUPTED, "interrupted: stopping every process")
        finally:
            console.clear_progress()
            codes = launcher.stop()
        if launcher.supervisor is not None:
            # the supervisor's own exit, not stop()'s: it had ended before
            codes["supervisor"] = int(launcher.supervisor.popen.returncode)
        ending.processes = codes
    report(ending, launcher.children, as_json=args.json, out=sys.stdout)
    return ending.code


if __name__ == "__main__":
    sys.exit(main())
