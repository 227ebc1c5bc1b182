"""The cell's children: the argv of each process, their start in order, the watch over them, their stop."""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

from common.access import CredentialSet, Identity
from common.bus import BusConfig, Credentials, Shutdown, ZenohBus
from common.faults import fault_rates
from common.wire.keys import Keys
from common.wire.messages import SupervisorStatus
from services.launch.arguments import clock_of
from services.launch.console import Console, progress_text
from services.launch.cpus import sim_cpu_args
from services.launch.ending import (
    EXIT_CHILD_DIED,
    EXIT_INTERRUPTED,
    EXIT_TIMEOUT,
    Ending,
    describe_exit,
    read_result,
)
from services.launch.processes import STOP_TIMEOUT_S, Child, python_module, spawn, stop_all
from services.router.node import client_args, router_argv
from sim.safety import safety_argv

logger = logging.getLogger("launch")

POLL_S = 0.05  # how often the main loop checks the children and the signals [s]
START_TIMEOUT_S = 180.0  # longest wait for every process's liveliness token [s]
# How long the supervisor's start waits for the view's token, so that the view shows the
# route from its start; a view that is not up by then is waited for no longer [s].
VIEW_START_TIMEOUT_S = 30.0
VIEW = "view"  # the view's child name, role and token name (services.view.node.ROLE)
# How long the view may take to stop (SIGTERM) before it is killed: niced on a busy machine,
# it can take more than the others' 5 s to draw its last frame and close its file [s].
VIEW_STOP_TIMEOUT_S = 30.0
# Processes that declare a liveliness token before the supervisor starts: (name, role).
# Each declares keys.alive(role, role).
BACKGROUND = (("sim", "sim"), ("estimator", "estimator"), ("vision", "vision"), ("recorder", "recorder"))
# Stopped after the others, so that they record and draw the route to its end.
LAST_TO_STOP = ("recorder", VIEW)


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
