"""The insertion MP's feed-forward force profiles f(t) / F."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.profiles import PROFILES, profile_fraction

T_RISE_S = 0.8
N_SAMPLES = 1000
RISING = ["linear", "log", "exp"]
# Closed forms of the fractions at mid-rise (s = 1/2), kept here as the slow
# reference: log1p(9 s) / log(10) and the saturating (1 - e^{-15 s}) / (1 - e^{-15}) [-].
MID_RISE = {
    "linear": 0.5,
    "log": math.log(5.5) / math.log(10.0),
    "exp": (1.0 - math.exp(-7.5)) / (1.0 - math.exp(-15.0)),
}
# The paper's exponential push is quasi-constant after 800 ms of T_push = 3000 ms (Fig. 5).
EXP_QUASI_CONSTANT_FRACTION = 0.97
FRACTION_TOL = 1e-12  # [-]


def test_the_profile_names_are_the_four_the_insertion_mp_knows() -> None:
    assert set(PROFILES) == {"constant", *RISING}


@pytest.mark.parametrize("kind", RISING)
def test_a_rising_profile_starts_at_zero(kind: str) -> None:
    assert profile_fraction(kind, 0.0, T_RISE_S) == 0.0


@pytest.mark.parametrize("kind", RISING)
def test_a_rising_profile_reaches_one_at_the_rise_time(kind: str) -> None:
    assert profile_fraction(kind, T_RISE_S, T_RISE_S) == pytest.approx(1.0, abs=FRACTION_TOL)


@pytest.mark.parametrize("kind", RISING)
def test_a_rising_profile_is_strictly_increasing_inside_the_rise(kind: str) -> None:
    t = np.linspace(0.0, T_RISE_S, N_SAMPLES + 2)[1:-1]
    f = np.array([profile_fraction(kind, float(ti), T_RISE_S) for ti in t])
    assert np.all(np.diff(f) > 0.0)
    assert np.all((f > 0.0) & (f < 1.0))


@pytest.mark.parametrize("kind", RISING)
@pytest.mark.parametrize("t_s", [-1e-9, -T_RISE_S, -1e6])
def test_a_rising_profile_is_zero_before_its_start(kind: str, t_s: float) -> None:
    assert profile_fraction(kind, t_s, T_RISE_S) == 0.0


@pytest.mark.parametrize("kind", RISING)
@pytest.mark.parametrize("t_s", [T_RISE_S * (1 + 1e-9), 2 * T_RISE_S, 1e6])
def test_a_rising_profile_holds_one_after_the_rise_time(kind: str, t_s: float) -> None:
    assert profile_fraction(kind, t_s, T_RISE_S) == pytest.approx(1.0, abs=FRACTION_TOL)


@pytest.mark.parametrize("kind", RISING)
def test_a_rising_profile_matches_its_closed_form_at_mid_rise(kind: str) -> None:
    got = profile_fraction(kind, T_RISE_S / 2, T_RISE_S)
    assert got == pytest.approx(MID_RISE[kind], abs=FRACTION_TOL)


def test_at_mid_rise_exp_is_above_log_which_is_above_linear() -> None:
    log, linear, exp = (profile_fraction(k, T_RISE_S / 2, T_RISE_S) for k in ("log", "linear", "exp"))
    assert exp > log > linear


def test_the_exponential_push_is_quasi_constant_after_800_ms_of_3000_as_in_fig_5() -> None:
    assert profile_fraction("exp", 0.8, 3.0) > EXP_QUASI_CONSTANT_FRACTION


@pytest.mark.parametrize("t_s", [-1.0, 0.0, T_RISE_S / 2, T_RISE_S, 100.0])
@pytest.mark.parametrize("t_rise_s", [T_RISE_S, 0.0, -1.0])
def test_the_constant_profile_is_one_whatever_the_time_and_rise_time(t_s: float, t_rise_s: float) -> None:
    assert profile_fraction("constant", t_s, t_rise_s) == 1.0


@pytest.mark.parametrize("kind", RISING)
@pytest.mark.parametrize("t_rise_s", [0.0, -T_RISE_S])
def test_a_rising_profile_with_a_non_positive_rise_time_is_a_value_error(kind: str, t_rise_s: float) -> None:
    with pytest.raises(ValueError, match=r"t_rise_s=.* must be > 0"):
        profile_fraction(kind, 0.1, t_rise_s)


def test_an_unknown_profile_is_a_value_error_listing_the_profiles() -> None:
    with pytest.raises(ValueError, match=r"profile='sine' is invalid") as info:
        profile_fraction("sine", 0.1, T_RISE_S)
    for kind in PROFILES:
        assert kind in str(info.value)
