"""Measurements of ``clipfix-bench choices`` on the bus: how the 1 kHz streams are sent and taken.

``subscriber-decode``: a process subscribed to the streams the supervisor takes
(both arms' states, the clips' truth), with a real paced sim and the estimator
running, either decoding every message in a zenoh callback, only counting them
there, or taking them as :class:`services.supervisor.link.Link` does (rings
filled on zenoh's thread, decoded only when the planner's poll reads them): its
CPU share of one core and the messages a second it saw.

``state-batching``: the sim's loop (``SimServer``, in this process) with the
state and truth publishers batched (the default, ``services/sim/publish.py``)
or express, three subscriber processes receiving the states: the loop's CPU in
those puts a tick and the states' arrival latency at the subscribers.

The subscribers are this module run as a child:
``python -m services.tools.bench.choices_bus {take,arrivals} ...``; each prints one
JSON line when done.
"""

from __future__ import annotations

import argparse
import re
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, cast

import msgpack
import numpy as np

from common.bus import Bus, BusConfig, Publisher, ZenohBus, add_bus_arguments
from common.cli import positive_float
from common.primitives import ARMS
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClipTruth, Message, SimStatus
from common.wire.vocabulary import Role
from services.launch.processes import Child, free_port, python_module, spawn
from services.supervisor.config import DEFAULT_CONFIG
from services.supervisor.link import Link
from services.tools.bench.measurements import Measurement, figures_of, print_figures

CELL = "benchbus"
MODULE = "services.tools.bench.choices_bus"
TAKE_MODES = ("link", "callback-decode", "callback-count")
SUBSCRIBERS = 3  # state-batching: subscriber processes, as in the measurement the default rests on
START_TIMEOUT_S = 60.0  # processes coming up on a loaded machine


def _cpu_s() -> float:
    """This process's CPU time so far, every thread, user + system [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _result(child: Child, timeout_s: float) -> dict[str, Any]:
    """The figures a subscriber child gave; it must have exited within ``timeout_s``."""
    child.popen.wait(timeout_s)
    child.stop()  # joins its output pump
    return figures_of(child.lines, child.name)


def _wait_ready(children: list[Child], timeout_s: float) -> None:
    """Until every child printed ``ready`` (it has subscribed), or RuntimeError."""
    deadline = time.monotonic() + timeout_s
    while not all("ready" in c.lines for c in children):
        dead = [c.name for c in children if not c.alive()]
        if dead or time.monotonic() > deadline:
            raise RuntimeError(f"subscriber(s) not ready: {dead or 'timeout'}")
        time.sleep(0.02)


# ---------------------------------------------------------------- subscriber-decode


class _CountingLink(Link):
    """``Link`` as the supervisor builds it, counting the messages it decodes."""

    decoded: int = 0

    def on_state(self, m: ArmState) -> None:
        self.decoded += 1
        super().on_state(m)

    def on_truth(self, m: ClipTruth) -> None:
        self.decoded += 1
        super().on_truth(m)


def take(bus: Bus, keys: Keys, mode: str, warmup_s: float, seconds: float) -> dict[str, Any]:
    """Take both arms' states and the truth for ``seconds`` after ``warmup_s``, in ``mode``.

    Every mode runs the supervisor's poll loop (a sleep of ``poll_s``). ``link``:
    the supervisor's intake (``services.supervisor.commander`` builds the same
    inboxes) pulled at each poll; ``callback-decode``: every message decoded
    and handed to ``Link.on_state`` / ``Link.on_truth`` in a callback (a stand-in
    for the supervisor's intake before it was pulled; the code no longer has it);
    ``callback-count``: callbacks on the raw payloads, counting only.
    """
    count = [0]
    link: _CountingLink | None = None
    if mode == "link":
        link = _CountingLink(config=DEFAULT_CONFIG)
        link.state_inboxes = {
            a: bus.queue(keys.arm_state(a), maxlen=1, keep_latest=True, expect=ArmState) for a in ARMS
        }
        link.truth_inbox = bus.queue(
            keys.sim_truth(), maxlen=DEFAULT_CONFIG.truth_inbox_depth, keep_latest=True, expect=ClipTruth
        )
    elif mode == "callback-decode":
        # As the supervisor subscribed before its intake was pulled: Link's own handlers.
        link = _CountingLink(config=DEFAULT_CONFIG)
        bus.subscribe(keys.arm_state_all(), link.on_state, expect=ArmState)
        bus.subscribe(keys.sim_truth(), link.on_truth, expect=ClipTruth)
    else:

        def on_raw(_key: str, _data: bytes) -> None:
            count[0] += 1

        for key in (*(keys.arm_state(a) for a in ARMS), keys.sim_truth()):
            bus.subscribe_raw(key, on_raw)

    pulled = link if mode == "link" else None

    def arrived() -> int:
        if link is None:
            return count[0]
        dropped = sum(i.dropped for i in link.state_inboxes.values())  # a full ring drops its oldest
        dropped += link.truth_inbox.dropped if link.truth_inbox is not None else 0
        return link.decoded + dropped

    def run_for(s: float) -> None:
        # The supervisor's loop polls every poll_s whichever way the streams come in;
        # only a pulled intake takes them there.
        end = time.monotonic() + s
        while time.monotonic() < end:
            if pulled is not None:
                pulled.pull()
            time.sleep(DEFAULT_CONFIG.poll_s)

    def decoded() -> int:
        return 0 if link is None else link.decoded

    run_for(warmup_s)
    n0, d0, cpu0, t0 = arrived(), decoded(), _cpu_s(), time.monotonic()
    run_for(seconds)
    n1, d1, cpu1, t1 = arrived(), decoded(), _cpu_s(), time.monotonic()
    wall = t1 - t0
    return {
        "mode": mode,
        "seconds": round(wall, 3),
        "messages": n1 - n0,
        "messages_per_s": round((n1 - n0) / wall, 1),
        "decoded_per_s": round((d1 - d0) / wall, 1),
        "cpu_s": round(cpu1 - cpu0, 4),
        "cpu_share_of_a_core_pct": round(100.0 * (cpu1 - cpu0) / wall, 2),
    }


def _cmd_take(args: argparse.Namespace) -> None:
    with ZenohBus(BusConfig.from_args(args)) as bus:
        print_figures(take(bus, Keys(args.cell), args.take, args.warmup_s, args.seconds))


def subscriber_decode(quick: bool) -> dict[str, Any]:
    """A real paced sim and the estimator; one subscriber process per mode, one at a time, alternating."""
    seconds, warmup_s, rounds = (1.0, 0.25, 1) if quick else (10.0, 2.0, 2)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(CELL)
    quiet = ("--log-level", "WARNING")
    sim = spawn("sim", python_module("services.sim", "--listen", endpoint, "--cell", CELL, *quiet), echo=None)
    est = spawn(
        "estimator",
        python_module("services.estimator", "--connect", endpoint, "--cell", CELL, *quiet),
        echo=None,
    )
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in TAKE_MODES}
    rtf: list[float] = []  # the sim's own real-time factor, from its periodic stats status

    def on_status(m: SimStatus) -> None:
        if m.code == "stats" and (found := re.search(r"\brtf=([0-9.]+)", m.message)):
            rtf.append(float(found.group(1)))

    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            alive = [keys.alive(Role.SIM, Role.SIM), keys.alive(Role.ESTIMATOR, Role.ESTIMATOR)]
            if not bus.wait_alive(alive, START_TIMEOUT_S):
                raise RuntimeError("the sim or the estimator did not come up")
            bus.subscribe(keys.sim_status(), on_status, expect=SimStatus)
            for _ in range(rounds):
                for mode in TAKE_MODES:
                    argv = ["take", "--connect", endpoint, "--cell", CELL, "--take", mode]
                    argv += ["--seconds", str(seconds), "--warmup-s", str(warmup_s)]
                    child = spawn(f"take-{mode}", python_module(MODULE, *argv), echo=None)
                    try:
                        runs[mode].append(_result(child, START_TIMEOUT_S + seconds + warmup_s))
                    finally:
                        child.stop()
    finally:
        est.stop()
        sim.stop()

    def summary(rs: list[dict[str, Any]]) -> dict[str, Any]:
        cpu = [r["cpu_share_of_a_core_pct"] for r in rs]
        return {
            "cpu_share_of_a_core_pct": round(float(np.median(cpu)), 2),
            "cpu_share_of_a_core_pct_runs": cpu,
            "messages_per_s": round(float(np.median([r["messages_per_s"] for r in rs])), 1),
            "decoded_per_s": round(float(np.median([r["decoded_per_s"] for r in rs])), 1),
            "seconds_per_run": seconds,
        }

    return {
        "variants": {mode: summary(rs) for mode, rs in runs.items()},
        "default": "link",
        "sim_real_time_factor": rtf[-1] if rtf else None,
        "streams": ["arm_state/left", "arm_state/right", "sim/truth"],
        "note": "one subscriber process at a time beside a paced sim and the estimator; median of runs",
    }


# ---------------------------------------------------------------- state-batching


class _TimedPublisher:
    """A publisher whose puts' CPU (this thread's) and wall time are summed per tick (the message's seq)."""

    def __init__(
        self, inner: Publisher, cpu_ns: dict[int, int], wall_ns: dict[int, int], puts: list[int]
    ) -> None:
        self._inner = inner
        self._cpu_ns = cpu_ns
        self._wall_ns = wall_ns
        self._puts = puts

    @property
    def key(self) -> str:
        return self._inner.key

    @property
    def matching(self) -> bool:
        return self._inner.matching

    def put(self, msg: Message) -> None:
        w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        self._inner.put(msg)
        c1, w1 = time.thread_time_ns(), time.perf_counter_ns()
        seq = int(getattr(msg, "seq", -1))
        self._cpu_ns[seq] = self._cpu_ns.get(seq, 0) + c1 - c0
        self._wall_ns[seq] = self._wall_ns.get(seq, 0) + w1 - w0
        self._puts[0] += 1

    def undeclare(self) -> None:
        self._inner.undeclare()


class _PublishingBus:
    """The sim's bus with its 1 kHz state and truth publishers declared ``express`` or not, and timed.

    Everything else goes to the real bus unchanged. It stands in for the
    publisher flag in ``services/sim/publish.py`` (``TickPublisher``), whose
    publishers take the bus's default, batched.
    """

    def __init__(self, bus: Bus, keys: Keys, *, express: bool) -> None:
        self._bus = bus
        self._express = express
        self._timed = {*(keys.arm_state(a) for a in ARMS), keys.sim_truth()}
        self.cpu_ns: dict[int, int] = {}
        self.wall_ns: dict[int, int] = {}
        self.puts = [0]  # the timed puts so far

    def publisher(self, key: str, *, express: bool = False, drop: bool = True) -> Publisher:
        if key not in self._timed:
            return self._bus.publisher(key, express=express, drop=drop)
        inner = self._bus.publisher(key, express=self._express, drop=drop)
        return _TimedPublisher(inner, self.cpu_ns, self.wall_ns, self.puts)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def arrivals(bus: Bus, keys: Keys, stop: threading.Event, limit_s: float) -> dict[str, Any]:
    """Both arms' states as they arrive (on zenoh's thread), until ``stop``: their latency [ms] from
    the sender's ``wall_ns`` (``CLOCK_MONOTONIC``, one clock for every process of the machine)."""
    lat_ns: list[int] = []

    def on_raw(_key: str, data: bytes) -> None:
        now = time.monotonic_ns()
        lat_ns.append(now - int(msgpack.unpackb(data, raw=False)["wall_ns"]))

    sub = bus.subscribe_raw(keys.arm_state_all(), on_raw, inline=True)
    print("ready", flush=True)
    stop.wait(limit_s)
    sub.undeclare()
    a = np.array(lat_ns, dtype=float) / 1e6
    if a.size == 0:
        return {"states": 0}
    return {
        "states": int(a.size),
        "arrival_p50_ms": round(float(np.percentile(a, 50)), 4),
        "arrival_p99_ms": round(float(np.percentile(a, 99)), 4),
    }


def _cmd_arrivals(args: argparse.Namespace) -> None:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with ZenohBus(BusConfig.from_args(args)) as bus:
        print_figures(arrivals(bus, Keys(args.cell), stop, args.seconds))


def _sim_run(express: bool, seconds: float) -> dict[str, Any]:
    """The paced sim loop in this process for ``seconds``, three subscriber processes receiving."""
    from services.sim.loop import SimServer
    from sim.physics import Cell
    from sim.runner import CellRunner
    from sim.scene import load_scene

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(CELL)
    argv = ["arrivals", "--connect", endpoint, "--cell", CELL, "--seconds", str(seconds + START_TIMEOUT_S)]
    with ZenohBus(BusConfig(listen=(endpoint,))) as real:
        sinks = [spawn(f"arrivals-{i}", python_module(MODULE, *argv), echo=None) for i in range(SUBSCRIBERS)]
        try:
            _wait_ready(sinks, START_TIMEOUT_S)
            bus = _PublishingBus(real, keys, express=express)
            runner = CellRunner(Cell(load_scene(None)))
            server = SimServer(runner, cast(Bus, bus), keys, realtime=True)
            try:
                cpu0 = _cpu_s()
                st = server.run(duration_s=seconds)
                cpu = _cpu_s() - cpu0
            finally:
                server.close()
            for s in sinks:
                s.signal_group(signal.SIGTERM)
            got = [_result(s, 30.0) for s in sinks]
        finally:
            for s in sinks:
                s.stop()
    ticks = [seq for seq in bus.cpu_ns if seq >= 0]
    cpu_us = np.array([bus.cpu_ns[q] for q in ticks], dtype=float) / 1e3
    wall_us = np.array([bus.wall_ns[q] for q in ticks], dtype=float) / 1e3
    return {
        "ticks": st.ticks,
        "timed_puts_per_tick": round(bus.puts[0] / max(len(ticks), 1), 3),
        "put_cpu_per_tick_p50_us": round(float(np.percentile(cpu_us, 50)), 2),
        "put_cpu_per_tick_mean_us": round(float(cpu_us.mean()), 2),
        "put_wall_per_tick_p50_us": round(float(np.percentile(wall_us, 50)), 2),
        "tick_work_p50_us": round(st.work_p50_us, 2),
        "real_time_factor": round(st.real_time_factor, 3),
        "process_cpu_per_tick_us": round(cpu / max(st.ticks, 1) * 1e6, 2),
        "arrival_p50_ms": round(float(np.median([g["arrival_p50_ms"] for g in got])), 4),
        "arrival_p99_ms": round(float(np.median([g["arrival_p99_ms"] for g in got])), 4),
        "states_received_per_subscriber": [g["states"] for g in got],
    }


def state_batching(quick: bool) -> dict[str, Any]:
    """Batched and express runs alternating; each figure the median over its runs."""
    seconds, rounds = (1.0, 1) if quick else (12.0, 2)
    runs: dict[str, list[dict[str, Any]]] = {"batched": [], "express": []}
    for _ in range(rounds):
        for name in runs:
            runs[name].append(_sim_run(name == "express", seconds))

    def summary(rs: list[dict[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in rs[0].items():
            if isinstance(v, list):
                out[k] = [x for r in rs for x in r[k]]
            elif isinstance(v, int):
                out[k] = int(np.median([r[k] for r in rs]))
            else:
                out[k] = round(float(np.median([r[k] for r in rs])), 4)
        out["runs"] = len(rs)
        return out

    return {
        "variants": {name: summary(rs) for name, rs in runs.items()},
        "default": "batched",
        "subscribers": SUBSCRIBERS,
        "seconds_per_run": seconds,
        "note": "the puts' CPU is the sim loop thread's, encoding included; latency: the states' wall_ns "
        "to their arrival on each subscriber's zenoh thread, the median of the subscribers' p50",
    }


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "subscriber-decode",
        "the supervisor's 1 kHz streams: decoded in callbacks, or pulled when its poll reads them",
        "services/supervisor/link.py, Link",
        subscriber_decode,
    ),
    Measurement(
        "state-batching",
        "the sim's 1 kHz state and truth puts: batched, or express",
        "services/sim/publish.py, TickPublisher",
        state_batching,
    ),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {MODULE}", description="subscriber processes of the benches")
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("take", help="take the supervisor's 1 kHz streams for a while; print CPU and rate")
    t.add_argument("--take", choices=TAKE_MODES, required=True)
    t.add_argument("--seconds", type=positive_float, required=True)
    t.add_argument("--warmup-s", type=positive_float, default=1.0)
    a = sub.add_parser("arrivals", help="the states' arrival latency until SIGTERM or --seconds")
    a.add_argument("--seconds", type=positive_float, required=True)
    for s in (t, a):
        s.add_argument("--cell", required=True)
        add_bus_arguments(s, default_connect=())
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command: Callable[[argparse.Namespace], None] = _cmd_take if args.what == "take" else _cmd_arrivals
    command(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
