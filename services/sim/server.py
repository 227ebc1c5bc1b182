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

    clipfix-sim --scene sim/assets/table3.toml --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import math
import os
import secrets
import sys
import threading
import time
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass

import msgpack
import numpy as np

from common.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    Inbox,
    SenderThreads,
    Shutdown,
    add_bus_arguments,
)
from common.cli import CpuLatencyRequest, add_cpu_latency, add_log_level, freeze_gc
from common.errors import ClipFixError, ConfigError
from common.faults import FaultInjector, FaultRates, add_fault_arguments, fault_rates
from common.node import Node, Running, Setup, add_cell_argument, run_node
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import (
    CLOCK_ROLES,
    SKILL_DETECTOR,
    ArmState,
    CableShape,
    ClipTruth,
    ContactEvent,
    GripperCommand,
    MPCommand,
    SetpointRenewal,
    SimStatus,
)
from common.wire.vocabulary import Role
from services.sim.clock import LockstepBarrier, check_parties
from sim.physics import Cell, ClipContacts
from sim.reflex import Reflexes
from sim.robot import Prepared, Rejection
from sim.runner import ArmSnapshot, CellRunner
from sim.safety import SafetyLimits, SafetyMonitor, Violation, add_safety_arguments, safety_limits
from sim.scene import Scene, load_scene

logger = logging.getLogger("clipfix.sim")

SIM_ROLE = Role.SIM
COMMANDER_ROLE = Role.COMMANDER
# A commander whose liveliness token has not been seen this long after its
# first accepted command is treated as gone [s].
COMMANDER_GRACE_S = 0.5
# A tick later than this counts as late [s] (the benchmark's threshold).
LATE_TICK_S = 0.0015
# After a stall longer than this the schedule restarts from now instead of
# bursting to catch up [s]: simulated time never runs faster than real time.
REANCHOR_AFTER_S = 0.02
STATS_WINDOW_TICKS = 60_000
STATUS_PERIOD_S = 1.0
INBOX_DEPTH = 256
# Lock-step clock: how long a tick waits for the estimator to take the one
# before, in wall time, before it goes on without it (and counts a stall) [s].
LOCKSTEP_PATIENCE_S = 1.0
# The same for a follower: longer, as a supervisor may think a while between two ticks [s].
LOCKSTEP_FOLLOWER_PATIENCE_S = 10.0
CLOCKS = ("realtime", "free", "lockstep")
# The detectors whose events the sim takes from the start: the skill's, so that
# no subscription is still on its way when its first event comes. A reflex
# armed on another adds that one then.
EVENTS_FROM_START = (SKILL_DETECTOR,)
PR_SET_TIMERSLACK = 29
# Off by default: on a 2-core machine a SCHED_FIFO sim loop improves its own
# p99 tick period a little (1.06 vs 1.19 ms measured) but stretches the
# estimator's latency tail 4-10x (p99 2.6 -> 10-25 ms). 20 (below the kernel's
# own threads at 50) when the sim runs alone.
RT_PRIORITY = 0
# Rate of the true cable shape in sim time [Hz]: twice the vision stub's 30 Hz,
# so what it shows is at most one shape period (17 ms) older than its latency.
SHAPE_HZ = 60.0
# Rate of the clips' ground truth in sim time [Hz]. Contacts are taken every
# tick and sent as a window (a contact or a force seen in any of its ticks
# counts), so a lower rate loses no touch; the pocket test is taken once per
# window. The truth is for evaluation only, and each message a tick sends
# costs the sim's loop tens of microseconds of CPU.
TRUTH_HZ = 100.0
RATE_HZ_MAX = 1000.0
# How the real-time loop waits for its next tick. "sleep" hands the CPU to the
# OS. "spin" polls the clock, yielding to the bus's threads between polls: on
# this 2-core VM a loop that wakes from a sleep runs its tick 1.5-2x slower
# than one that never left the CPU (tick work p50 0.72/0.75/0.44 ms sleeping,
# 0.46/0.36/0.35 ms spinning, with the estimator and a reader). It takes the
# whole CPU, so only for a sim with a CPU of its own (``--cpu``).
PACINGS = ("sleep", "spin")
_sched_yield = getattr(os, "sched_yield", lambda: None)  # Linux; elsewhere the senders are not deferred


def every_ticks(name: str, hz: float, control_period_s: float) -> int:
    """Ticks between two publications at ``hz`` of sim time; 0 when ``hz`` is 0 (off).

    Raises:
        ConfigError: ``hz`` is not within [0, 1000] Hz (the error names ``name``).
    """
    if not 0.0 <= hz <= RATE_HZ_MAX:  # also refuses NaN
        raise ConfigError(name, hz, f"must be within [0, {RATE_HZ_MAX:g}] Hz (0: off)")
    if hz == 0.0:
        return 0
    return max(1, round(1.0 / (hz * control_period_s)))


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

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0


class SimServer:
    """The sim loop over any ``Bus``.

    Args:
        runner: the cell's tick engine.
        bus: an open bus.
        keys: the cell's key expressions.
        realtime: pace ticks at the control period (else run free).
        truth_hz: rate of the clips' ground truth in sim time [Hz], each a
            window of the ticks since the last (``ClipContacts.then``); 0: not published.
        rt_priority: SCHED_FIFO priority of the loop, 0 for none.
        shape_hz: rate of the true cable shape in sim time [Hz]; 0: not published.
        pacing: how the real-time loop waits between ticks, one of ``PACINGS``.
        lockstep: the lock-step clock (``services.sim.clock``): a tick starts
            only once the estimator has published its indicators of the tick
            before and every follower has acked it (or after
            ``LOCKSTEP_PATIENCE_S``, ``LOCKSTEP_FOLLOWER_PATIENCE_S`` without:
            a stall, counted), so that they take every tick whatever the
            machine's speed. ``realtime`` must then be False. Every publisher
            then blocks rather than drops: a lost sample would change the run.
        followers: lock-step followers' roles (``CLOCK_ROLES``).
        estimator: lock-step waits for the estimator (False: a cell without one).
        limits: the safety limits and watchdogs the loop enforces (``sim.safety``).
        faults: drop, duplicate and reorder this share of the arm states it
            publishes (``common.faults``; the first tick always goes out whole,
            so every reader starts with each arm's state). In lock-step a tick
            waits only for the estimator's indicators of the newest tick whose
            states have all gone out, never for one whose states were dropped.

    Raises:
        ConfigError: ``truth_hz`` or ``shape_hz`` is out of range (see :func:`every_ticks`),
            ``pacing`` is not one of ``PACINGS``, or the clock's options do not fit
            (see :func:`check_clock`).
    """

    def __init__(
        self,
        runner: CellRunner,
        bus: Bus,
        keys: Keys,
        *,
        realtime: bool = True,
        truth_hz: float = TRUTH_HZ,
        rt_priority: int = 0,
        shape_hz: float = SHAPE_HZ,
        pacing: str = "sleep",
        lockstep: bool = False,
        followers: tuple[str, ...] = (),
        estimator: bool = True,
        limits: SafetyLimits | None = None,
        faults: FaultRates | None = None,
    ) -> None:
        if pacing not in PACINGS:
            raise ConfigError("pacing", pacing, f"must be one of {', '.join(PACINGS)}")
        if lockstep and realtime:
            raise ConfigError("clock", "lockstep", "must not be paced in real time as well")
        check_clock("lockstep" if lockstep else "realtime" if realtime else "free", followers, estimator)
        self.spin = pacing == "spin"
        period = runner.cell.scene.control_period_s
        self._truth_every = every_ticks("truth_hz", truth_hz, period)
        self._shape_every = every_ticks("shape_hz", shape_hz, period)
        self.runner = runner
        self.bus = bus
        self.keys = keys
        self.realtime = realtime
        self.rt_priority = rt_priority
        self.arms = tuple(runner.controllers)
        # This sim's epoch in every ArmState (never 0, which means "unknown"): its
        # readers restart their tick streams when it changes, as seq restarts from 0.
        self.epoch = secrets.randbelow(2**63 - 1) + 1
        self._log = ThrottledLog(logger)
        # Batched, not express: the tick's messages leave in one write. Measured
        # with three subscriber processes, three express puts a tick cost the
        # loop 176 us of CPU and arrive p50 0.29 ms later; batched, 98 us and 0.18 ms.
        # Droppable (latest-value topics) but in lock-step, where a lost sample
        # would change the run and no sample is ever more than a tick late.
        drop = not lockstep
        self._pub_state = {a: bus.publisher(keys.arm_state(a), drop=drop) for a in self.arms}
        self._pub_truth = bus.publisher(keys.sim_truth(), drop=drop) if self._truth_every else None
        self._contacts: ClipContacts | None = None  # the truth window's so far
        # Latest-value topic: batched (not express), droppable as a camera frame is.
        self._pub_shape = bus.publisher(keys.sim_shape(), drop=drop) if self._shape_every else None
        # Droppable, so it never blocks the loop: a flood of refused commands costs
        # their reports under congestion, never a tick.
        self._pub_status = bus.publisher(keys.sim_status(), drop=True)
        # Typed inboxes: a payload of another kind is counted as a bad sample
        # and skipped by the bus, like any payload that fails to decode. Bounded
        # rings: a flood drops the oldest (counted in the stats), and never blocks
        # the network thread, as a full FIFO would (and every key behind it).
        self._cmd_in = {
            a: bus.queue(keys.arm_command(a), maxlen=INBOX_DEPTH, keep_latest=True, expect=MPCommand)
            for a in self.arms
        }
        self._grip_in = {
            a: bus.queue(keys.gripper_command(a), maxlen=INBOX_DEPTH, keep_latest=True, expect=GripperCommand)
            for a in self.arms
        }
        self.faults = faults if faults is not None and faults.active else None
        self._injector: FaultInjector[ArmState] | None = (
            FaultInjector(self.faults) if self.faults is not None else None
        )
        self._sent_arms: dict[int, set[str]] = {}  # with faults: the arms of each recent tick sent
        self._complete = 0  # with faults: the newest tick whose states have all gone out
        # The estimator's events fire the armed set-points (reflexes): only those of
        # the detectors a reflex waits on, each detector's on its own key.
        self._events_in: dict[str, Inbox[ContactEvent]] = {}
        # Commands taken off the inboxes (in lock-step also while a tick waits, to count
        # them against the followers' acks), for the next tick to process, by arm.
        self._cmd_buf: dict[str, list[MPCommand]] = {a: [] for a in self.arms}
        self._grip_buf: dict[str, list[GripperCommand]] = {a: [] for a in self.arms}
        self._renew_in = {
            a: bus.queue(keys.arm_renew(a), maxlen=INBOX_DEPTH, keep_latest=True, expect=SetpointRenewal)
            for a in self.arms
        }
        self.safety = SafetyMonitor(self.arms, limits or SafetyLimits(), period)
        # The estimator watchdog needs only the indicators' arrival, not their content:
        # raw, so that the sim decodes none of the 1000 a second, and inline, so that
        # no Python thread's lag reads as the estimator's. On the lock-step clock the
        # barrier knows which ticks the estimator took (see run()).
        self._indicators_sub = (
            None
            if lockstep
            else bus.subscribe_raw(keys.estimator_indicators(), self._on_indicators, inline=True)
        )
        for detector in EVENTS_FROM_START:
            self._listen_for(detector)
        self.reflexes: Reflexes[Prepared] = Reflexes()
        # Reflexes fired since the last tick (most while a spinning loop waited), by arm.
        self._fired: dict[str, Prepared] = {}
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._lost: deque[tuple[str, int]] = deque()
        self._first_cmd_wall: dict[str, float] = {}
        self._status_seq = 0
        self._periods = np.zeros(STATS_WINDOW_TICKS)
        self._work = np.zeros(STATS_WINDOW_TICKS)
        self._n = 0
        self._late = 0
        self._wall0 = 0.0
        self.hold_latency_s: list[float] = []
        # The bus's sender threads write when the loop sleeps, not inside its tick.
        self._senders = SenderThreads()
        self._watch = bus.watch_alive(keys.alive_role(COMMANDER_ROLE), self._on_commander)
        self.lockstep = lockstep
        self._barrier = (
            LockstepBarrier(
                bus,
                keys,
                estimator=estimator,
                followers=followers,
                estimator_patience_s=LOCKSTEP_PATIENCE_S,
                follower_patience_s=LOCKSTEP_FOLLOWER_PATIENCE_S,
            )
            if lockstep
            else None
        )

    @property
    def lockstep_stalls(self) -> int:
        """Lock-step ticks that went on without the estimator or a follower (0 off lock-step)."""
        return 0 if self._barrier is None else self._barrier.stalls

    # ------------------------------------------------------------ liveliness
    def _on_commander(self, key: str, alive: bool) -> None:
        """Bus thread: note a commander token appearing or vanishing."""
        try:
            _, name = self.keys.alive_parts(key)
        except ClipFixError:
            return
        with self._lock:
            if alive:
                self._alive.add(name)
            else:
                self._alive.discard(name)
                self._lost.append((name, time.monotonic_ns()))

    def _check_commanders(self) -> None:
        with self._lock:
            lost = list(self._lost)
            self._lost.clear()
            alive = set(self._alive)
        for name, t_ns in lost:
            for arm in self._arms_of(name):
                latency = (time.monotonic_ns() - t_ns) * 1e-9
                self.hold_latency_s.append(latency)
                self._hold(
                    arm,
                    "commander_lost",
                    f"commander {name!r} disappeared; holding {latency * 1e3:.2f} ms after its token went",
                )
        now = time.monotonic()
        for name, t0 in list(self._first_cmd_wall.items()):
            if name in alive:
                del self._first_cmd_wall[name]
            elif now - t0 > COMMANDER_GRACE_S:
                del self._first_cmd_wall[name]
                for arm in self._arms_of(name):
                    self._hold(arm, "commander_not_alive", f"commander {name!r} has no liveliness token")

    def _arms_of(self, commander: str) -> list[str]:
        return [a for a, c in self.runner.controllers.items() if c.commander == commander and not c.holding]

    def _hold(self, arm: str, code: str, text: str, level: str = "warn") -> None:
        self.runner.hold(arm)
        self.reflexes.disarm(arm)
        self._fired.pop(arm, None)
        self.runner.controllers[arm].commander = ""
        self.status(level, code, text, arm=arm)

    # ---------------------------------------------------------------- safety
    def _on_indicators(self, _key: str, data: bytes) -> None:
        """Bus thread: the estimator's indicators came in (the watchdog's input).

        What counts is the tick they judged (their ``stamp_ns``), read off the msgpack
        map without the schema's checks (a few microseconds on the network thread). A
        stamp ahead of the sim's clock counts as now: a forged one cannot buy silence.
        """
        try:
            stamp = msgpack.unpackb(data).get("stamp_ns")
        except Exception:  # noqa: BLE001  (any bad payload: not the estimator speaking)
            return
        if isinstance(stamp, int) and not isinstance(stamp, bool):
            self.safety.indicators(min(stamp * 1e-9, self.runner.time_s))

    def _switch(self, ready: Prepared) -> bool:
        """Switch ``ready`` in unless its target jumps too far (then hold); whether it was."""
        arm = ready.cmd.arm
        pos, _ = self.runner.cell.ee_pose(arm)
        jump = self.runner.controllers[arm].target_jump_m(ready, pos)
        if (v := self.safety.switched(arm, jump, self.runner.time_s)) is not None:
            self._violated(v)
            return False
        self.runner.switch(ready)
        return True

    def _violated(self, v: Violation) -> None:
        cmd = self.runner.controllers[v.arm].cmd
        during = f" in mp_id={cmd.mp_id} {cmd.mp_name!r}" if cmd is not None else ""
        self._hold(v.arm, v.code, f"{v.text}{during}; holding", level="error")

    def _check_safety(self, snaps: dict[str, ArmSnapshot]) -> None:
        """The tick's limits and watchdogs (``sim.safety``) for every arm not already holding."""
        now = self.runner.time_s
        for arm, snap in snaps.items():
            ctl = self.runner.controllers[arm]
            if ctl.holding:
                continue
            f0, f1, f2 = snap.O_F_ext_hat_K[:3].tolist()
            v = self.safety.tick(
                arm,
                now,
                external_n=math.sqrt(f0 * f0 + f1 * f1 + f2 * f2),
                spring_n=ctl.spring_n,
                pushing=ctl.pushing,
                commander=ctl.commander,
                reflex_armed=self.reflexes.armed(arm) is not None,
            )
            if v is not None:
                self._violated(v)

    # ---------------------------------------------------------------- inputs
    def _take_commands(self) -> tuple[list[MPCommand], int]:
        """Fire the reflexes this tick's events name, then take the tick's commands.

        The tick's reflexes are those a spinning loop fired while it waited and
        those the events in the inbox now fire, both by :meth:`_fire_events`.

        Events first: nothing stands between a contact event and the switch it
        fires. A command without a trigger (or a hold) for the same arm in the
        same tick still wins, as a commander's own switch racing the event
        must: it replaces the fired set-point before any torque follows it,
        and that reflex is not reported.

        Returns the reflexes in force and when they were applied
        (``monotonic_ns``, taken once they all are): from there on the tick's
        torques follow them. A reflex fired while the loop waited counts from
        here too, not from its switch: no torque followed it before this tick.
        """
        self._fire_events()  # what came in since the wait, after what the wait fired
        applied_ns = time.monotonic_ns()
        fired, self._fired = self._fired, {}
        self._check_commanders()
        self._drain_commands()
        now = self.runner.time_s
        for arm in self.arms:
            for renewal in self._renew_in[arm].drain():
                self.safety.heard(renewal.commander, now)
            grips, self._grip_buf[arm] = self._grip_buf[arm], []
            cmds, self._cmd_buf[arm] = self._cmd_buf[arm], []
            for grip in grips:
                self.safety.heard(grip.commander, now)
                if self.runner.grasp(arm, grip.grasp):
                    self.status("info", "gripper", f"{'grasp' if grip.grasp else 'release'}", arm=arm)
                else:
                    self.status("warn", "grasp_failed", "no cable within reach of the gripper", arm=arm)
            for cmd in cmds:
                if cmd.arm != arm:
                    self.status(
                        "error",
                        "command_rejected",
                        f"sent to {arm} for {cmd.arm!r}",
                        arm=arm,
                        field="arm",
                        mp_id=cmd.mp_id,
                    )
                    continue
                self.safety.heard(cmd.commander, now)
                ready, problems = self.runner.prepare(cmd)
                if ready is None:
                    self._reject(cmd, problems)
                    continue
                if cmd.trigger_detector:
                    self._listen_for(cmd.trigger_detector)
                    self.reflexes.arm(cmd, ready)
                else:
                    self.reflexes.disarm(arm)
                    fired.pop(arm, None)
                    if not self._switch(ready):
                        continue
                self._note_commander(cmd.commander)
        held = [arm for arm in fired if self.runner.controllers[arm].holding]  # the commander was lost
        for arm in held:
            del fired[arm]
        return [reflex.cmd for reflex in fired.values()], applied_ns

    def _drain_commands(self) -> None:
        """Take the commands that came in off the inboxes; in lock-step, count them by commander."""
        for arm in self.arms:
            grips = self._grip_in[arm].drain()
            cmds = self._cmd_in[arm].drain()
            self._grip_buf[arm] += grips
            self._cmd_buf[arm] += cmds
            if self._barrier is not None:
                for commander in [g.commander for g in grips] + [c.commander for c in cmds]:
                    self._barrier.note_command(commander)

    def _reject(self, cmd: MPCommand, problems: list[Rejection]) -> None:
        """Report ``problems`` of ``cmd`` on the status key."""
        for p in problems:
            self.status(
                "error",
                "command_rejected",
                f"mp_id={cmd.mp_id}: {p.reason}",
                arm=cmd.arm,
                field=p.field,
                mp_id=cmd.mp_id,
            )

    def _note_commander(self, commander: str) -> None:
        with self._lock:
            known = commander in self._alive
        if not known and commander not in self._first_cmd_wall:
            self._first_cmd_wall[commander] = time.monotonic()

    # --------------------------------------------------------------- outputs
    def status(
        self,
        level: str,
        code: str,
        text: str,
        *,
        arm: str = "",
        field: str = "",
        mp_id: int = 0,
        wall_ns: int | None = None,
    ) -> None:
        """Log and publish a ``SimStatus``; ``wall_ns`` defaults to now."""
        self._status_seq += 1
        # A commander that sends a bad command every tick gets one line per period and
        # code, not a thousand a second; every status is still published.
        where = f"{arm}.{field}" if field else arm
        if level == "info":
            logger.info("%s %s: %s", code, where, text)
        else:
            self._log.warning(f"{code}:{arm}", "%s %s: %s", code, where, text)
        self._pub_status.put(
            SimStatus(
                stamp_ns=int(round(self.runner.time_s * 1e9)),
                seq=self._status_seq,
                level=level,
                code=code,
                arm=arm,
                field=field,
                message=text,
                mp_id=mp_id,
                wall_ns=time.monotonic_ns() if wall_ns is None else wall_ns,
            )
        )

    def _publish(self, snaps: dict[str, ArmSnapshot]) -> int | None:
        """Publish the tick: each arm's state, the truth and the true shape (when due).

        In lock-step the truth and the shape go first: a reader that holds a
        tick's states then holds every truth and shape up to it (one session,
        one link, in order). Otherwise the states do: the estimator's
        reaction waits on them. Returns the seq of the shape published, or None.
        """
        stamp = int(round(self.runner.time_s * 1e9))
        seq = self.runner.tick_count
        if self.lockstep:
            shape_seq = self._publish_views(stamp, seq)
            self._publish_states(snaps, stamp, seq)
        else:
            self._publish_states(snaps, stamp, seq)
            shape_seq = self._publish_views(stamp, seq)
        return shape_seq

    def _publish_states(self, snaps: dict[str, ArmSnapshot], stamp: int, seq: int) -> None:
        states = []
        for arm, s in snaps.items():
            states.append(
                ArmState.from_arrays(
                    stamp_ns=stamp,
                    seq=seq,
                    arm=arm,
                    q_rad=s.q_rad,
                    dq_rad_s=s.dq_rad_s,
                    tau_J_Nm=s.tau_J_Nm,
                    O_T_EE=s.O_T_EE.reshape(16, order="F"),
                    O_dP_EE=s.O_dP_EE,
                    O_F_ext_hat_K=s.O_F_ext_hat_K,
                    O_F_ff_K=s.O_F_ff_K,
                    control_command_success_rate=s.control_command_success_rate,
                    mp_id=s.mp_id,
                    grasping=s.grasping,
                    epoch=self.epoch,
                    wall_ns=time.monotonic_ns(),
                )
            )
        if self._injector is not None and seq > 1:
            # by arm name: the order a reader that replays the faults feeds them in
            states = self._injector.feed(sorted(states, key=lambda m: m.arm))
            self._note_sent(states, seq)
        for m in states:
            self._pub_state[m.arm].put(m)

    def _note_sent(self, states: list[ArmState], seq: int) -> None:
        """With faults: which ticks are whole now; in lock-step, whose indicators this tick waits for."""
        for m in states:
            self._sent_arms.setdefault(m.seq, set()).add(m.arm)
        for q in [q for q in self._sent_arms if q < seq - 1]:  # a held sample is one tick late at most
            del self._sent_arms[q]
        newest = max((q for q, arms in self._sent_arms.items() if len(arms) == len(self.arms)), default=0)
        fresh = newest > self._complete
        self._complete = max(self._complete, newest)
        if self._barrier is not None:
            # The estimator emits each whole tick at once (``services.estimator.ticks``): wait for the
            # newest new one, or for nothing when this tick's states were dropped or held.
            self._barrier.indicators_due(newest if fresh else None)

    def fault_counts(self) -> dict[str, int]:
        """Arm states dropped, duplicated and reordered on purpose so far (zeros without faults)."""
        i = self._injector
        return {
            "dropped": i.dropped if i else 0,
            "duplicated": i.duplicated if i else 0,
            "reordered": i.reordered if i else 0,
        }

    def _counts(self) -> str:
        """The stats line's counts of what was lost on purpose or to a flood (empty when nothing)."""
        text = f" inbox_dropped={n}" if (n := self.inbox_drops()) else ""
        text += f" bad_payloads={n}" if (n := self.bus.decode_errors) else ""
        if self._barrier is not None and self._barrier.refused:
            text += f" clock_refused={self._barrier.refused}"
        if self._injector is not None:
            text += " faults " + " ".join(f"{k}={v}" for k, v in self.fault_counts().items())
        return text

    def inbox_drops(self) -> int:
        """Commands, gripper commands and events the full inboxes dropped, oldest first."""
        return sum(
            inbox.dropped
            for inboxes in (self._cmd_in, self._grip_in, self._renew_in, self._events_in)
            for inbox in inboxes.values()
        )

    def _publish_views(self, stamp: int, seq: int) -> int | None:
        """The truth window and the true shape of tick ``seq``, when due; the shape's seq or None."""
        if self._pub_truth is not None:
            cell = self.runner.cell
            now = cell.clip_contacts()
            window = now if self._contacts is None else self._contacts.then(now)
            if seq % self._truth_every:
                self._contacts = window
            else:
                self._contacts = None
                t = window.with_pocket(cell.in_pocket())
                self._pub_truth.put(
                    ClipTruth.from_arrays(
                        stamp_ns=stamp,
                        seq=seq,
                        clips=cell.clip_names,
                        touching_opening=t.touching_opening,
                        touching_base=t.touching_base,
                        in_pocket=t.in_pocket,
                        at_rear_wall=t.at_rear_wall,
                        force_n=t.force_n,
                        resist_y_n=t.resist_y_n,
                    )
                )
        shape_seq = None
        if self._pub_shape is not None and seq % self._shape_every == 0:
            shape_seq = seq // self._shape_every
            self._pub_shape.put(
                CableShape.from_arrays(
                    stamp_ns=stamp,
                    seq=shape_seq,
                    source="sim",
                    points_m=self.runner.cell.cable_points().reshape(-1),
                    noise_m=0.0,
                    wall_ns=time.monotonic_ns(),
                )
            )
        return shape_seq

    # ------------------------------------------------------------------ loop
    def run(self, shutdown: Shutdown | None = None, duration_s: float | None = None) -> TickStats:
        """Tick until shutdown or ``duration_s`` of simulated time."""
        period = self.runner.cell.scene.control_period_s
        end_tick = None if duration_s is None else self.runner.tick_count + round(duration_s / period)
        if self.realtime:
            for what in make_realtime(self.rt_priority):
                logger.warning("real-time setup: could not set %s; running without it", what)
        clock = (
            f"lock-step with {self._barrier.describe()}"
            if self._barrier is not None
            else "free-running"
            if not self.realtime
            else "real-time, spinning"
            if self.spin
            else "real-time"
        )
        stop = (lambda: shutdown.requested) if shutdown is not None else (lambda: False)
        if self._barrier is not None:
            self._barrier.wait_start(stop)
        self.status("info", "started", f"{clock} clock")
        self._defer_senders()
        self._wall0 = time.perf_counter()
        next_t = self._wall0
        last_start = self._wall0
        last_status = self._wall0
        while not (shutdown is not None and shutdown.requested):
            if end_tick is not None and self.runner.tick_count >= end_tick:
                break
            start = time.perf_counter()
            fired, applied_ns = self._take_commands()
            snaps = self.runner.tick()
            shape_seq = self._publish(snaps)
            if self._barrier is not None:
                self._barrier.wait(self.runner.tick_count, shape_seq, self._drain_commands, stop)
                for follower in self._barrier.acked(self.runner.tick_count):
                    self.safety.confirmed(follower, self.runner.time_s)
                if self._barrier.estimator_took(self.runner.tick_count):
                    self.safety.indicators(self.runner.time_s)
            self._check_safety(snaps)
            done = time.perf_counter()
            for cmd in fired:  # after the tick's state is out: the report must not delay it
                self.status(
                    "info",
                    "reflex",
                    f"mp_id={cmd.mp_id} {cmd.mp_name!r} fired",
                    arm=cmd.arm,
                    mp_id=cmd.mp_id,
                    wall_ns=applied_ns,
                )
            i = self._n % STATS_WINDOW_TICKS
            self._periods[i] = start - last_start
            self._work[i] = done - start
            if self._n and start - last_start > LATE_TICK_S:
                self._late += 1
            self._n += 1
            last_start = start
            if done - last_status > STATUS_PERIOD_S:
                # Cheap on purpose: percentiles over the window would cost a tick.
                rtf = self.runner.time_s / max(done - self._wall0, 1e-9)
                stalls = f" lockstep_stalls={self.lockstep_stalls}" if self._barrier is not None else ""
                stalls += self._counts()
                self.status("info", "stats", f"ticks={self._n} rtf={rtf:.2f} late={self._late}{stalls}")
                self._defer_senders()  # zenoh starts them with its first link
                last_status = done
            if self.realtime:
                next_t += period
                delay = next_t - time.perf_counter()
                if delay > 0:
                    if self.spin:
                        while time.perf_counter() < next_t:
                            self._fire_events()
                            _sched_yield()
                    else:
                        time.sleep(delay)
                    continue
                if -delay > REANCHOR_AFTER_S:
                    next_t = time.perf_counter()
            # No sleep this tick (late, or free-running): the deferred senders
            # write the tick's messages now, not when the scheduler next looks.
            _sched_yield()
        return self.stats()

    def _fire_events(self) -> None:
        """Take the inbox's events and switch to the reflexes they fire, at once.

        The tick calls it first; a spinning loop also calls it while it waits,
        so a switch made then costs the next tick nothing. Either way the
        switch comes before the next tick's commands (a commander's switch in
        that tick still wins) and reads the state the tick starts from (no
        physics runs in between), so the physics is the same. Measured in the
        loop (``clipfix-bench system --runs 8``, scratch timing): at the start
        of a tick, draining one event took 100-230 us (the decode ~80 % of it,
        cold after the physics), firing 40-100 us and switching both arms
        70-240 us, all of it between the event and its switch. Only the
        detectors a reflex waits on are subscribed: with every detector's
        events, 2-4 came in together and the drain at the tick took p50 0.12,
        max 0.38 ms; with the skill's alone, one, and 86 % were taken while
        the loop waited (33 % before).
        """
        events: list[ContactEvent] = []
        for inbox in self._events_in.values():
            events.extend(inbox.drain())
        if not events:
            return
        # Armed commands were checked and resolved on arrival: firing only switches.
        for reflex in self.reflexes.fire(events):
            if self._switch(reflex):
                self._fired[reflex.cmd.arm] = reflex

    def _listen_for(self, detector: str) -> None:
        """Take ``detector``'s events from now on (a reflex is armed on it); once per detector."""
        if detector not in self._events_in:
            key = self.keys.estimator_reflex(detector)
            self._events_in[detector] = self.bus.queue(
                key, maxlen=INBOX_DEPTH, keep_latest=True, expect=ContactEvent
            )

    def _defer_senders(self) -> None:
        if n := self._senders.update():
            logger.info("%d bus sender thread(s) now write when the loop sleeps (SCHED_BATCH)", n)

    def stats(self) -> TickStats:
        n = min(self._n, STATS_WINDOW_TICKS)
        per = self._periods[:n][1:] if self._n <= STATS_WINDOW_TICKS else self._periods
        work = self._work[:n]

        def pct(a: np.ndarray, q: float) -> float:
            return float(np.percentile(a, q)) if a.size else 0.0

        return TickStats(
            ticks=self._n,
            sim_time_s=self.runner.time_s,
            wall_time_s=time.perf_counter() - self._wall0,
            period_p50_ms=pct(per, 50) * 1e3,
            period_p99_ms=pct(per, 99) * 1e3,
            period_max_ms=float(per.max()) * 1e3 if per.size else 0.0,
            late_ticks=self._late,
            work_p50_us=pct(work, 50) * 1e6,
            work_p99_us=pct(work, 99) * 1e6,
        )

    def close(self) -> None:
        if self._indicators_sub is not None:
            self._indicators_sub.undeclare()
        self._watch.undeclare()
        if self._barrier is not None:
            self._barrier.close()


def check_clock(clock: str, followers: tuple[str, ...] = (), estimator: bool = True) -> None:
    """Refuse clock options that do not fit together.

    Raises:
        ConfigError: ``clock`` is not one of ``CLOCKS``; followers, or a cell
            without the estimator, off the lock-step clock; or a lock-step
            clock with unknown or repeated followers, or no one to wait for.
    """
    if clock not in CLOCKS:
        raise ConfigError("clock", clock, f"must be one of {', '.join(CLOCKS)}")
    if clock != "lockstep":
        if followers:
            raise ConfigError("follow", followers[0], "needs --clock lockstep")
        if not estimator:
            raise ConfigError("no-estimator", True, "needs --clock lockstep")
        return
    check_parties(estimator, followers)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clipfix-sim", description=__doc__.split("\n\n")[0])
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


def run_on_cpu(cpu: int) -> None:
    """Confine this process, and every thread it starts from now on, to ``cpu``; a refusal is logged."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as exc:
        logger.warning("could not run on CPU %d (%s); running on any", cpu, exc)
        return
    logger.info("running on CPU %d", cpu)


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
