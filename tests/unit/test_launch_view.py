"""clipfix-launch --view: the view's argv, --save refused without it, and a view that dies ending nothing."""

from __future__ import annotations

import io
import sys
from pathlib import Path

from common.bus import Shutdown
from services.launch import cli as launch
from services.launch.processes import spawn

EXIT_WAIT_S = 30.0  # a child that exits at once, on a busy machine [s]


def view_argv_of(*flags: str) -> list[str] | None:
    """The view's argv for a launch with ``flags`` (None: no view)."""
    args = launch.build_parser().parse_args(list(flags))
    args.sim_cpu = None
    with Shutdown(signals=()) as shutdown:
        launcher = launch.Launcher(
            args, "tcp/127.0.0.1:1", launch.Console(io.StringIO()), shutdown, Path("r")
        )
        return launcher.view_argv()


def test_without_view_no_view_process_is_started() -> None:
    assert view_argv_of() is None


def test_the_view_joins_the_launch_s_endpoint_and_cell_and_draws_its_scene_and_saves_where_asked(
    tmp_path: Path,
) -> None:
    argv = view_argv_of("--view", "--cell", "c7", "--scene", "board.toml", "--save", str(tmp_path / "x.rrd"))

    assert argv is not None
    assert argv[1:3] == ["-m", "services.view"]
    at = {flag: argv[argv.index(flag) + 1] for flag in ("--connect", "--cell", "--scene", "--save")}
    assert at == {
        "--connect": "tcp/127.0.0.1:1",
        "--cell": "c7",
        "--scene": "board.toml",
        "--save": str((tmp_path / "x.rrd").resolve()),
    }


def test_save_without_view_is_refused_before_anything_starts(capsys) -> None:
    assert launch.main(["--save", "x.rrd"]) == launch.EXIT_BAD_ARGS
    assert "--view" in capsys.readouterr().err


def test_a_view_that_dies_is_reported_and_the_run_goes_on_but_a_dead_sim_still_ends_it(caplog) -> None:
    args = launch.build_parser().parse_args(["--view"])
    args.sim_cpu = None
    with Shutdown(signals=()) as shutdown:
        launcher = launch.Launcher(
            args, "tcp/127.0.0.1:1", launch.Console(io.StringIO()), shutdown, Path("r")
        )
        sim = spawn("sim", [sys.executable, "-c", "import time; time.sleep(60)"], echo=None)
        view = spawn("view", [sys.executable, "-c", "raise SystemExit(3)"], echo=None)
        launcher.children, launcher.view = [sim, view], view
        try:
            view.popen.wait(EXIT_WAIT_S)

            assert launcher._check(lambda: "") is None  # the run goes on
            assert launcher.view is None
            assert "the view" in caplog.text and "exited with code 3" in caplog.text

            sim.stop()
            ending = launcher._check(lambda: "")
            assert ending is not None and ending.code == launch.EXIT_CHILD_DIED and ending.culprit == "sim"
        finally:
            launch.stop_all(launcher.children)
