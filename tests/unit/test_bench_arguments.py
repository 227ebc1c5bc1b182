"""clipfix-bench refuses counts and durations it cannot run with, before it starts anything."""

from __future__ import annotations

import argparse

import pytest

from common.cli import int_at_least, positive_float
from services.tools.bench.cli import build_parser


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "--ticks", "-5"],
        ["sim", "--paced-s", "0"],
        ["estimator", "--samples", "0"],
        ["estimator", "--hour-ticks", "1"],
        ["estimator", "--bus-s", "nan"],
        ["detect", "--trials", "x"],
        ["system", "--runs", "0"],
        ["system", "--match-window-ms", "-1"],
    ],
)
def test_a_count_or_duration_it_cannot_run_with_is_a_usage_error(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2
    assert f"argument {argv[1]}" in capsys.readouterr().err


def test_the_argument_types_take_what_is_in_range() -> None:
    assert int_at_least(2)("2") == 2
    assert positive_float("0.5") == 0.5
    for bad in ("inf", "-0.1", "0"):
        with pytest.raises(argparse.ArgumentTypeError):
            positive_float(bad)
