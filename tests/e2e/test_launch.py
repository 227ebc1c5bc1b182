"""clipfix-launch as a user runs it: the whole cell, one route, and nothing left behind; on the
lock-step clock (--fast) the same seed gives the same result."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from common.bus import BusConfig, ZenohBus
from common.wire.keys import Keys
from services.launch.cli import (
    EXIT_BAD_ARGS,
    EXIT_CHILD_DIED,
    EXIT_INTERRUPTED,
    EXIT_TIMEOUT,
)
from services.launch.processes import Child, free_port, python_module, spawn
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, wait_for
from tests.results import same_apart_from_wall_clock

pytestmark = pytest.mark.e2e

CELL = "e2e-launch"
# Generous: the machine is shared, and stopping may take SIGTERM's grace period and then SIGKILL.
LAUNCHER_EXIT_TIMEOUT_S = 60.0
GONE_TIMEOUT_S = 10.0  # a stopped process may take a moment to be reaped
ROUTE_TIMEOUT_S = 900.0
STARTED = re.compile(r"^\[launch\] started (\w+) pid (\d+)$")
BACKGROUND_ROLES = ("sim", "estimator", "vision")


def started_pids(launcher: Child) -> dict[str, int]:
    """The children the launcher said it started, by name."""
    found = (STARTED.match(line) for line in list(launcher.lines))
    return {m.group(1): int(m.group(2)) for m in found if m is not None}


def gone(pid: int) -> bool:
    """True once neither the process nor anything in its process group exists."""
    try:
        os.kill(pid, 0)
        return False
    except ProcessLookupError:
        pass
    try:
        os.killpg(pid, 0)  # each child leads its own group: grandchildren would be here
        return False
    except ProcessLookupError:
        return True


def assert_nothing_left(pids: dict[str, int]) -> None:
    for name, pid in pids.items():
        wait_for(functools.partial(gone, pid), GONE_TIMEOUT_S, f"the {name} (pid {pid}) to be gone")


@pytest.fixture
def launch() -> Iterator[Callable[..., tuple[Child, str]]]:
    """Start ``python -m services.launch.cli --fast`` on a fresh endpoint; returns (launcher, endpoint).

    After the test the launcher and anything it started are killed, so a failing
    test leaves nothing behind either.
    """
    started: list[Child] = []

    def start(*args: str) -> tuple[Child, str]:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = python_module("services.launch", "--fast", "--listen", endpoint, "--cell", CELL, *args)
        launcher = spawn("launch", argv, echo=None)
        started.append(launcher)
        return launcher, endpoint

    yield start
    for launcher in started:
        pids = started_pids(launcher)
        launcher.stop()
        for pid in pids.values():
            for kill in (os.killpg, os.kill):
                with contextlib.suppress(ProcessLookupError):
                    kill(pid, signal.SIGKILL)


def wait_until_up(launcher: Child, endpoint: str) -> dict[str, int]:
    """Wait for the sim, estimator and vision liveliness tokens; return the children's pids."""
    keys = Keys(CELL)
    needed = {keys.alive(role, role) for role in BACKGROUND_ROLES}
    alive: set[str] = set()

    def track(key: str, is_alive: bool) -> None:
        (alive.add if is_alive else alive.discard)(key)

    with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
        bus.watch_alive(keys.alive_all(), track)
        wait_for(
            lambda: needed <= alive or not launcher.alive(), PROCESS_START_TIMEOUT_S, "the cell to come up"
        )
    assert launcher.alive(), "the launcher ended early:\n" + "\n".join(launcher.lines[-40:])
    pids = started_pids(launcher)
    assert set(BACKGROUND_ROLES) <= set(pids), launcher.lines
    return pids


def wait_exit(launcher: Child) -> int:
    wait_for(lambda: not launcher.alive(), LAUNCHER_EXIT_TIMEOUT_S, "the launcher to exit")
    return launcher.stop()


def test_a_killed_child_stops_the_launcher_which_names_it_and_leaves_nothing_behind(launch) -> None:
    launcher, endpoint = launch()
    pids = wait_until_up(launcher, endpoint)
    os.kill(pids["estimator"], signal.SIGKILL)

    code = wait_exit(launcher)

    text = "\n".join(launcher.lines)
    assert code == EXIT_CHILD_DIED, text
    assert f"the estimator (pid {pids['estimator']}) was killed by SIGKILL" in text, text
    assert "last 20 lines of the estimator:" in text, text
    assert_nothing_left(started_pids(launcher))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_launcher_stops_every_child(launch, sig: signal.Signals) -> None:
    launcher, endpoint = launch()
    pids = wait_until_up(launcher, endpoint)
    os.kill(launcher.pid, sig)  # the launcher alone, as a terminal's Ctrl-C reaches it

    code = wait_exit(launcher)

    text = "\n".join(launcher.lines)
    assert code == EXIT_INTERRUPTED, text
    assert f"received {sig.name}" in text and "interrupted" in text, text
    assert_nothing_left(pids | started_pids(launcher))


def test_children_stop_by_themselves_when_the_launcher_is_killed_with_sigkill(launch) -> None:
    launcher, endpoint = launch()
    pids = wait_until_up(launcher, endpoint)
    os.kill(launcher.pid, signal.SIGKILL)  # no cleanup of its own: the kernel tells the children

    assert_nothing_left(pids | started_pids(launcher))


def test_an_unknown_scene_file_exits_2_and_starts_nothing(launch) -> None:
    launcher, _ = launch("--scene", "/nonexistent.toml")

    code = wait_exit(launcher)

    text = "\n".join(launcher.lines)
    assert code == EXIT_BAD_ARGS, text
    assert "scene" in text and "/nonexistent.toml" in text, text
    assert started_pids(launcher) == {}, text


def test_a_run_past_its_time_limit_stops_everything_and_says_what_it_waited_for(launch) -> None:
    launcher, _ = launch("--timeout-s", "0.2")  # far less than a MuJoCo process takes to start

    code = wait_exit(launcher)

    text = "\n".join(launcher.lines)
    assert code == EXIT_TIMEOUT, text
    assert "timed out after 0.2 s" in text and "did not declare liveliness" in text, text
    assert_nothing_left(started_pids(launcher))


def run_route(*args: str) -> tuple[int, dict, str]:
    """Run a whole route with ``--fast --json``; returns (exit code, the JSON on stdout, stderr).

    On the lock-step clock: every process takes every tick it needs, so the
    outcome is the seed's, however loaded the machine (on the real-time clock
    a slow machine runs late ticks back to back and changes the outcomes).
    """
    argv = python_module("services.launch", "--fast", "--json", "--listen", f"tcp/127.0.0.1:{free_port()}")
    proc = subprocess.Popen(
        [*argv, "--cell", CELL, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=ROUTE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)  # the launcher cleans up on SIGTERM
        out, err = proc.communicate(timeout=LAUNCHER_EXIT_TIMEOUT_S)
        pytest.fail(f"the route took more than {ROUTE_TIMEOUT_S} s:\n{err[-5000:]}")
    return proc.returncode, json.loads(out), err  # stdout holds the JSON and nothing else


def test_the_default_route_with_estimation_fixes_every_clip() -> None:
    code, result, err = run_route()

    assert "mode" in result, f"no result: {result}\n{err[-5000:]}"  # the launch ended in an error
    assert result["mode"] == "estimation", err[-5000:]
    assert [f["outcome"] for f in result["fixtures"]] == ["success"] * 4, result
    assert [f["truth"] for f in result["fixtures"]] == ["in pocket"] * 4, result  # the physics agrees
    assert all(1 <= f["iterations"] <= 8 for f in result["fixtures"])
    assert result["success"] is True
    assert code == 0, err[-5000:]
    assert set(result["processes"]) == {"sim", "estimator", "vision", "supervisor"}
    assert all(c == 0 for c in result["processes"].values()), result["processes"]


def test_the_default_route_without_estimation_shows_the_prior_skills_failures() -> None:
    code, result, err = run_route("--no-estimation")

    assert "mode" in result, f"no result: {result}\n{err[-5000:]}"  # the launch ended in an error
    assert result["mode"] == "baseline", err[-5000:]
    outcomes = {f["fixture"]: f["outcome"] for f in result["fixtures"]}
    assert outcomes == {
        "P1": "missed contact",
        "P2": "entry blockage",
        "P3": "entry blockage",
        "P4": "success",
    }, result
    assert [f["iterations"] for f in result["fixtures"]] == [1] * 4  # the prior skill does not retry
    assert result["success"] is False
    assert code == 1, err[-5000:]
    assert "estimator" not in result["processes"]


# A short route, P3 then P4 (two iterations at P3, one at P4, the shape tracking between them):
# vision decides the regrasp and checks each detachment, so every process takes part.
SHORT_ROUTE_SCENE = """
name = "p3-p4"
[[fixtures]]
name = "P3"
clip = "C3"
xy_m = [0.52, -0.055]
yaw_deg = -80.0
dz_m = 0.005

[[fixtures]]
name = "P4"
clip = "C3"
xy_m = [0.56, -0.165]
yaw_deg = -90.0
dz_m = 0.0

[cable]
start_fixture = "P3"
"""


def test_two_fast_launches_with_the_same_seed_give_the_same_result(tmp_path: Path) -> None:
    scene = tmp_path / "p3-p4.toml"
    scene.write_text(SHORT_ROUTE_SCENE)
    runs = [run_route("--scene", str(scene), "--seed", "3") for _ in range(2)]

    for code, result, err in runs:
        assert "mode" in result, f"no result: {result}\n{err[-5000:]}"
        assert [f["fixture"] for f in result["fixtures"]] == ["P3", "P4"], result
        assert code in (0, 1), err[-5000:]
    (_, first, _), (_, second, _) = runs
    # A stall (a process that did not take a tick within its patience) is what could explain a difference.
    stalls = [line for _, _, err in runs for line in err.splitlines() if "lock-step: no " in line]
    assert same_apart_from_wall_clock(first, second) == [], stalls
