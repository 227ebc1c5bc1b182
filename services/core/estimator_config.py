"""The contact estimator's parameters and the phases a tick is read in.

Kept apart from the detectors so that the processes and tools that only
configure or label the estimator (the view, the experiment CLI) read one short
module; ``services.core.estimator`` re-exports both names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum

from common.errors import ConfigError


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
