"""The shared machinery of both buses: the typed :class:`~common.bus.api.Bus` API over byte primitives.

Each implementation provides byte-level primitives (``_raw_*``); :class:`_BusBase`
turns them into the typed API, with one copy of the decode/error/callback policy.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol, overload

from common.bus.api import Declared, Inbox, M, OnError, Publisher
from common.closable import Closable
from common.errors import ClipFixError, ConfigError, MessageError, QueryError
from common.throttle import ThrottledLog
from common.wire.messages import Message, decode, encode, max_payload_bytes

logger = logging.getLogger(__name__)

_UNTIL_POLL_S = 0.05  # how often wait_alive asks its until() [s]


class _RawPublisher(Protocol):
    @property
    def matching(self) -> bool: ...
    def put(self, data: bytes) -> None: ...
    def undeclare(self) -> None: ...


class _RawInbox(Protocol):
    @property
    def dropped(self) -> int: ...
    def try_recv(self) -> tuple[str, bytes] | None: ...
    def recv(self, timeout_s: float) -> tuple[str, bytes] | None: ...
    def undeclare(self) -> None: ...


class _Ring:
    """A bounded, thread-safe queue of raw samples that drops its oldest when full, and counts it.

    ``push`` runs on the delivering (network) thread and never waits; a
    consumer pulls with ``try_recv`` or waits with ``recv``.
    """

    def __init__(self, maxlen: int) -> None:
        self._items: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=maxlen)
        self._changed = threading.Condition()
        self.dropped = 0
        self.remove: Callable[[], None] = lambda: None

    def push(self, key: str, data: bytes) -> None:
        with self._changed:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1  # the deque drops the oldest on append
            self._items.append((key, data))
            self._changed.notify()

    def try_recv(self) -> tuple[str, bytes] | None:
        with self._changed:
            return self._items.popleft() if self._items else None

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        with self._changed:
            if not self._changed.wait_for(lambda: bool(self._items), timeout=timeout_s):
                return None
            return self._items.popleft()

    def undeclare(self) -> None:
        self.remove()


# a reply: (True, key, payload) or (False, key, error text)
_Reply = tuple[bool, str, bytes]
# what a queryable answers: (True, encoded message) or (False, error text)
_Answer = Callable[[bytes | None], tuple[bool, bytes]]


class _Handle:
    """Idempotent undeclare that also forgets the entity in its bus."""

    def __init__(self, bus: _BusBase, undeclare: Callable[[], None]) -> None:
        self._bus = bus
        self._undeclare: Callable[[], None] | None = undeclare
        bus._handles.add(self)

    def undeclare(self) -> None:
        undeclare, self._undeclare = self._undeclare, None
        if undeclare is not None:
            self._bus._handles.discard(self)
            undeclare()


class _EncodingPublisher:
    def __init__(self, bus: _BusBase, key: str, raw: _RawPublisher) -> None:
        self._bus = bus
        self._key = key
        self._raw = raw
        self._handle = _Handle(bus, raw.undeclare)

    @property
    def key(self) -> str:
        return self._key

    @property
    def matching(self) -> bool:
        return self._raw.matching

    def put(self, msg: Message) -> None:
        if self._bus._closed:
            raise ClipFixError(f"bus is closed; cannot publish on {self._key}")
        self._raw.put(encode(msg))

    def undeclare(self) -> None:
        self._handle.undeclare()


class _DecodingInbox:
    def __init__(self, bus: _BusBase, raw: _RawInbox, expect: type[Message] | None) -> None:
        self._bus = bus
        self._raw = raw
        self._expect = expect
        self._handle = _Handle(bus, raw.undeclare)

    @property
    def dropped(self) -> int:
        return self._raw.dropped

    def try_recv(self) -> Message | None:
        while (sample := self._raw.try_recv()) is not None:
            msg = self._bus._decode(*sample, self._expect)
            if msg is not None:
                return msg
        return None

    def drain(self) -> list[Message]:
        out = []
        while (msg := self.try_recv()) is not None:
            out.append(msg)
        return out

    def recv(self, timeout_s: float) -> Message | None:
        deadline = time.monotonic() + timeout_s
        while (sample := self._raw.recv(max(0.0, deadline - time.monotonic()))) is not None:
            msg = self._bus._decode(*sample, self._expect)
            if msg is not None:
                return msg
        return None

    def undeclare(self) -> None:
        self._handle.undeclare()


class _PlainInbox:
    """A raw inbox with the :class:`Inbox` API: samples as ``(key, payload)``."""

    def __init__(self, bus: _BusBase, raw: _RawInbox) -> None:
        self._raw = raw
        self._handle = _Handle(bus, raw.undeclare)

    @property
    def dropped(self) -> int:
        return self._raw.dropped

    def try_recv(self) -> tuple[str, bytes] | None:
        return self._raw.try_recv()

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        while (sample := self._raw.try_recv()) is not None:
            out.append(sample)
        return out

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        return self._raw.recv(timeout_s)

    def undeclare(self) -> None:
        self._handle.undeclare()


class _BusBase(Closable):
    """The typed :class:`Bus` API over an implementation's byte-level primitives."""

    def __init__(self, on_error: OnError | None) -> None:
        self._on_error = on_error or self._log_error
        self._lock = threading.Lock()
        self._decode_errors = 0
        self._oversized = 0
        self._callback_errors = 0
        self._logged_errors: collections.Counter[str] = collections.Counter()
        # A callback that fails on every 1 kHz sample must not write a traceback each time,
        # nor a flood of bad payloads a line each: throttled by key.
        self._callback_log = ThrottledLog(logger)
        self._error_log = ThrottledLog(logger)
        self._handles: set[_Handle] = set()
        self._closed = False

    # -- primitives each implementation provides
    def _raw_publisher(self, key: str, *, express: bool, drop: bool) -> _RawPublisher:
        raise NotImplementedError

    def _raw_put(self, key: str, data: bytes) -> None:
        raise NotImplementedError

    def _raw_subscribe(
        self, key: str, deliver: Callable[[str, bytes], None], *, inline: bool = False
    ) -> Callable[[], None]:
        raise NotImplementedError

    def _raw_queue(self, key: str, maxlen: int, keep_latest: bool) -> _RawInbox:
        raise NotImplementedError

    def _raw_token(self, key: str) -> Callable[[], None]:
        raise NotImplementedError

    def _raw_watch(
        self, key_expr: str, deliver: Callable[[str, bool], None], history: bool
    ) -> Callable[[], None]:
        raise NotImplementedError

    def _raw_alive_now(self, key_expr: str, timeout_s: float) -> set[str]:
        raise NotImplementedError

    def _raw_serve(self, key: str, answer: _Answer) -> Callable[[], None]:
        raise NotImplementedError

    def _raw_query(self, key: str, payload: bytes | None, timeout_s: float) -> list[_Reply]:
        raise NotImplementedError

    def _raw_close(self) -> None:
        raise NotImplementedError

    # -- counters
    @property
    def decode_errors(self) -> int:
        """Received payloads that failed to decode, over the bus's life."""
        return self._decode_errors

    @property
    def oversized(self) -> int:
        """Received payloads refused unread for their size (counted in ``decode_errors`` too)."""
        return self._oversized

    @property
    def callback_errors(self) -> int:
        """Exceptions raised by user callbacks (logged, not propagated)."""
        return self._callback_errors

    # -- typed API
    def publisher(self, key: str, *, express: bool = False, drop: bool = True) -> Publisher:
        self._check_open()
        return _EncodingPublisher(self, key, self._raw_publisher(key, express=express, drop=drop))

    def put_raw(self, key: str, data: bytes) -> None:
        self._check_open()
        self._raw_put(key, data)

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
        def deliver(sample_key: str, data: bytes) -> None:
            msg = self._decode(sample_key, data, expect)
            if msg is not None:
                self._call(sample_key, callback, msg)

        self._check_open()
        return _Handle(self, self._raw_subscribe(key, deliver, inline=inline))

    @overload
    def queue(self, key: str, *, maxlen: int, keep_latest: bool) -> Inbox[Message]: ...
    @overload
    def queue(self, key: str, *, maxlen: int, keep_latest: bool, expect: type[M]) -> Inbox[M]: ...
    def queue(
        self, key: str, *, maxlen: int, keep_latest: bool, expect: type[Message] | None = None
    ) -> Inbox[Any]:
        return _DecodingInbox(self, self._open_queue(key, maxlen, keep_latest), expect)

    def queue_raw(self, key: str, *, maxlen: int, keep_latest: bool) -> Inbox[tuple[str, bytes]]:
        return _PlainInbox(self, self._open_queue(key, maxlen, keep_latest))

    def _open_queue(self, key: str, maxlen: int, keep_latest: bool) -> _RawInbox:
        if type(maxlen) is not int or maxlen < 1:
            raise ConfigError("maxlen", maxlen, "must be an int >= 1")
        self._check_open()
        return self._raw_queue(key, maxlen, keep_latest)

    def subscribe_raw(
        self, key: str, callback: Callable[[str, bytes], None], *, inline: bool = False
    ) -> Declared:
        def deliver(sample_key: str, data: bytes) -> None:
            self._call(sample_key, callback, sample_key, data)

        self._check_open()
        return _Handle(self, self._raw_subscribe(key, deliver, inline=inline))

    def declare_alive(self, key: str) -> Declared:
        self._check_open()
        return _Handle(self, self._raw_token(key))

    def watch_alive(
        self, key_expr: str, callback: Callable[[str, bool], None], *, history: bool = True
    ) -> Declared:
        def deliver(token_key: str, alive: bool) -> None:
            self._call(token_key, callback, token_key, alive)

        self._check_open()
        return _Handle(self, self._raw_watch(key_expr, deliver, history))

    def alive_now(self, key_expr: str, timeout_s: float = 1.0) -> set[str]:
        self._check_open()
        return self._raw_alive_now(key_expr, timeout_s)

    def wait_alive(
        self, key_exprs: str | Iterable[str], timeout_s: float, *, until: Callable[[], bool] | None = None
    ) -> bool:
        exprs = [key_exprs] if isinstance(key_exprs, str) else list(key_exprs)
        alive: list[set[str]] = [set() for _ in exprs]
        changed = threading.Condition()

        def tracker(i: int) -> Callable[[str, bool], None]:
            def track(token_key: str, is_alive: bool) -> None:
                with changed:
                    if is_alive:
                        alive[i].add(token_key)
                    else:
                        alive[i].discard(token_key)
                    changed.notify_all()

            return track

        watchers = [self.watch_alive(e, tracker(i), history=True) for i, e in enumerate(exprs)]
        deadline = time.monotonic() + timeout_s
        try:
            with changed:
                while not all(alive):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or (until is not None and until()):
                        return False
                    changed.wait(remaining if until is None else min(remaining, _UNTIL_POLL_S))
                return True
        finally:
            for watcher in watchers:
                watcher.undeclare()

    def serve(self, key: str, handler: Callable[[bytes | None], Message]) -> Declared:
        def answer(payload: bytes | None) -> tuple[bool, bytes]:
            try:
                return True, encode(handler(payload))
            except Exception as exc:  # a queryable must answer, never crash the bus thread
                logger.exception("queryable %s failed", key)
                return False, f"{type(exc).__name__}: {exc}".encode()

        self._check_open()
        return _Handle(self, self._raw_serve(key, answer))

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
        self._check_open()
        out = []
        for ok, reply_key, data in self._raw_query(key, payload, timeout_s):
            if not ok:
                self._report(reply_key, QueryError(key, data.decode("utf-8", "replace")))
            elif (msg := self._decode(reply_key, data, expect)) is not None:
                out.append(msg)
        return out

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._handles.clear()  # the session drops them all
        self._raw_close()

    # -- policy
    def _check_open(self) -> None:
        if self._closed:
            raise ClipFixError("bus is closed")

    def _decode(self, key: str, data: bytes, expect: type[Message] | None) -> Message | None:
        try:
            cap = max_payload_bytes(expect)
            if len(data) > cap:  # before msgpack or numpy read a byte of it
                with self._lock:
                    self._oversized += 1
                kind = expect.KIND if expect is not None else "message"
                raise MessageError(kind, "payload", f"{len(data)} bytes, over the {cap}-byte cap")
            return decode(data, expect) if expect is not None else decode(data)
        except MessageError as exc:
            with self._lock:
                self._decode_errors += 1
            self._report(key, exc)
            return None

    def _report(self, key: str, exc: Exception) -> None:
        try:
            self._on_error(key, exc)
        except Exception:
            logger.exception("on_error hook failed for %s", key)

    def _log_error(self, key: str, exc: Exception) -> None:
        # a broken sender at 1 kHz must not flood the log: throttled by key
        with self._lock:
            self._logged_errors[key] += 1
            count = self._logged_errors[key]
        self._error_log.warning(key, "%s: %s (%d so far on this key)", key, exc, count)

    def _call(self, key: str, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:  # never raise into the bus thread
            with self._lock:
                self._callback_errors += 1
                count = self._callback_errors
            self._callback_log.exception(key, "callback for %s failed (%d so far on the bus)", key, count)
