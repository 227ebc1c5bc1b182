"""The real bus: :class:`ZenohBus`, one zenoh session."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import zenoh

from common.bus.api import OnError
from common.bus.base import _Answer, _BusBase, _RawInbox, _RawPublisher, _Reply, _Ring
from common.bus.config import BusConfig
from common.errors import ClipFixError

logger = logging.getLogger(__name__)

# zenoh channels have no receive-with-timeout, so Inbox.recv polls try_recv
_POLL_S = 0.0005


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
            # zenoh-python's unstable indirect=False: the network thread runs the callback,
            # which saves a thread switch per sample (docs/performance.md).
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
