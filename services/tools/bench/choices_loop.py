"""``clipfix-bench choices`` measurements of the sim's 1 kHz loop (:mod:`services.tools.bench.measurements`).

Every variant runs the cell as ``clipfix-launch`` does, three processes on a
real zenoh session: the sim (``clipfix-sim``'s own node, listening), the
estimator, and a reader of the 1 kHz state and of the estimator's indicators
(what the live view or the recorder is to the sim), both connected to it. The
sim starts ticking once both are up, ticks for the variant's seconds and exits;
its process reports the loop's ``TickStats`` and the involuntary context
switches of the loop's thread, the reader the latency from each state to the
indicators that judged it. With a CPU kept for the sim
(:func:`services.launch.cpus.keep_cpu_for_the_sim`) the estimator and the reader
run on the other CPUs, as the launcher places them.

Each full measurement runs every variant ``FULL_RUNS`` times for ``FULL_S``
seconds, alternating, and gives each figure once per run, in run order.

Run as a module it is one of those processes: ``sim [--senders-alone] -- <clipfix-sim
arguments>`` or ``reader --connect ENDPOINT``, each printing its figures as one
line (:func:`services.tools.bench.measurements.print_figures`).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.bus import BusConfig, SenderThreads, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import Indicators
from common.wire.vocabulary import Role
from services.launch.processes import Child, free_port, keep_cpu_for_the_sim, python_module, spawn
from services.tools.bench.measurements import Measurement, figures_of, print_figures

CELL = "benchloop"
FULL_S = 8.0
FULL_RUNS = 2
QUICK_S = 1.0
# The SCHED_FIFO priority the alternative asks for: the one timing.RT_PRIORITY's comment names.
FIFO_PRIORITY = 20
READY_TIMEOUT_S = 60.0
# The reader's name on the bus; it reads what the live view reads.
READER = (Role.VIEW, "bench-reader")


@dataclass(frozen=True)
class LoopSetup:
    """One variant of the loop: its pacing, CPU, priority and sender threads.

    ``own_cpu``: the sim gets a CPU of its own (``--cpu``), the others the rest.
    ``senders_alone``: zenoh's sender threads keep their normal scheduling
    instead of ``SCHED_BATCH`` (:class:`SendersLeftAlone`).
    """

    pacing: str = "spin"
    own_cpu: bool = True
    rt_priority: int = 0
    senders_alone: bool = False


class SendersLeftAlone(SenderThreads):
    """Stand-in for the loop without :class:`common.bus.SenderThreads`: it never touches a thread.

    The loop calls ``update`` as before; the sender threads stay under the
    normal scheduler, so a ``put`` that wakes one lets it preempt the loop.
    """

    def update(self) -> int:
        return 0


def _involuntary_switches(tid: int) -> int:
    """``nonvoluntary_ctxt_switches`` of thread ``tid`` of this process so far."""
    with open(f"/proc/self/task/{tid}/status") as f:
        for line in f:
            if line.startswith("nonvoluntary_ctxt_switches:"):
                return int(line.split()[1])
    raise RuntimeError(f"no nonvoluntary_ctxt_switches in /proc/self/task/{tid}/status")


# ------------------------------------------------------------ the processes
def sim_main(argv: list[str], *, senders_alone: bool) -> int:
    """``clipfix-sim`` with ``argv``, its loop measured: it waits for the estimator and the reader first.

    The sim's node runs unchanged but for its ``SimServer``, a subclass that
    waits (bounded) for both liveliness tokens before ticking, reads the loop
    thread's involuntary switches around its run and, with ``senders_alone``,
    leaves zenoh's sender threads alone.
    """
    from services.sim import server as sim_server

    figures: dict[str, Any] = {}

    class MeasuredServer(sim_server.SimServer):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            if senders_alone:
                self._senders = SendersLeftAlone()

        def run(self, shutdown: Any = None, duration_s: float | None = None) -> sim_server.TickStats:
            readers = [self.keys.alive(Role.ESTIMATOR, Role.ESTIMATOR), self.keys.alive(*READER)]
            if not self.bus.wait_alive(readers, READY_TIMEOUT_S):
                raise RuntimeError("the estimator or the reader did not come up")
            tid = threading.get_native_id()
            before = _involuntary_switches(tid)
            st = super().run(shutdown, duration_s)
            switches = _involuntary_switches(tid) - before
            figures.update(
                ticks=st.ticks,
                tick_work_p50_us=round(st.work_p50_us, 2),
                tick_work_p99_us=round(st.work_p99_us, 2),
                start_lateness_p50_ms=round(st.start_late_p50_ms, 4),
                start_lateness_p99_ms=round(st.start_late_p99_ms, 4),
                period_p50_ms=round(st.period_p50_ms, 4),
                period_p99_ms=round(st.period_p99_ms, 4),
                period_max_ms=round(st.period_max_ms, 3),
                late_ticks_over_1_5ms=st.late_ticks,
                loop_involuntary_switches=switches,
                real_time_factor=round(st.real_time_factor, 3),
            )
            return st

    sim_server.SimServer = MeasuredServer  # type: ignore[misc]  # serve() looks it up when it runs
    rc = sim_server.main(argv)
    print_figures(figures)
    return rc


def reader_main(endpoint: str, max_s: float) -> int:
    """Read both arms' state and the estimator's indicators until SIGTERM (or ``max_s``).

    Counts the states, and takes each indicator's latency from the state it
    judged (``wall_ns - source_wall_ns``, one machine's clock).
    """
    keys = Keys(CELL)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    states = [0]
    latency_ns: list[int] = []

    def on_state(_msg: object) -> None:
        states[0] += 1

    def on_indicators(m: Indicators) -> None:
        latency_ns.append(m.wall_ns - m.source_wall_ns)

    with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
        subs = [
            bus.subscribe(keys.arm_state_all(), on_state),
            bus.subscribe(keys.estimator_indicators(), on_indicators, expect=Indicators),
        ]
        token = bus.declare_alive(keys.alive(*READER))
        stop.wait(max_s)
        token.undeclare()
        for sub in subs:
            sub.undeclare()
    a = np.array(latency_ns, dtype=float) / 1e6
    figures: dict[str, Any] = {"arm_states_read": states[0], "indicators_read": int(a.size)}
    if a.size:
        figures.update(
            state_to_indicators_p50_ms=round(float(np.percentile(a, 50)), 4),
            state_to_indicators_p99_ms=round(float(np.percentile(a, 99)), 4),
            state_to_indicators_max_ms=round(float(a.max()), 3),
        )
    print_figures(figures)
    return 0


# ------------------------------------------------------------ one variant
@contextmanager
def _children_placed(own_cpu: bool) -> Iterator[int | None]:
    """Within: children started run on all CPUs but the sim's (yielded; None: on every CPU).

    This process goes back to its own CPUs afterwards, so that the measurements
    after this one run as they would alone.
    """
    saved = os.sched_getaffinity(0)
    try:
        yield keep_cpu_for_the_sim() if own_cpu else None
    finally:
        os.sched_setaffinity(0, saved)


def run_loop(setup: LoopSetup, seconds: float) -> dict[str, Any]:
    """One run of the three processes with ``setup``; the sim's and the reader's figures, merged."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim_argv = ["--listen", endpoint, "--cell", CELL, "--log-level", "WARNING", "--clock", "realtime"]
    sim_argv += ["--duration-s", str(seconds), "--pacing", setup.pacing]
    sim_argv += ["--rt-priority", str(setup.rt_priority)]
    connect = ["--connect", endpoint]
    children: list[Child] = []
    try:
        with _children_placed(setup.own_cpu) as cpu:
            if cpu is not None:
                sim_argv += ["--cpu", str(cpu)]
            own = ["sim", *(["--senders-alone"] if setup.senders_alone else []), "--", *sim_argv]
            children.append(spawn("sim", python_module(__name__, *own), echo=None))
            children.append(spawn("reader", python_module(__name__, "reader", *connect), echo=None))
            est = python_module("services.estimator", *connect, "--cell", CELL, "--log-level", "WARNING")
            children.append(spawn("estimator", est, echo=None))
        sim = children[0]
        sim.popen.wait(READY_TIMEOUT_S + seconds + 30.0)
        if sim.stop() != 0:
            raise RuntimeError("the sim failed:\n" + "\n".join(sim.lines[-20:]))
        figures = figures_of(sim.lines, "sim")
        children[1].stop()
        figures.update(figures_of(children[1].lines, "reader"))
    finally:
        for child in reversed(children):
            child.stop()
    return figures


def compare(variants: dict[str, LoopSetup], quick: bool) -> dict[str, Any]:
    """Every variant ``FULL_RUNS`` times (once if ``quick``), alternating; each figure a list, one per run."""
    seconds, runs = (QUICK_S, 1) if quick else (FULL_S, FULL_RUNS)
    out: dict[str, dict[str, list[Any]]] = {name: {} for name in variants}
    for _ in range(runs):
        for name, setup in variants.items():
            for figure, value in run_loop(setup, seconds).items():
                out[name].setdefault(figure, []).append(value)
    return {"seconds_per_run": seconds, "runs_per_variant": runs, "variants": out}


def _ratio(result: dict[str, Any], figure: str, num: str, den: str) -> list[float]:
    v = result["variants"]
    return [
        round(a / b, 3) if b else float("nan") for a, b in zip(v[num][figure], v[den][figure], strict=True)
    ]


# ------------------------------------------------------------ the measurements
def pacing(quick: bool) -> dict[str, Any]:
    result = compare({"sleep": LoopSetup(pacing="sleep"), "spin": LoopSetup(pacing="spin")}, quick)
    result["sleep_over_spin_tick_work_p50"] = _ratio(result, "tick_work_p50_us", "sleep", "spin")
    return {
        "setup": "the sim on a CPU of its own (--cpu), the estimator and a reader on the others",
        "default": "spin",
        **result,
    }


def rt_priority(quick: bool) -> dict[str, Any]:
    from services.sim.timing import RT_PRIORITY

    variants = {
        "normal": LoopSetup(pacing="sleep", own_cpu=False, rt_priority=0),
        f"sched_fifo_{FIFO_PRIORITY}": LoopSetup(pacing="sleep", own_cpu=False, rt_priority=FIFO_PRIORITY),
    }
    return {
        "setup": "every process on every CPU (clipfix-launch --share-cpus: sleep pacing), "
        "the sim's --rt-priority 0 or 20",
        "default": "normal" if RT_PRIORITY == 0 else f"sched_fifo_{RT_PRIORITY}",
        **compare(variants, quick),
    }


def sender_threads(quick: bool) -> dict[str, Any]:
    result = compare({"sched_batch": LoopSetup(), "left_alone": LoopSetup(senders_alone=True)}, quick)
    return {
        "setup": "as clipfix-launch: the sim spinning on a CPU of its own; two subscriber processes "
        "of its state (the estimator and a reader)",
        "default": "sched_batch",
        **result,
    }


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "pacing",
        "between ticks, should the real-time loop on its own CPU sleep or spin on the clock?",
        "services/sim/timing.py PACINGS; services/launch/cpus.py sim_cpu_args (spin with --cpu)",
        pacing,
    ),
    Measurement(
        "rt-priority",
        "should the sim loop run under SCHED_FIFO: its tick period against the estimator's latency?",
        "services/sim/timing.py RT_PRIORITY",
        rt_priority,
    ),
    Measurement(
        "sender-threads",
        "should zenoh's sender threads in the sim run under SCHED_BATCH, off the loop's tick?",
        "common/bus/tuning.py SenderThreads (services/sim/loop.py SimServer._senders)",
        sender_threads,
    ),
)


def main(argv: list[str]) -> int:
    """The processes of a run (see the module's docstring); exit 2 on arguments it does not know."""
    if argv[:1] == ["reader"] and len(argv) == 3 and argv[1] == "--connect":
        return reader_main(argv[2], max_s=READY_TIMEOUT_S + 600.0)
    if argv[:1] == ["sim"] and "--" in argv:
        flags = argv[1 : argv.index("--")]
        if flags in ([], ["--senders-alone"]):
            return sim_main(argv[argv.index("--") + 1 :], senders_alone=bool(flags))
    print(
        "usage: python -m services.tools.bench.choices_loop "
        "(sim [--senders-alone] -- SIM_ARGS... | reader --connect ENDPOINT)",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
