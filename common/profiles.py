"""Feed-forward force profiles f(t) of the insertion MP: constant, linear, log, exp."""

from __future__ import annotations

import math
from typing import Final

from common.wire.vocabulary import Profile

# As plain strings: the rejections that quote them travel in SimStatus messages.
PROFILES: Final = tuple(p.value for p in Profile)

# Shape constants: every pattern is normalised so that f(0) = 0, f(T) = F and
# df/dt > 0 on [0, T] (the paper's insertion prerequisite).
_LOG_GAIN: Final = 9.0  # log1p(9 s) / log(10): concave, a quarter of the way at 2 % of T
# The paper's "exponential" push saturates: Fig. 5 plots only its first 800 ms of
# T_push = 3000 ms "as f_push remains quasi-constant afterwards". With rate 15/T,
# (1 - e^{-15 s}) / (1 - e^{-15}) is at 98 % by 800 ms of 3000.
_EXP_RATE: Final = 15.0


def profile_fraction(kind: str, t_s: float, t_rise_s: float) -> float:
    """Fraction of the profile's final force reached at time ``t_s`` after its start.

    Args:
        kind: one of ``PROFILES``.
        t_s: time since the profile started [s]; negative values count as 0.
        t_rise_s: rise time T [s], > 0 (ignored for ``constant``).

    Returns:
        A value in [0, 1]; 1 for ``constant`` and for ``t_s >= t_rise_s``.
    """
    if kind == "constant":
        return 1.0
    if t_rise_s <= 0.0:
        raise ValueError(f"t_rise_s={t_rise_s} is invalid: must be > 0")
    s = min(max(t_s / t_rise_s, 0.0), 1.0)
    if kind == "linear":
        return s
    if kind == "log":
        return math.log1p(_LOG_GAIN * s) / math.log1p(_LOG_GAIN)
    if kind == "exp":
        return math.expm1(-_EXP_RATE * s) / math.expm1(-_EXP_RATE)
    raise ValueError(f"profile={kind!r} is invalid: must be one of {PROFILES}")
