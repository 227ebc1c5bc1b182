"""The sim loop's timing: how it waits for a tick, its real-time setup, and its tick statistics.

The loop paces itself at the control period (``Pacer``, ``--pacing``), asks the OS for a
tight timer and optionally a real-time priority, and keeps the periods and the
work of its last ``STATS_WINDOW_TICKS`` ticks for its status lines and its final
``TickStats``.
"""

from __future__ import annotations

import ctypes
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common.cli import freeze_gc

logger = logging.getLogger("clipfix.sim")

# A tick later than this counts as late [s] (the benchmark's threshold).
LATE_TICK_S = 0.0015
# After a stall longer than this the schedule restarts from now instead of
# bursting to catch up [s]: simulated time never runs faster than real time.
REANCHOR_AFTER_S = 0.02
STATS_WINDOW_TICKS = 60_000
PR_SET_TIMERSLACK = 29
# Off by default: on a machine with few cores a SCHED_FIFO sim loop gains a
# little on its own tick period but stretches the estimator's latency tail
# several times over (``clipfix-bench choices --only rt-priority``). 20 (below the kernel's own threads
# at 50) when the sim runs alone.
RT_PRIORITY = 0
# How the real-time loop waits for its next tick. "sleep" hands the CPU to the
# OS. "spin" polls the clock, yielding to the bus's threads between polls: a
# loop that wakes from a sleep runs its tick slower than one that never left
# the CPU (``clipfix-bench choices --only pacing``). It takes the whole CPU, so only for a sim with
# a CPU of its own (``--cpu``).
PACINGS = ("sleep", "spin")
sched_yield = getattr(os, "sched_yield", lambda: None)  # Linux; elsewhere the senders are not deferred


def make_realtime(priority: int) -> list[str]:
    """Best-effort real-time setup of the calling process; returns what failed.

    Like libfranka's ``RealtimeConfig::kIgnore``: try SCHED_FIFO and a 1 ns
    timer slack, and keep running (with a warning) where the OS refuses.
    The collector is frozen and slowed so no GC pause lands inside a tick.
    """
    failed = []
    if not set_timer_slack_ns(1):
        failed.append("timer slack")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            failed.append(f"SCHED_FIFO priority {priority} ({exc})")
    freeze_gc()
    return failed


def set_timer_slack_ns(ns: int = 1) -> bool:
    """Ask Linux for a 1 ns timer slack so sleep() wakes on time (no-op elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, ns, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def run_on_cpu(cpu: int) -> None:
    """Confine this process, and every thread it starts from now on, to ``cpu``; a refusal is logged."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as exc:
        logger.warning("could not run on CPU %d (%s); running on any", cpu, exc)
        return
    logger.info("running on CPU %d", cpu)


class Pacer:
    """The real-time loop's schedule: one tick every ``period_s`` of wall time from ``start_s``.

    Args:
        period_s: the control period [s].
        start_s: the first tick's ``perf_counter`` time [s].
        spin: wait by polling the clock (``--pacing spin``) instead of sleeping.
    """

    def __init__(self, period_s: float, start_s: float, *, spin: bool) -> None:
        self.period_s = period_s
        self.spin = spin
        self.next_t = start_s
        # When the tick about to start was due [s]: its lateness is how long after this it starts.
        self.due_s = start_s

    def wait(self, while_spinning: Callable[[], None]) -> bool:
        """Wait for the next tick's time; False when it has passed already (the tick is late).

        A spinning wait calls ``while_spinning`` between polls, yielding to the
        bus's threads after each. A tick more than ``REANCHOR_AFTER_S`` late
        restarts the schedule from now.
        """
        self.next_t += self.period_s
        self.due_s = self.next_t
        delay = self.next_t - time.perf_counter()
        if delay > 0:
            if self.spin:
                while time.perf_counter() < self.next_t:
                    while_spinning()
                    sched_yield()
            else:
                time.sleep(delay)
            return True
        if -delay > REANCHOR_AFTER_S:
            self.next_t = time.perf_counter()
        return False


@dataclass(frozen=True)
class TickStats:
    """Timing of the loop over its last ``STATS_WINDOW_TICKS`` ticks."""

    ticks: int
    sim_time_s: float
    wall_time_s: float
    period_p50_ms: float
    period_p99_ms: float
    period_max_ms: float
    late_ticks: int
    work_p50_us: float
    work_p99_us: float
    # How long after its due time each tick started (0 for a loop not paced in real time).
    start_late_p50_ms: float = 0.0
    start_late_p99_ms: float = 0.0

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0


class TickTimes:
    """Periods, work and start lateness of the loop's last ``STATS_WINDOW_TICKS`` ticks, in rings.

    Recording is cheap on purpose (three stores and a compare a tick); the
    percentiles are computed only when :meth:`stats` is asked for.
    """

    def __init__(self) -> None:
        self.periods = np.zeros(STATS_WINDOW_TICKS)
        self.work = np.zeros(STATS_WINDOW_TICKS)
        self.start_late = np.zeros(STATS_WINDOW_TICKS)
        self.n = 0  # ticks recorded
        self.late = 0  # ticks that started more than LATE_TICK_S after the one before

    def record(self, period_s: float, work_s: float, start_late_s: float = 0.0) -> None:
        """Note one tick: the wall time since the last one started, its own work, and how
        long after its due time it started [s]."""
        i = self.n % STATS_WINDOW_TICKS
        self.periods[i] = period_s
        self.work[i] = work_s
        self.start_late[i] = start_late_s
        if self.n and period_s > LATE_TICK_S:
            self.late += 1
        self.n += 1

    def stats(self, sim_time_s: float, wall_time_s: float) -> TickStats:
        """The window's percentiles (the first tick has no period, so it is left out)."""
        n = min(self.n, STATS_WINDOW_TICKS)
        per = self.periods[:n][1:] if self.n <= STATS_WINDOW_TICKS else self.periods
        work = self.work[:n]
        late = self.start_late[:n]

        def pct(a: np.ndarray, q: float) -> float:
            return float(np.percentile(a, q)) if a.size else 0.0

        return TickStats(
            ticks=self.n,
            sim_time_s=sim_time_s,
            wall_time_s=wall_time_s,
            period_p50_ms=pct(per, 50) * 1e3,
            period_p99_ms=pct(per, 99) * 1e3,
            period_max_ms=float(per.max()) * 1e3 if per.size else 0.0,
            late_ticks=self.late,
            work_p50_us=pct(work, 50) * 1e6,
            work_p99_us=pct(work, 99) * 1e6,
            start_late_p50_ms=pct(late, 50) * 1e3,
            start_late_p99_ms=pct(late, 99) * 1e3,
        )
