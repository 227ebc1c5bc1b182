"""services.launch.cli.Console: child lines and the progress line, on a terminal and off it."""

from __future__ import annotations

import io

from services.launch.cli import Console


def test_a_child_line_clears_the_progress_line_and_draws_it_again_below() -> None:
    stream = io.StringIO()
    console = Console(stream, tty=True)
    console.redraw("P2 (2/4) fixing")
    console.line("[sim] hello")
    console.clear_progress()

    assert (
        stream.getvalue() == "\r\x1b[KP2 (2/4) fixing" + "\r\x1b[K[sim] hello\nP2 (2/4) fixing" + "\r\x1b[K"
    )


def test_off_a_terminal_the_console_draws_no_progress_line() -> None:
    stream = io.StringIO()
    console = Console(stream, tty=False)
    console.redraw("P2 (2/4) fixing")
    console.line("[sim] hello")

    assert stream.getvalue() == "[sim] hello\n"
