"""A follower's side of the sim's lock-step clock: its liveliness token and its acks.

``clipfix-sim --clock lockstep --follow ROLE`` holds its first tick until the
follower's token ``alive/clock/<role>`` is up; after publishing each tick it
waits (besides the estimator's indicators) until the follower's ``ClockAck``
covers the tick and the sim has received every command the ack counts. So
what a follower sends while it holds a tick takes effect at the next tick,
whatever the machine's speed: same seed, same run. A follower whose token
vanishes is no longer waited for; one that is alive but silent costs the
sim a counted stall after its patience, never a hang.

A follower:

- declares its subscriptions before it builds its :class:`ClockFollower`
  (whose token lets the first tick start), and sends nothing before it has
  taken the sim's first tick;
- calls :meth:`ClockFollower.count` for every message its reader must have
  before the next tick, as it puts it (a commander's ``MPCommand`` and
  ``GripperCommand``, whose ``commander`` field must be its role; the
  vision stub's frames);
- calls :meth:`ClockFollower.ack` once it is done with a tick (the vision
  stub: with a true shape), then waits for the next one.

    clock = ClockFollower(bus, keys, "commander")
    ...  # take tick n's state, decide
    cmd_pub.put(cmd); clock.count()
    clock.ack(n, state.stamp_ns)
"""

from __future__ import annotations

import threading
import time

from common.bus import Bus
from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.messages import CLOCK_ROLES, ClockAck
from common.wire.vocabulary import Role

# The liveliness role of every follower's clock token: alive/clock/<role>.
CLOCK_TOKEN_ROLE = Role.CLOCK


class ClockFollower:
    """One process's part in the sim's lock-step clock (see the module docstring).

    Thread-safe: acks go out in order, each with the count of messages
    counted before it.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        role: one of ``CLOCK_ROLES``; a commander's role is the ``commander``
            field of its commands.

    Raises:
        ConfigError: ``role`` is not one of ``CLOCK_ROLES``.
    """

    def __init__(self, bus: Bus, keys: Keys, role: str) -> None:
        if role not in CLOCK_ROLES:
            raise ConfigError("role", role, f"must be one of {', '.join(CLOCK_ROLES)}")
        self.role = role
        self._lock = threading.Lock()
        self._sent = 0
        # Express: the sim's next tick waits for it. Never dropped: a lost ack is a stall.
        self._pub = bus.publisher(keys.clock_ack(role), express=True, drop=False)
        self._token = bus.declare_alive(keys.alive(CLOCK_TOKEN_ROLE, role))

    @property
    def sent(self) -> int:
        """The messages counted so far."""
        with self._lock:
            return self._sent

    def count(self, n: int = 1) -> None:
        """Count ``n`` messages just put that the reader must have before the next tick.

        Raises:
            ConfigError: ``n`` is negative.
        """
        if type(n) is not int or n < 0:
            raise ConfigError("n", n, "must be an int >= 0")
        with self._lock:
            self._sent += n

    def ack(self, seq: int, stamp_ns: int) -> None:
        """Tell the sim this follower is done with tick ``seq`` (sim time ``stamp_ns`` [ns])."""
        with self._lock:  # held over the put: acks leave in order, their counts never go back
            self._pub.put(
                ClockAck(
                    stamp_ns=stamp_ns, seq=seq, role=self.role, sent=self._sent, wall_ns=time.monotonic_ns()
                )
            )

    def close(self) -> None:
        """Withdraw the token (the sim stops waiting for this follower) and the publisher."""
        self._token.undeclare()
        self._pub.undeclare()
