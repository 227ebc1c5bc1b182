"""common.node.run_node: a process's steps in order, refusals, exit codes and its liveliness token."""

from __future__ import annotations

import argparse
import socket
from contextlib import ExitStack

from common.bus import BusConfig, ZenohBus, add_bus_arguments
from common.cli import EXIT_BAD_INPUT, add_log_level
from common.errors import ConfigError
from common.node import DEFAULT_CELL, Exit, Node, Running, Setup, add_cell_argument, run_node
from common.wire.keys import Keys
from common.wire.vocabulary import Role

WAIT_S = 5.0  # upper bound for a token to cross loopback zenoh [s]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clipfix-test")
    add_cell_argument(p)
    p.add_argument("--limit", type=int, default=1)
    add_log_level(p)
    add_bus_arguments(p, default_listen=(), default_connect=())
    return p


def configure(args: argparse.Namespace, keys: Keys) -> int:
    if args.limit < 0:
        raise ConfigError("limit", args.limit, "must be >= 0")
    if args.limit == 99:
        raise Exit(7)
    return int(args.limit)


def test_cell_defaults_to_one_constant_and_is_a_key_segment() -> None:
    args = parser().parse_args([])
    assert args.cell == DEFAULT_CELL == "cell0"


def test_bad_input_is_refused_with_exit_2_before_anything_starts(capsys) -> None:
    steps: list[str] = []

    def serve(run: Running[int]) -> int:
        steps.append("serve")
        return 0

    node = Node("clipfix-test", Role.VISION, parser(), configure, serve)
    assert run_node(node, ["--limit", "-1"]) == EXIT_BAD_INPUT
    assert run_node(node, ["--cell", "a/b"]) == EXIT_BAD_INPUT
    assert run_node(node, ["--connect", "nowhere"]) == EXIT_BAD_INPUT
    assert steps == []
    err = capsys.readouterr().err
    assert "clipfix-test: limit=-1 is invalid" in err and "cell=" in err and "connect=" in err


def test_exit_from_any_step_ends_the_process_with_its_code() -> None:
    def prepare(setup: Setup[int], stack: ExitStack) -> None:
        if setup.config == 5:
            raise Exit(3)

    def serve(run: Running[int]) -> int:
        raise Exit(4)

    node = Node("clipfix-test", Role.VISION, parser(), configure, serve, prepare=prepare)
    assert run_node(node, ["--limit", "99"]) == 7  # configure
    assert run_node(node, ["--limit", "5"]) == 3  # prepare
    assert run_node(node, ["--limit", "1"]) == 4  # serve


def test_serve_gets_an_open_bus_and_declares_the_roles_token_and_the_stack_closes_after_it() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys("nodetest")
    steps: list[str] = []

    def prepare(setup: Setup[int], stack: ExitStack) -> None:
        steps.append("prepare")
        stack.callback(steps.append, "closed")

    with ZenohBus(BusConfig(listen=(endpoint,))) as observer:

        def serve(run: Running[int]) -> int:
            steps.append("serve")
            run.alive()
            run.alive("second")
            assert observer.wait_alive(
                [keys.alive(Role.RECORDER, Role.RECORDER), keys.alive(Role.RECORDER, "second")], WAIT_S
            )
            assert not run.shutdown.requested
            return 5

        node = Node("clipfix-test", Role.RECORDER, parser(), configure, serve, prepare=prepare)
        code = run_node(node, ["--cell", "nodetest", "--connect", endpoint])
    assert code == 5
    assert steps == ["prepare", "serve", "closed"]
