"""Which samples of a sequenced stream to believe: the rule that keeps one forged seq from taking it over.

A sim numbers its ticks (``seq``) within one run (``epoch``). A reader that
follows the newest seq is at the mercy of one sample that lies: a seq of
2**62 makes every true sample after it look stale, for good. A
:class:`StreamGate` takes a sample into the stream it follows when its epoch
is the stream's and its seq lies within ``rewind_ticks`` behind and
``jump_ticks`` ahead of the newest so far. Any other sample is *held aside*
(counted in ``outliers``): it changes nothing, unless ``adopt_samples`` held
samples of one epoch, each within ``window_ticks`` of the others, say that a
new stream really began (a restarted sim, whose seq starts from 0 again under
a new epoch; or, in the same epoch, a link back after more than ``jump_ticks``
of silence). Then the gate follows that stream, and hands back its held
samples in seq order, so nothing of it is lost.

A lone forged sample, or a flood of them with random seqs or epochs, is held
aside and forgotten; only a consistent forged stream could take over, which is
impersonating the sim (the bus's access control is against that, not this).

Pure: no bus, no clock; the caller feeds samples in arrival order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Generic, TypeVar

from common.errors import ConfigError

T = TypeVar("T")

# A second at 1 kHz: later than that, a sample is not late but from another run.
REWIND_TICKS = 1_000
# A second of lost ticks: no link of a working cell loses more and goes on; past it, a
# sample is held aside until ADOPT_SAMPLES say the stream really went on there.
JUMP_TICKS = 1_000
# Consistent samples that start a new stream: two ticks of both arms, 2 ms at 1 kHz.
ADOPT_SAMPLES = 4
WINDOW_TICKS = 20  # how close the samples of one new stream lie to each other [ticks]
CANDIDATES_KEPT = 8  # streams held aside at once; past it the least supported is forgotten
HELD_PER_CANDIDATE = 64  # samples held per candidate stream; past it its oldest are forgotten


class Verdict(Enum):
    """What :meth:`StreamGate.admit` made of a sample."""

    TAKEN = "taken"  # in the stream followed: use it
    HELD = "held"  # held aside: ignore it (for now)
    NEW_STREAM = "new_stream"  # a new stream (epoch or seq) replaced the one followed: restart
    JUMPED = "jumped"  # the same stream went on far ahead (a long silence): go on from there


@dataclass
class _Candidate(Generic[T]):
    epoch: int
    lo: int
    hi: int
    born: int
    held: list[tuple[int, T]] = field(default_factory=list)


class StreamGate(Generic[T]):
    """Follows one stream of ``(epoch, seq)`` samples (see the module docstring).

    Args:
        rewind_ticks: a seq this far behind the newest is not of this stream.
        jump_ticks: nor one this far ahead.
        adopt_samples: consistent samples held aside that start a new stream.
        window_ticks: how close those lie to each other.

    Raises:
        ConfigError: a bound below 1.
    """

    def __init__(
        self,
        *,
        rewind_ticks: int = REWIND_TICKS,
        jump_ticks: int = JUMP_TICKS,
        adopt_samples: int = ADOPT_SAMPLES,
        window_ticks: int = WINDOW_TICKS,
    ) -> None:
        for name, value in (
            ("rewind_ticks", rewind_ticks),
            ("jump_ticks", jump_ticks),
            ("adopt_samples", adopt_samples),
            ("window_ticks", window_ticks),
        ):
            if type(value) is not int or value < 1:
                raise ConfigError(name, value, "must be an int >= 1")
        self.rewind_ticks = rewind_ticks
        self.jump_ticks = jump_ticks
        self.adopt_samples = adopt_samples
        self.window_ticks = window_ticks
        self.epoch: int | None = None
        self.newest = -1  # the newest seq taken in this stream (-1: none yet)
        self.outliers = 0  # samples held aside, over the gate's life
        self.forgotten = 0  # of them, those never adopted (evicted)
        self._candidates: list[_Candidate[T]] = []
        self._born = 0

    def admit(self, epoch: int, seq: int, item: T) -> tuple[Verdict, list[tuple[int, T]]]:
        """Judge one sample; returns the verdict and the samples to take now, in seq order.

        ``TAKEN``: ``[(seq, item)]``. ``HELD``: nothing. ``NEW_STREAM``/``JUMPED``:
        the new stream's held samples (this one among them), oldest seq first;
        after ``NEW_STREAM`` the caller starts over before taking them.
        """
        if self.epoch is None:
            self.epoch = epoch
        if epoch == self.epoch and (
            self.newest < 0 or self.newest - self.rewind_ticks <= seq <= self.newest + self.jump_ticks
        ):
            self.newest = max(self.newest, seq)
            return Verdict.TAKEN, [(seq, item)]
        self.outliers += 1
        c = self._candidate_of(epoch, seq)
        c.held.append((seq, item))
        c.lo, c.hi = min(c.lo, seq), max(c.hi, seq)
        if len(c.held) > HELD_PER_CANDIDATE:
            del c.held[0]
            self.forgotten += 1
        if len(c.held) < self.adopt_samples:
            return Verdict.HELD, []
        return self._adopt(c)

    # -------------------------------------------------------------- private
    def _candidate_of(self, epoch: int, seq: int) -> _Candidate[T]:
        w = self.window_ticks
        for c in self._candidates:
            if c.epoch == epoch and c.lo - w <= seq <= c.hi + w:
                return c
        self._born += 1
        c = _Candidate(epoch, seq, seq, self._born)
        self._candidates.append(c)
        if len(self._candidates) > CANDIDATES_KEPT:
            # the least supported goes, the oldest of those: a flood of lone samples
            # forgets its own, not a stream that is gathering samples
            weakest = min(self._candidates[:-1], key=lambda k: (len(k.held), k.born))
            self._candidates.remove(weakest)
            self.forgotten += len(weakest.held)
        return c

    def _adopt(self, c: _Candidate[T]) -> tuple[Verdict, list[tuple[int, T]]]:
        verdict = Verdict.JUMPED if c.epoch == self.epoch and c.lo > self.newest else Verdict.NEW_STREAM
        self.outliers -= len(c.held)  # taken after all
        for other in self._candidates:
            if other is not c:
                self.forgotten += len(other.held)
        self._candidates.clear()
        self.epoch = c.epoch
        held = sorted(c.held, key=lambda h: h[0])
        self.newest = held[-1][0]
        return verdict, held
