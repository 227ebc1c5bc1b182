"""The one runner every bus process's ``main()`` is: parse, log, refuse bad input, open the bus, run.

A process gives its parser and three steps; :func:`run_node` does the rest::

    def main(argv: list[str] | None = None) -> int:
        return run_node(Node("clipfix-x", Role.X, build_parser(), configure, serve), argv)

1. parse the arguments and start logging (``--log-level``);
2. build the cell's :class:`~common.wire.keys.Keys` (``--cell``), the bus configuration
   (``--connect``/``--listen``/...) and the process's own config (``configure``); a
   :class:`~common.errors.ClipFixError` on the way is refused on stderr with exit
   status 2 (:func:`common.cli.refuse`), before anything is started;
3. ``prepare`` (optional): what must happen before the bus opens (lower priority, a
   CPU, a robot's connection, a file to write); it may enter context managers on the
   stack, which close after the bus;
4. install :class:`~common.bus.Shutdown` (SIGINT/SIGTERM), open the zenoh bus and
   call ``serve``, which builds its node (its subscriptions), declares the liveliness
   token with :meth:`Running.alive` (so a peer that sees the token finds it ready),
   loops until shutdown and returns the exit status.

Any step may end the process with a given status by raising :class:`Exit`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Generic, TypeVar

from common.bus import BusConfig, Shutdown, ZenohBus
from common.cli import refuse, start_logging
from common.errors import ClipFixError
from common.wire.keys import Keys
from common.wire.vocabulary import Role

DEFAULT_CELL = "cell0"  # the cell namespace on the bus when --cell is not given

C = TypeVar("C")  # what a process's configure() resolves from its arguments


def add_cell_argument(parser: argparse.ArgumentParser, help: str = "cell namespace on the bus") -> None:
    """``--cell NAME``, the cell namespace of every key (default :data:`DEFAULT_CELL`)."""
    parser.add_argument("--cell", default=DEFAULT_CELL, help=f"{help} (default: {DEFAULT_CELL})")


class Exit(Exception):
    """End the process now with exit status ``code`` (what it says is logged or printed before)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass(frozen=True)
class Setup(Generic[C]):
    """What a process resolved from its command line, before its bus opens."""

    args: argparse.Namespace
    keys: Keys
    bus_config: BusConfig
    config: C


@dataclass(frozen=True)
class Running(Setup[C]):
    """A process's setup with its open bus and its shutdown flag."""

    bus: ZenohBus
    shutdown: Shutdown
    role: Role

    def alive(self, name: str | None = None) -> None:
        """Declare this process's liveliness token, ``alive/<role>/<name>`` (name: the role's)."""
        self.bus.declare_alive(self.keys.alive(self.role, self.role if name is None else name))


@dataclass(frozen=True)
class Node(Generic[C]):
    """One bus process: its program name, role, parser and steps (see the module docstring).

    Attributes:
        configure: ``configure(args, keys)``, the process's config; raises ClipFixError on bad input.
        serve: ``serve(running)``, the node's life on the open bus; returns the exit status.
        prepare: ``prepare(setup, stack)``, what comes before the bus; None: nothing.
    """

    prog: str
    role: Role
    parser: argparse.ArgumentParser
    configure: Callable[[argparse.Namespace, Keys], C]
    serve: Callable[[Running[C]], int]
    prepare: Callable[[Setup[C], ExitStack], None] | None = None


def run_node(node: Node[C], argv: list[str] | None = None) -> int:
    """Run ``node`` as this process's ``main()``; returns its exit status (2: bad input)."""
    args = node.parser.parse_args(argv)
    start_logging(args.log_level)
    try:
        keys = Keys(args.cell)
        bus_config = BusConfig.from_args(args)
        config = node.configure(args, keys)
    except ClipFixError as exc:
        return refuse(node.prog, exc)
    except Exit as stop:
        return stop.code
    setup = Setup(args, keys, bus_config, config)
    try:
        with ExitStack() as stack:
            if node.prepare is not None:
                node.prepare(setup, stack)
            shutdown = stack.enter_context(Shutdown())
            bus = stack.enter_context(ZenohBus(bus_config))
            return node.serve(Running(args, keys, bus_config, config, bus, shutdown, node.role))
    except Exit as stop:
        return stop.code
