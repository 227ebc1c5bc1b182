"""The estimator's pure core: smoothing and statistics against slow references, CEI, CCI on test traces.

Traces are built here at 1 kHz: a contact MP (constant 6 N push) followed by an
insertion MP whose push rises from 0 to 20 N over 3 s in one of the paper's
patterns, with the measured force ``f_c_raw`` a gain times the push plus white
Gaussian noise, and with snap-in drops and rear-wall rises injected.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from common.errors import ConfigError
from common.profiles import profile_fraction
from services.core.estimator import (
    DETECTORS,
    Bartlett,
    ContactEstimator,
    EstimatorConfig,
    Output,
    Phase,
    RunningMean,
    Welford,
)

SEED = 20251214
RISING = ("linear", "log", "exp")

# --- the synthetic cell ---------------------------------------------------------------------------
DT_S = 0.001  # tick period [s]
DT_NS = 1_000_000  # tick period [ns]
T0_NS = 7_000_000_000  # sim time of the first tick [ns]; not 0, so that a time of 0 shows as a bug
CONTACT_MP, INSERTION_MP, NEXT_MP = 2, 3, 4
ATTEMPT = 1
CONTACT_S = 0.5  # duration of the contact MP [s]
F_PUSH_CONTACT_N = 6.0  # Table III [N]
CONTACT_APPROACH_S = 0.1  # the cable reaches the clip this long into the contact MP [s]
CONTACT_RATE_N_S = 60.0  # f_c rises at this rate until it meets the push [N/s]
T_PUSH_S = 3.0  # insertion rise time T_push [s]
F_PUSH_N = 20.0  # insertion final push F_push [N]
NOISE_N = 0.15  # standard deviation of the measured force's white noise [N]
SNAP_S = 0.002  # the force falls to ~0 within this after the snap [s]
REGAIN_RATE_N_S = 50.0  # rate at which the force rises again on the rear wall [N/s]
SNAP_T_S = 1.5  # default snap time into the insertion (f_push = 10 N on the linear push) [s]
REAR_WALL_AFTER_S = 0.150  # the force stays ~0 this long after the snap [s]

# --- tolerances -----------------------------------------------------------------------------------
FILTER_TOL = 1e-9  # smoother and running mean against the references [N]
WELFORD_TOL = 1e-12  # relative, against numpy's two-pass mean and std [-]
QUOTIENT_TOL = 1e-9  # CCI and rate quotients against their recomputation [-], [N/s]
DETACH_WITHIN_S = 0.030  # a snap-in is detected this soon after it [s]
ESTABLISH_WITHIN_S = 0.100  # CEI establishment this soon after f_c reaches E * f_push [s]
REESTABLISH_WITHIN_S = 0.100  # re-establishment this soon after the force starts rising again [s]
FC_WITHIN_S = 0.050  # the F_c baseline sees a crossing within one window of smoothing delay [s]
RHO_C_TOL = 0.1  # mean CCI against the force gain [-]
RATE_PATTERN_FACTOR = 2.0  # the mean force rate differs at least this much between patterns [-]
RHO_E_TOL = 0.01  # settled CEI against the contact force ratio [-]
# A smoothed push this far from min_push_n (or its rise over a stride this far from min_dpush_n)
# is on a known side of it: the core's compensated sums and the test's reference Bartlett
# (numpy's convolve, whose rounding depends on the CPU) differ by a few ulps, never by this [N].
BOUNDARY_MARGIN_N = 1e-6
NOISE_BOUND_N = 5 * NOISE_N  # the raw force noise stays within this of its mean [N]
# The 50-sample Bartlett window passes ~1/sqrt(38) of white noise; 5 sigma of that, rounded up [N].
SMOOTHED_NOISE_BOUND_N = 5 * NOISE_N / math.sqrt(38)

# The stride's difference quotient sees a change for one window plus one stride,
# so nothing settled is read before this long into an MP [s].
SETTLE_S = 0.100


# --------------------------------------------------------------------------- slow references
def reference_kernel(n: int) -> np.ndarray:
    """The Bartlett kernel of ``n`` samples as the docstring builds it: two boxes convolved."""
    a = (n + 1) // 2
    b = n + 1 - a
    return np.convolve(np.ones(a) / a, np.ones(b) / b)


def reference_bartlett(x: np.ndarray, n: int) -> np.ndarray:
    """Full-window causal convolution, the history before x[0] filled with x[0]."""
    padded = np.concatenate([np.full(n - 1, x[0]), x])
    return np.convolve(padded, reference_kernel(n), mode="valid")


# --------------------------------------------------------------------------- synthetic traces
@dataclass
class Trace:
    """One attempt's ticks: the inputs of ``update`` and where the injected events are."""

    f_c_raw: np.ndarray  # (T,) [N]
    f_push: np.ndarray  # (T,) [N]
    phase: list[Phase]
    mp_id: list[int]
    attempt: list[int]
    insertion_start: int  # index of the first insertion tick
    marks_s: dict[str, float] = field(default_factory=dict)  # event times since the insertion start [s]

    def t_ns(self, i: int) -> int:
        return T0_NS + i * DT_NS


def insertion_push(pattern: str, n: int) -> np.ndarray:
    return np.array([F_PUSH_N * profile_fraction(pattern, i * DT_S, T_PUSH_S) for i in range(n)])


def make_trace(
    pattern: str = "linear",
    *,
    gain: float = 1.0,
    seed: int = SEED,
    contact_ratio: float = 1.0,
    snap_t_s: float | None = None,
    snap_at_push_n: float | None = None,
    rear_wall_after_s: float | None = None,
    contact_force: bool = True,
    insertion_force: bool = True,
    snap_s: float = SNAP_S,
) -> Trace:
    """Contact MP then insertion MP of one attempt.

    Args:
        pattern: rising pattern of the insertion push.
        gain: f_c / f_push during the insertion while the cable rests on the clip [-].
        seed: seed of the force noise.
        contact_ratio: f_c / f_push the contact force settles at [-].
        snap_t_s: time of the snap-in drop since the insertion start [s].
        snap_at_push_n: or: snap when the push first reaches this [N].
        rear_wall_after_s: the force rises again this long after the drop ended [s].
        contact_force, insertion_force: False leaves only noise in that MP.
        snap_s: how long the snap's drop takes [s].
    """
    rng = np.random.default_rng(seed)
    n_c = round(CONTACT_S / DT_S)
    n_i = round(T_PUSH_S / DT_S)
    t_c = np.arange(n_c) * DT_S
    t_i = np.arange(n_i) * DT_S
    fp_c = np.full(n_c, F_PUSH_CONTACT_N)
    fc_c = np.clip((t_c - CONTACT_APPROACH_S) * CONTACT_RATE_N_S, 0.0, contact_ratio * F_PUSH_CONTACT_N)
    fp_i = insertion_push(pattern, n_i)
    fc_i = gain * fp_i
    marks: dict[str, float] = {}
    if snap_at_push_n is not None:
        snap_t_s = float(t_i[np.argmax(fp_i >= snap_at_push_n)])
    if snap_t_s is not None:
        marks["snap"] = snap_t_s
        remaining = np.clip(1.0 - (t_i - snap_t_s) / snap_s, 0.0, 1.0)
        fc_i = np.where(t_i >= snap_t_s, fc_i * remaining, fc_i)
        if rear_wall_after_s is not None:
            t_rise = snap_t_s + snap_s + rear_wall_after_s
            marks["rise"] = t_rise
            rising = np.minimum(REGAIN_RATE_N_S * (t_i - t_rise), gain * fp_i)
            fc_i = np.where(t_i >= t_rise, rising, fc_i)
    if not contact_force:
        fc_c = np.zeros(n_c)
    if not insertion_force:
        fc_i = np.zeros(n_i)
    f_c = np.concatenate([fc_c, fc_i])
    reach = np.flatnonzero(fc_c >= EstimatorConfig().E * F_PUSH_CONTACT_N)
    if contact_force and reach.size:
        marks["reach_E"] = (reach[0] - n_c) * DT_S  # negative: in the contact MP
    return Trace(
        f_c_raw=f_c + rng.normal(0.0, NOISE_N, f_c.size),
        f_push=np.concatenate([fp_c, fp_i]),
        phase=[Phase.CONTACT] * n_c + [Phase.INSERTION] * n_i,
        mp_id=[CONTACT_MP] * n_c + [INSERTION_MP] * n_i,
        attempt=[ATTEMPT] * (n_c + n_i),
        insertion_start=n_c,
        marks_s=marks,
    )


def run(trace: Trace, est: ContactEstimator | None = None) -> tuple[ContactEstimator, list[Output]]:
    est = est or ContactEstimator()
    update = est.update
    f_c = trace.f_c_raw.tolist()
    f_p = trace.f_push.tolist()
    outs = [
        update(T0_NS + i * DT_NS, f_c[i], f_p[i], trace.phase[i], trace.mp_id[i], trace.attempt[i])
        for i in range(len(f_c))
    ]
    return est, outs


def transitions(est: ContactEstimator, trace: Trace, detector: str = "cci") -> list[tuple[int, float]]:
    """(state, time since the insertion start [s]) of each entry of zeta after the first."""
    start = trace.t_ns(trace.insertion_start)
    pairs = zip(est.zeta(detector), est.zeta_times_ns(detector), strict=True)
    return [(s, (t - start) * 1e-9) for s, t in list(pairs)[1:]]


def first_after(pairs: list[tuple[int, float]], state: int, t_s: float) -> float | None:
    """Delay [s] from ``t_s`` to the first transition to ``state`` at or after it."""
    later = [t - t_s for s, t in pairs if s == state and t >= t_s - 1e-12]
    return later[0] if later else None


# =========================================================================== smoothing, statistics
@pytest.mark.parametrize("n", [1, 2, 5, 49, 50])
def test_bartlett_equals_a_full_window_causal_convolution_sample_by_sample(n: int) -> None:
    x = 3.0 + np.random.default_rng(SEED + n).normal(0.0, 1.0, 3000)
    smoother = Bartlett(n)
    got = np.array([smoother.push(v) for v in x.tolist()])
    np.testing.assert_allclose(got, reference_bartlett(x, n), rtol=0.0, atol=FILTER_TOL)


@pytest.mark.parametrize("n", [1, 5, 49, 51])
def test_for_odd_n_the_two_boxes_make_numpys_bartlett_window_normalised(n: int) -> None:
    w = np.bartlett(n + 2)[1:-1]
    np.testing.assert_allclose(reference_kernel(n), w / w.sum(), rtol=0.0, atol=1e-15)
    m = (n + 1) // 2  # the docstring's (1, 2, .., M, .., 2, 1) / M^2
    triangle = np.concatenate([np.arange(1, m + 1), np.arange(m - 1, 0, -1)]) / m**2
    np.testing.assert_allclose(reference_kernel(n), triangle, rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("n", [2, 50])
def test_for_even_n_the_two_boxes_make_a_two_sample_topped_triangle(n: int) -> None:
    m = n // 2  # the docstring's (1, .., M, M, .., 1) / (M (M + 1))
    topped = np.concatenate([np.arange(1, m + 1), np.arange(m, 0, -1)]) / (m * (m + 1))
    np.testing.assert_allclose(reference_kernel(n), topped, rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("n", [1, 2, 5, 49, 50])
def test_bartlett_lags_a_ramp_by_its_group_delay_of_half_the_window_minus_one(n: int) -> None:
    slope = 0.37  # [N/sample]
    x = 2.0 + slope * np.arange(400)
    smoother = Bartlett(n)
    got = np.array([smoother.push(v) for v in x.tolist()])
    full = slice(n - 1, None)  # from here on the window holds only ramp samples
    delay = (x[full] - got[full]) / slope
    np.testing.assert_allclose(delay, (n - 1) / 2, rtol=0.0, atol=FILTER_TOL)


def test_bartlett_starts_at_its_first_sample_with_no_transient_towards_zero() -> None:
    smoother = Bartlett(50)
    assert [smoother.push(7.25) for _ in range(60)] == [7.25] * 60


def test_a_bartlett_window_shorter_than_one_sample_is_refused() -> None:
    with pytest.raises(ConfigError) as err:
        Bartlett(0)
    assert "at least 1 sample" in str(err.value)


RM_WINDOW = 25  # the first of the two means of a 50-sample window [samples]
RM_SAMPLES = 2_000_000
RM_OFFSET_N = 1e6  # a large offset makes every rounding of a running sum count [N]


@pytest.fixture(scope="module")
def offset_trace() -> tuple[np.ndarray, np.ndarray]:
    """A long large-offset trace and its exact window means (offset taken out exactly first)."""
    x = RM_OFFSET_N + np.random.default_rng(SEED).normal(0.0, 1.0, RM_SAMPLES)
    # Near 1e6 both x and the offset are doubles within a factor 2: x - offset is exact.
    windows = np.lib.stride_tricks.sliding_window_view(x - RM_OFFSET_N, RM_WINDOW)
    return x, RM_OFFSET_N + windows.mean(axis=1)


def test_running_mean_stays_on_the_exact_window_mean_over_two_million_samples(
    offset_trace: tuple[np.ndarray, np.ndarray],
) -> None:
    x, exact = offset_trace
    push = RunningMean(RM_WINDOW).push
    got = np.array([push(v) for v in x.tolist()])[RM_WINDOW - 1 :]
    err = np.abs(got - exact)
    assert err.max() < FILTER_TOL, f"worst error {err.max():.3g} N at sample {err.argmax() + RM_WINDOW - 1}"


def test_the_running_mean_reference_catches_a_naive_running_sum(
    offset_trace: tuple[np.ndarray, np.ndarray],
) -> None:
    # The same data through an uncompensated s += x_new - x_old (numpy's cumsum
    # adds in order): it drifts past the tolerance, so the test above can fail.
    x, exact = offset_trace
    d = x[RM_WINDOW - 1 :] - np.concatenate([[0.0], x[:-RM_WINDOW]])
    naive = np.cumsum(np.concatenate([[x[: RM_WINDOW - 1].sum()], d]))[1:] / RM_WINDOW
    assert np.abs(naive - exact).max() > 10 * FILTER_TOL


def test_welford_equals_numpys_two_pass_mean_and_population_std_at_every_step() -> None:
    x = 5.0 + 3.0 * np.random.default_rng(SEED).standard_normal(1500)
    w = Welford()
    for i, v in enumerate(x.tolist()):
        w.push(v)
        head = x[: i + 1]
        assert w.n == i + 1
        assert w.mean == pytest.approx(np.mean(head), rel=WELFORD_TOL, abs=WELFORD_TOL)
        assert w.std == pytest.approx(np.std(head, ddof=0), rel=WELFORD_TOL, abs=WELFORD_TOL)
    w.reset()
    assert (w.n, w.mean, w.std) == (0, 0.0, 0.0)


# =========================================================================== indicators
def test_the_cei_is_the_smoothed_force_over_the_equally_smoothed_push_and_zero_below_min_push() -> None:
    cfg = EstimatorConfig()
    n = cfg.samples(cfg.window_s)
    # Pushes well clear of min_push_n on either side: at the boundary itself the core's
    # compensated sums and the reference may round to different sides.
    pushes = np.repeat([0.0, 0.5, cfg.min_push_n * 0.9, cfg.min_push_n * 1.1, 6.0, 12.0], 2 * n)
    push_s = reference_bartlett(pushes, n)
    est = ContactEstimator(cfg)
    checked = 0
    for i, f_push in enumerate(pushes.tolist()):
        out = est.update(T0_NS + i * DT_NS, 5.0, f_push, Phase.PAUSE, CONTACT_MP, ATTEMPT)
        if abs(push_s[i] - cfg.min_push_n) < BOUNDARY_MARGIN_N:
            continue  # the smoothed push crossing the boundary on its way between two levels
        checked += 1
        expected = out.f_c / push_s[i] if push_s[i] >= cfg.min_push_n else 0.0
        assert out.rho_e == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert checked > len(pushes) - 10


@pytest.mark.parametrize("side", [-1.0, 1.0], ids=["just_below", "just_above"])
def test_a_steady_push_a_margin_below_min_push_gives_a_cei_of_0_and_a_margin_above_the_quotient(
    side: float,
) -> None:
    # What the boundary means, tested a margin either side of it and never at it (where the
    # smoothing's last bit decides, and may decide differently on another CPU).
    cfg = EstimatorConfig()
    f_push = cfg.min_push_n + side * BOUNDARY_MARGIN_N
    f_c_n = 5.0
    est = ContactEstimator(cfg)
    for i in range(2 * cfg.samples(cfg.window_s)):  # the window full of the steady push
        out = est.update(T0_NS + i * DT_NS, f_c_n, f_push, Phase.PAUSE, CONTACT_MP, ATTEMPT)
    if side < 0:
        assert out.rho_e == 0.0
    else:
        assert out.rho_e == pytest.approx(f_c_n / f_push, rel=1e-9)


def test_a_push_below_min_push_never_establishes_contact_however_large_the_force() -> None:
    est = ContactEstimator()
    for i in range(500):
        out = est.update(T0_NS + i * DT_NS, 50.0, 0.5, Phase.CONTACT, CONTACT_MP, ATTEMPT)
        assert out.rho_e == 0.0
    assert all(est.zeta(d) == (0,) for d in DETECTORS)


@pytest.mark.parametrize("pattern", RISING)
def test_cci_and_rate_are_difference_quotients_over_one_stride_of_the_smoothed_force(pattern: str) -> None:
    cfg = EstimatorConfig()
    k = cfg.samples(cfg.stride_s)
    trace = make_trace(pattern)
    _, outs = run(trace)
    ins = outs[trace.insertion_start :]
    f_c = np.array([o.f_c for o in ins])
    # The push is smoothed by the same window as the force (same group delay).
    n = cfg.samples(cfg.window_s)
    f_p = reference_bartlett(np.array([o.f_push for o in outs]), n)[trace.insertion_start :]
    d_fc = f_c[k:] - f_c[:-k]
    d_fp = f_p[k:] - f_p[:-k]
    valid = d_fp >= cfg.min_dpush_n
    # Validity is compared only where the reference's push rise is clear of min_dpush_n: at the
    # boundary itself the core's compensated sums and the reference may round to different sides.
    clear = np.abs(d_fp - cfg.min_dpush_n) >= BOUNDARY_MARGIN_N
    assert clear.sum() > clear.size - 10
    got = ins[k:]
    core_valid = np.array([o.rho_c_valid for o in got])
    assert core_valid[clear].tolist() == valid[clear].tolist()
    rho = np.array([o.rho_c for o in got])
    on, off = valid & clear, ~valid & clear
    np.testing.assert_allclose(rho[on], d_fc[on] / d_fp[on], rtol=1e-9, atol=QUOTIENT_TOL)
    assert np.all(rho[off] == 0.0)
    dfdt = np.array([o.dfdt for o in got])
    np.testing.assert_allclose(dfdt, d_fc / (k * cfg.dt_s), rtol=0.0, atol=QUOTIENT_TOL)
    # The stride history restarts with the MP: nothing is valid before it is full again.
    assert not any(o.rho_c_valid for o in ins[:k])


def test_invalid_cci_samples_neither_test_nor_update_the_statistics() -> None:
    # The exponential push is flat after ~800 ms: from then on no quotient is valid.
    trace = make_trace("exp")
    _, outs = run(trace)
    ins = outs[trace.insertion_start :]
    invalid_run = [o for o in ins[1000:] if not o.rho_c_valid]
    assert len(invalid_run) == len(ins) - 1000
    assert len({(o.mu, o.sigma) for o in invalid_run}) == 1
    assert invalid_run[0].sigma > 0.0  # the statistics did learn before


# =========================================================================== CEI establishment
def test_cei_establishment_happens_in_the_contact_mp_soon_after_the_force_reaches_e_times_the_push() -> None:
    trace = make_trace()
    est, outs = run(trace)
    establish = [i for i, o in enumerate(outs) if o.events]
    first = establish[0]
    assert trace.phase[first] == Phase.CONTACT
    # CEI establishment appends 1 to every detector's sequence at once.
    assert sorted(outs[first].events) == [(d, 1) for d in range(len(DETECTORS))]
    delay_s = (first - trace.insertion_start) * DT_S - trace.marks_s["reach_E"]
    assert 0.0 <= delay_s <= ESTABLISH_WITHIN_S, (
        f"established {delay_s * 1e3:.1f} ms after f_c reached E f_push"
    )
    for d in DETECTORS:
        assert est.zeta_times_ns(d)[1] == trace.t_ns(first)


def contact_mp_only(trace: Trace) -> Trace:
    n = trace.insertion_start
    return dataclasses.replace(
        trace,
        f_c_raw=trace.f_c_raw[:n],
        f_push=trace.f_push[:n],
        phase=trace.phase[:n],
        mp_id=trace.mp_id[:n],
        attempt=trace.attempt[:n],
    )


@pytest.mark.parametrize(("ratio", "established"), [(0.7, False), (0.8, True)])
def test_cei_establishes_only_when_the_contact_force_exceeds_e_times_the_push(
    ratio: float, established: bool
) -> None:
    assert (ratio > EstimatorConfig().E) == established
    # After a stretch, as on the cell: the CEI counts the force from the contact MP's first tick.
    est, outs = run(with_offset(contact_mp_only(make_trace(contact_ratio=ratio)), 0.0))
    assert est.zeta() == ((0, 1) if established else (0,))
    settled = np.array([o.rho_e for o in outs[-100:]])
    assert abs(settled.mean() - ratio) < RHO_E_TOL


def test_pure_noise_never_establishes_and_every_zeta_stays_zero_through_the_insertion() -> None:
    trace = make_trace(contact_force=False, insertion_force=False)
    est, outs = run(trace)
    assert all(est.zeta(d) == (0,) for d in DETECTORS)
    assert all(o.states == (0, 0, 0, 0) and not o.events for o in outs)


STRETCH_MP = 1
STRETCH_S = 0.3  # the stretch MP before the contact: no push along y [s]


def with_offset(trace: Trace, offset_n: float) -> Trace:
    """``trace`` with a stretch MP before it and a constant offset on the measured force throughout.

    On the route the cable's pull from the clip fixed last reads as +-1.2 N along
    the next fixture's insertion axis (measured at P2-P4 of the Table III board).
    """
    n = round(STRETCH_S / DT_S)
    noise = np.random.default_rng(SEED + 1).normal(0.0, NOISE_N, n)
    return dataclasses.replace(
        trace,
        f_c_raw=np.concatenate([offset_n + noise, trace.f_c_raw + offset_n]),
        f_push=np.concatenate([np.zeros(n), trace.f_push]),
        phase=[Phase.OTHER] * n + list(trace.phase),
        mp_id=[STRETCH_MP] * n + list(trace.mp_id),
        attempt=[ATTEMPT] * n + list(trace.attempt),
        insertion_start=trace.insertion_start + n,
    )


@pytest.mark.parametrize("offset_n", [-1.2, 1.2, 3.0])
def test_an_offset_of_the_measured_force_neither_establishes_early_nor_changes_the_attempt(
    offset_n: float,
) -> None:
    base = make_trace(snap_t_s=SNAP_T_S)
    trace = with_offset(base, offset_n)
    est, outs = run(trace)
    contact_start = trace.insertion_start - round(CONTACT_S / DT_S)
    first = next(i for i, o in enumerate(outs) if o.events)
    # Not in the free motion before the cable reaches the clip (the offset alone
    # is ~E times the push's first smoothed millisecond: rho_e was > 1 there).
    delay_s = (first - trace.insertion_start) * DT_S - base.marks_s["reach_E"]
    assert first > contact_start and 0.0 <= delay_s <= ESTABLISH_WITHIN_S, (
        f"established {delay_s * 1e3:.1f} ms after f_c reached E f_push"
    )
    free = outs[contact_start : contact_start + round(CONTACT_APPROACH_S / DT_S)]
    assert max(abs(o.rho_e) for o in free) < 1.0 - EstimatorConfig().E
    assert est.zeta() == (0, 1, 0)


def test_a_contact_below_e_stays_unestablished_on_top_of_an_offset() -> None:
    # 0.7 x 6 N + 1.2 N is 0.9 x the push: established if the offset counted.
    est, _ = run(with_offset(contact_mp_only(make_trace(contact_ratio=0.7)), 1.2))
    assert est.zeta() == (0,)


def test_a_missed_contact_stays_zero_even_if_the_insertion_then_loads_the_clip() -> None:
    # Changes are tested only after the CEI established contact in this attempt.
    trace = make_trace(contact_force=False, snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, _ = run(trace)
    assert all(est.zeta(d) == (0,) for d in DETECTORS)


# =========================================================================== CCI change detection
def test_a_snap_in_drop_gives_the_ideal_zeta_with_the_detachment_found_within_30_ms() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S)
    est, _ = run(trace)
    assert est.zeta("cci") == (0, 1, 0)
    delay = first_after(transitions(est, trace), 0, trace.marks_s["snap"])
    assert delay is not None and delay <= DETACH_WITHIN_S, f"detachment {delay} s after the snap"
    # the CEI establishment was in the contact MP
    assert transitions(est, trace)[0][1] < 0.0


def test_the_smoothed_force_follows_the_push_then_falls_to_zero_after_the_snap() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S)
    _, outs = run(trace)
    cfg = EstimatorConfig()
    snap = trace.insertion_start + round(SNAP_T_S / DT_S)
    window = cfg.samples(cfg.window_s)
    before = outs[snap - 300 : snap]
    lag_n = (window - 1) / 2 * (F_PUSH_N / T_PUSH_S) * DT_S  # group delay on the linear push [N]
    follow = np.array([o.f_push - o.f_c for o in before])
    assert abs(follow.mean() - lag_n) < SMOOTHED_NOISE_BOUND_N
    after = np.array([o.f_c for o in outs[snap + window + 2 : snap + 500]])
    assert np.abs(after).max() < SMOOTHED_NOISE_BOUND_N


def test_a_drop_then_a_rise_on_the_rear_wall_gives_zeta_0_1_0_1_within_100_ms_of_the_rise() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, _ = run(trace)
    pairs = transitions(est, trace)
    assert est.zeta("cci") == (0, 1, 0, 1), pairs
    delay = first_after(pairs, 1, trace.marks_s["rise"])
    assert delay is not None and delay <= REESTABLISH_WITHIN_S


def test_the_transient_of_a_detected_change_is_neither_tested_nor_learnt() -> None:
    cfg = EstimatorConfig()
    trace = make_trace("linear", snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, outs = run(trace)
    detect = next(i for i, o in enumerate(outs) if (0, 0) in [(d, s) for d, s in o.events if d == 0])
    frozen = outs[detect : detect + cfg.samples(cfg.rearm_s)]
    # Cumulative statistics, as the paper's: frozen through the transient ...
    assert all((o.mu, o.sigma) == (outs[detect].mu, outs[detect].sigma) for o in frozen)
    assert not any(e for o in frozen[1:] for e in o.events if e[0] == 0)


def test_a_slow_drop_keeps_the_test_frozen_until_it_has_left_the_quotient() -> None:
    # A drop over 60 ms is detected at its start and stays in the stride quotient
    # for 60 ms + window + stride: past the fixed freeze, its extreme samples would
    # be learnt and widen sigma so much that the rise back on the rear wall hid.
    cfg = EstimatorConfig()
    trace = make_trace("linear", snap_t_s=SNAP_T_S, snap_s=0.060, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, outs = run(trace)
    detect = next(i for i, o in enumerate(outs) if (0, 0) in o.events)
    held = next(i for i in range(detect, len(outs)) if outs[i].sigma != outs[detect].sigma) - detect
    assert held > cfg.samples(cfg.rearm_s)
    assert outs[detect + held].sigma < 2 * outs[detect].sigma  # what it learns next is no transient
    pairs = transitions(est, trace)
    assert est.zeta("cci") == (0, 1, 0, 1), pairs
    delay = first_after(pairs, 1, trace.marks_s["rise"])
    assert delay is not None and delay <= REESTABLISH_WITHIN_S


def test_with_a_rearm_covering_the_transient_the_rise_is_found_within_100_ms() -> None:
    # The same trace as the xfail above, the freeze lengthened to window + stride:
    # the scenario is sound, the default rearm_s is what misses it.
    cfg = EstimatorConfig(rearm_s=SETTLE_S)
    trace = make_trace("linear", snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, _ = run(trace, ContactEstimator(cfg))
    pairs = transitions(est, trace)
    assert est.zeta("cci") == (0, 1, 0, 1), pairs
    delay = first_after(pairs, 1, trace.marks_s["rise"])
    assert delay is not None and delay <= REESTABLISH_WITHIN_S


NO_CHANGE_SEEDS = range(100, 110)


@pytest.mark.parametrize(
    "pattern",
    [
        "linear",
        "log",
        "exp",
    ],
)
def test_no_change_gives_no_false_detachment_over_ten_seeds(pattern: str) -> None:
    false_alarms = {}
    for seed in NO_CHANGE_SEEDS:
        est, _ = run(make_trace(pattern, seed=seed))
        if est.zeta("cci") != (0, 1):
            false_alarms[seed] = est.zeta("cci")
    assert false_alarms == {}


def armed_insertion(
    outs: list[Output], trace: Trace, t_from_s: float = 0.0, t_to_s: float = T_PUSH_S
) -> list[Output]:
    """The insertion outputs with a valid CCI and the push at least min_push_n, in [t_from_s, t_to_s)."""
    cfg = EstimatorConfig()
    lo = trace.insertion_start + round(t_from_s / DT_S)
    hi = trace.insertion_start + round(t_to_s / DT_S)
    return [o for o in outs[lo:hi] if o.rho_c_valid and o.f_push >= cfg.min_push_n]


@pytest.mark.parametrize("gain", [1.0, 0.6])
@pytest.mark.parametrize("pattern", RISING)
def test_the_mean_cci_over_the_armed_insertion_is_the_gain_whatever_the_pattern(
    pattern: str, gain: float
) -> None:
    trace = make_trace(pattern, gain=gain)
    _, outs = run(trace)
    rho = np.array([o.rho_c for o in armed_insertion(outs, trace)])
    assert abs(rho.mean() - gain) < RHO_C_TOL, f"mean rho_c {rho.mean():.3f} over {rho.size} samples"


@pytest.mark.parametrize("gain", [1.0, 0.6])
def test_the_mean_force_rate_over_the_same_samples_depends_on_the_pattern(gain: float) -> None:
    means = {}
    for pattern in RISING:
        trace = make_trace(pattern, gain=gain)
        _, outs = run(trace)
        means[pattern] = np.mean([o.dfdt for o in armed_insertion(outs, trace)])
    assert max(means.values()) > RATE_PATTERN_FACTOR * min(means.values()), means


# On a common stretch of the insertion, every pattern valid and past the MP-start transient [s].
COMMON_FROM_S, COMMON_TO_S = 0.2, 0.6


@pytest.mark.parametrize("pattern", ["linear", "log", "exp"])
def test_on_a_common_stretch_the_cci_is_the_gain_for_every_pattern(pattern: str) -> None:
    trace = make_trace(pattern)
    _, outs = run(trace)
    rho = np.array([o.rho_c for o in armed_insertion(outs, trace, COMMON_FROM_S, COMMON_TO_S)])
    assert rho.size == round((COMMON_TO_S - COMMON_FROM_S) / DT_S)
    assert abs(rho.mean() - 1.0) < RHO_C_TOL, f"mean rho_c {rho.mean():.3f}"


def test_on_a_common_stretch_the_mean_force_rate_differs_between_patterns() -> None:
    means = {}
    for pattern in RISING:
        trace = make_trace(pattern)
        _, outs = run(trace)
        means[pattern] = np.mean([o.dfdt for o in armed_insertion(outs, trace, COMMON_FROM_S, COMMON_TO_S)])
    assert max(means.values()) > RATE_PATTERN_FACTOR * min(means.values()), means


SETTLED_SIGMA_MAX = (
    0.2  # sigma of rho_c once learnt on a settled contact; the quotient noise is <= 0.1 here [-]
)
LEARNT_BY_S = 0.4  # every pattern has had its warm-up by then [s]


@pytest.mark.parametrize(
    "pattern",
    ["linear", "log", "exp"],
)
def test_the_cci_statistics_learn_the_settled_contact_not_the_contact_mps_unloading(pattern: str) -> None:
    trace = make_trace(pattern)
    _, outs = run(trace)
    learnt = outs[trace.insertion_start + round(LEARNT_BY_S / DT_S)]
    assert learnt.sigma > 0.0
    assert abs(learnt.mu - 1.0) < RHO_C_TOL
    assert learnt.sigma < SETTLED_SIGMA_MAX, f"sigma {learnt.sigma:.3f} after {LEARNT_BY_S} s"


SNAP_AT_PUSH_N = 10.0


@pytest.mark.parametrize("pattern", RISING)
def test_a_drop_at_the_same_push_level_is_detected_by_the_cci_for_every_pattern(pattern: str) -> None:
    trace = make_trace(pattern, snap_at_push_n=SNAP_AT_PUSH_N)
    est, _ = run(trace)
    pairs = transitions(est, trace)
    snap = trace.marks_s["snap"]
    assert [s for s, t in pairs if t < snap] == [1], f"state before the snap: {pairs}"
    delay = first_after(pairs, 0, snap)
    assert delay is not None and delay <= DETACH_WITHIN_S, f"{pattern}: detachment {delay} s after the snap"


# =========================================================================== the F_c baseline


def test_the_fc_baseline_never_arms_when_the_insertion_force_stays_below_f_c() -> None:
    cfg = EstimatorConfig()
    gain = 0.1
    assert gain * F_PUSH_N + NOISE_BOUND_N < cfg.F_c_n
    trace = make_trace(gain=gain)
    est, _ = run(trace)
    assert est.zeta("fc") == (0, 1)


def test_the_fc_baseline_never_arms_when_no_force_of_the_attempt_exceeds_f_c() -> None:
    # The rule itself holds once the contact MP's force is below F_c too.
    cfg = EstimatorConfig(F_c_n=7.0)
    gain = 0.3
    assert max(F_PUSH_CONTACT_N, gain * F_PUSH_N) + NOISE_BOUND_N < cfg.F_c_n
    trace = make_trace(gain=gain)
    est, _ = run(trace, ContactEstimator(cfg))
    assert est.zeta("fc") == (0, 1)


def test_the_fc_baseline_reads_a_fall_below_f_c_as_detachment_and_a_rise_above_as_re_establishment() -> None:
    cfg = EstimatorConfig()
    trace = make_trace("linear", snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, _ = run(trace)
    pairs = transitions(est, trace, "fc")
    delay = first_after(pairs, 0, trace.marks_s["snap"])
    assert delay is not None and delay <= FC_WITHIN_S
    crossing = trace.marks_s["rise"] + cfg.F_c_n / REGAIN_RATE_N_S  # the raw force crosses F_c again
    delay = first_after(pairs, 1, crossing)
    assert delay is not None and delay <= FC_WITHIN_S
    assert est.zeta("fc")[-2:] == (0, 1)


# =========================================================================== sequences
def test_every_transition_carries_the_sim_time_of_its_tick() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est = ContactEstimator()
    update = est.update
    seen = {d: [T0_NS] for d in DETECTORS}
    for i, (fc, fp) in enumerate(zip(trace.f_c_raw.tolist(), trace.f_push.tolist(), strict=True)):
        t_ns = trace.t_ns(i)
        out = update(t_ns, fc, fp, trace.phase[i], trace.mp_id[i], trace.attempt[i])
        for index, state in out.events:
            name = DETECTORS[index]
            seen[name].append(t_ns)
            assert est.zeta(name)[-1] == state
            assert est.zeta_times_ns(name)[-1] == t_ns
        assert out.states == tuple(est.zeta(d)[-1] for d in DETECTORS)
    for d in DETECTORS:
        assert est.zeta_times_ns(d) == tuple(seen[d])
        assert len(est.zeta_times_ns(d)) == len(est.zeta(d))
    assert len(est.zeta("cci")) >= 3  # the run did produce transitions


def test_a_new_attempt_restarts_every_zeta_at_zero_with_its_own_start_time() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S)
    est, _ = run(trace)
    assert est.zeta("cci") == (0, 1, 0)
    t_ns = trace.t_ns(len(trace.f_c_raw))
    out = est.update(t_ns, 0.0, 0.0, Phase.OTHER, NEXT_MP, ATTEMPT + 1)
    assert out.states == (0, 0, 0, 0)
    for d in DETECTORS:
        assert est.zeta(d) == (0,)
        assert est.zeta_times_ns(d) == (t_ns,)


def test_the_same_attempt_keeps_its_zeta_across_mps() -> None:
    trace = make_trace("linear", snap_t_s=SNAP_T_S)
    est, _ = run(trace)
    before = est.zeta("cci"), est.zeta_times_ns("cci")
    est.update(trace.t_ns(len(trace.f_c_raw)), 0.0, 0.0, Phase.OTHER, NEXT_MP, ATTEMPT)
    assert (est.zeta("cci"), est.zeta_times_ns("cci")) == before


def two_insertion_mps(switch_mp: bool, drop_after_switch_s: float) -> tuple[Trace, int]:
    """A linear insertion whose set-point id changes at 1.5 s (or not), a drop soon after."""
    trace = make_trace("linear", snap_t_s=SNAP_T_S + drop_after_switch_s)
    switch = trace.insertion_start + round(SNAP_T_S / DT_S)
    if switch_mp:
        trace.mp_id[switch:] = [NEXT_MP] * (len(trace.mp_id) - switch)
    return trace, switch


def test_a_new_mp_id_restarts_the_statistics_and_the_stride() -> None:
    cfg = EstimatorConfig()
    trace, switch = two_insertion_mps(switch_mp=True, drop_after_switch_s=1.0)
    _, outs = run(trace)
    assert outs[switch - 1].sigma > 0.0 and abs(outs[switch - 1].mu - 1.0) < RHO_C_TOL
    k = cfg.samples(cfg.stride_s)
    for o in outs[switch : switch + k]:
        assert (o.mu, o.sigma, o.rho_c_valid) == (0.0, 0.0, False)


def test_a_new_mp_id_restarts_the_warm_up_so_an_early_drop_is_only_learnt() -> None:
    cfg = EstimatorConfig()
    k = cfg.samples(cfg.stride_s)
    drop_s = (k + 10) * DT_S  # valid again, still inside the new MP's warm-up
    armed_after = (k + 1 + cfg.samples(cfg.warmup_s)) * DT_S
    same, switch = two_insertion_mps(switch_mp=False, drop_after_switch_s=drop_s)
    est, _ = run(same)
    delay = first_after(transitions(est, same), 0, same.marks_s["snap"])
    assert delay is not None and delay <= DETACH_WITHIN_S  # without the switch it is detected
    new, switch = two_insertion_mps(switch_mp=True, drop_after_switch_s=drop_s)
    est, _ = run(new)
    switch_s = (switch - new.insertion_start) * DT_S
    early = [(s, t) for s, t in transitions(est, new) if switch_s <= t < switch_s + armed_after]
    assert early == []


def test_max_transitions_bounds_every_zeta_which_keeps_alternating_and_the_state_stays_current() -> None:
    bound = 3
    # The measured force drops to 0 and comes back every 200 ms.
    trace = make_trace("linear")
    ins = np.arange(len(trace.f_c_raw)) - trace.insertion_start
    off = (ins > 500) & ((ins // 200) % 2 == 1)
    trace.f_c_raw = np.where(off, trace.f_c_raw - trace.f_push, trace.f_c_raw)
    unbounded, _ = run(trace, ContactEstimator(EstimatorConfig(max_transitions=1000)))
    assert len(unbounded.zeta("fc")) > bound
    est, outs = run(trace, ContactEstimator(EstimatorConfig(max_transitions=bound)))
    for d in DETECTORS:
        z = est.zeta(d)
        assert len(z) <= bound
        assert len(est.zeta_times_ns(d)) == len(z)
        # A full sequence keeps its first entries, still alternating ...
        assert z == unbounded.zeta(d)[: len(z)]
        assert all(a != b for a, b in zip(z, z[1:], strict=False))
        # ... and the current state is still reported.
        assert outs[-1].states[DETECTORS.index(d)] == unbounded.zeta(d)[-1]


# =========================================================================== constant state
# The state's size is checked here; the per-tick cost over a long run is a benchmark
# (clipfix-bench estimator: us_per_tick_first_minute and us_per_tick_last_minute).
LONG_SAMPLES = 300_000
EARLY_FROM = 1_000  # past the warm-up, when every test already runs [samples]


def _containers(obj: object, path: str = "est", depth: int = 0) -> Iterator[tuple[str, int]]:
    """(path, length) of every list, tuple, dict, set or deque reachable from ``obj``'s attributes."""
    if depth > 4:
        return
    names: list[str] = list(getattr(obj, "__dict__", {}))
    for cls in type(obj).__mro__:
        names += [s for s in getattr(cls, "__slots__", ()) if hasattr(obj, s)]
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, list | tuple | dict | set | deque):
            yield f"{path}.{name}", len(value)
            if isinstance(value, list | tuple):
                for i, item in enumerate(value):
                    if hasattr(item, "__dict__") or hasattr(type(item), "__slots__"):
                        yield from _containers(item, f"{path}.{name}[{i}]", depth + 1)
        elif (hasattr(value, "__dict__") or hasattr(type(value), "__slots__")) and not isinstance(
            value, type | EstimatorConfig
        ):
            yield from _containers(value, f"{path}.{name}", depth + 1)


def _feed_insertion(est: ContactEstimator, start: int, stop: int, noise: Sequence[float]) -> None:
    """Feed ticks start..stop of a push rising at 10 N/s."""
    update = est.update
    for i in range(start, stop):
        f_push = 1.0 + 0.01 * i
        update(
            T0_NS + i * DT_NS, f_push + noise[i % len(noise)], f_push, Phase.INSERTION, INSERTION_MP, ATTEMPT
        )


def test_the_state_does_not_grow_with_the_run_length() -> None:
    est = ContactEstimator()
    for i in range(600):  # establish contact first (after a stretch: the CEI's tare), so that every test runs
        f_c, phase, mp = (
            (0.0, Phase.OTHER, STRETCH_MP) if i < 100 else (F_PUSH_CONTACT_N, Phase.CONTACT, CONTACT_MP)
        )
        est.update(T0_NS - (600 - i) * DT_NS, f_c, F_PUSH_CONTACT_N * (i >= 100), phase, mp, ATTEMPT)
    assert est.zeta() == (0, 1)
    noise = np.random.default_rng(SEED).normal(0.0, NOISE_N, 65_537).tolist()
    _feed_insertion(est, 0, EARLY_FROM, noise)
    sizes_early = {p: n for p, n in _containers(est) if ".seqs[" not in p}
    _feed_insertion(est, EARLY_FROM, LONG_SAMPLES, noise)
    sizes_late = {p: n for p, n in _containers(est) if ".seqs[" not in p}
    assert sizes_early, "found no internal buffers to compare"
    assert sizes_late == sizes_early
    # Contact-state sequences are bounded, not constant: transitions may append.
    for d in DETECTORS:
        assert len(est.zeta(d)) <= est.config.max_transitions
    assert est.ticks == 600 + LONG_SAMPLES


# =========================================================================== configuration
def test_the_defaults_are_the_papers_numbers() -> None:
    cfg = EstimatorConfig()
    assert (cfg.window_s, cfg.E, cfg.Z) == (0.050, 0.75, 2.807)


BAD_VALUES = [
    ("window_s", 0.0, "(0, 2] s"),
    ("window_s", -0.05, "(0, 2] s"),
    ("window_s", 2.5, "(0, 2] s"),
    ("window_s", 0.0004, "at least one sample"),
    ("window_s", math.inf, "(0, 2] s"),
    ("stride_s", 0.0, "(0, 2] s"),
    ("stride_s", 0.0004, "at least one sample"),
    ("E", 0.0, "(0, 10]"),
    ("E", -0.75, "(0, 10]"),
    ("E", 11.0, "(0, 10]"),
    ("E", "0.75", "(0, 10]"),
    ("Z", 0.0, "(0, 20]"),
    ("Z", -2.807, "(0, 20]"),
    ("Z", 25.0, "(0, 20]"),
    ("dt_s", 0.0, "[1e-05, 0.1] s"),
    ("dt_s", 0.5, "[1e-05, 0.1] s"),
    ("min_dpush_n", 0.0, "(0, 10] N"),
    ("min_push_n", -1.0, "(0, 40] N"),
    ("warmup_s", -0.1, "[0, 10] s"),
    ("rearm_s", -0.001, "[0, 10] s"),
    ("sigma_floor_cci", 0.0, "(0, 100]"),
    ("sigma_floor_dfdt", -1.0, "(0, 1e4] N/s"),
    ("F_c_n", 0.0, "(0, 40] N"),
    ("F_c_n", 41.0, "(0, 40] N"),
    ("cusum_k", -0.5, "[0, 10] sigma"),
    ("cusum_h", 0.0, "(0, 1000] sigma"),
    ("loading_min_rho", -10.0, "(-10, 10]"),
    ("max_transitions", 16.0, "[3, 1000]"),
    ("max_transitions", True, "[3, 1000]"),
    ("max_transitions", "16", "[3, 1000]"),
    ("max_transitions", 2, "[3, 1000]"),
    ("max_transitions", 1001, "[3, 1000]"),
]


@pytest.mark.parametrize(("name", "value", "valid"), BAD_VALUES)
def test_the_config_rejects_a_bad_value_naming_the_field_and_the_valid_range(
    name: str, value: object, valid: str
) -> None:
    kwargs: dict[str, Any] = {name: value}
    with pytest.raises(ConfigError) as err:
        EstimatorConfig(**kwargs)
    assert err.value.name == name
    assert err.value.value == value
    assert valid in str(err.value)


FLOAT_FIELDS = [f.name for f in dataclasses.fields(EstimatorConfig) if f.name != "max_transitions"]


@pytest.mark.parametrize("name", FLOAT_FIELDS)
@pytest.mark.parametrize("value", [math.nan, -math.inf])
def test_the_config_rejects_a_non_finite_value_in_every_field(name: str, value: float) -> None:
    kwargs: dict[str, Any] = {name: value}
    with pytest.raises(ConfigError) as err:
        EstimatorConfig(**kwargs)
    assert err.value.name == name
    assert "must be within" in str(err.value)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"warmup_s": 0.0, "rearm_s": 0.0, "cusum_k": 0.0},
        {"window_s": 0.001, "stride_s": 0.001},
        {"max_transitions": 3},
    ],
)
def test_the_config_accepts_the_edges_of_its_ranges(changes: dict[str, Any]) -> None:
    cfg = EstimatorConfig(**changes)
    ContactEstimator(cfg).update(T0_NS, 1.0, 1.0, Phase.CONTACT, CONTACT_MP, ATTEMPT)


# --- restarts: a new stream, a non-finite value ------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_a_non_finite_input_gives_a_neutral_tick_restarts_the_core_and_is_counted(bad: float) -> None:
    trace = make_trace(snap_t_s=SNAP_T_S)
    est, _ = run(trace)
    assert len(est.zeta()) > 1  # the run left a sequence ...
    out = est.update(T0_NS, bad, 1.0, Phase.INSERTION, INSERTION_MP, ATTEMPT)
    assert est.nonfinite == 1
    assert all(math.isfinite(x) for x in out[:9]) and out.states == (0, 0, 0, 0) and not out.events
    assert est.zeta() == (0,) and est.mp_id is None  # ... a fresh core has none


def test_after_a_non_finite_value_the_core_computes_what_a_fresh_core_does() -> None:
    trace = make_trace(snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    poisoned = ContactEstimator()
    run(make_trace(seed=SEED + 1), poisoned)
    poisoned.update(T0_NS, math.nan, 0.0, Phase.OTHER, 0, 0)

    _, after = run(trace, poisoned)
    fresh, expected = run(trace)

    assert after == expected  # NamedTuples of floats: exact
    assert poisoned.zeta() == fresh.zeta() and len(fresh.zeta()) > 2  # the test sees transitions


def test_finite_forces_whose_running_sums_overflow_restart_the_core_instead_of_poisoning_it() -> None:
    est = ContactEstimator()
    outs = [est.update(T0_NS + i * DT_NS, 1e308, 1e308, Phase.CONTACT, CONTACT_MP, ATTEMPT) for i in range(3)]
    assert est.nonfinite >= 1
    for out in outs:
        assert all(math.isfinite(x) for x in out[:9])
    # and it reads ordinary forces again at once
    out = est.update(T0_NS + 3 * DT_NS, 2.0, 4.0, Phase.CONTACT, CONTACT_MP, ATTEMPT)
    assert out.f_c == pytest.approx(2.0) and out.f_push == 4.0


def test_a_tick_of_a_new_stream_restarts_the_core_as_if_fresh() -> None:
    trace = make_trace(snap_t_s=SNAP_T_S, rear_wall_after_s=REAR_WALL_AFTER_S)
    est, _ = run(trace)
    f_c, f_p = trace.f_c_raw.tolist(), trace.f_push.tolist()

    after = [
        est.update(T0_NS + i * DT_NS, f_c[i], f_p[i], trace.phase[i], trace.mp_id[i], trace.attempt[i], 1)
        for i in range(len(f_c))
    ]
    fresh, expected = run(trace)

    assert est.restarts == 1 and est.nonfinite == 0
    assert after == expected
    assert est.zeta() == fresh.zeta()


def test_the_same_stream_never_restarts_the_core() -> None:
    est, _ = run(make_trace())
    assert est.restarts == 0 and est.nonfinite == 0
