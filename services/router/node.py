"""clipfix-router: a secure cell's zenoh router; it admits known users alone and enforces who may write what.

Every process of a secure cell is a zenoh client of this router. The router
authenticates each session (zenoh usrpwd, against a user:password
dictionary) and applies zenoh's access control to every message it routes
(``common.access``: the supervisor alone commands the arms, the estimator
alone reports contacts, the sim alone reports states). A session that is
refused is logged by zenoh; a message that is denied is dropped at the router.

    clipfix-router credentials /run/clipfix          # fresh passwords: router/users, <id>/credentials.json
    clipfix-router run --listen tcp/127.0.0.1:7447 --users /run/clipfix/router/users
    clipfix-sim --mode client --connect tcp/127.0.0.1:7447 --credentials /run/clipfix/sim/credentials.json
    clipfix-router config --users FILE               # print the router's zenoh configuration

``clipfix-launch --secure`` does all of this for one run.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

import zenoh

from common.access import CredentialSet, Identity, describe, read_users, router_config, write_credentials
from common.bus import DEFAULT_ENDPOINT, BusConfig, Shutdown
from common.cli import add_log_level, parser_from_doc, refuse, start_logging
from common.errors import ClipFixError, ConfigError
from common.node import add_cell_argument
from common.wire.keys import Keys
from services.launch.processes import python_module

logger = logging.getLogger("clipfix.router")

PROG = "clipfix-router"
# zenoh's own log (the Rust side; RUST_LOG overrides it): warnings, and every refused login,
# which zenoh logs at debug on its accept path alone ("UsrPwd extension - Recv InitSyn.
# Expected extension." without credentials, "... Invalid user." / "Invalid password."),
# besides a line for each accepted link.
ZENOH_LOG_LEVEL = "warn,zenoh_transport::unicast::establishment::accept=debug"


def router_argv(endpoint: str, cell: str, users_file: Path, log_level: str) -> list[str]:
    """argv of a router for one cell, listening on ``endpoint`` (as the launcher and the bench start it)."""
    return python_module(
        "services.router",
        "run",
        "--listen",
        endpoint,
        "--cell",
        cell,
        "--users",
        str(users_file),
        "--log-level",
        log_level,
    )


def client_args(endpoint: str, credentials: CredentialSet, identity: Identity) -> list[str]:
    """The bus flags of a ClipFix process that connects to the router at ``endpoint`` as ``identity``."""
    return [
        "--mode",
        "client",
        "--connect",
        endpoint,
        "--credentials",
        str(credentials.file(identity)),
    ]


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc(PROG, __doc__, epilog_from=1)
    sub = p.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the router")
    config = sub.add_parser("config", help="print the router's zenoh configuration (JSON) and exit")
    for q in (run, config):
        q.add_argument(
            "--listen",
            action="append",
            metavar="ENDPOINT",
            help=f"endpoint to listen on, repeatable (default: {DEFAULT_ENDPOINT}; "
            "tcp/0.0.0.0:PORT for every interface, e.g. in a container)",
        )
        add_cell_argument(q, help="the cell whose keys it serves")
        q.add_argument(
            "--users",
            required=True,
            metavar="FILE",
            help="user:password dictionary, one a line, mode 600 (clipfix-router credentials writes it)",
        )
        add_log_level(q)
    cred = sub.add_parser("credentials", help="write fresh credentials for every identity and exit")
    cred.add_argument("directory", type=Path, help="where (made 0700 if missing; must hold none yet)")
    cred.add_argument(
        "--identity",
        action="append",
        choices=[str(i) for i in Identity],
        help="only these identities, repeatable (default: all)",
    )
    cred.add_argument(
        "--replace", action="store_true", help="remove the credentials it holds first (a new deployment)"
    )
    add_log_level(cred)
    return p


def _config(args: argparse.Namespace) -> dict[str, object]:
    listen = tuple(args.listen or (DEFAULT_ENDPOINT,))
    BusConfig(listen=listen)  # the same endpoint checks as every process's
    users = Path(args.users)
    known = read_users(users)
    unknown = sorted(set(known) - {str(i) for i in Identity})
    if unknown:
        raise ConfigError("users", str(users), f"names users the ACL does not know: {', '.join(unknown)}")
    return router_config(listen, users.resolve(), Keys(args.cell))


def run(config: dict[str, object]) -> int:
    """Serve until SIGINT/SIGTERM."""
    zenoh.init_log_from_env_or(ZENOH_LOG_LEVEL)
    with Shutdown() as shutdown:
        try:
            session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        except zenoh.ZError as exc:
            print(f"{PROG}: zenoh refused the configuration or the endpoint: {exc}", file=sys.stderr)
            return 1
        with session:
            listen = config["listen"]
            logger.info("router %s listening on %s", session.zid(), listen)
            shutdown.wait()
    logger.info("stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    try:
        if args.cmd == "credentials":
            identities = tuple(Identity(i) for i in args.identity) if args.identity else tuple(Identity)
            out = write_credentials(args.directory, identities, replace=args.replace)
            print(f"wrote credentials for {', '.join(identities)} under {out.directory}")
            return 0
        config = _config(args)
    except ClipFixError as exc:
        return refuse(PROG, exc)
    if args.cmd == "config":
        print(describe(config))
        return 0
    logger.info("zenoh configuration (pid %d):\n%s", os.getpid(), describe(config))
    return run(config)


if __name__ == "__main__":
    sys.exit(main())
