"""clipfix-launch --view: the view's argv, and --save refused without it."""

from __future__ import annotations

import io
from pathlib import Path

from common.bus import Shutdown
from services import launch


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
