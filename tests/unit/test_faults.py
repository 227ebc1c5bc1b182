"""common.faults: a lossy bus on purpose, the same for the same seed."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from common.faults import FaultInjector, FaultRates, fault_rates

SAMPLES = 20_000
SHARE_TOL = 0.01  # a share measured over SAMPLES draws, against the rate asked for [-]


def run(rates: FaultRates) -> tuple[FaultInjector[tuple[int, str]], list[tuple[int, str]]]:
    inj: FaultInjector[tuple[int, str]] = FaultInjector(rates)
    out: list[tuple[int, str]] = []
    for tick in range(SAMPLES // 2):
        out += inj.feed([(tick, "left"), (tick, "right")])
    return inj, out


def test_no_faults_send_every_sample_once_in_order() -> None:
    _, out = run(FaultRates())
    assert out == [(t, a) for t in range(SAMPLES // 2) for a in ("left", "right")]


def test_each_fault_hits_about_its_share_and_is_counted() -> None:
    inj, out = run(FaultRates(drop=0.05, dup=0.02, reorder=0.03, seed=1))
    assert inj.dropped / SAMPLES == pytest.approx(0.05, abs=SHARE_TOL)
    assert inj.duplicated / SAMPLES == pytest.approx(0.02, abs=SHARE_TOL)
    assert inj.reordered / SAMPLES == pytest.approx(0.03, abs=SHARE_TOL)
    # every sample is sent once, twice or not at all; at most one is still held at the end
    assert SAMPLES - inj.dropped + inj.duplicated - len(out) in (0, 1)


def test_a_reordered_sample_goes_out_right_after_the_next_one() -> None:
    inj, out = run(FaultRates(reorder=0.2, seed=2))
    late = [i for i in range(1, len(out)) if out[i] < out[i - 1]]
    assert late and len(late) == inj.reordered - (1 if len(out) < SAMPLES else 0)
    for i in late:
        assert out[i - 1] > out[i]  # one place late: the next sample went first


def test_the_same_seed_makes_the_same_faults_and_another_seed_others() -> None:
    rates = FaultRates(drop=0.05, dup=0.05, reorder=0.05, seed=9)
    assert run(rates)[1] == run(rates)[1]
    assert run(rates)[1] != run(FaultRates(drop=0.05, dup=0.05, reorder=0.05, seed=10))[1]


@pytest.mark.parametrize(
    "kwargs",
    [{"drop": -0.1}, {"dup": 1.5}, {"reorder": float("nan")}, {"drop": 0.6, "dup": 0.6}, {"seed": -1}],
)
def test_rates_out_of_range_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        FaultRates(**kwargs)  # type: ignore[arg-type]


def test_the_flags_of_the_rates_read_back_equal() -> None:
    from services.sim.server import build_parser

    rates = FaultRates(drop=0.05, dup=0.01, reorder=0.02, seed=3)
    assert fault_rates(build_parser().parse_args(rates.argv())) == rates
    assert FaultRates().argv() == []


def test_the_launcher_passes_faults_to_the_sim_off_the_lockstep_clock_and_refuses_them_on_it() -> None:
    from services.launch.cli import build_parser as launch_parser
    from services.launch.cli import check_faults

    rates = FaultRates(drop=0.05, seed=2)
    check_faults(rates, "realtime")
    check_faults(FaultRates(), "lockstep")  # control: no faults, any clock
    with pytest.raises(ConfigError, match="lockstep"):
        check_faults(rates, "lockstep")
    args = launch_parser().parse_args(["--fault-drop", "0.05", "--fault-seed", "2"])
    assert fault_rates(args) == rates


def test_the_experiment_refuses_faults_without_live(capsys: pytest.CaptureFixture[str]) -> None:
    from services.tools.experiment.cli import main

    assert main(["table1", "--fault-drop", "0.05"]) == 2
    assert "--live" in capsys.readouterr().err
