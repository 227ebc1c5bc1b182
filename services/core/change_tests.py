"""The estimator's change tests and what they detect: the z-score test, CUSUM, the contact-state sequence.

One ``ZTest`` runs per signal (the CCI quotient, the force rate); ``Cusum``
adds two-sided cumulative sums over its own ``ZTest``'s statistics; a
``ContactSequence`` is one detector's zeta of the current attempt. All O(1)
per sample, plain floats: they run on every 1 kHz tick.
"""

from __future__ import annotations

from services.core.running_stats import Welford


class ContactSequence:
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


class ZTest:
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
        longer than ``n``: learnt, its extreme samples would widen sigma and
        hide the re-establishment that follows.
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
        # Armed once the warm-up is over; then x is learnt. Spelled out, not called:
        # this runs on every 1 kHz tick, where each call costs.
        if self.seen >= self._need and st.n > 1:
            sigma = self.sigma()
            if state == 1 and x < st.mean - z * sigma:
                verdict = -1
            elif state == 0 and x > st.mean + z * sigma:
                verdict = 1
        st.push(x)
        self.seen += 1
        return verdict


class Cusum:
    """Two-sided CUSUM of a signal standardised by its own cumulative mean and sigma.

    ``g+ = max(0, g+ + z - k)``, ``g- = max(0, g- - z - k)``; a transition when
    ``g > h``. Warm-up, freezes and the sigma floor are its ``ZTest``'s.
    """

    __slots__ = ("test", "k", "h", "gp", "gm")

    def __init__(self, floor: float, k: float, h: float) -> None:
        self.test = ZTest(floor)
        self.k = k
        self.h = h
        self.gp = 0.0
        self.gm = 0.0

    def restart(self, need: int) -> None:
        self.test.restart(need)
        self.gp = 0.0
        self.gm = 0.0

    def step(self, x: float, state: int, z: float) -> int:
        """Test x against the samples before it, then add it; -1 detach, +1 re-establish."""
        test = self.test
        if test.skip(x, z):
            return 0
        fired = 0
        st = test.stats
        if test.seen >= test._need and st.n > 1:  # as ZTest.step: armed, then learnt
            zx = (x - st.mean) / test.sigma()
            self.gp = max(0.0, self.gp + zx - self.k)
            self.gm = max(0.0, self.gm - zx - self.k)
            if state == 1 and self.gm > self.h:
                fired = -1
            elif state == 0 and self.gp > self.h:
                fired = 1
        st.push(x)
        test.seen += 1
        return fired

    def fired(self, rearm: int, change: int) -> None:
        """After a transition: freeze the test for ``rearm`` samples and start both sums over."""
        self.test.freeze(rearm, change)
        self.gp = 0.0
        self.gm = 0.0
