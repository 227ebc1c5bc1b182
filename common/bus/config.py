"""The bus configuration: endpoints, mode, credentials, and the shared command-line flags."""

from __future__ import annotations

import argparse
import json
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import zenoh

from common.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"  # listen here by default: never on all interfaces

Mode = Literal["peer", "client"]

_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):([0-9]{1,5})")
_MODES = ("peer", "client")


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
