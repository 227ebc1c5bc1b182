"""The message bus: a small :class:`Bus` protocol, its zenoh implementation and an in-memory twin.

Both implementations move the same bytes (``common.wire.messages.encode``) and decode
them on the receiving side, so a unit test on :class:`InMemoryBus` exercises the
same schema checks as two processes on :class:`ZenohBus`.

Callbacks (``subscribe``, ``subscribe_raw``, ``watch_alive``, ``serve``) run on a
bus thread (a zenoh thread; the publisher's thread for the in-memory bus), never
raise into it, and must be thread-safe. A payload that fails to decode is counted
in ``bus.decode_errors``, handed to ``on_error(key, exc)`` and skipped; so is one
larger than its kind's cap (``common.wire.messages.MAX_PAYLOAD_BYTES``), tested on its
length before msgpack or numpy read it. Inboxes that keep the latest messages
drop their oldest when full and count it (``Inbox.dropped``); they never block
the network thread that delivers.

One module per concern:

- ``config``: :class:`BusConfig`, :class:`Credentials` and the shared ``--connect``/``--listen`` flags;
- ``api``: the :class:`Bus`, :class:`Publisher`, :class:`Inbox` and :class:`Declared` protocols;
- ``base``: the typed API over each implementation's byte primitives, shared by both;
- ``zenoh_bus``: :class:`ZenohBus`; ``memory_bus``: :class:`InMemoryNetwork`, :class:`InMemoryBus`;
- ``tuning``: :class:`SenderThreads`, the OS scheduling of zenoh's sender threads;
- ``shutdown``: :class:`Shutdown`, signals and the spawner's death.
"""

from typing import TYPE_CHECKING

from common.bus.api import Bus, Declared, Inbox, OnError, Publisher
from common.bus.config import (
    CLIENT_CONNECT_TIMEOUT_S,
    DEFAULT_ENDPOINT,
    LOOPBACK_ANY_PORT,
    REDACTED,
    BusConfig,
    Credentials,
    Mode,
    add_bus_arguments,
)
from common.bus.memory_bus import InMemoryBus, InMemoryNetwork
from common.bus.shutdown import PARENT_PID_ENV, PR_SET_PDEATHSIG, Shutdown
from common.bus.tuning import ZENOH_SENDER_PREFIX, SenderThreads
from common.bus.zenoh_bus import ZenohBus

__all__ = [
    "CLIENT_CONNECT_TIMEOUT_S",
    "DEFAULT_ENDPOINT",
    "LOOPBACK_ANY_PORT",
    "PARENT_PID_ENV",
    "PR_SET_PDEATHSIG",
    "REDACTED",
    "ZENOH_SENDER_PREFIX",
    "Bus",
    "BusConfig",
    "Credentials",
    "Declared",
    "InMemoryBus",
    "InMemoryNetwork",
    "Inbox",
    "Mode",
    "OnError",
    "Publisher",
    "SenderThreads",
    "Shutdown",
    "ZenohBus",
    "add_bus_arguments",
]

if TYPE_CHECKING:  # both implementations must satisfy the protocol

    def _implements_bus(zenoh_bus: ZenohBus, memory_bus: InMemoryBus) -> tuple[Bus, Bus]:
        return zenoh_bus, memory_bus
