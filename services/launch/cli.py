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
import json
import logging
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from common.access import CredentialSet, Identity, write_credentials
from common.bus import BusConfig, Credentials, Shutdown, ZenohBus
from common.cli import EXIT_BAD_INPUT, EXIT_WRITE_FAILED, LOG_LEVELS
from common.errors import ClipFixError, ConfigError
from common.faults import FaultRates, add_fault_arguments, fault_rates
from common.wire.keys import Keys
from common.wire.messages import SupervisorStatus
from services.launch.processes import (
    STOP_TIMEOUT_S,
    Child,
    free_port,
    keep_cpu_for_the_sim,
    python_module,
    sim_cpu_args,
    spawn,
    stop_all,
)
from services.router.node import client_args, router_argv
from services.supervisor import format_table
from sim.safety import add_safety_arguments, safety_argv, safety_limits
from sim.scene import load_scene

logger = logging.getLogger("launch")

EXIT_OK = 0
EXIT_FIXTURE_FAILED = 1
EXIT_BAD_ARGS = 2
EXIT_CHILD_DIED = 3
EXIT_TIMEOUT = 4
# Not common.cli.EXIT_WRITE_FAILED (4): this launcher's 4 was its time-out first.
EXIT_RESULT_UNWRITTEN = 5
EXIT_INTERRUPTED = 130

POLL_S = 0.05  # how often the main loop checks the children and the signals [s]
START_TIMEOUT_S = 180.0  # longest wait for every process's liveliness token [s]
DEFAULT_TIMEOUT_S = 900.0
LAST_LINES = 20  # log lines of a dead child shown in the report
# How long the supervisor's start waits for the view's token, so that the view shows the
# route from its start; a view that is not up by then is waited for no longer [s].
VIEW_START_TIMEOUT_S = 30.0
VIEW = "view"  # the view's child name, role and token name (services.view.node.ROLE)
# How long the view may take to stop (SIGTERM) before it is killed: niced on a busy machine,
# it took more than the others' 5 s to draw its last frame and close its file (measured, load 13) [s].
VIEW_STOP_TIMEOUT_S = 30.0
# Processes that declare a liveliness token before the supervisor starts: (name, role).
# Each declares keys.alive(role, role).
BACKGROUND = (("sim", "sim"), ("estimator", "estimator"), ("vision", "vision"), ("recorder", "recorder"))
# Stopped after the others, so that they record and draw the route to its end.
LAST_TO_STOP = ("recorder", VIEW)
# The sim's clocks: real time; lock-step with every process, so that a run depends on
# its seed alone and not on the machine's speed (--fast); free-running (benchmarks).
CLOCKS = ("realtime", "lockstep", "free")
_CLEAR_LINE = "\r\x1b[K"


# --------------------------------------------------------------------------- console


def progress_text(st: SupervisorStatus) -> str:
    """One line saying where the supervisor is on its route."""
    where = f"{st.fixture} ({st.fixture_index + 1}/{st.fixtures_total})" if st.fixture else "route"
    parts = [f"{where} {st.state}"]
    if st.iteration > 0:
        parts.append(f"iteration {st.iteration}")
    if st.mp:
        parts.append(st.mp)
    if len(st.zeta):
        parts.append(f"ζ {[int(z) for z in st.zeta]}")
    if st.iteration > 0:
        parts.append(f"h {st.height_m * 1e3:+.1f} mm")
        parts.append(f"F_push {st.F_push_n:.1f} N")
    if st.message:
        parts.append(st.message)
    return " · ".join(parts)


class Console:
    """The stderr stream shared by child logs, the launcher's own lines and a progress line.

    On a terminal the progress line is redrawn in place; it is cleared before
    any other line is written and drawn again below it, so child logs are never
    garbled. Writes come from pump, bus and main threads: one lock.
    """

    def __init__(self, stream: TextIO, *, tty: bool | None = None) -> None:
        self._stream = stream
        self.tty = stream.isatty() if tty is None else tty
        self._lock = threading.Lock()
        self._progress = ""  # drawn on the terminal now

    def line(self, text: str) -> None:
        """Write one whole line (a child's or the launcher's)."""
        with self._lock:
            if self._progress:
                self._stream.write(_CLEAR_LINE)
            self._stream.write(text + "\n")
            if self._progress:
                self._stream.write(self._progress)
            self._stream.flush()

    def redraw(self, text: str) -> None:
        """Replace the progress line (on a terminal; elsewhere a no-op)."""
        if not self.tty:
            return
        with self._lock:
            width = max(20, shutil.get_terminal_size().columns - 1)
            self._progress = text[:width]
            self._stream.write(_CLEAR_LINE + self._progress)
            self._stream.flush()

    def clear_progress(self) -> None:
        """Remove the progress line (before the report)."""
        with self._lock:
            if self._progress:
                self._stream.write(_CLEAR_LINE)
                self._stream.flush()
                self._progress = ""


class _ConsoleHandler(logging.Handler):
    def __init__(self, console: Console) -> None:
        super().__init__()
        self._console = console

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._console.line(self.format(record))
        except Exception:
            self.handleError(record)


def _configure_logging(level: str, console: Console) -> None:
    handler = _ConsoleHandler(console)
    handler.setFormatter(logging.Formatter("[launch] %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(level)


# --------------------------------------------------------------------------- the run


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


class Launcher:
    """Starts the children, watches them and the supervisor's status, and stops them all.

    Args:
        args: the parsed command line.
        endpoint: where the sim listens and everyone else connects.
        console: where logs and progress go.
        shutdown: set by SIGINT/SIGTERM.
        result_path: the file the supervisor writes its result JSON to.
        credentials: the run's credentials, with ``--secure`` (a router then
            listens on ``endpoint``, and every process is its client); None: none.
    """

    def __init__(
        self,
        args: argparse.Namespace,
        endpoint: str,
        console: Console,
        shutdown: Shutdown,
        result_path: Path,
        credentials: CredentialSet | None = None,
    ) -> None:
        self.args = args
        self.credentials = credentials
        self.endpoint = endpoint
        self.keys = Keys(args.cell)
        self.console = console
        self.shutdown = shutdown
        self.result_path = result_path
        self.children: list[Child] = []
        self.supervisor: Child | None = None
        self.view: Child | None = None  # --view: optional, its end never ends the run
        self.bus: ZenohBus | None = None
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()
        self._last_status: tuple[str, int, str] | None = None
        self._deadline = time.monotonic() + args.timeout_s
        self.clock = clock_of(args)

    # -- argv of each process
    def _common(self) -> list[str]:
        return ["--cell", self.args.cell, "--log-level", self.args.log_level]

    def _bus(self, identity: Identity) -> list[str]:
        """A process's bus flags: a peer connecting to the sim, or a client of the router as ``identity``."""
        if self.credentials is None:
            return ["--connect", self.endpoint]
        return client_args(self.endpoint, self.credentials, identity)

    def router_argv(self) -> list[str] | None:
        """argv of the router, with ``--secure``; None without."""
        if self.credentials is None:
            return None
        return router_argv(self.endpoint, self.args.cell, self.credentials.users_file, self.args.log_level)

    def bus_config(self) -> BusConfig:
        """The launcher's own session: it reads the status and the tokens, and writes nothing."""
        if self.credentials is None:
            return BusConfig(connect=(self.endpoint,))
        return BusConfig(
            mode="client",
            connect=(self.endpoint,),
            credentials=Credentials.read(self.credentials.file(Identity.VIEW)),
        )

    def background_argv(self) -> dict[str, list[str]]:
        """argv of every process that runs before the supervisor, by name."""
        a = self.args
        listen = ["--listen", self.endpoint] if self.credentials is None else self._bus(Identity.SIM)
        sim = [*listen, *self._common(), "--seed", str(a.seed)]
        if a.scene:
            sim += ["--scene", a.scene]
        sim += ["--clock", self.clock]
        if self.clock == "lockstep":
            sim += ["--follow", "supervisor", "--follow", "vision"]
            if a.no_estimation:
                sim.append("--no-estimator")
        sim += safety_argv(a)
        sim += sim_cpu_args(a.sim_cpu)
        sim += fault_rates(a).argv()
        argv = {"sim": python_module("services.sim", *sim)}
        if not a.no_estimation:
            argv["estimator"] = python_module(
                "services.estimator", *self._bus(Identity.ESTIMATOR), *self._common(), *self._lockstep()
            )
        vision = [*self._bus(Identity.VISION), *self._common(), "--seed", str(a.seed)]
        argv["vision"] = python_module("services.vision", *vision, *self._lockstep())
        if a.record:
            out = ["--out", str(Path(a.record).resolve()), "--note", "clipfix-launch"]
            argv["recorder"] = python_module(
                "services.recorder", *self._bus(Identity.RECORDER), *self._common(), *out
            )
        return argv

    def view_argv(self) -> list[str] | None:
        """argv of the view (``services.view.node``), with ``--view``; None without."""
        a = self.args
        if not a.view:
            return None
        view = [*self._bus(Identity.VIEW), *self._common()]
        if a.scene:
            view += ["--scene", a.scene]
        if a.save:
            view += ["--save", str(Path(a.save).resolve())]
        return python_module("services.view", *view)

    def _lockstep(self) -> list[str]:
        """The followers' flag for the sim's lock-step clock, if it runs on it."""
        return ["--lockstep"] if self.clock == "lockstep" else []

    def supervisor_argv(self) -> list[str]:
        a = self.args
        sup = ["run", *self._bus(Identity.SUPERVISOR), *self._common(), "--seed", str(a.seed)]
        if a.scene:
            sup += ["--scene", a.scene]
        if a.no_estimation:
            sup.append("--no-estimation")
        sup += self._lockstep()
        sup += ["--result-file", str(self.result_path)]
        return python_module("services.supervisor", *sup)

    # -- running
    def _start(self, name: str, argv: list[str]) -> Child:
        child = spawn(name, argv, forward=self.console.line)
        self.children.append(child)
        logger.info("started %s pid %d", name, child.pid)
        logger.debug("%s: %s", name, " ".join(argv))
        return child

    def _on_token(self, key: str, alive: bool) -> None:
        with self._alive_lock:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)

    def _on_status(self, st: SupervisorStatus) -> None:
        """Show where the supervisor is: redrawn on a terminal, else logged when it moves on."""
        text = progress_text(st)
        if self.console.tty:
            self.console.redraw(text)
            return
        key = (st.fixture, st.iteration, st.state)  # one line each, so logs stay readable
        if key != self._last_status:
            self._last_status = key
            logger.info("%s", text)

    def _check(self, waiting_for: Callable[[], str]) -> Ending | None:
        """An ending if a signal came, a child died or time ran out; else None."""
        if self.shutdown.requested:
            return Ending(EXIT_INTERRUPTED, "interrupted: stopping every process")
        for c in self.children:
            if c is not self.supervisor and c.name != VIEW and not c.alive():
                return self._died(c)
        self._check_view()
        if time.monotonic() > self._deadline:
            return Ending(
                EXIT_TIMEOUT,
                f"timed out after {self.args.timeout_s:g} s: {waiting_for()}",
                culprit=self.supervisor.name if self.supervisor is not None else "",
            )
        return None

    def _check_view(self) -> None:
        """Say once that the view ended early; the run goes on without it."""
        v = self.view
        if v is not None and not v.alive():
            logger.warning(
                "the view (pid %d) %s; the route goes on without it", v.pid, describe_exit(v.returncode)
            )
            self.view = None

    def _wait_for_view(self) -> None:
        """Give the view up to ``VIEW_START_TIMEOUT_S`` to subscribe, so it sees the route from its start.

        Under ``--secure`` the view reads only and declares no token: not waited for.
        """
        if self.view is None or self.bus is None or self.credentials is not None:
            return
        deadline = time.monotonic() + VIEW_START_TIMEOUT_S
        key = self.keys.alive(VIEW, VIEW)
        while time.monotonic() < deadline and self.view is not None and not self.shutdown.requested:
            with self._alive_lock:
                if key in self._alive:
                    return
            self._check_view()
            self.shutdown.wait(POLL_S)
        if self.view is not None and self.view.alive():
            logger.warning(
                "the view is not up after %g s; the route starts without waiting", VIEW_START_TIMEOUT_S
            )

    def _died(self, c: Child) -> Ending:
        return Ending(
            EXIT_CHILD_DIED,
            f"the {c.name} (pid {c.pid}) {describe_exit(c.returncode)} before the route ended",
            culprit=c.name,
        )

    def run(self) -> Ending:
        """Start everything, run the route, and say how it ended (children still to stop)."""
        background = self.background_argv()
        router = self.router_argv()
        if router is not None:  # first: the others retry until it listens (BusConfig.connect_timeout_s)
            self._start("router", router)
        for name, argv in background.items():
            self._start(name, argv)
        if (view := self.view_argv()) is not None:
            self.view = self._start(VIEW, view)
        self.bus = ZenohBus(self.bus_config())
        self.bus.watch_alive(self.keys.alive_all(), self._on_token)
        needed = {self.keys.alive(role, role): name for name, role in BACKGROUND if name in background}
        start_deadline = time.monotonic() + START_TIMEOUT_S

        def missing() -> list[str]:
            with self._alive_lock:
                return [name for key, name in needed.items() if key not in self._alive]

        def not_up() -> str:
            return f"{', '.join(missing())} did not declare liveliness"

        while missing():
            if ending := self._check(not_up):
                if ending.code == EXIT_TIMEOUT:
                    ending.culprit = next(iter(missing()), "")
                return ending
            if time.monotonic() > start_deadline:
                return Ending(
                    EXIT_TIMEOUT,
                    f"{not_up()} within {START_TIMEOUT_S:g} s",
                    culprit=next(iter(missing()), ""),
                )
            self.shutdown.wait(POLL_S)
        logger.info("%s alive on %s", ", ".join(needed.values()), self.endpoint)
        self._wait_for_view()

        self.bus.subscribe(self.keys.supervisor_status(), self._on_status, expect=SupervisorStatus)
        sup = self.supervisor = self._start("supervisor", self.supervisor_argv())
        while sup.alive():
            if ending := self._check(lambda: "the supervisor is stuck (no result yet)"):
                return ending
            self.shutdown.wait(POLL_S)
        sup.stop()  # reaped already; this joins its log pump
        for c in self.children:  # a process that died may have taken the route down with it
            if c is not sup and c.name != VIEW and not c.alive():
                return self._died(c)
        return self._read_result(sup)

    def _read_result(self, sup: Child) -> Ending:
        return read_result(self.result_path, sup.returncode, sup.pid, sup.name)

    def stop(self) -> dict[str, int]:
        """Stop every child (SIGTERM, wait, SIGKILL) and whatever is left in their process groups."""
        # Stopping is bounded (STOP_TIMEOUT_S, then SIGKILL): a second Ctrl-C must not cut it short.
        previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            # The recorder and the view last, and with longer to go: they take every sample
            # to the end, and each writes its file's end only once it stops (the view runs
            # niced; killed, its file lacks its footer).
            last = [c for c in self.children if c.name in LAST_TO_STOP]
            codes = stop_all([c for c in self.children if c.name not in LAST_TO_STOP], STOP_TIMEOUT_S)
            codes.update(stop_all(last, VIEW_STOP_TIMEOUT_S))
            for c in self.children:  # grandchildren that outlived their parent
                c.signal_group(signal.SIGKILL)
            return codes
        finally:
            try:
                if self.bus is not None:
                    self.bus.close()
            finally:
                for s, handler in previous.items():
                    signal.signal(s, handler)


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


# --------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="clipfix-launch",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(__doc__.split("\n\n")[2:]),
    )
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
    p.add_argument("--cell", default="cell0", help="cell namespace on the bus (default: cell0)")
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
    return p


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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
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
    except ClipFixError as exc:
        print(f"clipfix-launch: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGS
    console = Console(sys.stderr)
    _configure_logging(args.log_level, console)
    # Lock-step: the processes take each tick in turn, so a CPU kept for the sim would
    # idle while the others queue on the rest (measured, one-fixture route, load ~5:
    # rtf 0.30 and 0.33 with the CPU kept, 0.47 and 0.39 shared).
    args.sim_cpu = None if args.share_cpus or clock == "lockstep" else keep_cpu_for_the_sim()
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
