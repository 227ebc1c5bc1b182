"""What every ClipFix process's command line shares: the log level and format,
and the exit status for bad input.

    p = argparse.ArgumentParser(prog="clipfix-x")
    add_log_level(p)
    args = p.parse_args()
    start_logging(args.log_level)
    try:
        config = ...                       # may raise ClipFixError
    except ClipFixError as exc:
        return refuse("clipfix-x", exc)    # one line on stderr, exit 2
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys

EXIT_BAD_INPUT = 2  # a wrong option value or a missing file: nothing was started
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
# How much a process off the 1 kHz path (the supervisor, the vision stub)
# lowers its own priority: when it wakes with the sim and the estimator on a
# two-core machine, the 1 kHz loops get the core first. 10 weighs it about a
# tenth of a nice-0 process; it still has the core whenever they sleep.
BACKGROUND_NICE = 10
# Linux's scheduling group of this process's session (autogroups): "/autogroup-N nice K".
AUTOGROUP_FILE = "/proc/self/autogroup"
NICE_MAX = 19


def add_log_level(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` (default INFO; any case; another value is refused by argparse, exit 2)."""
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default="INFO")


def start_logging(level: str) -> None:
    """Log to stderr in the format every process uses (the launcher prefixes each line)."""
    logging.basicConfig(level=level, format=LOG_FORMAT)


def refuse(prog: str, exc: Exception) -> int:
    """Say on stderr why ``prog`` will not start; returns the exit status for it."""
    print(f"{prog}: {exc}", file=sys.stderr)
    return EXIT_BAD_INPUT


# The collector of a 1 kHz process: what start-up made is frozen, and the young
# generation is collected every 50 000 allocations instead of every 700, so a
# collection pass seldom lands inside a tick. Measured on the estimator
# (callback latency after the sim's tick, p99, two 8 s runs each): 2.1 and 2.7
# ms with Python's thresholds, 1.8 and 2.0 ms with these.
GC_THRESHOLDS = (50_000, 50, 100)


def freeze_gc() -> None:
    """Collect, freeze what survives, and collect rarely from now on (see ``GC_THRESHOLDS``)."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


def run_in_background(increment: int = BACKGROUND_NICE) -> None:
    """Lower this process's CPU priority by ``increment``; a refusal is logged, not fatal.

    ``nice`` alone is not enough where Linux groups processes by session
    (autogroups, on by default in most distributions' kernels, and on this
    project's machines): the scheduler first shares a core among the groups,
    and nice orders only the threads within one. ``services.processes.spawn``
    starts each ClipFix process in a session of its own, so a niced supervisor
    still weighed as much as the estimator. A process that leads its own
    session therefore lowers its group too: that group holds only it and its
    children. A process started from a shell leaves the shell's group alone.
    Measured, ``clipfix-bench system --runs 8`` twice each (42 reactions):
    with nice alone reaction p90 2.31 ms, 6 above 2 ms; with the
    supervisor's group lowered as well p90 1.55 ms, 3 above 2 ms.
    """
    log = logging.getLogger("clipfix")
    try:
        os.nice(increment)
    except (OSError, AttributeError) as exc:  # AttributeError: no os.nice on this OS
        log.warning("could not lower the priority by %d: %s", increment, exc)
    if not _leads_own_session():
        return
    try:
        with open(AUTOGROUP_FILE) as f:
            nice = int(f.read().split("nice")[1])
        with open(AUTOGROUP_FILE, "w") as f:
            f.write(str(min(NICE_MAX, nice + increment)))
    except FileNotFoundError:  # a kernel without autogroups: nice did it all
        return
    except (OSError, ValueError, IndexError) as exc:
        log.warning("could not lower the priority of this session's group by %d: %s", increment, exc)


def _leads_own_session() -> bool:
    try:
        return os.getsid(0) == os.getpid()
    except (OSError, AttributeError):  # AttributeError: no sessions on this OS
        return False
