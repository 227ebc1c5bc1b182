"""What the sim publishes: each tick's arm states, the clips' truth window, the true cable shape, its status.

``TickPublisher`` owns the sim's publishers, the rates of the truth and the
shape in sim time, the truth window (contacts gathered over the ticks between
two truth messages) and the fault injection on the arm states.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from common.bus import Bus
from common.errors import ConfigError
from common.faults import FaultInjector, FaultRates
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import ArmState, CableShape, ClipTruth, SimStatus
from sim.runner import ArmSnapshot, CellRunner
from sim.truth import ClipContacts

logger = logging.getLogger("clipfix.sim")

# Rate of the true cable shape in sim time [Hz]: twice the vision stub's 30 Hz,
# so what it shows is at most one shape period (17 ms) older than its latency.
SHAPE_HZ = 60.0
# Rate of the clips' ground truth in sim time [Hz]. Contacts are taken every
# tick and sent as a window (a contact or a force seen in any of its ticks
# counts), so a lower rate loses no touch; the pocket test is taken once per
# window. The truth is for evaluation only, and each message a tick sends
# costs the sim's loop CPU.
TRUTH_HZ = 100.0
RATE_HZ_MAX = 1000.0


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


class TickPublisher:
    """The sim's publishers and what they send each tick.

    Args:
        runner: the cell's tick engine (the tick's time, seq, truth and shape).
        bus: an open bus.
        keys: the cell's key expressions.
        epoch: the sim's epoch in every ``ArmState``.
        truth_every: ticks between two truth windows, 0 for none (:func:`every_ticks`).
        shape_every: ticks between two true shapes, 0 for none.
        lockstep: on the lock-step clock every publisher blocks rather than
            drops, and the truth and the shape go out before the states.
        faults: the share of the arm states to drop, duplicate and reorder, or None.
    """

    def __init__(
        self,
        runner: CellRunner,
        bus: Bus,
        keys: Keys,
        *,
        epoch: int,
        truth_every: int,
        shape_every: int,
        lockstep: bool,
        faults: FaultRates | None,
    ) -> None:
        self.runner = runner
        self.arms = tuple(runner.controllers)
        self.epoch = epoch
        self.lockstep = lockstep
        self._truth_every = truth_every
        self._shape_every = shape_every
        self._log = ThrottledLog(logger)
        # Batched, not express: the tick's messages leave in one write; an
        # express put each costs the loop no less and reaches the readers no
        # sooner (``clipfix-bench choices --only state-batching``).
        # Droppable (latest-value topics) but in lock-step, where a lost sample
        # would change the run and no sample is ever more than a tick late.
        drop = not lockstep
        self._pub_state = {a: bus.publisher(keys.arm_state(a), drop=drop) for a in self.arms}
        self._pub_truth = bus.publisher(keys.sim_truth(), drop=drop) if truth_every else None
        self._contacts: ClipContacts | None = None  # the truth window's so far
        # Latest-value topic: batched (not express), droppable as a camera frame is.
        self._pub_shape = bus.publisher(keys.sim_shape(), drop=drop) if shape_every else None
        # Droppable, so it never blocks the loop: a flood of refused commands costs
        # their reports under congestion, never a tick.
        self._pub_status = bus.publisher(keys.sim_status(), drop=True)
        self._status_seq = 0
        self.faults = faults if faults is not None and faults.active else None
        self.injector: FaultInjector[ArmState] | None = (
            FaultInjector(self.faults) if self.faults is not None else None
        )
        self._sent_arms: dict[int, set[str]] = {}  # with faults: the arms of each recent tick sent
        self._complete = 0  # with faults: the newest tick whose states have all gone out
        # In lock-step with faults: told, after each tick's states, the newest whole
        # tick whose indicators to wait for (None: none new).
        self.indicators_due: Callable[[int | None], None] | None = None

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

    def publish(self, snaps: dict[str, ArmSnapshot]) -> int | None:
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
        if self.injector is not None and seq > 1:
            # by arm name: the order a reader that replays the faults feeds them in
            states = self.injector.feed(sorted(states, key=lambda m: m.arm))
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
        if self.indicators_due is not None:
            # The estimator emits each whole tick at once (``services.estimator.ticks``): wait for the
            # newest new one, or for nothing when this tick's states were dropped or held.
            self.indicators_due(newest if fresh else None)

    def fault_counts(self) -> dict[str, int]:
        """Arm states dropped, duplicated and reordered on purpose so far (zeros without faults)."""
        i = self.injector
        return {
            "dropped": i.dropped if i else 0,
            "duplicated": i.duplicated if i else 0,
            "reordered": i.reordered if i else 0,
        }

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
