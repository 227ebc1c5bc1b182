"""The commanders' liveliness as the sim sees it: whose token is up, whose vanished, who never had one.

The bus's thread notes tokens appearing and vanishing; the loop takes what
changed once a tick, and holds the arms of a commander that is gone
(``services.sim.loop``).
"""

from __future__ import annotations

import threading
import time
from collections import deque

from common.bus import Bus
from common.errors import ClipFixError
from common.wire.keys import Keys
from common.wire.vocabulary import Role

COMMANDER_ROLE = Role.COMMANDER
# A commander whose liveliness token has not been seen this long after its
# first accepted command is treated as gone [s].
COMMANDER_GRACE_S = 0.5


class CommanderWatch:
    """The commanders' liveliness tokens, watched from the bus's thread."""

    def __init__(self, bus: Bus, keys: Keys) -> None:
        self.keys = keys
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._lost: deque[tuple[str, int]] = deque()
        self._first_cmd_wall: dict[str, float] = {}
        self._watch = bus.watch_alive(keys.alive_role(COMMANDER_ROLE), self._on_commander)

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

    def take(self) -> tuple[list[tuple[str, int]], set[str]]:
        """The tokens lost since the last call (name, ``monotonic_ns`` of the loss), and who is alive."""
        with self._lock:
            lost = list(self._lost)
            self._lost.clear()
            alive = set(self._alive)
        return lost, alive

    def overdue(self, alive: set[str]) -> list[str]:
        """Commanders with no token ``COMMANDER_GRACE_S`` after their first command; each named once."""
        now = time.monotonic()
        late = []
        for name, t0 in list(self._first_cmd_wall.items()):
            if name in alive:
                del self._first_cmd_wall[name]
            elif now - t0 > COMMANDER_GRACE_S:
                del self._first_cmd_wall[name]
                late.append(name)
        return late

    def note(self, commander: str) -> None:
        """A command of ``commander`` was accepted: without a token it has the grace period to show one."""
        with self._lock:
            known = commander in self._alive
        if not known and commander not in self._first_cmd_wall:
            self._first_cmd_wall[commander] = time.monotonic()

    def close(self) -> None:
        self._watch.undeclare()
