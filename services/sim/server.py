"""The simulator process: the robot side of an FCI split for the two Panda arms.

It runs the arms' own 1 kHz loop (``sim.runner.CellRunner``), takes MP
set-points and gripper commands from the bus, holds the set-points armed with a
trigger and switches to them itself on the estimator's contact events
(``sim.reflex``), publishes each arm's state every tick, the clips' ground
truth at ``truth_hz`` and the cable's true shape at ``shape_hz`` of sim time
(the vision stub's input), and enforces the cell's safety rules:
refused commands are reported on the status key and leave the last valid
set-point in force; an arm whose commander's liveliness token disappears stops
pushing and holds. On the lock-step clock (``--clock lockstep``) a tick waits
for the estimator and the followers (``--follow``) to take the one before
(``services.sim.clock``), so a run is the same on any machine.

This module is the process: its command line, its setup and ``main()``. The
loop is ``services.sim.loop``; the names its callers import from here are
re-exported.

    clipfix-sim --scene sim/assets/table3.toml --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from contextlib import ExitStack
from dataclasses import dataclass

from common.bus import DEFAULT_ENDPOINT, Shutdown, add_bus_arguments
from common.cli import CpuLatencyRequest, add_cpu_latency, add_log_level, parser_from_doc
from common.errors import ConfigError
from common.faults import FaultRates, add_fault_arguments, fault_rates
from common.node import Node, Running, Setup, add_cell_argument, run_node
from common.wire.keys import Keys
from common.wire.messages import CLOCK_ROLES
from common.wire.vocabulary import Role
from services.sim.clock import CLOCKS, check_clock
from services.sim.commanders import COMMANDER_ROLE
from services.sim.loop import SimServer
from services.sim.publish import SHAPE_HZ, TRUTH_HZ, every_ticks
from services.sim.timing import PACINGS, RT_PRIORITY, TickStats, run_on_cpu
from sim.physics import Cell
from sim.runner import CellRunner
from sim.safety import SafetyLimits, add_safety_arguments, safety_limits
from sim.scene import Scene, load_scene

# What the process's callers import from here: the loop and its vocabulary.
__all__ = [
    "CLOCKS",
    "COMMANDER_ROLE",
    "PACINGS",
    "SHAPE_HZ",
    "SIM_ROLE",
    "TRUTH_HZ",
    "Shutdown",
    "SimServer",
    "TickStats",
    "build_parser",
    "check_clock",
    "main",
]

logger = logging.getLogger("clipfix.sim")

SIM_ROLE = Role.SIM


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-sim", __doc__)
    p.add_argument("--scene", help="scene TOML file (default: the built-in Table III board)")
    add_cell_argument(p)
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default: 0)")
    p.add_argument(
        "--robot-seed",
        type=int,
        default=None,
        help="seed of the robots' fixed estimate errors (torque sensor offsets, model error; "
        "default: --seed)",
    )
    p.add_argument(
        "--start-fixture",
        default=None,
        help="one-fixture runs: the cable starts in front of this fixture and is the held "
        "segment only (default: the scene's whole cable at its start fixture)",
    )
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default="realtime",
        help="pace at 1 kHz (default), run as fast as the CPU allows, or lock-step: a tick "
        "only once the estimator (and each --follow) has taken the one before",
    )
    p.add_argument(
        "--follow",
        action="append",
        default=[],
        choices=CLOCK_ROLES,
        metavar="ROLE",
        help="lock-step: also wait for this follower's ClockAck after each tick (vision: after "
        f"each tick with a true shape), repeatable; one of {', '.join(CLOCK_ROLES)}",
    )
    p.add_argument(
        "--no-estimator",
        action="store_true",
        help="lock-step without an estimator (a baseline cell): ticks wait for the followers alone",
    )
    add_fault_arguments(p)
    p.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time")
    p.add_argument(
        "--truth-hz",
        type=float,
        default=TRUTH_HZ,
        help="rate of the clips' ground truth in sim time, each a window of the ticks since the "
        f"last, 0 for none (default {TRUTH_HZ:g} Hz)",
    )
    p.add_argument(
        "--no-truth", action="store_true", help="do not publish the clips' ground truth (--truth-hz 0)"
    )
    p.add_argument(
        "--shape-hz",
        type=float,
        default=SHAPE_HZ,
        help=f"rate of the true cable shape in sim time, 0 for none (default {SHAPE_HZ:g} Hz)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=RT_PRIORITY,
        help=f"SCHED_FIFO priority of the 1 kHz loop, 0 for none (default {RT_PRIORITY}; "
        "refused without privileges, then the loop runs at normal priority)",
    )
    p.add_argument(
        "--cpu",
        type=int,
        default=None,
        help="run this process (its 1 kHz loop and its bus threads) on this CPU alone (default: "
        "any; clipfix-launch keeps one CPU free of everything else and gives it here)",
    )
    p.add_argument(
        "--pacing",
        choices=PACINGS,
        default="sleep",
        help="how the real-time loop waits for its next tick: sleep (default), or spin on the "
        "clock, yielding to the bus threads, which is faster on a VM but takes the whole CPU: "
        "use it with --cpu (clipfix-launch does)",
    )
    add_safety_arguments(p)
    add_cpu_latency(p)
    add_log_level(p)
    add_bus_arguments(p, default_listen=(DEFAULT_ENDPOINT,), default_connect=())
    return p


@dataclass
class _SimSetup:
    """What the command line resolves to, and the cell ``prepare`` builds before the bus."""

    scene: Scene
    truth_hz: float
    cpu_latency: CpuLatencyRequest
    followers: tuple[str, ...]
    limits: SafetyLimits
    faults: FaultRates
    runner: CellRunner | None = None


def configure(args: argparse.Namespace, keys: Keys) -> _SimSetup:
    """Scene, rates, CPU, clock, safety limits and faults from the command line; refuses bad ones."""
    scene = load_scene(args.scene)
    if args.start_fixture is not None:
        scene = scene.at_fixture(args.start_fixture)
    truth_hz = 0.0 if args.no_truth else args.truth_hz
    for name, hz in (("truth_hz", truth_hz), ("shape_hz", args.shape_hz)):
        every_ticks(name, hz, scene.control_period_s)  # refuse a bad rate before starting
    cpus = os.cpu_count() or 1
    if args.cpu is not None and not 0 <= args.cpu < cpus:
        raise ConfigError("cpu", args.cpu, f"must be a CPU of this machine, 0 to {cpus - 1}")
    cpu_latency = CpuLatencyRequest(args.cpu_latency_us)
    followers = tuple(args.follow)
    check_clock(args.clock, followers, not args.no_estimator)
    return _SimSetup(scene, truth_hz, cpu_latency, followers, safety_limits(args), fault_rates(args))


def prepare(setup: Setup[_SimSetup], stack: ExitStack) -> None:
    """Log the setup, take the CPU and build the cell, all before the bus's threads start."""
    args, sim = setup.args, setup.config
    logger.info("scene %s: %s", sim.scene.name, sim.scene)
    robot_seed = args.seed if args.robot_seed is None else args.robot_seed
    if sim.faults.active:
        logger.warning("fault injection on the arm states: %s", sim.faults)
    logger.info("seeds: sensor noise %d, robots' fixed errors %d", args.seed, robot_seed)
    logger.info(
        "bus %s, cell %s, clock %s%s, truth %g Hz, shape %g Hz",
        setup.bus_config,
        args.cell,
        args.clock,
        "".join(f" --follow {f}" for f in sim.followers) + (" --no-estimator" if args.no_estimator else ""),
        sim.truth_hz,
        args.shape_hz,
    )
    if args.cpu is not None:
        run_on_cpu(args.cpu)  # before the bus: its threads start here and stay on it
    sim.runner = CellRunner(Cell(sim.scene, seed=args.seed, robot_seed=robot_seed))
    stack.enter_context(sim.cpu_latency)


def serve(run: Running[_SimSetup]) -> int:
    """Step the cell until shutdown (or --duration-s), then log what it did."""
    args, sim = run.args, run.config
    if sim.runner is None:
        raise RuntimeError("serve() before prepare() built the cell")
    server = SimServer(
        sim.runner,
        run.bus,
        run.keys,
        realtime=args.clock == "realtime",
        lockstep=args.clock == "lockstep",
        followers=sim.followers,
        estimator=not args.no_estimator,
        truth_hz=sim.truth_hz,
        rt_priority=args.rt_priority,
        shape_hz=args.shape_hz,
        pacing=args.pacing,
        limits=sim.limits,
        faults=sim.faults,
    )
    run.alive()
    try:
        st = server.run(run.shutdown, args.duration_s)
    finally:
        server.close()
    logger.info(
        "stopped after %d ticks, %.3f s simulated, rtf %.2f, %d late ticks",
        st.ticks,
        st.sim_time_s,
        st.real_time_factor,
        st.late_ticks,
    )
    logger.info("safety peaks: %s", ", ".join(f"{k} {v:.3f}" for k, v in server.safety.peaks().items()))
    if counts := server._counts():
        logger.info("lost on purpose or to floods:%s", counts)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-sim", SIM_ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
