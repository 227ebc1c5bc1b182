"""The robot side's own safety rules: limits and watchdogs that hold an arm whatever it was commanded.

libfranka stops a motion by itself when a reflex limit is hit or the control
connection goes quiet; a remote commander cannot be relied on to do it. The
sim enforces the same kind of rules in its 1 kHz loop, each checked on sim
time so that a run on the lock-step clock is the same on any machine. A
violated rule holds the arm (``ArmController.hold``: the current pose, stiff,
no feed-forward) and is reported on the sim's status key with its code:

- ``force_limit``: the norm of the arm's estimated external force
  (``O_F_ext_hat_K``, what the robot itself measures) above
  ``external_force_n`` for ``sustain_s``;
- ``spring_limit``: the impedance's spring force ``|K (x_d - x)|`` above
  ``spring_force_n`` for ``sustain_s`` (the feed-forward is capped at the
  command's check; the spring is not, and a target far behind an obstacle
  presses with it);
- ``target_jump``: a set-point whose target lies more than ``target_jump_m``
  from the hand when it is switched in (a reflex or a command): the spring
  would pull the arm there at once;
- ``setpoint_expired``: a pushing set-point (a feed-forward force or a force
  profile) whose commander has not been heard from for
  ``setpoint_validity_s``. A commander is heard from by any command it sends,
  by a ``SetpointRenewal`` (``common.renewal``: the supervisor renews every 50 ms
  while it runs) and, on the lock-step clock, by its tick acks. A hung
  commander whose zenoh session lives on stops pushing this way; a set-point
  without force (a pose to hold) never expires;
- ``estimator_lost``: a reflex is armed on a detector (a push waits for the
  estimator to end it) and no estimator indicators have arrived for
  ``estimator_silence_s``: the push stops instead of running on to the
  commander's time limit.

``SafetyMonitor`` is the bookkeeping alone: it is told the tick's numbers and
returns the violations; the sim server applies and reports them.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, fields

from common.errors import ConfigError


@dataclass(frozen=True)
class SafetyLimits:
    """The sim's safety limits (see the module docstring); ``inf`` or 0 turns one off as noted."""

    external_force_n: float = 30.0  # norm of O_F_ext_hat_K[:3] per arm [N]; inf: off
    spring_force_n: float = 60.0  # norm of K (x_d - x) per arm [N]; inf: off
    sustain_s: float = 0.005  # how long a force limit must be exceeded before it holds [s]
    target_jump_m: float = 0.10  # a switched-in target's distance from the hand [m]; inf: off
    # A pushing set-point's life without its commander [s]; inf: off. Six renewal periods:
    # a supervisor that a loaded machine starves for a while is not taken for a hung one.
    setpoint_validity_s: float = 0.3
    estimator_silence_s: float = 0.02  # indicators' silence under an armed reflex [s]; inf: off

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not number or math.isnan(value) or value <= 0:
                raise ConfigError(f.name, value, "must be a positive number of its unit (inf turns it off)")
        if math.isinf(self.sustain_s):
            raise ConfigError("sustain_s", self.sustain_s, "must be finite")


@dataclass(frozen=True)
class Violation:
    """A broken rule: which arm, its code (see the module docstring) and what was seen."""

    arm: str
    code: str
    text: str


class _Sustained:
    """Counts the consecutive ticks a value stayed above its limit."""

    __slots__ = ("limit", "need", "run", "peak")

    def __init__(self, limit: float, need: int) -> None:
        self.limit = limit
        self.need = need
        self.run = 0
        self.peak = 0.0  # the largest value seen, for the report

    def over(self, value: float) -> bool:
        """Take one tick's value; whether it has now been above the limit for ``need`` ticks."""
        self.peak = max(self.peak, value)
        self.run = self.run + 1 if value > self.limit else 0
        return self.run >= self.need

    def reset(self) -> None:
        self.run = 0


class SafetyMonitor:
    """Per-arm bookkeeping of the rules; every time is sim time [s].

    Args:
        arms: the arms watched.
        limits: the limits.
        period_s: the control period, to turn ``sustain_s`` into ticks.
    """

    def __init__(self, arms: tuple[str, ...], limits: SafetyLimits, period_s: float) -> None:
        self.limits = limits
        need = max(1, round(limits.sustain_s / period_s))
        self._force = {a: _Sustained(limits.external_force_n, need) for a in arms}
        self._spring = {a: _Sustained(limits.spring_force_n, need) for a in arms}
        self._heard: dict[str, float] = {}  # commander -> when it was last heard from
        self._confirmed: dict[str, float] = {}  # commander -> the sim time its acks cover
        self._switched: dict[str, float] = {a: 0.0 for a in arms}
        self._indicators_s = -math.inf  # when the estimator's indicators last came in
        self.max_jump_m = 0.0  # the largest target jump switched in, for the report

    # ------------------------------------------------------------ what comes in
    def heard(self, commander: str, now_s: float) -> None:
        """``commander`` sent something (a command, a renewal) at ``now_s``."""
        self._heard[commander] = now_s

    def confirmed(self, commander: str, until_s: float) -> None:
        """``commander``'s lock-step ack covers the cell up to ``until_s``."""
        self._confirmed[commander] = max(self._confirmed.get(commander, -math.inf), until_s)

    def indicators(self, now_s: float) -> None:
        """The estimator's indicators came in at ``now_s``."""
        self._indicators_s = now_s

    # ---------------------------------------------------------------- the rules
    def switched(self, arm: str, jump_m: float, now_s: float) -> Violation | None:
        """A set-point was switched in with its target ``jump_m`` from the hand."""
        self._switched[arm] = now_s
        self._force[arm].reset()
        self._spring[arm].reset()
        self.max_jump_m = max(self.max_jump_m, jump_m)
        if jump_m > self.limits.target_jump_m:
            return Violation(
                arm,
                "target_jump",
                f"target {jump_m * 1e3:.0f} mm from the hand "
                f"(limit {self.limits.target_jump_m * 1e3:.0f} mm)",
            )
        return None

    def tick(
        self,
        arm: str,
        now_s: float,
        *,
        external_n: float,
        spring_n: float,
        pushing: bool,
        commander: str,
        reflex_armed: bool,
    ) -> Violation | None:
        """One tick of one arm (not holding): the first rule it breaks, or None.

        Args:
            external_n: norm of the estimated external force [N].
            spring_n: norm of the impedance's spring force [N].
            pushing: the set-point in force has a feed-forward force or profile.
            commander: who sent it.
            reflex_armed: a reflex waits on the estimator for this arm.
        """
        lim = self.limits
        if self._force[arm].over(external_n):
            return Violation(
                arm,
                "force_limit",
                f"external force {external_n:.1f} N above {lim.external_force_n:.0f} N "
                f"for {lim.sustain_s * 1e3:.0f} ms",
            )
        if self._spring[arm].over(spring_n):
            return Violation(
                arm,
                "spring_limit",
                f"spring force {spring_n:.1f} N above {lim.spring_force_n:.0f} N "
                f"for {lim.sustain_s * 1e3:.0f} ms",
            )
        if pushing:
            # From the commander's own last word: a reflex the sim fired for it since
            # (the set-point it armed) buys it no time.
            last = max(self._heard.get(commander, -math.inf), self._confirmed.get(commander, -math.inf))
            if now_s - last > lim.setpoint_validity_s:
                return Violation(
                    arm,
                    "setpoint_expired",
                    f"pushing set-point of {commander!r} not renewed for "
                    f"{(now_s - last) * 1e3:.0f} ms (validity {lim.setpoint_validity_s * 1e3:.0f} ms)",
                )
        if reflex_armed:
            silence = now_s - max(self._indicators_s, self._switched[arm])
            if silence >= lim.estimator_silence_s - 1e-9:
                return Violation(
                    arm,
                    "estimator_lost",
                    f"no estimator indicators for {silence * 1e3:.0f} ms with a reflex armed "
                    f"(limit {lim.estimator_silence_s * 1e3:.0f} ms)",
                )
        return None

    def peaks(self) -> dict[str, float]:
        """The largest external and spring force of each arm and the largest jump, for the log."""
        out = {f"{a}_external_n": s.peak for a, s in self._force.items()}
        out |= {f"{a}_spring_n": s.peak for a, s in self._spring.items()}
        out["max_jump_m"] = self.max_jump_m
        return out


# --------------------------------------------------------------------------- command line


def add_safety_arguments(p: argparse.ArgumentParser) -> None:
    """The safety limits and watchdogs of ``sim.safety``, each with its default."""
    d = SafetyLimits()
    g = p.add_argument_group("safety (sim.safety: a violation holds the arm and is reported)")
    g.add_argument(
        "--force-limit-n",
        type=float,
        default=d.external_force_n,
        help=f"hold an arm whose estimated external force exceeds this for {d.sustain_s * 1e3:g} ms "
        f"(default {d.external_force_n:g} N; inf: off)",
    )
    g.add_argument(
        "--spring-limit-n",
        type=float,
        default=d.spring_force_n,
        help=f"the same for the impedance's spring force |K e| (default {d.spring_force_n:g} N; inf: off)",
    )
    g.add_argument(
        "--target-jump-mm",
        type=float,
        default=d.target_jump_m * 1e3,
        help=f"hold instead of switching to a target this far from the hand (default "
        f"{d.target_jump_m * 1e3:g} mm; inf: off)",
    )
    g.add_argument(
        "--setpoint-validity-ms",
        type=float,
        default=d.setpoint_validity_s * 1e3,
        help="a pushing set-point whose commander is silent this long (no command, renewal or "
        f"lock-step ack) expires into a hold (default {d.setpoint_validity_s * 1e3:g} ms; inf: off)",
    )
    g.add_argument(
        "--estimator-timeout-ms",
        type=float,
        default=d.estimator_silence_s * 1e3,
        help="with a reflex armed, hold when the estimator's indicators stop this long "
        f"(default {d.estimator_silence_s * 1e3:g} ms of sim time; inf: off)",
    )


_SAFETY_FLAGS = (
    "force_limit_n",
    "spring_limit_n",
    "target_jump_mm",
    "setpoint_validity_ms",
    "estimator_timeout_ms",
)


def safety_argv(args: argparse.Namespace) -> list[str]:
    """The safety arguments of ``args`` as a sim's command line (for a launcher to pass on)."""
    out: list[str] = []
    for name in _SAFETY_FLAGS:
        out += ["--" + name.replace("_", "-"), repr(float(getattr(args, name)))]
    return out


def safety_limits(args: argparse.Namespace) -> SafetyLimits:
    """The limits the safety arguments give.

    Raises:
        ConfigError: a value is not a positive number.
    """
    flags = {
        "external_force_n": ("force_limit_n", 1.0),
        "spring_force_n": ("spring_limit_n", 1.0),
        "target_jump_m": ("target_jump_mm", 1e-3),
        "setpoint_validity_s": ("setpoint_validity_ms", 1e-3),
        "estimator_silence_s": ("estimator_timeout_ms", 1e-3),
    }
    for flag, _ in flags.values():
        value = getattr(args, flag)
        if math.isnan(value) or value <= 0:
            raise ConfigError("--" + flag.replace("_", "-"), value, "must be a positive number (inf: off)")
    return SafetyLimits(**{f: getattr(args, flag) * scale for f, (flag, scale) in flags.items()})
