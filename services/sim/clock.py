"""The sim's side of the lock-step clock: whom a tick waits for, and for how long.

In lock-step (``clipfix-sim --clock lockstep``) the sim, after publishing tick n,
waits for

- the estimator's ``Indicators`` with seq >= n (unless the cell runs without
  one): its events of tick n are then in the sim's inbox too (one link, in
  order), so the reflexes they fire switch at tick n+1;
- each per-tick follower (``--follow supervisor``, ``--follow commander``):
  its ``ClockAck`` with seq >= n, and every command that ack counts
  received (commands count for the follower their ``commander`` field names);
- the vision follower (``--follow vision``) only at a tick the sim published a
  true shape at: its ack of that shape's seq.

Before the first tick it waits until each of them has its liveliness token up
(the estimator's ``alive/estimator/estimator``, a follower's
``alive/clock/<role>``). One whose token vanishes is no longer waited for;
one that is alive but silent is waited for its patience, then the tick goes
on without it and a stall is counted (and logged): never a hang.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from common.bus import Bus, Declared
from common.clock import CLOCK_TOKEN_ROLE
from common.errors import ConfigError
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import CLOCK_ROLES, VISION_CLOCK_ROLE, ClockAck, Indicators

logger = logging.getLogger("clipfix.sim")

ESTIMATOR = "estimator"
START_LOG_S = 5.0  # while the first tick waits for someone to start, it says so this often [s]
WAKE_S = 0.05  # longest wait between two looks at the stop flag and the patience [s]
# An ack that came before the commands it counts: they are on their way (or in the
# inbox, to be drained): look again this soon [s].
COMMANDS_POLL_S = 0.0002
STALL_LOG_EVERY = 100  # a party's first stall is logged, then every this many
# How far past the tick a follower's ack may reach: a supervisor acks up to the end of
# its step, which a wait for a sim time makes seconds long; an ack past this cannot be
# one (a forged seq) and is ignored, as indicators of a tick not yet published are [ticks].
ACK_AHEAD_TICKS = 600_000
# The sim's clocks (``--clock``): paced at 1 kHz, as fast as the CPU allows, or lock-step.
CLOCKS = ("realtime", "free", "lockstep")


@dataclass
class Party:
    """One process a lock-step tick waits for."""

    name: str  # "estimator" or a follower's role
    token: str  # its liveliness key
    patience_s: float  # how long a tick waits for it [s of wall time]
    every_tick: bool  # waited for at every tick (else only where the sim published a shape)
    counts_commands: bool  # its acks count commands the sim must have received
    up: bool = False  # its token has been seen
    gone: bool = False  # its token vanished after that: no longer waited for
    seq: int = -1  # the newest tick (vision: sim shape) it is done with
    sent: int = 0  # the commands its newest ack counts
    stalls: int = 0  # ticks that went on without it

    def done(self, tick: int, shape_seq: int | None, received: int) -> bool:
        """Whether tick ``tick`` (with true shape ``shape_seq``, if any) need not wait for it."""
        if self.gone:
            return True
        if not self.every_tick:
            return shape_seq is None or self.seq >= shape_seq
        return self.seq >= tick and (not self.counts_commands or received >= self.sent)


class LockstepBarrier:
    """The parties of a lock-step sim and the wait after each tick (see the module docstring).

    The bus callbacks (acks, indicators, tokens) run inline or on bus
    threads; :meth:`wait_start`, :meth:`wait` and :meth:`note_command` on the
    sim's loop only.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        estimator: wait for the estimator's indicators (False: a cell without one).
        followers: the roles of the followers (``CLOCK_ROLES``), each at most once.
        estimator_patience_s: how long a tick waits for the estimator [s].
        follower_patience_s: how long a tick waits for a follower [s]; longer,
            as a supervisor may think a while between two ticks.

    Raises:
        ConfigError: a follower role is unknown or given twice, or there is no
            one to wait for.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        *,
        estimator: bool,
        followers: Sequence[str],
        estimator_patience_s: float,
        follower_patience_s: float,
    ) -> None:
        check_parties(estimator, followers)
        self._cv = threading.Condition()
        self._log = ThrottledLog(logger)
        self.parties: dict[str, Party] = {}
        if estimator:
            self.parties[ESTIMATOR] = Party(
                ESTIMATOR, keys.alive(ESTIMATOR, ESTIMATOR), estimator_patience_s, True, False
            )
        for role in followers:
            vision = role == VISION_CLOCK_ROLE
            token = keys.alive(CLOCK_TOKEN_ROLE, role)
            self.parties[role] = Party(role, token, follower_patience_s, not vision, not vision)
        # Commands received by the sim, by commander: the sim's loop alone counts and reads them.
        self.received: Counter[str] = Counter()
        # The tick whose indicators the next wait is for, when not that tick's own (a lossy
        # bus: ``indicators_due``); -1: none. The sim's loop alone sets and reads it.
        self._due: int | None = None
        self._tick = 0  # the tick the sim waits at (acks and indicators are bounded by it)
        self.refused = 0  # acks and indicators of ticks beyond any the sim could have sent
        self._decls: list[Declared] = []
        if estimator:
            # Inline: the indicators come after the estimator's events of the same tick on
            # the same link, so once they are in, so are the events.
            self._decls.append(
                bus.subscribe(
                    keys.estimator_indicators(), self._on_indicators, expect=Indicators, inline=True
                )
            )
        for role in followers:
            self._decls.append(
                bus.subscribe(keys.clock_ack(role), self._on_ack, expect=ClockAck, inline=True)
            )
        for party in self.parties.values():
            self._decls.append(bus.watch_alive(party.token, self._watcher(party)))

    # ------------------------------------------------------------ bus threads
    def _on_indicators(self, msg: Indicators) -> None:
        # Never of a tick the sim has not published (the one after the last wait's, at
        # most): one with a far-future seq would end every later wait for the estimator.
        if msg.seq > self._tick + 1:
            self._refuse("indicators", msg.seq)
            return
        self._took(self.parties[ESTIMATOR], msg.seq, 0)

    def _on_ack(self, msg: ClockAck) -> None:
        party = self.parties.get(msg.role)
        if party is None:  # another role's ack on this role's key is no ack of it
            return
        if msg.seq > self._tick + ACK_AHEAD_TICKS:
            self._refuse(f"{msg.role} ack", msg.seq)
            return
        self._took(party, msg.seq, msg.sent)

    def _refuse(self, what: str, seq: int) -> None:
        with self._cv:
            self.refused += 1
            n = self.refused
        self._log.warning(
            what, "lock-step: ignored %s of tick %d at tick %d (%d ignored so far)", what, seq, self._tick, n
        )

    def _took(self, party: Party, seq: int, sent: int) -> None:
        with self._cv:
            party.seq = max(party.seq, seq)
            party.sent = max(party.sent, sent)
            self._cv.notify_all()

    def _watcher(self, party: Party) -> Callable[[str, bool], None]:
        def on_token(key: str, alive: bool) -> None:
            with self._cv:
                if alive:
                    party.up = True
                elif party.up and not party.gone:
                    party.gone = True
                    logger.warning(
                        "lock-step: the %s is gone (%s); ticks no longer wait for it", party.name, key
                    )
                self._cv.notify_all()

        return on_token

    # ---------------------------------------------------------------- sim loop
    @property
    def stalls(self) -> int:
        """Ticks that went on without someone, summed over the parties."""
        with self._cv:
            return sum(p.stalls for p in self.parties.values())

    def describe(self) -> str:
        """Who the clock waits for, e.g. ``the estimator, supervisor and vision``."""
        names = list(self.parties)
        return "the " + (", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0])

    def note_command(self, commander: str) -> None:
        """The sim took a command (or gripper command) of ``commander`` off its inbox."""
        self.received[commander] += 1

    def wait_start(self, stop: Callable[[], bool]) -> None:
        """Hold the first tick until every party's token is up (or ``stop()``)."""
        since = time.monotonic()
        with self._cv:
            while not stop():
                missing = [p.name for p in self.parties.values() if not p.up]
                if not missing:
                    return
                if time.monotonic() - since >= START_LOG_S:
                    logger.info("lock-step: waiting for the %s before the first tick", ", ".join(missing))
                    since = time.monotonic()
                self._cv.wait(WAKE_S)

    def indicators_due(self, tick: int | None) -> None:
        """The next :meth:`wait` waits for the estimator's indicators of ``tick``, not its own;
        None: not for the estimator at all (a lossy bus dropped or held this tick's states)."""
        self._due = -1 if tick is None else tick

    def wait(
        self, tick: int, shape_seq: int | None, drain: Callable[[], None], stop: Callable[[], bool]
    ) -> None:
        """Block until every party is done with ``tick``, has run out of patience, or ``stop()``.

        Args:
            tick: the tick just published.
            shape_seq: the seq of the true shape published with it, if any.
            drain: takes the commands that came in off the inboxes (and
                calls :meth:`note_command` for each), so the acks' counts
                can be met while the tick waits.
            stop: a shutdown was requested.
        """
        t0 = time.monotonic()
        due, self._due = (tick if self._due is None else self._due), None
        with self._cv:
            self._tick = tick
        waiting = [
            p
            for p in self.parties.values()
            if (p.every_tick or shape_seq is not None) and not (p.name == ESTIMATOR and due < 0)
        ]
        while waiting:
            drain()
            with self._cv:
                elapsed = time.monotonic() - t0
                pending: list[Party] = []
                commands_due = False
                for p in waiting:
                    if p.done(due if p.name == ESTIMATOR else tick, shape_seq, self.received[p.name]):
                        continue
                    if elapsed >= p.patience_s:
                        self._stall(p, tick, shape_seq)
                        continue
                    pending.append(p)
                    commands_due = commands_due or (p.counts_commands and p.seq >= tick)
                waiting = pending
                if not waiting or stop():
                    return
                left = min(p.patience_s for p in waiting) - elapsed
                self._cv.wait(min(left, COMMANDS_POLL_S if commands_due else WAKE_S))

    def estimator_took(self, tick: int) -> bool:
        """Whether the estimator's indicators of ``tick`` (or a later one) are in (False without one)."""
        with self._cv:
            p = self.parties.get(ESTIMATOR)
            return p is not None and not p.gone and p.seq >= tick

    def acked(self, tick: int) -> list[str]:
        """The every-tick followers whose own acks cover ``tick`` (not a stall, not gone)."""
        with self._cv:
            return [
                p.name
                for p in self.parties.values()
                if p.every_tick and p.name != ESTIMATOR and not p.gone and p.seq >= tick
            ]

    def _stall(self, p: Party, tick: int, shape_seq: int | None) -> None:
        p.stalls += 1
        if p.stalls == 1 or p.stalls % STALL_LOG_EVERY == 0:
            if p.name == ESTIMATOR:
                what = "indicators"
            elif p.every_tick:
                what = f"ack (with {p.sent} commands, {self.received[p.name]} received)"
            else:
                what = f"ack of shape {shape_seq}"
            logger.warning(
                "lock-step: no %s of tick %d from the %s after %g s; going on without it (%d stalls so far)",
                what,
                tick,
                p.name,
                p.patience_s,
                p.stalls,
            )

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()
        self._decls.clear()


def check_parties(estimator: bool, followers: Sequence[str]) -> None:
    """Refuse a lock-step clock with unknown or repeated followers, or no one to wait for.

    Raises:
        ConfigError: naming the bad follower, or ``follow`` when there is no one.
    """
    for role in followers:
        if role not in CLOCK_ROLES:
            raise ConfigError("follow", role, f"must be one of {', '.join(CLOCK_ROLES)}")
        if list(followers).count(role) > 1:
            raise ConfigError("follow", role, "must be given once")
    if not estimator and not followers:
        raise ConfigError("follow", "", "a lock-step clock without the estimator needs a follower")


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
