"""The clip-fixing skill: one attempt walks the MP graph, a fixture re-samples until it is fixed.

Each iteration samples the hand height x_h^z and F_push, runs the MPs
(stretch, contact until the estimator's CEI, pause until still, insertion
until its CCI reports the detachment, fixed), reads the contact-state sequence
zeta, and after a failure retreats, moves the sampling ranges by the anomaly
(``services.core.supervisor``) and tries again, up to an iteration limit.

The switches on the estimator's events (contact -> pause, insertion -> fixed)
are reflexes: the supervisor sends each with its MP, armed with the event that
fires it, and the sim switches by itself at the next tick after the estimator
reports that event (``sim.reflex``); the supervisor only learns of it from the
mp_id the arms report. So the reaction does not wait for the supervisor.
``--no-estimation`` runs the paper's prior skill instead: contact ends when the
hands stop (velocity), the push rises on a fixed schedule, nominal parameters
(δz assumed 0), one iteration, no diagnosis.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from common.primitives import RETREAT_SPEED_M_S, SkillParams
from common.wire.vocabulary import MP, Arm, Outcome, Seen, TruthLabel
from services.core.supervisor import LIMIT_EVENTS, Attempt, Event, next_mp, passed_clip, sample, update
from services.supervisor.report import FixtureResult
from services.supervisor.status import RunState
from services.supervisor.vision_check import VisionCheck

logger = logging.getLogger("clipfix.supervisor")

NOMINAL = SkillParams()  # the baseline's fixed parameters: height 0, F_push 20 N
# The baseline's outcome from the truth at the clip: anything else is an entry blockage.
BASELINE_OUTCOMES = {TruthLabel.IN_POCKET: Outcome.SUCCESS, TruthLabel.NEVER_TOUCHED: Outcome.MISSED_CONTACT}


@dataclass
class _AttemptRun:
    """What one attempt's MPs learn on the way, for the next MP and the result."""

    n: int
    height_m: float
    F_push_n: float
    p: SkillParams
    preload: dict[str, float] = field(default_factory=dict)
    travel: float = 0.0  # hands' travel along y during the insertion
    ratio: float = 0.0  # |f_z / f_c| at the end of the insertion
    passed: bool = False  # over the clip: the hands past its rear wall, and vision, if asked, agrees
    t_fixed: float | None = None  # sim time of the reflex to "fixed" (a detachment)
    vision_y_m: float | None = None
    seen: Seen | None = None
    in_undetected: bool = False  # an MP ran to its limit, vision saw the cable in the pocket
    zeta: tuple[int, ...] = ()  # the estimator's, read once the forces were off

    def result(self) -> Attempt:
        return Attempt(
            self.height_m, self.F_push_n, self.zeta, insertion_travel_m=self.travel,
            vertical_ratio=self.ratio, passed_clip=self.passed, vision_y_m=self.vision_y_m, seen=self.seen,
            in_undetected=self.in_undetected,
        )  # fmt: skip


class ClipFixing(VisionCheck):
    """Clip fixing at one fixture, with the estimator (the improved skill) or without (the prior one)."""

    def _params(self, height_m: float, F_push_n: float) -> SkillParams:
        return SkillParams(
            height_m=height_m,
            F_push_n=F_push_n,
            half_span_m=self.base.half_span_m,
            approach_m=self.base.approach_m,
        )

    def _taut(self, p: SkillParams) -> SkillParams:
        """After the stretch: hold the span the hands stretched the segment to.

        The follower's grasp lands within a vertex of ``span_m`` along the cable,
        so the later MPs keep the stretched distance instead of pushing the
        hands back to the nominal one (which would leave the segment slack).
        """
        h = self.link.hands(self.frame)
        half = (h[Arm.RIGHT][0] - h[Arm.LEFT][0]) / 2
        return replace(
            p, half_span_m=float(np.clip(half, self.config.half_span_min_m, self.config.half_span_max_m))
        )

    def _preload(self) -> dict[str, float]:
        """Per arm, the force it exerts along y while the stretch holds it (the route's pull)."""
        acc: dict[str, list[float]] = {}

        def sampled() -> bool:
            for a, f in self.link.pushes(self.frame).items():
                acc.setdefault(a, []).append(f)
            return bool(acc) and min(len(v) for v in acc.values()) >= self.config.preload_polls

        self._until(sampled, self.config.preload_max_s)
        out = {
            a: float(np.clip(np.mean(v), -self.config.preload_max_n, self.config.preload_max_n))
            for a, v in acc.items()
        }
        logger.info("preload along y: %s", ", ".join(f"{a} {v:+.1f} N" for a, v in sorted(out.items())))
        return out

    def _fixed(self, p: SkillParams, n: int) -> None:
        self._send(MP.FIXED, p, n, hold_y_m=self._hands_y())

    def _hands_y(self) -> dict[str, float]:
        return {a: v[1] for a, v in self.link.hands(self.frame).items()}

    def attempt(self, n: int, height_m: float, F_push_n: float, iteration: int = 1) -> Attempt:
        """One clip-fixing iteration with the estimator (the paper's improved skill).

        Walks the skill's graph (``services.core.supervisor.TRANSITIONS``): each
        MP runs until the event that ends it, and the table names the next MP,
        up to DONE. ``n`` is the attempt id the estimator keys zeta by (unique
        over the route); ``iteration`` counts the attempts at this fixture.
        """
        self._set(iteration=iteration, height_m=height_m, F_push_n=F_push_n, zeta=(0,), mp="")
        run = _AttemptRun(n, height_m, F_push_n, self._params(height_m, F_push_n))
        handlers: dict[MP, Callable[[_AttemptRun], Event]] = {
            MP.APPROACH: self._mp_approach,
            MP.STRETCH: self._mp_stretch,
            MP.CONTACT: self._mp_contact,
            MP.PAUSE: self._mp_pause,
            MP.INSERTION: self._mp_insertion,
            MP.FIXED: self._mp_fixed,
            MP.RETREAT: self._mp_retreat,
        }
        mp = MP.APPROACH
        while mp is not MP.DONE:
            event = handlers[mp](run)
            nxt = next_mp(mp, event)
            if nxt is None:
                raise RuntimeError(f"the skill's graph has no edge from {mp} on {event}")
            if event in LIMIT_EVENTS:
                logger.info("attempt %d: %s ended on its %s", n, mp, event.value.replace("_", " "))
            logger.debug("attempt %d: %s -> %s on %s", n, mp, nxt, event)
            mp = nxt
        return run.result()

    def _mp_approach(self, run: _AttemptRun) -> Event:
        self._send(MP.APPROACH, run.p, run.n)
        self._wait(self.config.approach_settle_s)
        return Event.ARRIVED

    def _mp_stretch(self, run: _AttemptRun) -> Event:
        self._send(MP.STRETCH, run.p, run.n)
        self._wait(self.config.stretch_s)
        run.p = self._taut(run.p)
        if self.estimation:  # the prior skill pushes each arm with half of it
            run.preload = self._preload()
        return Event.STRETCHED

    def _mp_contact(self, run: _AttemptRun) -> Event:
        """Constant push until the estimator's establishment switches the sim to the pause."""
        y0 = self._mean_y()
        self._send(MP.CONTACT, run.p, run.n, preload_y_n=run.preload)
        pause = self._arm(MP.PAUSE, run.p, run.n, (0, 1), preload_y_n=run.preload)
        self._until(
            lambda: self.link.in_force(pause) or self._mean_y() - y0 > self.config.contact_travel_limit_m,
            self.config.contact_time_limit_s,
        )
        if self._switched(MP.PAUSE, pause, run.n):
            return Event.ESTABLISHED
        self._fixed(run.p, run.n)  # forces off before the retreat
        return (
            Event.DISPLACEMENT_LIMIT
            if self._mean_y() - y0 > self.config.contact_travel_limit_m
            else Event.TIME_LIMIT
        )

    def _mp_pause(self, run: _AttemptRun) -> Event:
        """The push held until the hands are still (at least ``config.pause_min_s``)."""
        t0, y0 = self.link.sim_time(), self._mean_y()
        self._until(
            lambda: (
                (
                    self.link.sim_time() - t0 >= self.config.pause_min_s
                    and self.link.speed() < self.config.still_m_s
                )
                or self._mean_y() - y0 > self.config.pause_travel_limit_m
            ),
            self.config.pause_max_s,
        )
        if self._mean_y() - y0 > self.config.pause_travel_limit_m:
            self._fixed(run.p, run.n)
            return Event.SEEN_IN if self._seen_in(run, MP.PAUSE) else Event.DISPLACEMENT_LIMIT
        if self.link.speed() >= self.config.still_m_s:
            self._fixed(run.p, run.n)
            return Event.TIME_LIMIT
        return Event.STILL

    def _mp_insertion(self, run: _AttemptRun) -> Event:
        """The rising push until the estimator's detachment switches the sim to "fixed"."""
        p, n = run.p, run.n
        y_ins = self._mean_y()
        self._send(MP.INSERTION, p, n, preload_y_n=run.preload)
        # With no stiffness along y, the fixed MP's y target holds nothing.
        fixed = self._arm(MP.FIXED, p, n, (0, 1, 0), hold_y_m=self._hands_y())
        record: deque[tuple[float, float]] = deque(maxlen=self.config.force_record_samples)

        def detached_or_limit() -> bool:
            record.append(self.link.vertical_and_insertion(self.frame))
            return self.link.in_force(fixed) or self._mean_y() - y_ins > self.config.insertion_travel_limit_m

        self._until(detached_or_limit, p.T_push_s + self.config.insertion_extra_s)
        run.travel = self._mean_y() - y_ins
        fz = float(np.mean([r[0] for r in record])) if record else 0.0
        fc = float(np.mean([r[1] for r in record])) if record else 0.0
        run.ratio = fz / fc if abs(fc) > 1e-6 else 0.0
        spec = self.scene.fixture(self.frame.name).spec
        hold_y = self._mean_y()
        run.passed = self._passed_clip(hold_y)
        if self._switched(MP.FIXED, fixed, n):
            run.t_fixed = self.link.sim_time()
            beyond = hold_y - (spec.rear_wall_y_m + self.scene.cable.cable.radius_m)
            logger.info(
                "detachment with the hands %.1f mm %s the rear wall%s", abs(beyond) * 1e3,
                "past" if beyond > 0 else "short of", ": the cable went over the clip" if run.passed else "",
            )  # fmt: skip
            return Event.DETACHED
        self._fixed(p, n)
        if (run.passed or run.travel > self.config.insertion_travel_limit_m) and self._seen_in(
            run, MP.INSERTION
        ):
            return Event.SEEN_IN
        if run.travel > self.config.insertion_travel_limit_m:
            logger.info("insertion: %.0f mm, no detachment", run.travel * 1e3)
            return Event.DISPLACEMENT_LIMIT
        return Event.TIME_LIMIT

    def _seen_in(self, run: _AttemptRun, mp: MP) -> bool:
        """``mp`` ran to a limit with the hands gone on (forces off): is the cable in the pocket?

        Hands that went on 2 cm after an establishment (the pause), or past the
        rear wall with no detachment (the insertion), either took the cable
        into the pocket unseen by the estimator (near the top of a clip's
        opening the contact push alone opens it, during the pause, where no
        detachment is watched for), dragged it over the clip's top, or bent
        the taut segment round the clip's front (blocked at the base, the
        hands go past the rear wall under a strong push).
        Where the hands are cannot tell these apart; where the cable crosses
        the clip can (``services.core.supervisor``, module notes). True: seen
        in the pocket, the attempt goes on to fixed. Otherwise seen behind,
        with the hands past the wall, is over the clip; in front, a blockage;
        without vision the hands decide as before.
        """
        t = self.link.sim_time()
        run.vision_y_m, run.seen = self._check_by_vision(t)
        if run.seen == Seen.POCKET:
            logger.info("%s: the clip took the cable with no detachment detected (vision: in the pocket)", mp)
            run.in_undetected = True
            run.t_fixed = t
            return True
        if run.seen is not None:
            run.passed = run.seen == Seen.BEHIND and self._passed_clip()
        logger.info(
            "%s: the hands went on, the cable %s", mp,
            "over the clip" if run.passed else "not seen" if run.seen is None
            else f"{run.seen.value}: blocked (bent round the clip)",
        )  # fmt: skip
        return False

    def _passed_clip(self, hands_y_m: float | None = None) -> bool:
        """Are the hands (now, or at ``hands_y_m``) past the active clip's rear wall?"""
        spec = self.scene.fixture(self.frame.name).spec
        y = self._mean_y() if hands_y_m is None else hands_y_m
        return passed_clip(y, spec.rear_wall_y_m, self.scene.cable.cable.radius_m)

    def _mp_fixed(self, run: _AttemptRun) -> Event:
        """Forces off after the detachment (or an MP that ran on with the cable seen in);
        settled if the checks agree the cable is in."""
        assert run.t_fixed is not None
        self._wait(self.config.fixed_s)
        run.zeta = self.link.zeta(run.n)
        self._set(zeta=run.zeta)
        if not run.passed:
            run.vision_y_m, run.seen = self._check_by_vision(run.t_fixed)
        return Event.SETTLED if run.result().outcome == Outcome.SUCCESS else Event.OVERRULED

    def _mp_retreat(self, run: _AttemptRun) -> Event:
        if run.t_fixed is None:  # from a limit: forces off, the estimator's last events come in
            self._wait(self.config.fixed_s)
            run.zeta = self.link.zeta(run.n)
            self._set(zeta=run.zeta)
        self._retreat(run.p, run.n)
        return Event.ARRIVED

    def baseline_attempt(self, n: int) -> Attempt:
        """The prior skill: velocity-ended contact, scheduled push, nominal parameters."""
        self._set(iteration=1, height_m=NOMINAL.height_m, F_push_n=NOMINAL.F_push_n, zeta=(), mp="")
        run = _AttemptRun(
            n, NOMINAL.height_m, NOMINAL.F_push_n, self._params(NOMINAL.height_m, NOMINAL.F_push_n)
        )
        self._mp_approach(run)
        self._mp_stretch(run)
        p = run.p
        y0 = self._mean_y()
        self._send(MP.CONTACT, p, n)
        still_since: list[float | None] = [None]

        def stopped() -> bool:
            if self._mean_y() - y0 > self.config.contact_travel_limit_m:
                return True
            now = self.link.sim_time()
            if self.link.speed() < self.config.still_m_s and self._mean_y() - y0 > self.config.arrived_m:
                since = now if still_since[0] is None else still_since[0]
                still_since[0] = since
                return now - since >= self.config.settled_for_s
            still_since[0] = None
            return False

        self._until(stopped, self.config.contact_time_limit_s)
        self._send(MP.PAUSE, p, n)
        self._wait(self.config.pause_min_s)
        self._send(MP.INSERTION, p, n)
        # Scheduled, but within the MP's displacement limit, as with estimation: a push
        # that met nothing (the hands above the clip) would run on towards the arms' reach.
        y_ins = self._mean_y()
        self._until(
            lambda: self._mean_y() - y_ins > self.config.insertion_travel_limit_m,
            p.T_push_s + self.config.insertion_extra_s,
        )
        self._fixed(p, n)
        self._wait(self.config.fixed_s)
        return Attempt(p.height_m, p.F_push_n, ())  # no estimator: no zeta

    def _retreat(self, p: SkillParams, n: int) -> None:
        """Back out in front of the clip; from behind it, over the clip first.

        With the hands past the clip's rear wall (a contact MP that missed and
        ran to its displacement limit, or an insertion that pushed the cable
        over the clip) the held segment lies behind the clip, below its top.
        Backing out at that height drags it into the clip's back and hooks it
        there, loading the clip far beyond its snap force, and every later
        attempt misses. So the hands rise by ``config.lift_m``, back out, and
        come down to where they were; the clip fixed before holds the cable
        through the lift because its pocket is roofed behind the hinges.
        """
        behind = self._passed_clip()
        z0 = self._mean_z()
        if behind:
            logger.info(
                "attempt %d: the hands are past the clip: up %.0f mm to back out over it",
                n,
                self.config.lift_m * 1e3,
            )
            self._send(MP.LIFT, p, n, from_m=self.link.hands(self.frame))
            self._until(lambda: self._mean_z() - z0 >= self.config.lift_m, self.config.lift_timeout_s)
        self._send(MP.RETREAT, p, n, from_m=self.link.hands(self.frame))
        goal = -p.approach_m
        self._until(lambda: abs(self._mean_y() - goal) < self.config.arrived_m, self.config.retreat_timeout_s)
        if behind:
            self._send(MP.LIFT, p, n, from_m=self.link.hands(self.frame), speed_m_s=-RETREAT_SPEED_M_S)
            self._until(lambda: self._mean_z() - z0 <= self.config.arrived_m, self.config.lift_timeout_s)

    def fix(self, name: str, first_attempt: int) -> FixtureResult:
        """Clip fixing with self-adjustment at fixture ``name`` (the hands are in front of it)."""
        self.frame = self.frames[name]
        clip = self.scene.fixture(name).clip
        self.link.watch(name)
        self._set(state=RunState.FIXING, fixture=name)
        attempts: list[Attempt] = []
        if not self.estimation:
            attempts.append(self.baseline_attempt(first_attempt))
            truth = self.link.truth_label()
            outcome = BASELINE_OUTCOMES.get(truth, Outcome.ENTRY_BLOCKAGE)
            return FixtureResult(name, clip, attempts, outcome, truth)
        r = self.ranges
        for i in range(self.max_iterations):
            h, f = sample(r, self.rng)
            a = self.attempt(first_attempt + i, h, f, iteration=i + 1)
            attempts.append(a)
            peaks, pocketed = self.link.take_peaks()
            logger.info("%s attempt %d: zeta %s -> %s (truth: the cable %s the pocket; peak clip forces: %s)",
                        name, i + 1, list(a.zeta), a.outcome.value, "entered" if pocketed else "never in",
                        ", ".join(f"{k} {v:.1f} N" for k, v in sorted(peaks.items())))  # fmt: skip
            if a.outcome == Outcome.SUCCESS:
                return FixtureResult(name, clip, attempts, Outcome.SUCCESS, self.link.truth_label())
            r = update(r, a, self.rule)
        return FixtureResult(
            name, clip, attempts, f"failed after {self.max_iterations} iterations", self.link.truth_label()
        )
