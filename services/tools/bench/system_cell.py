"""One run of ``clipfix-bench system``: a fresh cell of real processes and the reactions heard.

Each run starts fresh processes on a free loopback port: the sim (its
default real-time 1 kHz clock, the cable in front of the run's fixture), the
estimator, and the supervisor's one-fixture clip fixing (``run --fixture P``;
a fixed clip cannot be un-fixed, hence a new cell per run). The bench's own bus
session subscribes to events, contexts, the sim's status and both arms' state
(buffered, drained in batches); of the 1 kHz states it keeps only the first
(mp_id, wall_ns) per arm per new mp_id and a short ring of tick times for the
detection latency. Runs cycle through the fixtures; each successful fixing
gives about two reactions, and fixtures that need several iterations give
more. All children are stopped when a run ends, on error and on Ctrl-C. As
``clipfix-launch`` does, the bench keeps one CPU for the sim alone (its loop
and its bus threads) and runs itself and every other process on the rest
(``--share-cpus``: not). ``--secure``: as ``clipfix-launch --secure``, a
zenoh router with access control listens instead of the sim, and every
process (this one too) is its client, logged in with fresh credentials: the
measure of what the router's extra hop and checks cost. ``--view``: the
live view (``clipfix-view``, as ``clipfix-launch --view`` starts it, saving
to a temporary .rrd) runs beside every cell, up before the supervisor
starts: the reaction with and without it, run back to back, is what the
view costs the 1 kHz path.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from common.access import Identity, write_credentials
from common.bus import BusConfig, Credentials, Inbox, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import ContactEvent, MPContext, SimStatus
from common.wire.vocabulary import Role
from services.launch.cli import VIEW_STOP_TIMEOUT_S
from services.launch.processes import (
    Child,
    free_port,
    python_module,
    sim_cpu_args,
    spawn,
    stop_all,
)
from services.router.node import client_args, router_argv
from services.tools.bench.system_reactions import (
    MATCH_WINDOW_MS,
    Collector,
    Sample,
    Unmatched,
    match,
    state_fields,
)

CELL = "bench"
START_TIMEOUT_S = 60.0  # sim and estimator up
RUN_TIMEOUT_S = 240.0  # one supervisor run, default
POLL_S = 0.05  # how often the run loop checks whether the supervisor has exited [s]
STATE_BUFFER = 5000  # arm states held between the run loop's drains (2.5 s of both arms)


@dataclass
class RunResult:
    """What one run heard: the supervisor's outcome, the reactions matched and those not."""

    fixture: str
    seed: int
    supervisor_exit: int | None  # None: timed out
    exit_codes: dict[str, int]
    wall_s: float
    samples: list[Sample]
    unmatched: list[Unmatched]
    events: int
    bad_states: int = 0  # arm_state payloads that were not ArmState messages
    view_rrd_bytes: int | None = None  # --view: the size of the file the view wrote (None: no view)

    def to_json(self) -> dict[str, object]:
        view = {} if self.view_rrd_bytes is None else {"view_rrd_bytes": self.view_rrd_bytes}
        return {
            "fixture": self.fixture,
            "seed": self.seed,
            "supervisor": {0: "success", None: "timed out"}.get(self.supervisor_exit, "failed"),
            "exit_codes": self.exit_codes,
            "wall_s": round(self.wall_s, 1),
            "cci_events": self.events,
            "reactions": [s.reaction for s in self.samples],
            # each reaction's own numbers, in the order above: where a tail comes from
            "reaction_ms": [_ms(s.reaction_ns) for s in self.samples],
            "detection_ms": [_ms(s.detection_ns) for s in self.samples],
            "ticks": [s.ticks for s in self.samples],
            "unmatched": [u.to_json() for u in self.unmatched],
            "bad_states": self.bad_states,
            **view,
        }


def _ms(ns: int | None) -> float | None:
    return None if ns is None else round(ns * 1e-6, 3)


def _tail(children: Sequence[Child], lines: int = 15) -> str:
    return "\n".join(f"[{c.name}] {line}" for c in children for line in c.lines[-lines:])


def run_once(
    fixture: str,
    seed: int,
    *,
    scene: str | None,
    timeout_s: float,
    window_ms: float = MATCH_WINDOW_MS,
    sim_cpu: int | None = None,
    secure: bool = False,
    view: bool = False,
) -> RunResult:
    """Fresh sim + estimator, one supervisor fixing at ``fixture``; the reactions heard.

    ``secure``: as ``clipfix-launch --secure``, a router with access control
    listens and every process is its client, logged in with fresh credentials.
    ``view``: the view process runs beside them, saving to a temporary file.
    """
    with tempfile.TemporaryDirectory(prefix="clipfix-bench-") as tmp:
        credentials = Path(tmp) / "credentials" if secure else None
        view_file = Path(tmp) / "view.rrd" if view else None
        return _run_once(fixture, seed, scene, timeout_s, window_ms, sim_cpu, credentials, view_file)


def _run_once(
    fixture: str,
    seed: int,
    scene: str | None,
    timeout_s: float,
    window_ms: float,
    sim_cpu: int | None,
    credentials_dir: Path | None,
    view_file: Path | None = None,
) -> RunResult:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    creds = write_credentials(credentials_dir) if credentials_dir is not None else None

    def bus_args(identity: Identity) -> list[str]:
        return ["--connect", endpoint] if creds is None else client_args(endpoint, creds, identity)

    keys = Keys(CELL)
    common = ["--cell", CELL, "--log-level", "WARNING", *(["--scene", scene] if scene else [])]
    children: list[Child] = []
    t0 = time.monotonic()
    sup_exit: int | None = None
    bad_states = 0
    col = Collector()
    try:
        if creds is not None:
            router = router_argv(endpoint, CELL, creds.users_file, "WARNING")
            children.append(spawn("router", router, echo=None))
        children.append(
            spawn(
                "sim",
                python_module(
                    "services.sim",
                    *(["--listen", endpoint] if creds is None else bus_args(Identity.SIM)),
                    "--start-fixture",
                    fixture,
                    *common,
                    *sim_cpu_args(sim_cpu),
                ),
                echo=None,
            )
        )
        children.append(
            spawn(
                "estimator",
                python_module("services.estimator", *bus_args(Identity.ESTIMATOR), *common),
                echo=None,
            )
        )
        config = (
            BusConfig(connect=(endpoint,))
            if creds is None
            else BusConfig(
                mode="client", connect=(endpoint,), credentials=Credentials.read(creds.file(Identity.VIEW))
            )
        )
        up = [keys.alive(Role.SIM, Role.SIM), keys.alive(Role.ESTIMATOR, Role.ESTIMATOR)]
        if view_file is not None:
            view = python_module("services.view", *bus_args(Identity.VIEW), *common, "--save", str(view_file))
            children.append(spawn("view", view, echo=None))
            if creds is None:  # the view reads only: under access control it declares no token
                up.append(keys.alive(Role.VIEW, Role.VIEW))
        with ZenohBus(config) as bus:
            if not bus.wait_alive(up, START_TIMEOUT_S):
                raise RuntimeError("the sim, the estimator or the view did not come up:\n" + _tail(children))
            states = bus.queue_raw(keys.arm_state_all(), maxlen=STATE_BUFFER, keep_latest=True)
            bus.subscribe(keys.sim_status(), col.on_status, expect=SimStatus)
            bus.subscribe(keys.estimator_events(), col.on_event, expect=ContactEvent)
            bus.subscribe(keys.supervisor_context(), col.on_context, expect=MPContext)
            sup = spawn(
                "supervisor",
                python_module(
                    "services.supervisor",
                    "run",
                    "--fixture",
                    fixture,
                    "--seed",
                    str(seed),
                    *bus_args(Identity.SUPERVISOR),
                    *common,
                ),
                echo=None,
            )
            children.append(sup)
            deadline = time.monotonic() + timeout_s
            while sup.alive() and time.monotonic() < deadline:
                time.sleep(POLL_S)
                bad_states += _take_states(states, col)
            sup_exit = sup.returncode
            bad_states += _take_states(states, col)
    finally:
        # the view last, with longer to close its file (clipfix-launch's VIEW_STOP_TIMEOUT_S)
        codes = stop_all([c for c in children if c.name != "view"])
        codes.update(stop_all([c for c in children if c.name == "view"], VIEW_STOP_TIMEOUT_S))
    events, mp_names, first_state, applied = col.snapshot()
    samples, unmatched = match(events, mp_names, first_state, int(window_ms * 1e6), applied=applied)
    result = RunResult(
        fixture, seed, sup_exit, codes, time.monotonic() - t0, samples, unmatched, len(events), bad_states
    )
    if view_file is not None:
        result.view_rrd_bytes = view_file.stat().st_size if view_file.exists() else 0
    return result


def _take_states(states: Inbox[tuple[str, bytes]], col: Collector) -> int:
    """Hand the buffered arm states to ``col``; returns how many were not ``ArmState`` payloads."""
    bad = 0
    for _, data in states.drain():
        fields = state_fields(data)
        if fields is None:
            bad += 1
        else:
            col.on_state(fields)
    return bad
