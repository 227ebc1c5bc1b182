"""The shape-control supervisor: Algorithm 1 over a scene's route, and its CLI.

``run`` drives the route (``services.supervisor.route``) against a running
cell; ``status`` and ``abort`` ask the running supervisor.

    clipfix-supervisor run --connect tcp/127.0.0.1:7447            # the scene's route
    clipfix-supervisor run --lockstep --connect ...                 # on the sim's lock-step clock
    clipfix-supervisor run --fixture P2 --connect ...               # one fixture
    clipfix-supervisor status --connect ...                         # where it is
    clipfix-supervisor abort --connect ...                          # stop, forces off

Exit codes of ``run``: 0 every fixture fixed; 1 a fixture failed, the run was
aborted or the cell was not up; 2 bad arguments; 4 the ``--result-file`` could
not be written (disk full, no permission: the result is still printed on
stdout). The result file is written whole (a temporary file, renamed), so a
reader never sees part of one.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time

from common.bus import BusConfig, Shutdown, ZenohBus, add_bus_arguments
from common.cli import (
    EXIT_WRITE_FAILED,
    add_log_level,
    parser_from_doc,
    refuse,
    run_in_background,
    start_logging,
)
from common.errors import ClipFixError
from common.wire.keys import Keys
from common.wire.messages import SupervisorStatus
from common.wire.vocabulary import Role
from services.supervisor.commander import COMMANDER
from services.supervisor.config import DEFAULT_CONFIG
from services.supervisor.report import format_table, result_json, save_result
from services.supervisor.route import Supervisor
from sim.scene import load_scene

logger = logging.getLogger("clipfix.supervisor")


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-supervisor", __doc__, epilog_from=-1)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the scene's route (or one fixture) against a running cell")
    r.add_argument("--fixture", default=None, help="only this fixture (the cable must start there)")
    r.add_argument("--scene", default=None, help="scene TOML (default: the built-in Table III board)")
    r.add_argument("--no-estimation", action="store_true", help="the paper's prior skill, no estimator")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-iterations", type=int, default=8)
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the sim's lock-step clock (clipfix-sim --clock lockstep --follow supervisor): "
        "the cell moves only while this process waits, so a run depends on its seed alone",
    )
    r.add_argument(
        "--result-file",
        default=None,
        help=f"also write the result JSON here, whole (exit {EXIT_WRITE_FAILED} if it cannot be written)",
    )
    for name, helptext in (
        ("status", "print the running supervisor's status"),
        ("abort", "stop it, forces off"),
    ):
        q = sub.add_parser(name, help=helptext)
        q.add_argument("--json", action="store_true")
        q.add_argument("--timeout-s", type=float, default=2.0)
        sub.choices[name] = q
    for q in sub.choices.values():
        q.add_argument("--cell", default="cell0")
        add_log_level(q)
        add_bus_arguments(q)
    return p


def _status_text(m: SupervisorStatus) -> str:
    return (
        f"{m.state} ({m.mode}): fixture {m.fixture or '-'} [{m.fixture_index + 1}/{m.fixtures_total}] "
        f"mp {m.mp or '-'} iteration {m.iteration} zeta {[int(z) for z in m.zeta]} "
        f"h={m.height_m * 1e3:+.1f} mm F_push={m.F_push_n:.1f} N {m.message}"
    ).rstrip()


def _query(args: argparse.Namespace, keys: Keys, config: BusConfig) -> int:
    with ZenohBus(config) as bus:
        # A fresh session learns of the supervisor's queryables a moment after it
        # connects: wait for its liveliness token, then ask until it answers.
        deadline = time.monotonic() + args.timeout_s
        bus.wait_alive(keys.alive(Role.COMMANDER, COMMANDER), args.timeout_s)
        replies: list[SupervisorStatus] = []
        while not replies and time.monotonic() < deadline:
            remaining = max(0.05, min(0.5, deadline - time.monotonic()))
            replies = bus.query(keys.supervisor_query(args.cmd), timeout_s=remaining, expect=SupervisorStatus)
    if not replies:
        print(f"clipfix-supervisor: no supervisor answered on cell {keys.cell}", file=sys.stderr)
        return 1
    m = replies[0]
    if args.json:
        print(json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in vars_of(m).items()}))
    else:
        print(("abort requested; " if args.cmd == "abort" else "") + _status_text(m))
    return 0


def vars_of(m: SupervisorStatus) -> dict[str, object]:
    """The message's fields by name, as the status query's --json prints them."""
    return {name: getattr(m, name) for name, _ in m._FIELDS}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    try:
        keys = Keys(args.cell)
        config = BusConfig.from_args(args)
        if args.cmd != "run":
            return _query(args, keys, config)
        if not args.lockstep:  # in lock-step every step of the cell waits for this loop
            run_in_background()  # off the 1 kHz path: the sim's reflexes react, not this loop
        scene = load_scene(args.scene)
        if args.fixture is not None:
            scene.fixture(args.fixture)
        route = [args.fixture] if args.fixture else [f.name for f in scene.fixtures]
        start = route[0]
    except ClipFixError as exc:
        return refuse("clipfix-supervisor", exc)
    estimation = not args.no_estimation
    needed = [keys.alive(Role.SIM, Role.SIM)] + (
        [keys.alive(Role.ESTIMATOR, Role.ESTIMATOR)] if estimation else []
    )
    if len(route) > 1:
        needed.append(keys.alive(Role.VISION, Role.VISION))
    with Shutdown() as shutdown, ZenohBus(config) as bus:
        if not bus.wait_alive(needed, DEFAULT_CONFIG.start_timeout_s, until=lambda: shutdown.requested):
            if shutdown.requested:
                print("clipfix-supervisor: stopped while waiting for the cell", file=sys.stderr)
            else:
                print(f"clipfix-supervisor: not all of {needed} are alive on this cell", file=sys.stderr)
            return 1
        sup = Supervisor(
            bus,
            keys,
            scene,
            estimation=estimation,
            seed=args.seed,
            max_iterations=args.max_iterations,
            lockstep=args.lockstep,
        )
        if scene.cable.start_fixture != start:
            # One fixture of a cell started elsewhere: clip fixing only, where the sim put the cable.
            logger.info(
                "fixture %s: the cable must start there (clipfix-sim --start-fixture %s)", start, start
            )
        sup.frame = sup.frames[start]

        def abort_on_signal() -> None:  # SIGINT/SIGTERM: abort like a request, forces off
            while not shutdown.requested:
                time.sleep(0.05)
            sup.abort_requested.set()

        threading.Thread(target=abort_on_signal, name="signal-abort", daemon=True).start()
        results = sup.run(route)
    out = result_json(
        results,
        mode="estimation" if estimation else "baseline",
        scene=scene.name,
        seed=args.seed,
        route=route,
    )
    text = json.dumps(out, indent=2)
    saved = save_result(args.result_file, text) if args.result_file else 0
    print(text if args.json else format_table(out))
    if saved:
        return saved
    return 0 if out["success"] else 1
