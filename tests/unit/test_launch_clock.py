"""The launcher's clock: --fast runs every process on the sim's lock-step clock."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from common.bus import Shutdown
from common.errors import ConfigError
from services.launch import cli as launch


def argv_of(*flags: str) -> dict[str, list[str]]:
    """Every process's argv for a launch with ``flags`` (the sim on no CPU of its own)."""
    args = launch.build_parser().parse_args(list(flags))
    args.sim_cpu = None
    with Shutdown(signals=()) as shutdown:
        launcher = launch.Launcher(
            args, "tcp/127.0.0.1:1", launch.Console(io.StringIO()), shutdown, Path("r")
        )
        return {**launcher.background_argv(), "supervisor": launcher.supervisor_argv()}


def clock_args(argv: list[str]) -> list[str]:
    i = argv.index("--clock")
    return argv[i : i + 2]


def test_fast_puts_the_sim_on_the_lockstep_clock_with_the_supervisor_and_vision_following() -> None:
    argv = argv_of("--fast")
    sim = argv["sim"]
    assert clock_args(sim) == ["--clock", "lockstep"]
    assert [sim[i + 1] for i, a in enumerate(sim) if a == "--follow"] == ["supervisor", "vision"]
    assert "--no-estimator" not in sim
    assert "--lockstep" in argv["vision"] and "--lockstep" in argv["supervisor"]
    # Every tick waits for the estimator's indicators: it must never drop one.
    assert "--lockstep" in argv["estimator"]


def test_without_estimation_the_lockstep_sim_waits_for_no_estimator() -> None:
    argv = argv_of("--fast", "--no-estimation")
    assert "estimator" not in argv
    assert "--no-estimator" in argv["sim"]


@pytest.mark.parametrize("clock", ["realtime", "free"])
def test_off_the_lockstep_clock_nobody_follows(clock: str) -> None:
    argv = argv_of("--clock", clock)
    assert clock_args(argv["sim"]) == ["--clock", clock]
    assert "--follow" not in argv["sim"]
    assert all("--lockstep" not in a for a in argv.values())


def test_the_default_clock_is_real_time() -> None:
    assert clock_args(argv_of()["sim"]) == ["--clock", "realtime"]


def test_fast_with_another_clock_is_refused() -> None:
    args = launch.build_parser().parse_args(["--fast", "--clock", "free"])
    with pytest.raises(ConfigError, match="clock"):
        launch.clock_of(args)
