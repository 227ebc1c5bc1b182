"""The contact estimator's pure core: CEI, CCI, the paper's baselines and CUSUM, one sample at a time.

No zenoh, msgpack or MuJoCo here, and no numpy in the per-sample path: at 1 kHz
the cost of a numpy call on a scalar (~1 us) would dominate. Every sample costs
the same constant work and no buffer grows with the length of a run.

Signals (per tick, both arms summed along the active fixture's insertion axis y):
``f_c_raw`` from ``O_F_ext_hat_K`` (the clip's resistance is positive) and the
applied feed-forward ``f_push`` from ``O_F_ff_K``.

How the indicators are taken from sampled, noisy data
-----------------------------------------------------
- **Smoothing**: a causal Bartlett window of ``window_s`` (50 ms) as two cascaded
  running means of lengths ``a = ceil(N/2)`` and ``b = N + 1 - a`` samples (their
  convolution is the triangle (1, 2, .., M, .., 2, 1)/M^2 for odd N; for even N
  the two-sample-topped (1, .., M, M, .., 1)/(M(M+1))). Running sums are
  Neumaier-compensated, so nothing drifts over hours. The buffers start filled
  with the first sample (no start-up transient towards 0).
- **CEI** ``rho_e = f_c / f_push``, 0 while ``f_push < min_push_n``; the push is
  smoothed by the same window as the force, so both carry the same delay.
  Establishment (state 0 -> 1) in the contact MP when ``rho_e > E``. In the
  contact MP ``f_c`` is counted from its value at the MP's first tick (the
  *tare* ``f_c0``, the smoothed force of the window before the push): the
  paper's CEI assumes ``f_c ~ 0`` before contact, but the arms' estimate
  carries an offset (a real Franka's ``O_F_ext_hat_K`` drifts by a few N, and
  on the route the cable's pull from the clip fixed last reads as +-1.2 N
  along y). An offset of ``E`` times the first millisecond's smoothed push
  (~1 N) set the CEI above ``E`` before the hands had moved.
- **CCI** ``rho_c = d f_c / d f_push`` as a difference quotient over a stride of
  ``stride_s`` (default: one window) of the *smoothed* force and the applied
  push: the noise of a 1 ms difference would swamp the quotient. A quotient is
  valid only when the (equally smoothed) push rose by at least ``min_dpush_n`` over the stride
  (the exponential push is flat after ~800 ms; dividing by ~0 is meaningless);
  invalid samples neither test nor update the statistics.
- **Test**: ``rho_c(t)`` against ``mu, sigma`` of the valid samples *before* it
  (Welford, O(1)): detachment below ``mu - Z sigma``, re-establishment above
  ``mu + Z sigma``. ``sigma`` is floored (``sigma_floor_cci`` = 0.3): the
  quotient's noise grows as the push flattens while the cumulative sigma
  remembers the quiet start, and Z = 2.807 applied to thousands of correlated
  samples would otherwise raise false detachments on a steady contact.
- **Warm-up and restarts**: the statistics restart when a new MP starts (a new
  ``mp_id``) and are cumulative from then on, as in the paper. For ``warmup_s``
  worth of valid samples with ``f_push >= min_push_n`` they only learn: at the
  start of the insertion MP the push restarts from 0 and the cable first
  settles back on the clip. After a detected transition the test is frozen for
  ``rearm_s`` = a window plus a stride, as long as the change stays in the
  quotient (it neither tests nor learns), so the transient of the change
  itself neither fires again nor inflates sigma: a detachment followed by the
  cable hitting the rear wall later shows as [.., 1, 0, 1]. A detachment is
  found at the start of the drop, and a snap's force may take 20-40 ms to
  fall: after a detachment the freeze lasts on while the samples stay below
  the band, until the drop has left the quotient.
- Changes are tested only after the CEI established contact in this attempt,
  and, in the insertion MP, once the clip is loaded by the rising push: a
  valid ``rho_c >= loading_min_rho`` (0) with ``f_push >= min_push_n``, held
  for ``quasi_static_s``. At the start of the insertion the push restarts from
  0 while the cable may still press the clip with the contact MP's force and
  unloads it slowly through the hands' damping (f_c falls as f_push rises,
  rho_c < 0): learnt as "normal", that would make the first rise look like a
  change. The F_c baseline obeys the same gate. (A gate on ``|rho_e - 1|``
  would be the paper's quasi-static condition, but a fast push such as the
  exponential one outruns the damped hands and f_c settles near half of it.)
  Samples feed the warm-up only while the clip is loading; an unloading sample
  before the gate latches discards what was learnt.
- **Baselines**, same samples, same rules: ``fc`` — a constant force threshold
  ``F_c``: armed once ``f_c`` has exceeded ``F_c`` in the insertion MP, detachment
  when it falls below, re-establishment when it rises above again; ``dfdt`` —
  ``d f_c / dt`` over the same stride under the same z-score test.
- **Beyond the paper**: ``cusum`` — two-sided CUSUM on ``rho_c`` standardised
  by its own cumulative ``mu, sigma`` (same warm-up): ``g+ = max(0, g+ + z - k)``,
  ``g- = max(0, g- - z - k)``; a transition when ``g > h``.

The contact-state sequence zeta of an attempt starts ``[0]`` and each detector
keeps its own; CEI establishment appends 1 to all of them.

Restarts
--------
A tick of another *stream* (``update(stream=...)``: the tick assembler started
over, e.g. on a sim restart) restarts everything, as a fresh core would
(counted in ``restarts``). So does a non-finite value met in the inputs or in
what a tick computed (counted in ``nonfinite``; e.g. finite but huge forces
whose running sums overflow): that tick returns a neutral output, all zeros,
and the next tick starts afresh. Without it one such sample left the running
sums inf or NaN for good. The check is one sum of the tick's results: constant
and small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import NamedTuple

from common.errors import ConfigError
from common.wire.vocabulary import DETECTOR_NAMES as DETECTORS

CCI, FC, DFDT, CUSUM = range(4)


class Phase(IntEnum):
    """How a tick is read: only the contact and insertion MPs decide anything."""

    OTHER = 0
    CONTACT = 1
    PAUSE = 2
    INSERTION = 3

    @staticmethod
    def of_mp(mp_name: str) -> Phase:
        return _PHASE_OF_MP.get(mp_name, Phase.OTHER)


_PHASE_OF_MP = {"contact": Phase.CONTACT, "pause": Phase.PAUSE, "insertion": Phase.INSERTION}


@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of the estimator (the paper's where it gives them).

    Attributes:
        dt_s: sample period [s].
        window_s: Bartlett window length [s] (paper: 50 ms).
        E: CEI establishment threshold (paper: 0.75).
        Z: z-score of the change tests (paper: 2.807, the 99.5 % interval).
        stride_s: difference stride of the CCI and rate quotients [s].
        min_dpush_n: least push rise over the stride for a valid CCI [N].
        min_push_n: push below which the CEI is 0 and no test is armed [N].
        loading_min_rho: the insertion tests arm once the clip loads again:
            rho_c at least this for ``quasi_static_s`` (no more unloading).
        warmup_s: valid samples before the test is armed at MP start [s].
        rearm_s: how long the tests pause after a transition [s]; a change stays in
            the stride quotient for a window plus a stride (100 ms).
        quasi_static_s: how long the quasi-static condition must hold [s].
        sigma_floor_cci: least sigma of the CCI test [-]: the smallest change
            flagged is a drop of the force gain rho_c ~ 1 by Z * 0.3 (84 %).
        sigma_floor_dfdt: least sigma of the rate test [N/s], the same share of
            the nominal rate F_push / T_push ~ 6.7 N/s.
        F_c_n: threshold of the constant-force baseline [N].
        cusum_k: CUSUM allowance [sigma].
        cusum_h: CUSUM decision interval [sigma].
        max_transitions: longest contact-state sequence kept per attempt.
    """

    dt_s: float = 0.001
    window_s: float = 0.050
    E: float = 0.75
    Z: float = 2.807
    stride_s: float = 0.050
    min_dpush_n: float = 0.15
    min_push_n: float = 1.0
    loading_min_rho: float = 0.0
    warmup_s: float = 0.050
    rearm_s: float = 0.100
    quasi_static_s: float = 0.050
    sigma_floor_cci: float = 0.3
    sigma_floor_dfdt: float = 2.0
    F_c_n: float = 3.0
    cusum_k: float = 2.0
    cusum_h: float = 20.0
    max_transitions: int = 16

    def __post_init__(self) -> None:
        rules: dict[str, tuple[float, float, str]] = {
            "dt_s": (1e-5, 0.1, "[1e-05, 0.1] s"),
            "window_s": (0.0, 2.0, "(0, 2] s and at least one sample"),
            "E": (0.0, 10.0, "(0, 10]"),
            "Z": (0.0, 20.0, "(0, 20]"),
            "stride_s": (0.0, 2.0, "(0, 2] s and at least one sample"),
            "min_dpush_n": (0.0, 10.0, "(0, 10] N"),
            "min_push_n": (0.0, 40.0, "(0, 40] N"),
            "loading_min_rho": (-10.0, 10.0, "(-10, 10]"),
            "warmup_s": (-1.0, 10.0, "[0, 10] s"),
            "rearm_s": (-1.0, 10.0, "[0, 10] s"),
            "quasi_static_s": (-1.0, 10.0, "[0, 10] s"),
            "sigma_floor_cci": (0.0, 100.0, "(0, 100]"),
            "sigma_floor_dfdt": (0.0, 1e4, "(0, 1e4] N/s"),
            "F_c_n": (0.0, 40.0, "(0, 40] N"),
            "cusum_k": (-1.0, 10.0, "[0, 10] sigma"),
            "cusum_h": (0.0, 1000.0, "(0, 1000] sigma"),
        }
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "max_transitions":
                if type(v) is not int or not 3 <= v <= 1000:
                    raise ConfigError(f.name, v, "must be an integer within [3, 1000]")
                continue
            lo, hi, text = rules[f.name]
            ok = type(v) in (int, float) and math.isfinite(v) and lo < v <= hi
            if f.name in ("warmup_s", "rearm_s", "quasi_static_s", "cusum_k"):
                ok = ok and v >= 0.0
            if not ok:
                raise ConfigError(f.name, v, f"must be within {text}")
        for name in ("window_s", "stride_s"):
            if round(getattr(self, name) / self.dt_s) < 1:
                raise ConfigError(name, getattr(self, name), f"must be at least one sample of {self.dt_s} s")

    def samples(self, seconds: float) -> int:
        return max(0, round(seconds / self.dt_s))


class RunningMean:
    """Mean of the last ``n`` samples, O(1), Neumaier-compensated."""

    __slots__ = ("_buf", "_i", "_n", "_sum", "_comp")

    def __init__(self, n: int) -> None:
        self._n = n
        self._buf = [0.0] * n
        self._i = 0
        self._sum = 0.0
        self._comp = 0.0

    def fill(self, x: float) -> None:
        self._buf = [x] * self._n
        self._sum = x * self._n
        self._comp = 0.0
        self._i = 0

    def push(self, x: float) -> float:
        buf = self._buf
        i = self._i
        d = x - buf[i]
        buf[i] = x
        self._i = i + 1 if i + 1 < self._n else 0
        # Neumaier: keep the rounding error of s + d in comp.
        s = self._sum
        t = s + d
        if abs(s) >= abs(d):
            self._comp += (s - t) + d
        else:
            self._comp += (d - t) + s
        self._sum = t
        return (t + self._comp) / self._n


class Bartlett:
    """Causal Bartlett (triangular) smoother of ``n`` samples as two cascaded running means.

    The two means are inlined here (the per-sample path); ``RunningMean`` is the
    same arithmetic, kept as the readable building block and for tests.
    """

    __slots__ = ("a", "b", "_m1", "_m2", "_started")

    def __init__(self, n: int) -> None:
        if n < 1:
            raise ConfigError("window", n, "must be at least 1 sample")
        self.a = (n + 1) // 2
        self.b = n + 1 - self.a
        self._m1 = RunningMean(self.a)
        self._m2 = RunningMean(self.b)
        self._started = False

    def push(self, x: float) -> float:
        if not self._started:
            self._m1.fill(x)
            self._m2.fill(x)
            self._started = True
        return self._m2.push(self._m1.push(x))

    def reset(self) -> None:
        self._started = False


class Welford:
    """Cumulative mean and standard deviation, O(1) per sample."""

    __slots__ = ("n", "mean", "_m2")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0

    def push(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self._m2 += d * (x - self.mean)

    @property
    def std(self) -> float:
        # Population standard deviation of the samples so far.
        return math.sqrt(self._m2 / self.n) if self.n > 1 else 0.0

    def reset(self) -> None:
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0


class Output(NamedTuple):
    """One tick's result."""

    f_c_raw: float
    f_c: float
    f_push: float
    rho_e: float
    rho_c: float
    rho_c_valid: bool
    mu: float
    sigma: float
    dfdt: float
    states: tuple[int, int, int, int]  # per DETECTORS
    events: tuple[tuple[int, int], ...]  # (detector index, new state) detected at this tick


_NEUTRAL = Output(0.0, 0.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, (0, 0, 0, 0), ())


class _Sequence:
    """One detector's contact-state sequence of the current attempt (bounded)."""

    __slots__ = ("zeta", "t_ns", "_max", "overflow")

    def __init__(self, max_len: int) -> None:
        self._max = max_len
        self.zeta: list[int] = [0]
        self.t_ns: list[int] = [0]
        self.overflow = 0

    def restart(self, t_ns: int) -> None:
        self.zeta = [0]
        self.t_ns = [t_ns]
        self.overflow = 0

    def append(self, state: int, t_ns: int) -> None:
        # A full sequence keeps its first entries (still alternating) and counts
        # the rest; the current state is tracked apart (ContactEstimator._state).
        if len(self.zeta) < self._max:
            self.zeta.append(state)
            self.t_ns.append(t_ns)
        else:
            self.overflow += 1


class _ZTest:
    """Z-score change test of one signal with restarts, warm-up and a sigma floor."""

    __slots__ = ("stats", "floor", "_need", "seen", "frozen", "_change")

    def __init__(self, floor: float) -> None:
        self.stats = Welford()
        self.floor = floor
        self._need = 0
        self.seen = 0
        self.frozen = 0
        self._change = 0  # the side of the band the last transition left by: -1 below, +1 above

    def restart(self, need: int) -> None:
        self.stats.reset()
        self._need = need
        self.seen = 0
        self.frozen = 0
        self._change = 0

    def freeze(self, n: int, change: int) -> None:
        """Neither test nor learn from the next ``n`` samples, nor after them while
        the samples stay beyond the band on the side of ``change`` (-1 a drop, +1 a rise).

        The detection comes at the start of a change, and a change that takes
        a while (a snap's force falls over 20-40 ms) stays in the quotient for
        longer than ``n``: learnt, its extreme samples widened sigma several
        times over and hid the re-establishment that followed.
        """
        self.frozen = n
        self._change = change

    def sigma(self) -> float:
        sigma = self.stats.std
        return sigma if sigma >= self.floor else self.floor

    def skip(self, x: float, z: float) -> bool:
        """Whether ``x`` falls in a freeze (and is neither tested nor learnt)."""
        if not self.frozen:
            return False
        self.frozen -= 1
        if not self.frozen and self.stats.n > 1:
            band = z * self.sigma()
            mean = self.stats.mean
            if self._change < 0 and x < mean - band:
                self.frozen = 1  # the drop is still in the quotient
        return True

    def step(self, x: float, state: int, z: float) -> int:
        """Test x against the samples before it, then add it; -1 detach, +1 re-establish."""
        if self.skip(x, z):
            return 0
        st = self.stats
        verdict = 0
        if self.seen >= self._need and st.n > 1:
            sigma = self.sigma()
            if state == 1 and x < st.mean - z * sigma:
                verdict = -1
            elif state == 0 and x > st.mean + z * sigma:
                verdict = 1
        st.push(x)
        self.seen += 1
        return verdict


class ContactEstimator:
    """CEI, CCI and the comparison detectors over one stream of ticks.

    Drive it with :meth:`update` once per tick, in tick order.
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config or EstimatorConfig()
        self.ticks = 0
        self.stream = 0  # the stream being read (see the module docstring, "Restarts")
        self.restarts = 0  # restarts on a new stream
        self.nonfinite = 0  # restarts on a non-finite value
        self._start()

    def _start(self) -> None:
        """(Re)initialise every piece of state but the counters: a fresh core."""
        c = self.config
        self._smooth = Bartlett(c.samples(c.window_s))
        # The push is smoothed by the same window so that both sides of the
        # quotient carry the same group delay.
        self._smooth_push = Bartlett(c.samples(c.window_s))
        self._qs_need = c.samples(c.quasi_static_s)
        self._qs_run = 0
        self._k = c.samples(c.stride_s)
        self._fc_hist = [0.0] * (self._k + 1)
        self._fp_hist = [0.0] * (self._k + 1)
        self._hist_i = 0
        self._hist_n = 0
        self._warm = c.samples(c.warmup_s)
        self._rearm = c.samples(c.rearm_s)
        self._cci = _ZTest(c.sigma_floor_cci)
        self._dfdt = _ZTest(c.sigma_floor_dfdt)
        self._cusum = _ZTest(c.sigma_floor_cci)  # its own statistics of rho_c
        self._gp = 0.0
        self._gm = 0.0
        self._fc_armed = False
        self._quasi_static = False
        self._f_c0 = 0.0  # the contact MP's tare: f_c at its first tick
        self.seqs = [_Sequence(c.max_transitions) for _ in DETECTORS]
        self._state = [0, 0, 0, 0]  # last entry of each detector's zeta (mirrors seqs)
        self.mp_id: int | None = None
        self.attempt: int | None = None

    # -------------------------------------------------------------- public
    def zeta(self, detector: str = "cci") -> tuple[int, ...]:
        return tuple(self.seqs[DETECTORS.index(detector)].zeta)

    def zeta_times_ns(self, detector: str = "cci") -> tuple[int, ...]:
        return tuple(self.seqs[DETECTORS.index(detector)].t_ns)

    def band(self, detector: str = "cci") -> tuple[float, float]:
        """(mu, sigma) the z-test of ``detector`` ("cci" or "dfdt") compares its next sample
        with: the cumulative mean and the standard deviation, floored as the test floors it."""
        test = {"cci": self._cci, "dfdt": self._dfdt}[detector]
        return test.stats.mean, max(test.stats.std, test.floor)

    def update(
        self,
        t_ns: int,
        f_c_raw: float,
        f_push: float,
        phase: Phase,
        mp_id: int,
        attempt: int,
        stream: int = 0,
    ) -> Output:
        """Process one tick.

        Args:
            t_ns: the tick's time [ns].
            f_c_raw: measured contact force along y, both arms summed [N].
            f_push: applied push along y, both arms summed [N].
            phase: how to read the tick (from the MP in force).
            mp_id: the set-point in force; a new id restarts the tests.
            attempt: the clip-fixing iteration; a new one restarts zeta.
            stream: the tick stream (``services.estimator.ticks.Tick.stream``); a new one restarts all.
        """
        c = self.config
        self.ticks += 1
        if stream != self.stream:
            self.stream = stream
            self.restarts += 1
            self._start()
        if not math.isfinite(f_c_raw + f_push):
            return self._nonfinite()
        if attempt != self.attempt:
            self.attempt = attempt
            for s in self.seqs:
                s.restart(t_ns)
            self._state = [0, 0, 0, 0]
        tare = mp_id != self.mp_id
        if tare:
            self.mp_id = mp_id
            self._restart_tests(self._warm)
            self._hist_n = 0
            self._fc_armed = False
            self._quasi_static = False
            self._qs_run = 0
        f_c = self._smooth.push(f_c_raw)
        if tare:
            self._f_c0 = f_c if phase == Phase.CONTACT else 0.0
        f_push_s = self._smooth_push.push(f_push)
        # Stride history of the smoothed force and the push (ring of k + 1).
        k = self._k
        i = self._hist_i
        self._fc_hist[i] = f_c
        self._fp_hist[i] = f_push_s
        j = i + 1 if i < k else 0  # the oldest entry, k samples back
        self._hist_i = j
        if self._hist_n <= k:
            self._hist_n += 1
        full = self._hist_n > k
        # Both smoothed: a raw push would run 25 ms ahead of f_c on a fast rise.
        rho_e = (f_c - self._f_c0) / f_push_s if f_push_s >= c.min_push_n else 0.0
        rho_c = 0.0
        dfdt = 0.0
        valid = False
        if full:
            d_fc = f_c - self._fc_hist[j]
            d_fp = f_push_s - self._fp_hist[j]
            dfdt = d_fc / (k * c.dt_s)
            if d_fp >= c.min_dpush_n:
                rho_c = d_fc / d_fp
                valid = True
        seqs = self.seqs
        events: list[tuple[int, int]] = []
        state = self._state
        if phase == Phase.CONTACT:
            if state[CCI] == 0 and rho_e > c.E:
                for d, s in enumerate(seqs):
                    if state[d] == 0:
                        s.append(1, t_ns)
                        state[d] = 1
                        events.append((d, 1))
        elif phase == Phase.INSERTION and len(seqs[CCI].zeta) > 1:
            # Changes are tested only once contact was established: a missed
            # contact stays [0] whatever the push does next.
            pushing = f_push >= c.min_push_n
            if not self._quasi_static:
                # The cable may still be unloading the contact MP's push while
                # this push restarts from 0. Samples feed the statistics (the
                # warm-up) only while the clip is loading; an unloading sample
                # before the gate latches discards what was learnt.
                agree = pushing and valid and rho_c >= c.loading_min_rho
                if agree:
                    self._qs_run += 1
                elif self._qs_run:
                    self._qs_run = 0
                    self._restart_tests(self._warm)
                self._quasi_static = self._qs_run >= self._qs_need
            if self._quasi_static or self._qs_run > 0:
                if valid and pushing:
                    self._step_ztest(CCI, self._cci, rho_c, t_ns, events)
                    self._step_cusum(rho_c, t_ns, events)
                if full and pushing:
                    self._step_ztest(DFDT, self._dfdt, dfdt, t_ns, events)
                self._step_threshold(f_c, t_ns, events)
        st = self._cci.stats
        sigma = st.std
        # One sum proves every result and running statistic finite (an overflow of
        # finite values counts too: they are far beyond anything physical).
        if not math.isfinite(
            f_c
            + f_push_s
            + rho_e
            + rho_c
            + dfdt
            + st.mean
            + sigma
            + self._dfdt.stats._m2
            + self._gp
            + self._gm
        ):
            return self._nonfinite()
        return Output(
            f_c_raw,
            f_c,
            f_push,
            rho_e,
            rho_c,
            valid,
            st.mean,
            sigma,
            dfdt,
            (state[0], state[1], state[2], state[3]),
            tuple(events) if events else (),
        )

    # ------------------------------------------------------------- private
    def _nonfinite(self) -> Output:
        """Restart on a non-finite value; the neutral output of the tick that met it."""
        self.nonfinite += 1
        self._start()
        return _NEUTRAL

    def _restart_tests(self, need: int) -> None:
        self._cci.restart(need)
        self._dfdt.restart(need)
        self._cusum.restart(need)
        self._gp = 0.0
        self._gm = 0.0

    def _step_ztest(self, d: int, test: _ZTest, x: float, t_ns: int, events: list[tuple[int, int]]) -> None:
        verdict = test.step(x, self._state[d], self.config.Z)
        if verdict:
            new = 1 if verdict > 0 else 0
            self.seqs[d].append(new, t_ns)
            self._state[d] = new
            events.append((d, new))
            test.freeze(self._rearm, verdict)

    def _step_cusum(self, x: float, t_ns: int, events: list[tuple[int, int]]) -> None:
        test = self._cusum
        st = test.stats
        state = self._state[CUSUM]
        c = self.config
        fired = 0
        if test.skip(x, c.Z):
            return
        if test.seen >= test._need and st.n > 1:
            z = (x - st.mean) / test.sigma()
            self._gp = max(0.0, self._gp + z - c.cusum_k)
            self._gm = max(0.0, self._gm - z - c.cusum_k)
            if state == 1 and self._gm > c.cusum_h:
                fired = -1
            elif state == 0 and self._gp > c.cusum_h:
                fired = 1
        st.push(x)
        test.seen += 1
        if fired:
            new = 1 if fired > 0 else 0
            self.seqs[CUSUM].append(new, t_ns)
            self._state[CUSUM] = new
            events.append((CUSUM, new))
            test.freeze(self._rearm, fired)
            self._gp = 0.0
            self._gm = 0.0

    def _step_threshold(self, f_c: float, t_ns: int, events: list[tuple[int, int]]) -> None:
        fc = self.config.F_c_n
        if not self._fc_armed:
            self._fc_armed = f_c > fc
            return
        state = self._state[FC]
        if (state == 1 and f_c < fc) or (state == 0 and f_c > fc):
            new = 1 - state
            self.seqs[FC].append(new, t_ns)
            self._state[FC] = new
            events.append((FC, new))
