"""The bus API every process is typed against: :class:`Bus`, :class:`Publisher`, :class:`Inbox`."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Any, Protocol, Self, TypeVar, overload

from common.wire.messages import Message

M = TypeVar("M", bound=Message)
T = TypeVar("T")  # what an inbox holds: a message kind, or raw samples

OnError = Callable[[str, Exception], None]


class Declared(Protocol):
    """Something declared on the bus (subscription, token, queryable, watcher)."""

    def undeclare(self) -> None: ...


class Publisher(Protocol):
    """Sends messages on one key."""

    @property
    def key(self) -> str: ...

    @property
    def matching(self) -> bool:
        """True while at least one subscriber matches the key."""
        ...

    def put(self, msg: Message) -> None:
        """Encode and send ``msg``."""
        ...

    def undeclare(self) -> None: ...


class Inbox(Protocol[T]):
    """Pull-style subscription; undecodable payloads are skipped and counted."""

    def try_recv(self) -> T | None:
        """The next message, or None at once if there is none."""
        ...

    def drain(self) -> list[T]:
        """Every message waiting now, oldest first."""
        ...

    def recv(self, timeout_s: float) -> T | None:
        """The next message, waiting up to ``timeout_s`` [s]; None on timeout."""
        ...

    @property
    def dropped(self) -> int:
        """Samples dropped, oldest first, because the inbox was full (``keep_latest=True``)."""
        ...

    def undeclare(self) -> None: ...


class Bus(Protocol):
    """What a ClipFix process needs from the network."""

    @property
    def decode_errors(self) -> int:
        """Received payloads that failed to decode, over the bus's life."""
        ...

    @property
    def oversized(self) -> int:
        """Received payloads refused unread for their size (counted in ``decode_errors`` too)."""
        ...

    def publisher(self, key: str, *, express: bool = False, drop: bool = True) -> Publisher:
        """Declare a publisher on ``key``.

        ``drop=True`` (latest-value topics such as 1 kHz state): samples may be
        dropped under congestion. ``drop=False`` (commands, events): block and
        deliver reliably. ``express``: send at once instead of batching.
        """
        ...

    def put_raw(self, key: str, data: bytes) -> None:
        """Send bytes that are not (necessarily) a message: replay, tests."""
        ...

    @overload
    def subscribe(
        self, key: str, callback: Callable[[Message], None], *, inline: bool = False
    ) -> Declared: ...
    @overload
    def subscribe(
        self, key: str, callback: Callable[[M], None], *, expect: type[M], inline: bool = False
    ) -> Declared: ...
    def subscribe(
        self,
        key: str,
        callback: Callable[[Any], None],
        *,
        expect: type[Message] | None = None,
        inline: bool = False,
    ) -> Declared:
        """Call ``callback(msg)`` on the bus thread for each message on ``key``.

        With ``expect``, a message of another kind counts as a decode error.
        ``inline=True``: call it on the thread that read the message off the
        network, not on a Python thread it is handed to: one thread switch
        less a message, for a short callback on a 1 kHz stream. It must never
        block: the link's other messages wait for it.
        """
        ...

    @overload
    def queue(self, key: str, *, maxlen: int, keep_latest: bool) -> Inbox[Message]: ...
    @overload
    def queue(self, key: str, *, maxlen: int, keep_latest: bool, expect: type[M]) -> Inbox[M]: ...
    def queue(
        self, key: str, *, maxlen: int, keep_latest: bool, expect: type[Message] | None = None
    ) -> Inbox[Any]:
        """Buffer up to ``maxlen`` messages on ``key`` for pulling.

        ``keep_latest=True``: when full, the oldest is dropped and counted
        (``Inbox.dropped``); delivery never waits for the consumer.
        ``keep_latest=False``: when full, delivery blocks until the consumer pulls
        (zenoh FifoChannel) -- a slow consumer then stalls the whole session, and
        a flood on the key stalls every other key of the link: not for input
        from outside the process's control.
        """
        ...

    def queue_raw(self, key: str, *, maxlen: int, keep_latest: bool) -> Inbox[tuple[str, bytes]]:
        """:meth:`queue` of the payloads undecoded, as ``(sample_key, payload)``.

        For a reader that needs a field or two of many samples (a benchmark
        timing 1 kHz states): it parses what it reads, and checks it.
        """
        ...

    def subscribe_raw(
        self, key: str, callback: Callable[[str, bytes], None], *, inline: bool = False
    ) -> Declared:
        """Call ``callback(sample_key, payload)`` for every sample on ``key`` (recorders).

        ``inline=True`` as for :meth:`subscribe`: on the thread that read the sample, for a
        callback that only notes its arrival and must not wait behind a Python thread.
        """
        ...

    def declare_alive(self, key: str) -> Declared:
        """Declare a liveliness token; it disappears on undeclare or close (or a crash)."""
        ...

    def watch_alive(
        self, key_expr: str, callback: Callable[[str, bool], None], *, history: bool = True
    ) -> Declared:
        """Call ``callback(token_key, alive)`` as tokens matching ``key_expr`` come and go.

        ``history=True`` first reports the tokens already alive.
        """
        ...

    def alive_now(self, key_expr: str, timeout_s: float = 1.0) -> set[str]:
        """Keys of the tokens matching ``key_expr`` alive now (waits up to ``timeout_s``)."""
        ...

    def wait_alive(
        self, key_exprs: str | Iterable[str], timeout_s: float, *, until: Callable[[], bool] | None = None
    ) -> bool:
        """Wait until every key expression has a live token; False on timeout,
        or as soon as ``until()`` is true (e.g. a shutdown was requested)."""
        ...

    def serve(self, key: str, handler: Callable[[bytes | None], Message]) -> Declared:
        """Answer queries on ``key`` with ``encode(handler(query_payload))``.

        An exception in ``handler`` becomes an error reply (and a log entry).
        """
        ...

    @overload
    def query(self, key: str, payload: bytes | None = None, timeout_s: float = 1.0) -> list[Message]: ...
    @overload
    def query(
        self, key: str, payload: bytes | None = None, timeout_s: float = 1.0, *, expect: type[M]
    ) -> list[M]: ...
    def query(
        self,
        key: str,
        payload: bytes | None = None,
        timeout_s: float = 1.0,
        *,
        expect: type[Message] | None = None,
    ) -> list[Any]:
        """Query ``key`` and return the decoded replies that arrive within ``timeout_s``.

        Error replies and undecodable replies are left out, logged and handed to
        ``on_error`` (as :class:`QueryError` / :class:`MessageError`).
        """
        ...

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...
