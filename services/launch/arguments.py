"""The launcher's command-line flags and the checks that refuse a bad command line before anything starts."""

from __future__ import annotations

import argparse
from pathlib import Path

from common.bus import BusConfig
from common.cli import LOG_LEVELS
from common.errors import ConfigError
from common.faults import FaultRates, add_fault_arguments, fault_rates
from common.node import add_cell_argument
from common.wire.keys import Keys
from services.launch.processes import free_port
from sim.safety import add_safety_arguments, safety_limits
from sim.scene import load_scene

DEFAULT_TIMEOUT_S = 900.0
# The sim's clocks: real time; lock-step with every process, so that a run depends on
# its seed alone and not on the machine's speed (--fast); free-running (benchmarks).
CLOCKS = ("realtime", "lockstep", "free")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Every flag of ``clipfix-launch`` on ``p``."""
    p.add_argument("--scene", help="scene TOML file (default: the built-in Table III board)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sim, vision and supervisor (default: 0)")
    p.add_argument(
        "--fast",
        action="store_true",
        help="the lock-step clock (--clock lockstep): as fast as the processes take each tick, "
        "and the same result for the same seed on any machine",
    )
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default=None,
        help="the sim's clock: realtime (default), lockstep (--fast: every process takes every "
        "tick it needs before the next) or free (runs as fast as the CPU allows; the result "
        "depends on the machine's speed: benchmarks only)",
    )
    p.add_argument(
        "--share-cpus",
        action="store_true",
        help="do not keep a CPU for the sim alone (default: with two CPUs or more, the last one is "
        "the sim's, its 1 kHz loop's and its bus threads', and every other process runs on the rest; "
        "on the lock-step clock every process shares every CPU)",
    )
    p.add_argument(
        "--no-estimation",
        action="store_true",
        help="baseline: the paper's prior skill, without the contact estimator",
    )
    add_cell_argument(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.add_argument(
        "--secure",
        action="store_true",
        help="access control: a zenoh router listens on the endpoint, every process is its client "
        "and logs in with fresh credentials of its own, and the router lets each write only its "
        "own keys (docs/security.md)",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="endpoint the sim (with --secure: the router) listens on and the others connect to "
        "(default: a free loopback port)",
    )
    p.add_argument(
        "--timeout-s",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"wall-clock limit of the whole run [s] (default: {DEFAULT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="also start the live view (clipfix-view, rerun): a window with a display; without one "
        "it is served on loopback, or only saved with --save (docs/view.md)",
    )
    p.add_argument(
        "--save", metavar="FILE.rrd", help="with --view: write the view to FILE.rrd (rerun FILE.rrd)"
    )
    p.add_argument(
        "--record",
        metavar="FILE",
        help="also record every bus sample of the run (clipfix-recorder) to FILE: MCAP if it ends "
        "in .mcap (opens in Foxglove, docs/mcap.md), else .cfxrec; the supervisor starts once the "
        "recorder is up, so the file holds the whole route",
    )
    p.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default="INFO")
    add_safety_arguments(p)
    add_fault_arguments(p)


def clock_of(args: argparse.Namespace) -> str:
    """The sim's clock the command line asks for: ``--clock``, else lockstep with ``--fast``, else realtime.

    Raises:
        ConfigError: ``--fast`` with a ``--clock`` other than lockstep.
    """
    if args.fast and args.clock not in (None, "lockstep"):
        raise ConfigError("clock", args.clock, "must be lockstep with --fast (its clock), or left out")
    return str(args.clock or ("lockstep" if args.fast else "realtime"))


def check_faults(faults: FaultRates, clock: str) -> None:
    """Refuse faults the cell cannot run with.

    Raises:
        ConfigError: faults on the lock-step clock, whose supervisor waits for
            every tick's states (``clipfix-experiment --live`` runs lossy trials
            in lock-step: its commander replays the faults).
    """
    if faults.active and clock == "lockstep":
        raise ConfigError(
            "fault-drop", faults.drop, "fault injection needs the realtime or free clock here, not lockstep"
        )


def check_record_path(path: Path) -> None:
    """Refuse a ``--record`` file the recorder would refuse, before anything starts.

    Raises:
        ConfigError: the file exists (a record is never overwritten), or its folder does not.
    """
    if path.exists():
        raise ConfigError("record", str(path), "exists (a record is never overwritten): remove it first")
    if not path.resolve().parent.is_dir():
        raise ConfigError("record", str(path), "must be a file in an existing folder")


def check_arguments(args: argparse.Namespace) -> tuple[str, str]:
    """Check the whole command line; return the endpoint (``--listen`` or a free loopback port) and the clock.

    Raises:
        ClipFixError: a bad scene, safety limit, cell, endpoint, time-out, view file,
            record file, clock or fault.
    """
    load_scene(args.scene)  # a bad scene fails here, before anything starts
    safety_limits(args)
    Keys(args.cell)
    endpoint = args.listen or f"tcp/127.0.0.1:{free_port()}"
    BusConfig(listen=(endpoint,))
    if not args.timeout_s > 0:
        raise ConfigError("timeout-s", args.timeout_s, "must be > 0")
    if args.save and not args.view:
        raise ConfigError("save", args.save, "is the view's file: give --view with it")
    if args.save and not Path(args.save).resolve().parent.is_dir():
        raise ConfigError("save", args.save, "must be a file in an existing folder")
    if args.record:
        check_record_path(Path(args.record))
    clock = clock_of(args)
    check_faults(fault_rates(args), clock)
    return endpoint, clock
