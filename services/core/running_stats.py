"""The estimator's O(1) per-sample statistics: running mean, Bartlett smoother, Welford.

Plain floats, no numpy: each runs once per signal per 1 kHz tick, where a numpy
call on a scalar would cost more than the arithmetic. Running sums are
Neumaier-compensated so that nothing drifts over hours.
"""

from __future__ import annotations

import math

from common.errors import ConfigError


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
