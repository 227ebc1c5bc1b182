"""The sim's 1 kHz loop over any ``Bus``: commands and events in, a tick, its messages out, safety.

``SimServer`` takes MP set-points and gripper commands off the bus, holds the
set-points armed with a trigger and switches to them itself on the
estimator's contact events (``sim.reflex``), steps the cell, has
``TickPublisher`` send the tick, and enforces the cell's safety rules
(``sim.safety``): refused commands are reported on the status key and leave
the last valid set-point in force; an arm whose commander's liveliness token
disappears stops pushing and holds. Its clock is real-time, free-running or
lock-step (``services.sim.clock``).
"""

from __future__ import annotations

import logging
import math
import secrets
import time

import msgpack

from common.bus import Bus, SenderThreads, Shutdown
from common.errors import ConfigError
from common.faults import FaultRates
from common.wire.keys import Keys
from common.wire.messages import SKILL_DETECTOR, MPCommand
from services.sim.clock import LockstepBarrier, check_clock
from services.sim.commanders import CommanderWatch
from services.sim.intake import CommandIntake
from services.sim.publish import SHAPE_HZ, TRUTH_HZ, TickPublisher, every_ticks
from services.sim.timing import PACINGS, Pacer, TickStats, TickTimes, make_realtime, sched_yield
from sim.reflex import Reflexes
from sim.robot import Prepared, Rejection
from sim.runner import ArmSnapshot, CellRunner
from sim.safety import SafetyLimits, SafetyMonitor, Violation

logger = logging.getLogger("clipfix.sim")

STATUS_PERIOD_S = 1.0
# Lock-step clock: how long a tick waits for the estimator to take the one
# before, in wall time, before it goes on without it (and counts a stall) [s].
LOCKSTEP_PATIENCE_S = 1.0
# The same for a follower: longer, as a supervisor may think a while between two ticks [s].
LOCKSTEP_FOLLOWER_PATIENCE_S = 10.0
# The detectors whose events the sim takes from the start: the skill's, so that
# no subscription is still on its way when its first event comes. A reflex
# armed on another adds that one then.
EVENTS_FROM_START = (SKILL_DETECTOR,)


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
        truth_every = every_ticks("truth_hz", truth_hz, period)
        shape_every = every_ticks("shape_hz", shape_hz, period)
        self.runner = runner
        self.bus = bus
        self.keys = keys
        self.realtime = realtime
        self.rt_priority = rt_priority
        self.arms = tuple(runner.controllers)
        # This sim's epoch in every ArmState (never 0, which means "unknown"): its
        # readers restart their tick streams when it changes, as seq restarts from 0.
        self.epoch = secrets.randbelow(2**63 - 1) + 1
        self._out = TickPublisher(
            runner,
            bus,
            keys,
            epoch=self.epoch,
            truth_every=truth_every,
            shape_every=shape_every,
            lockstep=lockstep,
            faults=faults,
        )
        self.faults = self._out.faults
        # Log and publish a ``SimStatus`` (``TickPublisher.status``).
        self.status = self._out.status
        self._intake = CommandIntake(bus, keys, self.arms)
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
            self._intake.listen_for(detector)
        self.reflexes: Reflexes[Prepared] = Reflexes()
        # Reflexes fired since the last tick (most while a spinning loop waited), by arm.
        self._fired: dict[str, Prepared] = {}
        self._times = TickTimes()
        self._wall0 = 0.0
        self.hold_latency_s: list[float] = []
        # The bus's sender threads write when the loop sleeps, not inside its tick.
        self._senders = SenderThreads()
        self._commanders = CommanderWatch(bus, keys)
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
        if self._barrier is not None:
            self._out.indicators_due = self._barrier.indicators_due
            self._intake.note_command = self._barrier.note_command

    @property
    def lockstep_stalls(self) -> int:
        """Lock-step ticks that went on without the estimator or a follower (0 off lock-step)."""
        return 0 if self._barrier is None else self._barrier.stalls

    # ------------------------------------------------------------ liveliness
    def _check_commanders(self) -> None:
        """Hold the arms of a commander whose token vanished, or that never showed one."""
        lost, alive = self._commanders.take()
        for name, t_ns in lost:
            for arm in self._arms_of(name):
                latency = (time.monotonic_ns() - t_ns) * 1e-9
                self.hold_latency_s.append(latency)
                self._hold(
                    arm,
                    "commander_lost",
                    f"commander {name!r} disappeared; holding {latency * 1e3:.2f} ms after its token went",
                )
        for name in self._commanders.overdue(alive):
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
        map without the schema's checks, so the network thread spends little on it. A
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
        self._intake.drain()
        now = self.runner.time_s
        for arm in self.arms:
            for renewal in self._intake.renewals(arm):
                self.safety.heard(renewal.commander, now)
            grips, cmds = self._intake.take(arm)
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
                    self._intake.listen_for(cmd.trigger_detector)
                    self.reflexes.arm(cmd, ready)
                else:
                    self.reflexes.disarm(arm)
                    fired.pop(arm, None)
                    if not self._switch(ready):
                        continue
                self._commanders.note(cmd.commander)
        held = [arm for arm in fired if self.runner.controllers[arm].holding]  # the commander was lost
        for arm in held:
            del fired[arm]
        return [reflex.cmd for reflex in fired.values()], applied_ns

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

    # --------------------------------------------------------------- outputs
    def fault_counts(self) -> dict[str, int]:
        """Arm states dropped, duplicated and reordered on purpose so far (zeros without faults)."""
        return self._out.fault_counts()

    def _counts(self) -> str:
        """The stats line's counts of what was lost on purpose or to a flood (empty when nothing)."""
        text = f" inbox_dropped={n}" if (n := self.inbox_drops()) else ""
        text += f" bad_payloads={n}" if (n := self.bus.decode_errors) else ""
        if self._barrier is not None and self._barrier.refused:
            text += f" clock_refused={self._barrier.refused}"
        if self._out.injector is not None:
            text += " faults " + " ".join(f"{k}={v}" for k, v in self.fault_counts().items())
        return text

    def inbox_drops(self) -> int:
        """Commands, gripper commands and events the full inboxes dropped, oldest first."""
        return self._intake.drops()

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
        pacer = Pacer(period, self._wall0, spin=self.spin)
        last_start = self._wall0
        last_status = self._wall0
        while not (shutdown is not None and shutdown.requested):
            if end_tick is not None and self.runner.tick_count >= end_tick:
                break
            start = time.perf_counter()
            fired, applied_ns = self._take_commands()
            snaps = self.runner.tick()
            shape_seq = self._out.publish(snaps)
            if self._barrier is not None:
                self._barrier.wait(self.runner.tick_count, shape_seq, self._intake.drain, stop)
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
            self._times.record(
                start - last_start, done - start, start - pacer.due_s if self.realtime else 0.0
            )
            last_start = start
            if done - last_status > STATUS_PERIOD_S:
                # Cheap on purpose: percentiles over the window would cost a tick.
                rtf = self.runner.time_s / max(done - self._wall0, 1e-9)
                stalls = f" lockstep_stalls={self.lockstep_stalls}" if self._barrier is not None else ""
                stalls += self._counts()
                self.status(
                    "info", "stats", f"ticks={self._times.n} rtf={rtf:.2f} late={self._times.late}{stalls}"
                )
                self._defer_senders()  # zenoh starts them with its first link
                last_status = done
            if self.realtime and pacer.wait(self._fire_events):
                continue
            # No sleep this tick (late, or free-running): the deferred senders
            # write the tick's messages now, not when the scheduler next looks.
            sched_yield()
        return self.stats()

    def _fire_events(self) -> None:
        """Take the inbox's events and switch to the reflexes they fire, at once.

        The tick calls it first; a spinning loop also calls it while it waits,
        so a switch made then costs the next tick nothing. Either way the
        switch comes before the next tick's commands (a commander's switch in
        that tick still wins) and reads the state the tick starts from (no
        physics runs in between), so the physics is the same. Draining,
        decoding and firing an event at the start of a tick all lie between
        the event and its switch, so only the detectors a reflex waits on are
        subscribed: fewer events come in together, and more of them are taken
        while the loop waits (docs/performance.md).
        """
        events = self._intake.events()
        if not events:
            return
        # Armed commands were checked and resolved on arrival: firing only switches.
        for reflex in self.reflexes.fire(events):
            if self._switch(reflex):
                self._fired[reflex.cmd.arm] = reflex

    def _defer_senders(self) -> None:
        if n := self._senders.update():
            logger.info("%d bus sender thread(s) now write when the loop sleeps (SCHED_BATCH)", n)

    def stats(self) -> TickStats:
        """The loop's timing over its last ticks."""
        return self._times.stats(self.runner.time_s, time.perf_counter() - self._wall0)

    def close(self) -> None:
        if self._indicators_sub is not None:
            self._indicators_sub.undeclare()
        self._commanders.close()
        if self._barrier is not None:
            self._barrier.close()
