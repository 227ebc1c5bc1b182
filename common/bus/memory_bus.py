"""The zenoh bus's in-memory twin for unit tests: :class:`InMemoryNetwork` and :class:`InMemoryBus`."""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from common.bus.api import OnError
from common.bus.base import _Answer, _BusBase, _RawInbox, _RawPublisher, _Reply
from common.errors import ClipFixError

# the in-memory FIFO inbox blocks a publisher like zenoh's FifoChannel, but a test
# whose only consumer is the publishing thread would hang: fail loudly instead
_FIFO_BLOCK_S = 2.0


def _intersects(a: zenoh.KeyExpr, b: zenoh.KeyExpr) -> bool:
    return bool(a.intersects(b))


@dataclass(eq=False)
class _Entry:
    """One declaration in an InMemoryNetwork."""

    owner: InMemoryBus
    key: zenoh.KeyExpr
    target: Any  # deliver callback, token marker or queryable answer


class InMemoryNetwork:
    """What several :class:`InMemoryBus` instances share, like one zenoh network.

    Delivery is synchronous, in the sender's thread. Key expressions are parsed
    and matched by zenoh itself (``zenoh.KeyExpr``), so wildcards behave alike.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.subscribers: list[_Entry] = []
        self.tokens: list[_Entry] = []
        self.watchers: list[_Entry] = []
        self.queryables: list[_Entry] = []

    def add(self, table: list[_Entry], entry: _Entry) -> Callable[[], None]:
        with self._lock:
            table.append(entry)

        def remove() -> None:
            with self._lock:
                if entry in table:
                    table.remove(entry)

        return remove

    def matching(self, table: list[_Entry], key: zenoh.KeyExpr) -> list[_Entry]:
        with self._lock:
            return [e for e in table if _intersects(e.key, key)]

    def drop(self, owner: InMemoryBus) -> list[_Entry]:
        """Remove every declaration of ``owner``; return its tokens."""
        with self._lock:
            tokens = [e for e in self.tokens if e.owner is owner]
            for table in (self.subscribers, self.tokens, self.watchers, self.queryables):
                table[:] = [e for e in table if e.owner is not owner]
        return tokens


class _MemoryPublisher:
    def __init__(self, bus: InMemoryBus, key: str) -> None:
        self._bus = bus
        self._key = key
        self._key_expr = zenoh.KeyExpr(key)  # parsed as zenoh would: bad keys fail here

    @property
    def matching(self) -> bool:
        return bool(self._bus.network.matching(self._bus.network.subscribers, self._key_expr))

    def put(self, data: bytes) -> None:
        self._bus._raw_put(self._key, data)

    def undeclare(self) -> None:
        pass


class _MemoryInbox:
    def __init__(self, maxlen: int, keep_latest: bool) -> None:
        self._maxlen = maxlen
        self._keep_latest = keep_latest
        self._items: collections.deque[tuple[str, bytes]] = collections.deque(
            maxlen=maxlen if keep_latest else None
        )
        self._changed = threading.Condition()
        self.dropped = 0
        self.remove: Callable[[], None] = lambda: None

    def push(self, key: str, data: bytes) -> None:
        with self._changed:
            if self._keep_latest and len(self._items) == self._maxlen:
                self.dropped += 1
            if not self._keep_latest and not self._changed.wait_for(
                lambda: len(self._items) < self._maxlen, timeout=_FIFO_BLOCK_S
            ):
                raise ClipFixError(
                    f"in-memory FIFO inbox on {key} stayed full for {_FIFO_BLOCK_S} s "
                    "(zenoh would block the sender here)"
                )
            self._items.append((key, data))  # a full ring drops its oldest
            self._changed.notify_all()

    def try_recv(self) -> tuple[str, bytes] | None:
        with self._changed:
            if not self._items:
                return None
            item = self._items.popleft()
            self._changed.notify_all()
            return item

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        with self._changed:
            if not self._changed.wait_for(lambda: bool(self._items), timeout=timeout_s):
                return None
            item = self._items.popleft()
            self._changed.notify_all()
            return item

    def undeclare(self) -> None:
        self.remove()


class InMemoryBus(_BusBase):
    """A bus for unit tests: same API and semantics as :class:`ZenohBus`, no network.

    Several instances built on one ``network`` see each other like processes on
    one zenoh network; each is its own "session" (closing it drops its tokens).

    Args:
        network: shared network; default: a private one.
        on_error: as for :class:`ZenohBus`.
    """

    def __init__(self, network: InMemoryNetwork | None = None, *, on_error: OnError | None = None) -> None:
        super().__init__(on_error)
        self.network = network or InMemoryNetwork()

    def _raw_publisher(self, key: str, *, express: bool, drop: bool) -> _RawPublisher:
        return _MemoryPublisher(self, key)

    def _raw_put(self, key: str, data: bytes) -> None:
        if self._closed:
            raise ClipFixError("bus is closed")
        for entry in self.network.matching(self.network.subscribers, zenoh.KeyExpr(key)):
            entry.target(key, data)

    def _raw_subscribe(
        self, key: str, deliver: Callable[[str, bytes], None], *, inline: bool = False
    ) -> Callable[[], None]:
        # Callbacks already run on the publisher's thread: inline changes nothing here.
        return self.network.add(self.network.subscribers, _Entry(self, zenoh.KeyExpr(key), deliver))

    def _raw_queue(self, key: str, maxlen: int, keep_latest: bool) -> _RawInbox:
        inbox = _MemoryInbox(maxlen, keep_latest)
        inbox.remove = self._raw_subscribe(key, inbox.push)
        return inbox

    def _raw_token(self, key: str) -> Callable[[], None]:
        key_expr = zenoh.KeyExpr(key)
        remove = self.network.add(self.network.tokens, _Entry(self, key_expr, None))
        self._notify_watchers(key_expr, alive=True)

        def undeclare() -> None:
            remove()
            self._notify_watchers(key_expr, alive=False)

        return undeclare

    def _notify_watchers(self, key: zenoh.KeyExpr, *, alive: bool) -> None:
        for entry in self.network.matching(self.network.watchers, key):
            entry.target(str(key), alive)

    def _raw_watch(
        self, key_expr: str, deliver: Callable[[str, bool], None], history: bool
    ) -> Callable[[], None]:
        watched = zenoh.KeyExpr(key_expr)
        remove = self.network.add(self.network.watchers, _Entry(self, watched, deliver))
        if history:
            for token in self.network.matching(self.network.tokens, watched):
                deliver(str(token.key), True)
        return remove

    def _raw_alive_now(self, key_expr: str, timeout_s: float) -> set[str]:
        tokens = self.network.matching(self.network.tokens, zenoh.KeyExpr(key_expr))
        return {str(token.key) for token in tokens}

    def _raw_serve(self, key: str, answer: _Answer) -> Callable[[], None]:
        return self.network.add(self.network.queryables, _Entry(self, zenoh.KeyExpr(key), answer))

    def _raw_query(self, key: str, payload: bytes | None, timeout_s: float) -> list[_Reply]:
        asked = zenoh.KeyExpr(key)
        out: list[_Reply] = []
        for entry in self.network.matching(self.network.queryables, asked):
            ok, data = entry.target(payload)
            reply_key = key if "*" in str(entry.key) else str(entry.key)
            out.append((ok, reply_key, data))
        return out

    def _raw_close(self) -> None:
        for token in self.network.drop(self):  # like a closed session: its tokens vanish
            self._notify_watchers(token.key, alive=False)
