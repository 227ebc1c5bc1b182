"""clipfix-fuzz against a running cell: ten thousand hostile payloads on every key a process reads,
while ``clipfix-launch --fast`` runs a route. Nothing crashes or hangs, nothing turns NaN, every
process counts what it refused, and the route's result is the unfuzzed run's."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest

from common.bus import BusConfig, ZenohBus
from common.wire.keys import Keys
from services.launch.processes import free_port, python_module
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, wait_for
from tests.e2e.test_launch import ROUTE_TIMEOUT_S, SHORT_ROUTE_SCENE
from tests.results import same_apart_from_wall_clock

pytestmark = pytest.mark.e2e

CELL = "e2e-fuzz"
PAYLOADS = 10_000
RATE_HZ = 1000.0  # spread over ~10 s of the route, not a burst before it gets going [1/s]
FUZZ_TIMEOUT_S = 300.0
PROCESSES = ("sim", "estimator", "vision", "supervisor")
REFUSED = "so far on this key"  # the bus's (throttled) line for a refused payload, with its count


def _no_nan(text: str) -> Any:
    def refuse(constant: str) -> None:
        raise AssertionError(f"{constant} in the result")

    return json.loads(text, parse_constant=refuse)


def launch(scene: Path, endpoint: str) -> subprocess.Popen[str]:
    argv = python_module("services.launch", "--fast", "--json", "--listen", endpoint, "--cell", CELL)
    return subprocess.Popen(
        [*argv, "--scene", str(scene), "--seed", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def finish(proc: subprocess.Popen[str]) -> tuple[int, dict[str, Any], str]:
    try:
        out, err = proc.communicate(timeout=ROUTE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        pytest.fail(f"the route hung for {ROUTE_TIMEOUT_S} s:\n{err[-5000:]}")
    return proc.returncode, _no_nan(out), err


def wait_for_the_cell(endpoint: str, proc: subprocess.Popen[str]) -> None:
    keys = Keys(CELL)
    with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
        wait_for(
            lambda: proc.poll() is not None or bus.wait_alive(keys.alive("sim", "sim"), 0.2),
            PROCESS_START_TIMEOUT_S,
            "the sim to come up",
        )


def test_a_fuzzed_fast_route_ends_as_the_unfuzzed_one_and_every_process_counted_the_refusals(
    tmp_path: Path,
) -> None:
    scene = tmp_path / "p3-p4.toml"
    scene.write_text(SHORT_ROUTE_SCENE)
    code0, plain, err0 = finish(launch(scene, f"tcp/127.0.0.1:{free_port()}"))
    assert "mode" in plain, err0[-5000:]

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = launch(scene, endpoint)
    wait_for_the_cell(endpoint, proc)
    fuzz = subprocess.run(
        python_module(
            "services.tools.fuzz", "--connect", endpoint, "--cell", CELL, "--count", str(PAYLOADS),
            "--rate-hz", f"{RATE_HZ:g}", "--json",
        ),
        capture_output=True, text=True, timeout=FUZZ_TIMEOUT_S,
    )  # fmt: skip
    code, fuzzed, err = finish(proc)

    assert fuzz.returncode == 0, fuzz.stderr[-3000:]
    sent = json.loads(fuzz.stdout)
    assert sent["sent"] == PAYLOADS and sent["epoch_known"], sent
    assert len(sent["by_key"]) >= 20  # every key a process reads (see services.tools.fuzz.targets)
    # no process crashed or hung: the launcher reaped each as in the plain run (the background
    # ones with 0; the supervisor's says whether every fixture was fixed)
    assert "mode" in fuzzed, err[-5000:]
    assert fuzzed["processes"] == plain["processes"], (fuzzed, err[-3000:])
    assert set(plain["processes"]) == set(PROCESSES)
    assert all(plain["processes"][p] == 0 for p in PROCESSES if p != "supervisor"), plain["processes"]
    assert code == code0
    assert same_apart_from_wall_clock(plain, fuzzed) == [], err[-5000:]
    # what each process said it refused (pytest -s shows it: the numbers in docs/reliability.md)
    told = [line for line in err.splitlines() if REFUSED in line or "stopped" in line or "floods" in line]
    print(json.dumps(sent["by_case"]), *told, sep="\n")
    for name in PROCESSES:  # each one refused (and counted) what it was sent
        assert any(line.startswith(f"[{name}]") and REFUSED in line for line in err.splitlines()), name
    assert not any(REFUSED in line for line in err0.splitlines())  # control: nothing refused unfuzzed
    assert "Traceback" not in err, err[-5000:]
