"""The contact estimator's pure core: CEI, CCI, the paper's baselines and CUSUM, one sample at a time.

No zenoh, msgpack or MuJoCo here, and no numpy in the per-sample path: at 1 kHz
the fixed cost of a numpy call on a scalar would dominate. Every sample costs
the same constant work and no buffer grows with the length of a run.

This module runs the detectors over a tick; its parts live beside it and are
re-exported from here: the parameters and phases in ``estimator_config``, the
smoothing and running statistics in ``running_stats``, the z-score test, CUSUM
and the contact-state sequence in ``change_tests``.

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
  carries an offset (a real Franka's ``O_F_ext_hat_K`` drifts, and on the
  route the cable's pull from the clip fixed last shows along y): an offset of
  ``E`` times the first millisecond's smoothed push would set the CEI above
  ``E`` before the hands moved.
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
and the next tick starts afresh: without it one such sample would leave the
running sums inf or NaN for good. The check is one sum of the tick's results: constant
and small.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from common.wire.vocabulary import DETECTOR_NAMES as DETECTORS
from services.core.change_tests import ContactSequence, Cusum, ZTest
from services.core.estimator_config import EstimatorConfig, Phase
from services.core.running_stats import Bartlett, RunningMean, Welford

__all__ = [
    "CCI",
    "CUSUM",
    "DETECTORS",
    "DFDT",
    "FC",
    "Bartlett",
    "ContactEstimator",
    "EstimatorConfig",
    "Output",
    "Phase",
    "RunningMean",
    "Welford",
]

CCI, FC, DFDT, CUSUM = range(4)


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
        self._cci = ZTest(c.sigma_floor_cci)
        self._dfdt = ZTest(c.sigma_floor_dfdt)
        self._cusum = Cusum(c.sigma_floor_cci, c.cusum_k, c.cusum_h)  # its own statistics of rho_c
        self._fc_armed = False
        self._quasi_static = False
        self._f_c0 = 0.0  # the contact MP's tare: f_c at its first tick
        self.seqs = [ContactSequence(c.max_transitions) for _ in DETECTORS]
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
                for d in range(len(seqs)):
                    if state[d] == 0:
                        self._transition(d, 1, t_ns, events)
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
                    fired = self._cusum.step(rho_c, state[CUSUM], c.Z)
                    if fired:
                        self._transition(CUSUM, 1 if fired > 0 else 0, t_ns, events)
                        self._cusum.fired(self._rearm, fired)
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
            + self._cusum.gp
            + self._cusum.gm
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

    def _transition(self, d: int, new: int, t_ns: int, events: list[tuple[int, int]]) -> None:
        """Detector ``d`` enters state ``new`` at ``t_ns``: its zeta, its state, this tick's events."""
        self.seqs[d].append(new, t_ns)
        self._state[d] = new
        events.append((d, new))

    def _step_ztest(self, d: int, test: ZTest, x: float, t_ns: int, events: list[tuple[int, int]]) -> None:
        verdict = test.step(x, self._state[d], self.config.Z)
        if verdict:
            self._transition(d, 1 if verdict > 0 else 0, t_ns, events)
            test.freeze(self._rearm, verdict)

    def _step_threshold(self, f_c: float, t_ns: int, events: list[tuple[int, int]]) -> None:
        fc = self.config.F_c_n
        if not self._fc_armed:
            self._fc_armed = f_c > fc
            return
        state = self._state[FC]
        if (state == 1 and f_c < fc) or (state == 0 and f_c > fc):
            self._transition(FC, 1 - state, t_ns, events)
