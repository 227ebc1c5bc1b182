"""The 1 kHz contact estimator process: arm state in, indicators and contact events out.

It subscribes to both arms' state and the supervisor's MP context, joins the
two arms' samples by tick (``services.estimator.ticks``), runs the pure core
(``services.core.estimator``) on every tick and publishes the indicators of
every tick, a contact event on every transition of any detector, and 1 Hz
health counters. Bad input is counted and skipped; the loop never stops on it.
A restarted sim (a new epoch), a seq far off the stream's, or a non-finite
value in the core restarts the assembler's stream or the core, counted in the
status (``restarts``, ``nonfinite``) and logged, throttled by kind.

    clipfix-estimator --connect tcp/127.0.0.1:7447 --cell cell0
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass

import numpy as np

from common.bus import Bus, add_bus_arguments
from common.cli import (
    SHORT_SLICE_US,
    CpuLatencyRequest,
    add_cpu_latency,
    add_log_level,
    freeze_gc,
    parser_from_doc,
    request_short_slice,
)
from common.node import Node, Running, Setup, add_cell_argument, run_node
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import (
    MP_PHASES,
    SKILL_DETECTOR,
    ArmState,
    ContactEvent,
    EstimatorStatus,
    Indicators,
    MPContext,
)
from common.wire.vocabulary import Role
from services.core.estimator import DETECTORS, ContactEstimator, EstimatorConfig, Output
from services.estimator.ticks import Tick, TickAssembler

logger = logging.getLogger("clipfix.estimator")

ROLE = Role.ESTIMATOR
STATUS_PERIOD_S = 1.0
COST_WINDOW = 1000
RT_PRIORITY = 0  # off: on SCHED_FIFO a zenoh runtime thread starves the others


class EstimatorNode:
    """The estimator over any bus: callbacks in, messages out.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        config: the core's parameters.
        rt_priority: SCHED_FIFO priority of the thread that processes ticks, 0 for none.
        lockstep: the sim runs on the lock-step clock: indicators are never dropped.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        config: EstimatorConfig,
        *,
        rt_priority: int = 0,
        lockstep: bool = False,
    ) -> None:
        self.bus = bus
        self.rt_priority = rt_priority
        self._rt_threads: set[int] = set()
        self._closing = False
        self.keys = keys
        self.core = ContactEstimator(config)
        self.ticks = TickAssembler()
        self.lock = threading.Lock()
        self.costs: deque[float] = deque(maxlen=COST_WINDOW)
        self.processed = 0
        self.last_stamp_ns = 0
        self.last_seq: int | None = None
        self._status_seq = 0
        self._event_seq = 0
        self._log = ThrottledLog(logger)
        self._nonfinite_seen = 0
        self._lost_seen = (0, 0, 0, 0)
        # A latest-value topic, droppable under congestion; on the sim's lock-step
        # clock every tick waits for its indicators, and one dropped cost the tick
        # the sim's patience (1 s) and the run its determinism: delivered reliably.
        self._pub_ind = bus.publisher(keys.estimator_indicators(), express=True, drop=not lockstep)
        # Express: the sim's reflexes and the supervisor switch MPs on these. By
        # DETECTORS index, a key each: the sim subscribes only to the detector its
        # reflexes wait on, and decodes nothing else between an event and its switch.
        self._pub_evt = [
            bus.publisher(keys.estimator_event(name), express=True, drop=False) for name in DETECTORS
        ]
        # The same events for the sim's reflexes alone, sent first: a put costs per
        # subscriber, in this thread (``Keys.estimator_reflex``).
        self._pub_reflex = [
            bus.publisher(keys.estimator_reflex(name), express=True, drop=False) for name in DETECTORS
        ]
        self._pub_status = bus.publisher(keys.estimator_status(), drop=False)
        self._subs = [
            # Inline: the 1 kHz state is processed on the thread that read it off the network.
            bus.subscribe(keys.arm_state_all(), self._on_state, expect=ArmState, inline=True),
            bus.subscribe(keys.supervisor_context(), self._on_context, expect=MPContext),
        ]

    # ---------------------------------------------------------- bus threads
    def _realtime_thread(self) -> None:
        """Put the calling bus thread on SCHED_FIFO once (it runs the 1 kHz work)."""
        ident = threading.get_ident()
        if ident in self._rt_threads:
            return
        self._rt_threads.add(ident)
        if self.rt_priority > 0:
            try:
                # On Linux, pid 0 is the calling thread.
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            except (OSError, AttributeError) as exc:
                logger.warning("real-time setup: SCHED_FIFO %d refused (%s)", self.rt_priority, exc)

    def _on_state(self, msg: ArmState) -> None:
        self._realtime_thread()
        with self.lock:
            if self._closing:
                return
            stream, outliers = self.ticks.stream, self.ticks.outliers
            ticks = self.ticks.add_state(msg)
            if self.ticks.outliers > outliers:
                self._log.warning(
                    "outlier",
                    "held aside a %s sample off the stream: seq %d, epoch %d, after seq %s (%d held so far)",
                    msg.arm,
                    msg.seq,
                    msg.epoch,
                    self.last_seq,
                    self.ticks.outliers,
                )
            if self.ticks.stream != stream:
                self._log.warning(
                    "restart",
                    "tick stream %d: %s sample seq %d, epoch %d, after seq %s of the stream before",
                    self.ticks.stream,
                    msg.arm,
                    msg.seq,
                    msg.epoch,
                    self.last_seq,
                )
            for tick in ticks:
                self._process(tick)

    def _on_context(self, msg: MPContext) -> None:
        with self.lock:
            if self._closing:
                return
            for tick in self.ticks.add_context(msg):
                self._process(tick)

    def _process(self, t: Tick) -> None:
        t0 = time.perf_counter()
        out = step(self.core, t)
        self.costs.append(time.perf_counter() - t0)
        self.processed += 1
        self.last_stamp_ns = t.stamp_ns
        self.last_seq = t.seq
        if self.core.nonfinite != self._nonfinite_seen:
            self._nonfinite_seen = self.core.nonfinite
            self._log.warning(
                "nonfinite",
                "core met a non-finite value at tick %d (f_c_raw %r, f_push %r); restarted (%d so far)",
                t.seq,
                t.f_c_raw,
                t.f_push,
                self.core.nonfinite,
            )
        # Events first: the sim's reflexes wait on them, the indicators' readers do not;
        # and the reflexes' copies before everyone else's.
        sent = []
        for d, state in out.events:
            self._event_seq += 1
            event = contact_event_of(self.core, t, d, state, self._event_seq, time.monotonic_ns())
            self._pub_reflex[d].put(event)
            sent.append((d, event))
        for d, event in sent:
            self._pub_evt[d].put(event)
            if event.detector == SKILL_DETECTOR:
                logger.info(
                    "attempt %d %s: zeta %s at t=%.3f s",
                    t.attempt,
                    t.fixture,
                    list(self.core.zeta(SKILL_DETECTOR)),
                    t.stamp_ns * 1e-9,
                )
        self._pub_ind.put(indicators_of(t, out, time.monotonic_ns()))

    # ---------------------------------------------------------- main thread
    def publish_status(self) -> EstimatorStatus:
        with self.lock:
            costs = np.array(self.costs) if self.costs else np.zeros(1)
            a = self.ticks
            bad = a.bad_samples + self.bus.decode_errors
            self._status_seq += 1
            lost = (a.gaps, a.unmatched, a.duplicates, a.stale)
            if lost != self._lost_seen:
                # the gaps a lossy bus made, once per status period at most
                self._log.warning(
                    "gaps",
                    "arm states lost or repeated so far: gaps=%d ticks, unmatched=%d, duplicates=%d, "
                    "stale=%d (after tick %s)",
                    *lost,
                    self.last_seq,
                )
                self._lost_seen = lost
            msg = EstimatorStatus(
                stamp_ns=self.last_stamp_ns,
                seq=self._status_seq,
                ticks=self.processed,
                gaps=a.gaps,
                stale=a.stale,
                bad_samples=bad,
                unmatched=a.unmatched,
                core_p99_us=float(np.percentile(costs, 99) * 1e6),
                message=f"ticks={self.processed} gaps={a.gaps} stale={a.stale} bad={bad} "
                f"unmatched={a.unmatched} duplicates={a.duplicates} outliers={a.outliers} "
                f"restarts={a.stream} nonfinite={self.core.nonfinite} oversized={self.bus.oversized}",
                restarts=a.stream,
                nonfinite=self.core.nonfinite,
                duplicates=a.duplicates,
                outliers=a.outliers,
            )
        self._pub_status.put(msg)
        return msg

    def close(self) -> None:
        # A callback still in flight must not publish on a closing bus.
        with self.lock:
            self._closing = True
        for s in self._subs:
            s.undeclare()


# --------------------------------------------------------------------------- per tick
# What the node does with one tick, as pure functions: the offline replay
# (services.tools.replay) calls the same ones, so it computes what the node published.


def step(core: ContactEstimator, t: Tick) -> Output:
    """Run the core on one tick; a tick of a new stream restarts it (``Tick.stream``)."""
    return core.update(t.stamp_ns, t.f_c_raw, t.f_push, t.phase, t.mp_id, t.attempt, t.stream)


def indicators_of(t: Tick, out: Output, wall_ns: int) -> Indicators:
    """The ``Indicators`` message of one tick; ``wall_ns`` is the publish time [ns]."""
    s = out.states
    return Indicators.from_arrays(
        stamp_ns=t.stamp_ns,
        seq=t.seq,
        mp_id=t.mp_id,
        attempt=t.attempt,
        phase=MP_PHASES[int(t.phase)],
        f_c_raw_n=out.f_c_raw,
        f_c_n=out.f_c,
        f_push_n=out.f_push,
        rho_e=out.rho_e,
        rho_c=out.rho_c,
        rho_c_valid=out.rho_c_valid,
        mu=out.mu,
        sigma=out.sigma,
        dfdt_n_s=out.dfdt,
        state_cci=s[0],
        state_fc=s[1],
        state_dfdt=s[2],
        state_cusum=s[3],
        source_wall_ns=t.source_wall_ns,
        wall_ns=wall_ns,
    )


def contact_event_of(
    core: ContactEstimator,
    t: Tick,
    detector: int,
    state: int,
    seq: int,
    wall_ns: int,
    build: Callable[..., ContactEvent] = ContactEvent,
) -> ContactEvent:
    """The ``ContactEvent`` of one transition, right after ``step`` reported it.

    Args:
        core: the core that just processed ``t`` (its zeta so far goes in the event).
        t: the tick.
        detector: index into ``DETECTORS`` of the detector that changed state.
        state: its new state.
        seq: the event's sequence number (the estimator counts its events).
        wall_ns: the publish time [ns].
        build: what makes the event from its fields: the checking constructor,
            or ``ContactEvent.from_arrays`` (``clipfix-bench choices --only event-build``).
    """
    name = DETECTORS[detector]
    return build(
        stamp_ns=t.stamp_ns,
        seq=seq,
        mp_id=t.mp_id,
        attempt=t.attempt,
        fixture=t.fixture,
        detector=name,
        state=state,
        zeta=np.array(core.zeta(name), dtype=float),
        zeta_t_s=np.array(core.zeta_times_ns(name), dtype=float) * 1e-9,
        wall_ns=wall_ns,
    )


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-estimator", __doc__)
    add_cell_argument(p)
    d = EstimatorConfig()
    p.add_argument("--window-ms", type=float, default=d.window_s * 1e3, help="Bartlett window [ms]")
    p.add_argument("--E", type=float, default=d.E, help="CEI establishment threshold")
    p.add_argument("--Z", type=float, default=d.Z, help="z-score of the change tests")
    p.add_argument("--F-c", dest="F_c", type=float, default=d.F_c_n, help="F_c baseline threshold [N]")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=RT_PRIORITY,
        help=f"SCHED_FIFO priority of the thread that processes ticks, 0 for none "
        f"(default {RT_PRIORITY}; refused without privileges, then normal priority)",
    )
    p.add_argument(
        "--slice-us",
        type=int,
        default=SHORT_SLICE_US,
        help="scheduler slice to ask Linux for, for its threads and the bus's [us], 0 for the "
        f"kernel's default (default {SHORT_SLICE_US}: a woken thread runs at once)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the sim runs on the lock-step clock: never drop indicators, every tick waits for them",
    )
    add_cpu_latency(p)
    add_log_level(p)
    add_bus_arguments(p)
    return p


@dataclass(frozen=True)
class _Resolved:
    """The estimator's config and the CPU latency it holds while it runs."""

    estimator: EstimatorConfig
    cpu_latency: CpuLatencyRequest


def configure(args: argparse.Namespace, keys: Keys) -> _Resolved:
    """The estimator's thresholds from the command line, and its threads' scheduler slice."""
    config = EstimatorConfig(window_s=args.window_ms * 1e-3, E=args.E, Z=args.Z, F_c_n=args.F_c)
    cpu_latency = CpuLatencyRequest(args.cpu_latency_us)
    if args.slice_us:
        request_short_slice(args.slice_us)  # before the bus: its threads inherit it
    return _Resolved(config, cpu_latency)


def prepare(setup: Setup[_Resolved], stack: ExitStack) -> None:
    """Log the config and hold the CPU latency request while the bus is open."""
    logger.info("config %s", setup.config.estimator)
    logger.info("bus %s, cell %s", setup.bus_config, setup.args.cell)
    stack.enter_context(setup.config.cpu_latency)


def serve(run: Running[_Resolved]) -> int:
    """Estimate until shutdown, a status every STATUS_PERIOD_S."""
    args = run.args
    node = EstimatorNode(
        run.bus, run.keys, run.config.estimator, rt_priority=args.rt_priority, lockstep=args.lockstep
    )
    freeze_gc()
    run.alive()
    try:
        while not run.shutdown.wait(STATUS_PERIOD_S):
            node.publish_status()
    finally:
        node.close()
        st = node.publish_status()
        logger.info("stopped: %s", st.message)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-estimator", ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
