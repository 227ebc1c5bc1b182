"""The message bus: a small :class:`Bus` protocol, its zenoh implementation and an in-memory twin.

Both implementations move the same bytes (``common.messages.encode``) and decode
them on the receiving side, so a unit test on :class:`InMemoryBus` exercises the
same schema checks as two processes on :class:`ZenohBus`.

Callbacks (``subscribe``, ``subscribe_raw``, ``watch_alive``, ``serve``) run on a
bus thread (a zenoh thread; the publisher's thread for the in-memory bus), never
raise into it, and must be thread-safe. A payload that fails to decode is counted
in ``bus.decode_errors``, handed to ``on_error(key, exc)`` and skipped; so is one
larger than its kind's cap (``common.messages.MAX_PAYLOAD_BYTES``), tested on its
length before msgpack or numpy read it. Inboxes that keep the latest messages
drop their oldest when full and count it (``Inbox.dropped``); they never block
the network thread that delivers.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import json
import logging
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, Literal, Protocol, Self, TypeVar, overload

import zenoh

from common.errors import ClipFixError, ConfigError, MessageError, QueryError
from common.messages import Message, decode, encode, max_payload_bytes
from common.throttle import ThrottledLog

logger = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"  # listen here by default: never on all interfaces

M = TypeVar("M", bound=Message)
T = TypeVar("T")  # what an inbox holds: a message kind, or raw samples

OnError = Callable[[str, Exception], None]
Mode = Literal["peer", "client"]

_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):([0-9]{1,5})")
_MODES = ("peer", "client")
# zenoh channels have no receive-with-timeout, so Inbox.recv polls try_recv
_POLL_S = 0.0005
_UNTIL_POLL_S = 0.05  # how often wait_alive asks its until() [s]
# the in-memory FIFO inbox blocks a publisher like zenoh's FifoChannel, but a test
# whose only consumer is the publishing thread would hang: fail loudly instead
_FIFO_BLOCK_S = 2.0


# --------------------------------------------------------------------------- configuration


# A client opens its session only once it is connected; it retries for this long before
# giving up (its router may still be starting, e.g. in another container) [s].
CLIENT_CONNECT_TIMEOUT_S = 30.0
_CONNECT_RETRY_MS = (50, 1000)  # a client's first and longest wait between connection attempts [ms]
REDACTED = "***"
# What a credentials file may hold: one zenoh user/password pair (transport.auth.usrpwd).
_CREDENTIAL_FIELDS = ("user", "password")
_USER = re.compile(r"[A-Za-z0-9_.-]{1,64}")


@dataclass(frozen=True)
class Credentials:
    """A zenoh user name and password (usrpwd authentication): a session's identity on the router.

    The password never appears in ``repr`` or in a logged configuration.

    Raises:
        ConfigError: an empty or malformed user, or a password that is not
            8 to 256 printable characters without white space.
    """

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.user, str) or not _USER.fullmatch(self.user):
            raise ConfigError("user", self.user, f"must match {_USER.pattern}")
        pw = self.password
        if (
            not isinstance(pw, str)
            or not 8 <= len(pw) <= 256
            or not pw.isprintable()
            or any(c.isspace() for c in pw)
        ):
            raise ConfigError("password", REDACTED, "must be 8 to 256 printable characters, no white space")

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> Credentials:
        """Read a credentials file: a JSON object ``{"user": ..., "password": ...}``.

        Like ssh with a private key, a file that its group or others may read or
        write is refused: the password in it is the process's identity.

        Raises:
            ConfigError: the file is missing, unreadable, open to others, or malformed.
        """
        name = "credentials"
        try:
            with open(path, "rb") as f:
                mode = os.fstat(f.fileno()).st_mode
                text = f.read(4096 + 1)
        except OSError as exc:
            raise ConfigError(name, str(path), f"must be a readable file ({exc.strerror})") from None
        if mode & 0o077:
            raise ConfigError(
                name, str(path), f"must be readable by its owner alone (mode {mode & 0o777:o}; chmod 600 it)"
            )
        if len(text) > 4096:
            raise ConfigError(name, str(path), "must be a small JSON object (over 4096 bytes)")
        try:
            doc = json.loads(text)
        except (ValueError, UnicodeDecodeError) as exc:
            raise ConfigError(name, str(path), f"must be JSON ({exc})") from None
        if not isinstance(doc, dict) or sorted(doc) != sorted(_CREDENTIAL_FIELDS):
            raise ConfigError(name, str(path), 'must be a JSON object {"user": ..., "password": ...}')
        try:
            return cls(doc["user"], doc["password"])
        except ConfigError as exc:
            raise ConfigError(name, str(path), f"holds a bad {exc.name}: {exc.valid}") from None

    def to_json(self) -> str:
        """The file's content (see :meth:`read`)."""
        return json.dumps({"user": self.user, "password": self.password})


@dataclass(frozen=True)
class BusConfig:
    """Where a bus session connects and listens, and as whom.

    Attributes:
        connect: endpoints to connect to, e.g. ``("tcp/127.0.0.1:7447",)``.
        listen: endpoints to listen on; empty = an ephemeral loopback port.
        mode: "peer" (routes with others) or "client" (needs a peer/router to connect to).
        multicast_scouting: discover peers by UDP multicast (off: endpoints are explicit).
        credentials: the user/password this session authenticates with
            (a router with access control, ``clipfix-router``); None: none.
        connect_timeout_s: how long a client retries to connect before its
            session fails to open [s] (peers connect in the background).
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: Mode = "peer"
    multicast_scouting: bool = False
    credentials: Credentials | None = None
    connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S

    def __post_init__(self) -> None:
        for name in ("connect", "listen"):
            endpoints = getattr(self, name)
            if isinstance(endpoints, str) or not isinstance(endpoints, Iterable):
                raise ConfigError(name, endpoints, "must be a sequence of endpoints")
            endpoints = tuple(endpoints)
            object.__setattr__(self, name, endpoints)  # accept lists, store tuples
            for endpoint in endpoints:
                _check_endpoint(name, endpoint)
        if self.mode not in _MODES:
            raise ConfigError("mode", self.mode, f"must be one of {_MODES}")
        if self.mode == "client" and not self.connect:
            raise ConfigError("connect", self.connect, "a client needs an endpoint to connect to")
        if self.mode == "client" and self.listen:
            raise ConfigError("listen", self.listen, "a client does not listen; use mode='peer'")
        if type(self.multicast_scouting) is not bool:
            raise ConfigError("multicast_scouting", self.multicast_scouting, "must be a bool")
        if self.credentials is not None and not isinstance(self.credentials, Credentials):
            raise ConfigError("credentials", self.credentials, "must be Credentials or None")
        t = self.connect_timeout_s
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0 < t < 86_400:
            raise ConfigError("connect_timeout_s", t, "must be > 0 and < 86400 s")

    def to_json5(self, *, secrets: bool = False) -> str:
        """The zenoh configuration as JSON5 text (log it at start: the password shows as ``***``).

        Args:
            secrets: put the password in (for zenoh only; never log that text).
        """
        config: dict[str, Any] = {
            "mode": self.mode,
            "connect": {"endpoints": list(self.connect)},
            "scouting": {"multicast": {"enabled": self.multicast_scouting}},
            # gossip scouting stays on (zenoh default): peers that only know the hub
            # endpoint still find each other
        }
        if self.mode == "peer":
            config["listen"] = {"endpoints": list(self.listen or (LOOPBACK_ANY_PORT,))}
        else:
            # zenoh's client default is one attempt: a router still starting would fail it
            first_ms, longest_ms = _CONNECT_RETRY_MS
            config["connect"].update(
                timeout_ms=int(self.connect_timeout_s * 1000),
                retry={"period_init_ms": first_ms, "period_max_ms": longest_ms, "period_increase_factor": 2},
            )
        if self.credentials is not None:
            password = self.credentials.password if secrets else REDACTED
            config["transport"] = {"auth": {"usrpwd": {"user": self.credentials.user, "password": password}}}
        return json.dumps(config)

    def to_zenoh_config(self) -> zenoh.Config:
        """The configuration for ``zenoh.open``."""
        return zenoh.Config.from_json5(self.to_json5(secrets=True))

    @classmethod
    def from_args(cls, ns: argparse.Namespace) -> BusConfig:
        """Build from flags added by :func:`add_bus_arguments`.

        A client does not listen: in client mode the parser's default listen
        endpoints (the sim's) are left out; ones given on the command line are not.

        Raises:
            ConfigError: a bad endpoint or mode, or an unusable ``--credentials`` file.
        """
        listen = ns.bus_listen
        if ns.bus_mode == "client" and listen is getattr(ns, "bus_default_listen", None):
            listen = ()
        return cls(
            connect=tuple(ns.bus_connect),
            listen=tuple(listen),
            mode=ns.bus_mode,
            multicast_scouting=ns.bus_scout,
            credentials=Credentials.read(ns.bus_credentials) if ns.bus_credentials else None,
        )


def _check_endpoint(name: str, endpoint: object) -> None:
    match = _ENDPOINT.fullmatch(endpoint) if isinstance(endpoint, str) else None
    if match is None or int(match.group(2)) > 65535:
        raise ConfigError(name, endpoint, "must look like proto/host:port, e.g. tcp/127.0.0.1:7447")


class _AppendReplacingDefault(argparse.Action):
    """``action="append"`` whose first use replaces the default instead of extending it."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        current = getattr(namespace, self.dest)
        if current is self.default:
            current = ()
        setattr(namespace, self.dest, (*current, values))


def add_bus_arguments(
    parser: argparse.ArgumentParser,
    *,
    default_listen: tuple[str, ...] = (),
    default_connect: tuple[str, ...] = (DEFAULT_ENDPOINT,),
) -> None:
    """Add ``--connect``, ``--listen`` (both repeatable), ``--mode``, ``--credentials`` and ``--scout``.

    Read them back with :meth:`BusConfig.from_args`.
    """
    group = parser.add_argument_group("bus (zenoh)")
    listen = tuple(default_listen)
    # the very tuple --listen defaults to, so from_args can tell it from a given one
    parser.set_defaults(bus_default_listen=listen)
    group.add_argument(
        "--connect",
        dest="bus_connect",
        metavar="ENDPOINT",
        action=_AppendReplacingDefault,
        default=tuple(default_connect),
        help=f"endpoint to connect to, repeatable (default: {' '.join(default_connect) or 'none'})",
    )
    group.add_argument(
        "--listen",
        dest="bus_listen",
        metavar="ENDPOINT",
        action=_AppendReplacingDefault,
        default=listen,
        help=f"endpoint to listen on, repeatable (default: {' '.join(default_listen) or LOOPBACK_ANY_PORT})",
    )
    group.add_argument(
        "--mode",
        dest="bus_mode",
        choices=_MODES,
        default="peer",
        help="peer (default: the sim listens, the others connect to it) or client (every process "
        "connects to a router, clipfix-router; a client does not listen)",
    )
    group.add_argument(
        "--credentials",
        dest="bus_credentials",
        metavar="FILE",
        default=None,
        help='authenticate to the router with the user/password in FILE (JSON {"user", "password"}, '
        "mode 600; clipfix-router credentials writes them)",
    )
    group.add_argument(
        "--scout",
        dest="bus_scout",
        action="store_true",
        help="enable UDP multicast scouting (off: only explicit endpoints)",
    )


# --------------------------------------------------------------------------- protocol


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


# --------------------------------------------------------------------------- shared machinery
# Each implementation provides byte-level primitives (_raw_*); _BusBase turns them
# into the typed API above, with one copy of the decode/error/callback policy.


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


class _BusBase:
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

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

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


# --------------------------------------------------------------------------- zenoh


class _ZenohPublisher:
    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._pub = publisher

    @property
    def matching(self) -> bool:
        # the stub says bool, but 1.10 returns a MatchingStatus object, always truthy
        status: Any = self._pub.matching_status
        return bool(status.matching)

    def put(self, data: bytes) -> None:
        self._pub.put(data)

    def undeclare(self) -> None:
        self._pub.undeclare()


class _ZenohInbox:
    """A zenoh FifoChannel (``keep_latest=False``): it blocks its sender when full, drops nothing."""

    dropped = 0

    def __init__(self, subscriber: Any) -> None:
        self._sub = subscriber

    def try_recv(self) -> tuple[str, bytes] | None:
        while (sample := self._sub.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.PUT:
                return str(sample.key_expr), sample.payload.to_bytes()
        return None

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        deadline = time.monotonic() + timeout_s
        while (sample := self.try_recv()) is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            time.sleep(min(_POLL_S, remaining))
        return sample

    def undeclare(self) -> None:
        self._sub.undeclare()


def _guarded(function: Callable[..., None], *args: Any) -> None:
    """Run a zenoh callback body; an exception is logged, never raised into zenoh."""
    try:
        function(*args)
    except Exception:
        logger.exception("zenoh callback failed")


class ZenohBus(_BusBase):
    """The real bus: one zenoh session. Use as a context manager so it is closed
    (a session with callback subscribers that is never closed hangs interpreter exit).

    Args:
        config: endpoints and mode.
        on_error: ``on_error(key, exc)`` for undecodable payloads and error
            replies; default logs a warning (rate-limited).
    """

    def __init__(self, config: BusConfig, *, on_error: OnError | None = None) -> None:
        super().__init__(on_error)
        self.config = config
        try:
            self._session = zenoh.open(config.to_zenoh_config())
        except zenoh.ZError as exc:  # e.g. no router there, or it refused the credentials
            who = f" as {config.credentials.user}" if config.credentials is not None else ""
            raise ClipFixError(
                f"could not open a zenoh {config.mode} session to {', '.join(config.connect) or 'nobody'}"
                f"{who}: {exc}"
            ) from exc
        logger.debug("zenoh session %s open: %s", self._session.zid(), config.to_json5())

    def _raw_publisher(self, key: str, *, express: bool, drop: bool) -> _RawPublisher:
        publisher = self._session.declare_publisher(
            key,
            express=express,
            congestion_control=zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.BEST_EFFORT if drop else zenoh.Reliability.RELIABLE,
        )
        return _ZenohPublisher(publisher)

    def _raw_put(self, key: str, data: bytes) -> None:
        self._session.put(key, data)

    def _raw_subscribe(
        self, key: str, deliver: Callable[[str, bytes], None], *, inline: bool = False
    ) -> Callable[[], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                _guarded(deliver, str(sample.key_expr), sample.payload.to_bytes())

        handler: Any = on_sample
        if inline:
            # zenoh-python's unstable indirect=False: the network thread runs the callback.
            # Measured, sim + estimator + a reader: the estimator's callback 0.41-0.42 ms
            # after the sim's tick ended instead of 0.47-0.50 (p50), p99 1.4-2.0 vs 2.4-2.5.
            try:
                handler = zenoh.handlers.Callback(on_sample, indirect=False)
            except TypeError:  # a zenoh without it: the callback runs on its own thread
                logger.info("this zenoh has no inline callbacks; %s is handed to a Python thread", key)
        return self._session.declare_subscriber(key, handler).undeclare

    def _raw_queue(self, key: str, maxlen: int, keep_latest: bool) -> _RawInbox:
        if not keep_latest:
            return _ZenohInbox(self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(maxlen)))
        # Our own ring, not zenoh's RingChannel: it counts what it drops. Filled on the
        # network thread (an append), so nothing waits on a Python thread either.
        ring = _Ring(maxlen)
        ring.remove = self._raw_subscribe(key, ring.push, inline=True)
        return ring

    def _raw_token(self, key: str) -> Callable[[], None]:
        return self._session.liveliness().declare_token(key).undeclare

    def _raw_watch(
        self, key_expr: str, deliver: Callable[[str, bool], None], history: bool
    ) -> Callable[[], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            _guarded(deliver, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        liveliness = self._session.liveliness()
        return liveliness.declare_subscriber(key_expr, on_sample, history=history).undeclare

    def _raw_alive_now(self, key_expr: str, timeout_s: float) -> set[str]:
        replies = self._session.liveliness().get(key_expr, timeout=timeout_s)
        return {str(reply.ok.key_expr) for reply in replies if reply.ok is not None}

    def _raw_serve(self, key: str, answer: _Answer) -> Callable[[], None]:
        concrete = "*" not in key

        def reply(query: zenoh.Query) -> None:
            # Leaving the with-block finalizes the query, so the querier stops waiting
            # now. Left to garbage collection, a log record that keeps the handler's
            # traceback (and so this frame) alive would hold it to the query timeout.
            with query:
                payload = query.payload.to_bytes() if query.payload is not None else None
                ok, data = answer(payload)
                if ok:
                    query.reply(key if concrete else query.key_expr, data)
                else:
                    query.reply_err(data)

        def on_query(query: zenoh.Query) -> None:
            _guarded(reply, query)

        return self._session.declare_queryable(key, on_query).undeclare

    def _raw_query(self, key: str, payload: bytes | None, timeout_s: float) -> list[_Reply]:
        out: list[_Reply] = []
        for reply in self._session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                out.append((True, str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
            elif reply.err is not None:
                out.append((False, key, reply.err.payload.to_bytes()))
        return out

    def _raw_close(self) -> None:
        self._session.close()


# zenoh names the worker threads of its transmit runtime "tx-0", "tx-1", ...
ZENOH_SENDER_PREFIX = "tx-"


class SenderThreads:
    """This process's zenoh sender threads, kept from preempting its 1 kHz loop.

    A ``put`` wakes zenoh's sender thread (``tx-N``), and under Linux's
    scheduler the woken thread preempts the loop at once: several switches a
    tick for each subscriber of the 1 kHz state, each a cost on a virtual
    machine. Under ``SCHED_BATCH`` (no privileges needed) the sender is not
    woken into the loop's tick: it writes when the loop sleeps or yields, and
    still gets its fair share of the CPU if the loop does not.

    zenoh starts its threads with the first link, so :meth:`update` looks
    again (cheaply: only when its threads changed). Where Linux
    scheduling policies are not available it does nothing.
    """

    def __init__(self, prefix: str = ZENOH_SENDER_PREFIX) -> None:
        self.prefix = prefix
        self.deferred: set[int] = set()  # thread ids set to SCHED_BATCH
        self._seen: frozenset[str] = frozenset()
        self._tasks = f"/proc/{os.getpid()}/task"
        self._batch: int | None = getattr(os, "SCHED_BATCH", None)

    def update(self) -> int:
        """Put new sender threads under ``SCHED_BATCH``; returns how many were changed."""
        if self._batch is None:
            return 0
        try:
            tids = frozenset(os.listdir(self._tasks))
        except OSError:
            return 0
        if tids == self._seen:
            return 0
        self._seen = tids
        changed = 0
        for tid in map(int, tids):
            if tid in self.deferred or not self._is_sender(tid):
                continue
            try:
                os.sched_setscheduler(tid, self._batch, os.sched_param(0))
            except OSError as exc:  # gone meanwhile, or refused: keep running as before
                logger.debug("could not defer thread %d: %s", tid, exc)
                continue
            self.deferred.add(tid)
            changed += 1
        return changed

    def _is_sender(self, tid: int) -> bool:
        try:
            with open(f"{self._tasks}/{tid}/comm") as f:
                return f.read().startswith(self.prefix)
        except OSError:
            return False


# --------------------------------------------------------------------------- in-memory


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


# --------------------------------------------------------------------------- shutdown


# Set by ``services.processes.spawn`` to the spawner's pid: the child asks the
# kernel for SIGTERM when that parent dies, however it dies (SIGKILL included).
PARENT_PID_ENV = "CLIPFIX_PARENT_PID"
PR_SET_PDEATHSIG = 1


class Shutdown:
    """Turns SIGINT/SIGTERM into a flag a process loop polls.

    ``while not shutdown.requested: ...`` then leave ``with bus:`` cleanly. A second
    signal of the same kind falls through to the previous handler (a second
    Ctrl-C raises KeyboardInterrupt). Handlers are installed only from the main
    thread (Python allows no other); elsewhere only :meth:`request` sets the flag.

    A process started by ``services.processes.spawn`` also stops when its
    spawner dies without stopping it (a launcher killed with SIGKILL): Linux
    sends it SIGTERM then (``PR_SET_PDEATHSIG``); if the spawner is gone
    already, shutdown is requested at once.
    """

    def __init__(self, signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)):
        self._event = threading.Event()
        self._previous: dict[signal.Signals, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in signals:
                self._previous[signum] = signal.signal(signum, self._on_signal)
            if signal.SIGTERM in signals:
                self._follow_parent()

    def _follow_parent(self) -> None:
        parent = os.environ.pop(PARENT_PID_ENV, "")  # popped: not for this process's own children
        if not parent.isdigit():
            return
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
                return
        except (OSError, AttributeError):  # not Linux: the spawner's own cleanup still applies
            return
        if os.getppid() != int(parent):  # it died before the request took hold
            logger.info("the process that started this one (pid %s) is gone: shutting down", parent)
            self._event.set()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._event.is_set():
            self.restore()
            signal.raise_signal(signum)
            return
        logger.info("received %s: shutting down", signal.Signals(signum).name)
        self._event.set()

    @property
    def requested(self) -> bool:
        """True once a signal arrived or :meth:`request` was called."""
        return self._event.is_set()

    def request(self) -> None:
        """Ask for shutdown without a signal (e.g. from a supervisor command)."""
        self._event.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` [s] for a shutdown request; True if requested."""
        return self._event.wait(timeout)

    def restore(self) -> None:
        """Put the previous signal handlers back; idempotent."""
        previous, self._previous = self._previous, {}
        for signum, handler in previous.items():
            if handler is not None:  # None: installed outside Python, cannot be restored
                signal.signal(signum, handler)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.restore()


if TYPE_CHECKING:  # both implementations must satisfy the protocol

    def _implements_bus(zenoh_bus: ZenohBus, memory_bus: InMemoryBus) -> tuple[Bus, Bus]:
        return zenoh_bus, memory_bus
