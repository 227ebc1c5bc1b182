"""Benchmarks with machine-readable output: ``clipfix-bench <bench>``.

The benches: sim, estimator, detect, system, sweep, faults, choices, physics.

``sim``: the default scene's real-time factor and per-tick cost, free-running
(physics + both arms' controllers + state and ground-truth publishing on a real
zenoh session), and the paced 1 kHz loop's tick periods while a separate
subscriber process receives both arms' state.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np

from common.bus import BusConfig, ZenohBus, add_bus_arguments
from common.cli import int_at_least, parser_from_doc, positive_float
from common.wire.keys import Keys
from services.launch.processes import free_port
from services.tools.bench.system import DEFAULT_FIXTURES, MATCH_WINDOW_MS, RUN_TIMEOUT_S
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import load_scene

BENCH_CELL = "bench"
TARGET_FREE_RTF = 4.0
TARGET_PACED_P99_MS = 1.1
TARGET_LATE_FRACTION = 0.001


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {
        "p50_us": round(float(np.percentile(us, 50)), 2),
        "p99_us": round(float(np.percentile(us, 99)), 2),
        "max_us": round(float(us.max()), 2),
    }


def bench_physics(scene_path: str | None, ticks: int) -> dict[str, Any]:
    """Physics + controllers + state report, no bus: the cell's own cost."""
    runner = CellRunner(Cell(load_scene(scene_path)))
    t = np.empty(ticks)
    for i in range(ticks):
        t0 = time.perf_counter()
        runner.tick()
        t[i] = time.perf_counter() - t0
    dt = runner.cell.scene.control_period_s
    return {
        "ticks": ticks,
        "real_time_factor": round(ticks * dt / float(t.sum()), 3),
        "tick": _percentiles(t * 1e6),
    }


def _spawn_sink(endpoint: str, seconds: float) -> subprocess.Popen[str]:
    """A separate process subscribed to both arms' state (so puts really go out)."""
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.tools.bench",
            "_sink",
            "--connect",
            endpoint,
            "--seconds",
            str(seconds),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )


def bench_server(
    scene_path: str | None, *, realtime: bool, seconds: float, rt_priority: int
) -> dict[str, Any]:
    """The sim server loop on a real zenoh session with a subscriber process."""
    from services.sim.server import SimServer

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(BENCH_CELL)
    runner = CellRunner(Cell(load_scene(scene_path)))
    with ZenohBus(BusConfig(listen=(endpoint,))) as bus:
        sink = _spawn_sink(endpoint, seconds + 15.0)
        try:
            # Wait (bounded) for the subscriber to be matched before timing.
            pub = bus.publisher(keys.arm_state("left"))
            deadline = time.monotonic() + 10.0
            while not pub.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            matched = pub.matching
            pub.undeclare()
            server = SimServer(runner, bus, keys, realtime=realtime, rt_priority=rt_priority)
            st = server.run(duration_s=seconds)
            server.close()
        finally:
            sink.terminate()
            out, _ = sink.communicate(timeout=20)
    received = int(out.strip() or 0) if out.strip().isdigit() else None
    return {
        "clock": "realtime" if realtime else "free",
        "rt_priority": rt_priority,
        "ticks": st.ticks,
        "sim_time_s": round(st.sim_time_s, 3),
        "wall_time_s": round(st.wall_time_s, 3),
        "real_time_factor": round(st.real_time_factor, 3),
        "tick_work_p50_us": round(st.work_p50_us, 2),
        "tick_work_p99_us": round(st.work_p99_us, 2),
        "period_p50_ms": round(st.period_p50_ms, 4),
        "period_p99_ms": round(st.period_p99_ms, 4),
        "period_max_ms": round(st.period_max_ms, 3),
        "late_ticks_over_1_5ms": st.late_ticks,
        "late_fraction": round(st.late_ticks / max(st.ticks, 1), 5),
        "subscriber_matched": matched,
        "arm_states_received_by_subscriber": received,
    }


def cmd_sim(args: argparse.Namespace) -> dict[str, Any]:
    physics = bench_physics(args.scene, args.ticks)
    free = bench_server(args.scene, realtime=False, seconds=args.ticks / 1000.0, rt_priority=0)
    paced = bench_server(args.scene, realtime=True, seconds=args.paced_s, rt_priority=args.rt_priority)
    return {
        "benchmark": "sim",
        "scene": args.scene or "table3 (built-in)",
        "cpu_count": os.cpu_count(),
        "physics_and_control": physics,
        "free_running": free,
        "paced": paced,
        "targets": {
            "free_running_rtf_min": TARGET_FREE_RTF,
            "paced_period_p99_ms_max": TARGET_PACED_P99_MS,
            "paced_late_fraction_max": TARGET_LATE_FRACTION,
        },
        "meets": {
            # The target names the cell (both arms, the cable, four clips); the
            # server loop's figure adds state and truth publishing on the bus.
            "free_running_rtf_cell": physics["real_time_factor"] >= TARGET_FREE_RTF,
            "free_running_rtf_server_loop": free["real_time_factor"] >= TARGET_FREE_RTF,
            "paced_period_p99": paced["period_p99_ms"] <= TARGET_PACED_P99_MS,
            "paced_late_fraction": paced["late_fraction"] < TARGET_LATE_FRACTION,
        },
    }


def cmd_sink(args: argparse.Namespace) -> None:
    """Internal: count both arms' state messages until SIGTERM or timeout."""
    import signal
    import threading

    keys = Keys(BENCH_CELL)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    count = [0]

    def on_state(_msg: object) -> None:
        count[0] += 1

    with ZenohBus(BusConfig.from_args(args)) as bus:
        bus.subscribe(keys.arm_state_all(), on_state)
        stop.wait(args.seconds)
    print(count[0], flush=True)


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-bench", __doc__)
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("sim", help="simulator real-time factor and 1 kHz pacing")
    s.add_argument("--scene", default=None)
    s.add_argument("--ticks", type=int_at_least(1), default=5000, help="free-running ticks (default 5000)")
    s.add_argument("--paced-s", type=positive_float, default=20.0, help="paced run length [s] (default 20)")
    s.add_argument("--json", action="store_true", help="print one JSON document")
    s.add_argument(
        "--rt-priority",
        type=int,
        default=20,
        help="SCHED_FIFO priority of the paced loop (0: none)",
    )
    e = sub.add_parser("estimator", help="estimator core cost, bus latency, throughput, memory")
    e.add_argument(
        "--samples", type=int_at_least(1), default=200_000, help="core samples timed (default 200000)"
    )
    e.add_argument(
        "--hour-ticks", type=int_at_least(2), default=3_600_000, help="ticks for the memory run (1 h)"
    )
    e.add_argument("--bus-s", type=positive_float, default=10.0, help="seconds of bus latency (default 10)")
    e.add_argument(
        "--share-cpus",
        action="store_true",
        help="the latency run does not keep a CPU for the sim alone (clipfix-launch --share-cpus)",
    )
    e.add_argument("--json", action="store_true", help="print one JSON document")
    t = sub.add_parser(
        "detect",
        help="every detector on the same simulated trials (Tables I, II; clipfix-experiment has more)",
    )
    t.add_argument("--trials", type=int_at_least(1), default=3, help="trials per setting (the paper: 10)")
    t.add_argument("--json", action="store_true", help="print one JSON document")
    y = sub.add_parser("system", help="contact event -> MP switch applied in the sim, real processes")
    y.add_argument(
        "--runs",
        type=int_at_least(1),
        default=48,
        help="fresh cells, one clip fixing each (default 48: about 125 reactions, ~10 min, so "
        "that the p99 is not simply the largest, which one stall of the machine can decide)",
    )
    y.add_argument(
        "--fixture",
        action="append",
        default=None,
        help=f"fixture of the runs, repeatable, cycled through (default: {' '.join(DEFAULT_FIXTURES)})",
    )
    y.add_argument("--scene", default=None)
    y.add_argument(
        "--secure",
        action="store_true",
        help="as clipfix-launch --secure: every process a client of a router with access control",
    )
    y.add_argument(
        "--run-timeout-s",
        type=positive_float,
        default=RUN_TIMEOUT_S,
        help=f"one supervisor run [s] (default {RUN_TIMEOUT_S:g})",
    )
    y.add_argument(
        "--match-window-ms",
        type=positive_float,
        default=MATCH_WINDOW_MS,
        help=f"an MP switch later than this after an event is not its reaction (default {MATCH_WINDOW_MS:g})",
    )
    y.add_argument(
        "--share-cpus",
        action="store_true",
        help="do not keep a CPU for the sim alone (clipfix-launch --share-cpus)",
    )
    y.add_argument(
        "--view",
        action="store_true",
        help="run the live view (clipfix-view, saving to a temporary .rrd) beside every cell: "
        "run with and without it back to back to see what it costs",
    )
    y.add_argument("--json", action="store_true", help="print one JSON document")
    w = sub.add_parser("sweep", help="the route with every fixture at one unseen dz, for several dz")
    w.add_argument(
        "--dz-mm", type=float, action="append", default=None, help="repeatable (default -10 -5 0 5 10)"
    )
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--fast", action="store_true", help="the lock-step clock (clipfix-launch --fast)")
    w.add_argument("--logs", metavar="DIR", default=None, help="keep each run's log in DIR/dz<+N>mm.log")
    w.add_argument("--json", action="store_true", help="print one JSON document")
    f = sub.add_parser("faults", help="fault scenarios on real processes: each one's reaction and pass/fail")
    f.add_argument(
        "--scenario",
        action="append",
        default=None,
        help="repeatable (default: all of estimator-kill, estimator-stop, supervisor-stop, force-limit, "
        "sim-restart, recorder-kill, lossy-bus)",
    )
    f.add_argument("--json", action="store_true", help="print one JSON document")
    for name, help_ in (
        ("choices", "the loop's and the messages' defaults, each measured against its alternative"),
        ("physics", "the model's physical facts: snap-in forces, the cable's and the clips' ablations"),
    ):
        m = sub.add_parser(name, help=help_)
        m.add_argument(
            "--only",
            action="append",
            default=None,
            metavar="NAME",
            help="one measurement, repeatable (default: all)",
        )
        m.add_argument("--quick", action="store_true", help="short runs: a smoke test, not a measurement")
        m.add_argument("--json", action="store_true", help="print one JSON document")
    k = sub.add_parser("_sink", help=argparse.SUPPRESS)
    k.add_argument("--seconds", type=positive_float, default=60.0)
    add_bus_arguments(k, default_connect=())
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.what == "_sink":
        cmd_sink(args)
        return 0
    if args.what == "estimator":
        from services.tools.bench import estimator as bench_estimator

        result = bench_estimator.run(args)
    elif args.what == "system":
        from services.tools.bench import system as bench_system

        result = bench_system.run(args)
        if not args.json:
            print(bench_system.summary(result))
            return 0
    elif args.what == "sweep":
        from services.tools.bench import sweep as bench_sweep

        result = bench_sweep.run(args)
    elif args.what == "faults":
        from services.tools.bench import faults as bench_faults

        result = bench_faults.run(args.scenario)
    elif args.what in ("choices", "physics"):
        from services.tools.bench.measurements import run_measurements

        if args.what == "choices":
            from services.tools.bench import choices_bus, choices_loop, choices_micro

            registry = (*choices_micro.MEASUREMENTS, *choices_bus.MEASUREMENTS, *choices_loop.MEASUREMENTS)
        else:
            from services.tools.bench import physics, physics_ablations

            registry = (*physics.MEASUREMENTS, *physics_ablations.MEASUREMENTS)
        try:
            result = run_measurements(args.what, registry, args.only, quick=args.quick)
        except ValueError as e:
            print(f"clipfix-bench {args.what}: {e}", file=sys.stderr)
            return 2
    elif args.what == "detect":
        from services.tools.experiment.cli import detect

        result = detect(args.trials)
    else:
        result = cmd_sim(args)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for section, value in result.items():
            print(f"{section}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
