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
import logging
import os
import sys

EXIT_BAD_INPUT = 2  # a wrong option value or a missing file: nothing was started
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
# How much a process off the 1 kHz path (the supervisor, the vision stub)
# lowers its own priority: when it wakes with the sim and the estimator on a
# two-core machine, the 1 kHz loops get the core first.
BACKGROUND_NICE = 5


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


def run_in_background(increment: int = BACKGROUND_NICE) -> None:
    """Lower this process's CPU priority by ``increment`` (``nice``); a refusal is logged, not fatal."""
    try:
        os.nice(increment)
    except (OSError, AttributeError) as exc:  # AttributeError: no os.nice on this OS
        logging.getLogger("clipfix").warning("could not lower the priority by %d: %s", increment, exc)
