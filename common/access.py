"""Who may do what on a cell's bus: the identities, zenoh's access-control rules, their credentials.

The rules are zenoh's own (``access_control`` in a zenoh configuration),
enforced by the router (``clipfix-router``) that every process of a secure
cell connects to as a client. Each process authenticates with a user name and
password (zenoh's ``usrpwd``); the user name is its identity, and the ACL's
subjects are those user names. Nothing here checks a message in Python.

What each identity may send (ingress at the router; default: deny):

==========  ==================================================================
identity    put                                        liveliness token
==========  ==================================================================
sim         ``arm/*/state``, ``sim/**``                ``alive/sim/*``
estimator   ``estimator/**``                           ``alive/estimator/*``
supervisor  ``arm/*/{command,gripper,renew}``,         ``alive/commander/*``,
            ``supervisor/{context,status}``,           ``alive/clock/supervisor``
            ``clock/supervisor``
vision      ``vision/shape``, ``clock/vision``         ``alive/vision/*``, ``alive/clock/vision``
recorder    nothing                                    ``alive/recorder/*``
view        nothing (the launcher, benchmarks, a user's status query)
==========  ==================================================================

Besides, every identity may subscribe to the cell's keys, watch and ask for
its liveliness tokens, and ask ``supervisor/query/status``; only the
supervisor may declare queryables (and reply) under ``supervisor/query/*`` and
ask ``supervisor/query/abort``. Everything the router forwards to a process
(egress) within the cell's keys is allowed: what matters is who may write.

Interfaces are deliberately not a subject: zenoh names a link's interface
after the interface that holds its local address, which says nothing about who
is at the other end (see docs/security.md for what an ``lo`` subject does).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from common.bus import Credentials
from common.clock import CLOCK_TOKEN_ROLE
from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.vocabulary import Role

USERS_FILE = "users"  # the router's user:password dictionary, in its own folder
CREDENTIALS_FILE = "credentials.json"  # a process's user/password, in its identity's folder
PASSWORD_BYTES = 24  # random bytes of each password (48 hex characters)
PRIVATE_DIR = 0o700
PRIVATE_FILE = 0o600

# zenoh 1.10's ACL message kinds (zenoh_config::AclMessage)
PUT = "put"
DELETE = "delete"
DECLARE_SUBSCRIBER = "declare_subscriber"
QUERY = "query"
REPLY = "reply"
DECLARE_QUERYABLE = "declare_queryable"
LIVELINESS_TOKEN = "liveliness_token"
LIVELINESS_QUERY = "liveliness_query"
DECLARE_LIVELINESS_SUBSCRIBER = "declare_liveliness_subscriber"
ALL_MESSAGES = (
    PUT,
    DELETE,
    DECLARE_SUBSCRIBER,
    QUERY,
    REPLY,
    DECLARE_QUERYABLE,
    LIVELINESS_TOKEN,
    LIVELINESS_QUERY,
    DECLARE_LIVELINESS_SUBSCRIBER,
)


class Identity(StrEnum):
    """A process's identity on a secure bus: its zenoh user name."""

    SIM = "sim"
    ESTIMATOR = "estimator"
    SUPERVISOR = "supervisor"
    VISION = "vision"
    RECORDER = "recorder"
    VIEW = "view"  # reads only: the launcher, benchmarks, a status query


ROUTER = "router"  # the folder of the router's dictionary (not an identity: it accepts, never logs in)


@dataclass(frozen=True)
class Grants:
    """What one identity may send, as key expressions (each also covers what it includes)."""

    put: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    queryables: tuple[str, ...] = ()


def grants(keys: Keys) -> dict[Identity, Grants]:
    """Each identity's rights beyond reading (see the module docstring's table)."""
    status_query = keys.supervisor_query("status")
    return {
        Identity.SIM: Grants(
            put=(keys.arm_state_all(), keys.sim_all()),
            tokens=(keys.alive_role(Role.SIM),),
            queries=(status_query,),
        ),
        Identity.ESTIMATOR: Grants(
            put=(keys.estimator_all(),),
            tokens=(keys.alive_role(Role.ESTIMATOR),),
            queries=(status_query,),
        ),
        Identity.SUPERVISOR: Grants(
            put=(
                keys.arm_command_all(),
                keys.gripper_command_all(),
                keys.arm_renew_all(),
                keys.supervisor_context(),
                keys.supervisor_status(),
                keys.clock_ack("supervisor"),
            ),
            tokens=(keys.alive_role(Role.COMMANDER), keys.alive(CLOCK_TOKEN_ROLE, Role.SUPERVISOR)),
            queries=(keys.supervisor_query_all(),),
            queryables=(keys.supervisor_query_all(),),
        ),
        Identity.VISION: Grants(
            put=(keys.vision_shape(), keys.clock_ack("vision")),
            tokens=(keys.alive_role(Role.VISION), keys.alive(CLOCK_TOKEN_ROLE, Role.VISION)),
            queries=(status_query,),
        ),
        Identity.RECORDER: Grants(tokens=(keys.alive_role(Role.RECORDER),), queries=(status_query,)),
        Identity.VIEW: Grants(queries=(status_query,)),
    }


def _rule(rule_id: str, flow: str, messages: tuple[str, ...], key_exprs: tuple[str, ...]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(key_exprs),
    }


def acl_config(keys: Keys, identities: tuple[Identity, ...] = tuple(Identity)) -> dict[str, Any]:
    """zenoh's ``access_control`` section for a router serving the cell of ``keys``.

    Default deny, both flows; a session that authenticated as none of
    ``identities`` matches no subject and so may do nothing at all.
    """
    everything = (keys.everything(),)
    rules = [
        # what every identity may ask for: data, tokens, and their history
        _rule(
            "read",
            "ingress",
            (DECLARE_SUBSCRIBER, DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY),
            everything,
        ),
        # what the router may hand on to every identity, within the cell
        _rule("deliver", "egress", ALL_MESSAGES, everything),
    ]
    policies = [{"id": "everyone", "rules": ["read", "deliver"], "subjects": [str(i) for i in identities]}]
    table = grants(keys)
    for identity in identities:
        g = table[identity]
        own: list[str] = []
        for kind, messages, key_exprs in (
            ("put", (PUT,), g.put),
            ("tokens", (LIVELINESS_TOKEN,), g.tokens),
            ("queries", (QUERY,), g.queries),
            ("queryables", (DECLARE_QUERYABLE, REPLY), g.queryables),
        ):
            if key_exprs:
                rule_id = f"{identity}-{kind}"
                rules.append(_rule(rule_id, "ingress", messages, key_exprs))
                own.append(rule_id)
        if own:
            policies.append({"id": str(identity), "rules": own, "subjects": [str(identity)]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": str(i), "usernames": [str(i)]} for i in identities],
        "policies": policies,
    }


def router_config(listen: tuple[str, ...], users_file: Path, keys: Keys) -> dict[str, Any]:
    """The zenoh configuration of the cell's router: where it listens, whom it admits, what they may do.

    It listens on ``listen`` alone, connects nowhere, scouts nothing, and
    admits only sessions that log in with a user/password of ``users_file``
    (zenoh's usrpwd dictionary: one ``user:password`` a line).
    """
    if not listen:
        raise ConfigError("listen", listen, "a router needs an endpoint to listen on")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(users_file)}}},
        "access_control": acl_config(keys),
    }


# --------------------------------------------------------------------------- credentials files


@dataclass(frozen=True)
class CredentialSet:
    """A run's credentials on disk: the router's dictionary and one file per identity.

    Layout (every folder 0700, every file 0600)::

        <directory>/router/users                     user:password, one a line
        <directory>/<identity>/credentials.json      {"user": ..., "password": ...}

    One folder each, so a deployment can hand each process (container) its own
    folder alone.
    """

    directory: Path

    @property
    def users_file(self) -> Path:
        return self.directory / ROUTER / USERS_FILE

    def file(self, identity: Identity) -> Path:
        """The credentials file of ``identity``."""
        return self.directory / str(identity) / CREDENTIALS_FILE


def _write_private(path: Path, text: str) -> None:
    # O_EXCL: never write through a file (or link) someone put there first
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_FILE)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def _private_dir(path: Path) -> None:
    path.mkdir(mode=PRIVATE_DIR, exist_ok=True)
    if path.is_symlink() or not path.is_dir():
        raise ConfigError("credentials directory", str(path), "must be a directory, not a link")
    os.chmod(path, PRIVATE_DIR)  # mkdir's mode is masked by the umask, and an existing one keeps its own


def write_credentials(
    directory: Path, identities: tuple[Identity, ...] = tuple(Identity), *, replace: bool = False
) -> CredentialSet:
    """Make fresh random passwords for ``identities`` and write them under ``directory``.

    ``directory`` may exist (a mount point) but must hold no credentials yet;
    with ``replace``, the ones it holds (of these identities) are removed first.

    Raises:
        ConfigError: ``directory`` cannot be made private, or already holds credentials.
    """
    out = CredentialSet(Path(directory))
    try:
        if replace:
            for old in (out.users_file, *(out.file(i) for i in identities)):
                old.unlink(missing_ok=True)
        _private_dir(out.directory)
        pairs = [Credentials(str(i), secrets.token_hex(PASSWORD_BYTES)) for i in identities]
        _private_dir(out.users_file.parent)
        _write_private(out.users_file, "".join(f"{c.user}:{c.password}\n" for c in pairs))
        for identity, c in zip(identities, pairs, strict=True):
            _private_dir(out.file(identity).parent)
            _write_private(out.file(identity), c.to_json() + "\n")
    except FileExistsError as exc:
        raise ConfigError("credentials directory", str(directory), f"already holds {exc.filename}") from None
    except OSError as exc:
        raise ConfigError("credentials directory", str(directory), f"could not be written ({exc})") from None
    return out


def read_users(path: Path) -> dict[str, str]:
    """Check the router's dictionary as zenoh reads it; returns user -> password.

    zenoh would refuse to start on a malformed one, with a less precise message.

    Raises:
        ConfigError: missing, unreadable, open to others, or a line that is not ``user:password``.
    """
    name = "users"
    try:
        with open(path) as f:
            mode = os.fstat(f.fileno()).st_mode
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(name, str(path), f"must be a readable text file ({exc})") from None
    if mode & 0o077:
        raise ConfigError(name, str(path), f"must be readable by its owner alone (mode {mode & 0o777:o})")
    users: dict[str, str] = {}
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        user, sep, password = line.strip().partition(":")
        try:
            if not sep:
                raise ConfigError("line", n, "must be user:password")
            c = Credentials(user.strip(), password.strip())
        except ConfigError as exc:
            raise ConfigError(name, str(path), f"line {n}: bad {exc.name}: {exc.valid}") from None
        users[c.user] = c.password
    if not users:
        raise ConfigError(name, str(path), "must hold at least one user:password line")
    return users


def describe(config: dict[str, Any]) -> str:
    """A configuration as JSON text for the log (it holds file paths, never a password)."""
    return json.dumps(config, indent=1)
