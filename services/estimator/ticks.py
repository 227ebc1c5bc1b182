"""From bus messages to estimator ticks: join both arms by tick, read them in the active frame.

``TickAssembler`` is the one place that turns ``ArmState`` and ``MPContext``
messages into the core's per-tick inputs, so the estimator process and the
offline replay compute exactly the same ticks from the same messages:

- both arms' samples are joined by ``seq`` (the sim's tick number) and each
  tick comes out as soon as it is whole, in order: the sim's samples come over
  one link, in order, so an older tick still incomplete then has lost a sample
  and is given up (``unmatched``; waiting for it would delay every tick behind
  it, and on the lock-step clock hang the sim's wait). Sequence numbers that
  never show up are ``gaps``, a sample for a tick already passed is ``stale``,
  a second sample of one arm and tick is a ``duplicate``;
- a tick is read in the MP context its ``mp_id`` names: the fixture's object
  frame gives the insertion axis y, the MP name the phase. A tick whose context
  has not arrived waits up to ``context_wait_ticks`` ticks, then goes out read
  as ``Phase.OTHER`` and counts as ``stale``;
- ``f_c_raw = y . F_left + y . F_right`` from ``O_F_ext_hat_K`` and ``f_push``
  the same from ``O_F_ff_K``, each product by ``common.frames.along``;
- which samples belong to the stream is a ``common.streams.StreamGate``'s
  call: a sample of another sim epoch (``ArmState.epoch``: a restarted sim
  counts its ticks from 0 again), or whose seq lies more than ``rewind_ticks``
  behind the newest or ``jump_ticks`` ahead of it, is held aside and counted
  (``outliers``), and changes nothing, unless ``ADOPT_SAMPLES`` consistent
  ones say a new stream began. Then what was waiting is dropped (counted), and
  the ticks after it carry the next ``Tick.stream``, on which the core
  restarts too (``services.estimator.node.step``); the same stream resumed far
  ahead (a long silence) goes on without a restart. One forged sample with a
  huge seq, or a flood of them, is ignored: the stream and the core go on.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

from common.errors import ConfigError
from common.frames import along, insertion_axis
from common.streams import JUMP_TICKS, REWIND_TICKS, StreamGate, Verdict
from common.wire.messages import ArmState, MPContext
from common.wire.vocabulary import ARM_NAMES as ARMS
from services.core.estimator import Phase

CONTEXTS_KEPT = 256


@dataclass(frozen=True, slots=True)
class Tick:
    """One tick of both arms, read in its MP's frame."""

    seq: int
    stamp_ns: int
    f_c_raw: float
    f_push: float
    phase: Phase
    mp_id: int
    attempt: int
    fixture: str
    source_wall_ns: int  # the later of the two samples' publish times
    stream: int = 0  # the assembler's restarts before this tick (a new one restarts the core)


@dataclass
class _Context:
    phase: Phase
    attempt: int
    fixture: str
    axis: tuple[float, float, float]


class TickAssembler:
    """Joins arm samples into ticks (see the module docstring).

    Args:
        arms: the arms whose samples make a tick.
        context_wait_ticks: how long a tick may wait for its MP context.
        match_window_ticks: how far newer ticks may run ahead before an
            incomplete older tick is given up.
        rewind_ticks: a seq this far behind the newest is not of the stream
            (a sender that restarted without saying so); closer, it is stale.
        jump_ticks: nor is a seq this far ahead of the newest: within one sim
            run no working link loses a second of ticks.

    Raises:
        ConfigError: a window is out of its range.
    """

    def __init__(
        self,
        arms: tuple[str, ...] = ARMS,
        *,
        context_wait_ticks: int = 20,
        match_window_ticks: int = 20,
        rewind_ticks: int = REWIND_TICKS,
        jump_ticks: int = JUMP_TICKS,
    ) -> None:
        if not match_window_ticks < rewind_ticks:
            raise ConfigError(
                "rewind_ticks", rewind_ticks, f"must be > match_window_ticks ({match_window_ticks})"
            )
        if not rewind_ticks <= jump_ticks:
            raise ConfigError("jump_ticks", jump_ticks, f"must be >= rewind_ticks ({rewind_ticks})")
        self.arms = arms
        self.context_wait_ticks = context_wait_ticks
        self.match_window_ticks = match_window_ticks
        self.rewind_ticks = rewind_ticks
        self.jump_ticks = jump_ticks
        self._gate: StreamGate[ArmState] = StreamGate(rewind_ticks=rewind_ticks, jump_ticks=jump_ticks)
        self.stream = 0  # restarts so far (Tick.stream of the ticks now assembled)
        self._contexts: OrderedDict[int, _Context] = OrderedDict()
        self._pending: dict[int, dict[str, ArmState]] = {}
        self._ready: list[int] = []  # complete ticks not yet emitted, in order
        self._stash: dict[int, dict[str, ArmState]] = {}  # their samples
        self._last_seq: int | None = None
        self._newest: int = -1
        self._axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
        self._fixture = ""
        self.gaps = 0
        self.unmatched = 0
        self.stale = 0
        self.duplicates = 0
        self.bad_samples = 0

    @property
    def outliers(self) -> int:
        """Samples held aside as not of the stream (a forged seq or epoch), never taken."""
        return self._gate.outliers

    # ---------------------------------------------------------------- inputs
    def add_context(self, ctx: MPContext) -> list[Tick]:
        """Learn an MP context; returns ticks that were waiting for it."""
        q = ctx.frame_quat_wxyz
        self._contexts[ctx.mp_id] = _Context(
            Phase.of_mp(ctx.mp_name),
            ctx.attempt,
            ctx.fixture,
            insertion_axis(q),
        )
        self._contexts.move_to_end(ctx.mp_id)
        while len(self._contexts) > CONTEXTS_KEPT:
            self._contexts.popitem(last=False)
        return self._release()

    def add_state(self, s: ArmState) -> list[Tick]:
        """Take one arm sample; returns the ticks it completes, in order."""
        if s.arm not in self.arms:
            self.bad_samples += 1
            return []
        verdict, taken = self._gate.admit(s.epoch, s.seq, s)
        if verdict is Verdict.TAKEN:
            return self._take(s)
        if verdict is Verdict.HELD:
            return []
        if verdict is Verdict.NEW_STREAM:
            self._restart()
        else:  # the stream went on far ahead: what waits here will never complete
            self.unmatched += len(self._pending)
            self._pending.clear()
        out: list[Tick] = []
        for _, sample in taken:
            out += self._take(sample)
        return out

    def _take(self, s: ArmState) -> list[Tick]:
        """A sample of the stream followed."""
        if self._last_seq is not None and s.seq <= self._last_seq:
            if s.seq == self._last_seq:
                self.duplicates += 1  # most likely: the tick just emitted, again
            else:
                self.stale += 1
            return []
        slot = self._pending.setdefault(s.seq, {})
        if s.arm in slot:
            self.duplicates += 1  # keep the first
            return []
        slot[s.arm] = s
        if s.seq > self._newest:
            self._newest = s.seq
        if len(slot) == len(self.arms):
            del self._pending[s.seq]
            ready = self._ready
            ready.append(s.seq)
            if len(ready) > 1 and ready[-2] > s.seq:
                ready.sort()
            self._stash[s.seq] = slot
        self._expire()
        return self._release()

    def flush(self) -> list[Tick]:
        """Emit every complete tick now (end of a replay), waiting for nothing."""
        out = self._release(force=True)
        self.unmatched += len(self._pending)
        self._pending.clear()
        return out

    # -------------------------------------------------------------- private
    def _restart(self) -> None:
        """Start a new stream: drop what waits (counted), keep the MP contexts."""
        self.stream += 1
        self.unmatched += len(self._pending)
        self.stale += len(self._ready)
        self._pending.clear()
        self._ready.clear()
        self._stash.clear()
        self._last_seq = None
        self._newest = -1

    def _expire(self) -> None:
        horizon = self._newest - self.match_window_ticks
        if not self._pending or min(self._pending) >= horizon:
            return
        for seq in [q for q in self._pending if q < horizon]:
            del self._pending[seq]
            self.unmatched += 1

    def _release(self, force: bool = False) -> list[Tick]:
        out: list[Tick] = []
        while self._ready:
            seq = self._ready[0]
            if self._pending and min(self._pending) < seq:
                # one link, in order: an older tick still incomplete lost a sample
                for old in [q for q in self._pending if q < seq]:
                    del self._pending[old]
                    self.unmatched += 1
            slot = self._stash[seq]
            mp_id = slot[self.arms[0]].mp_id
            ctx = self._contexts.get(mp_id)
            if ctx is None and mp_id != 0 and not force and self._newest - seq < self.context_wait_ticks:
                break  # wait a little for the supervisor's context
            self._ready.pop(0)
            del self._stash[seq]
            if self._last_seq is not None and seq > self._last_seq + 1:
                self.gaps += seq - self._last_seq - 1
            self._last_seq = seq
            out.append(self._tick(seq, slot, ctx, mp_id))
        return out

    def _tick(self, seq: int, slot: dict[str, ArmState], ctx: _Context | None, mp_id: int) -> Tick:
        if ctx is None:
            if mp_id != 0:
                self.stale += 1
            phase, attempt = Phase.OTHER, -1
        else:
            phase, attempt = ctx.phase, ctx.attempt
            self._axis, self._fixture = ctx.axis, ctx.fixture
        f_c = 0.0
        f_p = 0.0
        wall = 0
        stamp = 0
        axis = self._axis
        for s in slot.values():
            # tolist(): plain floats, far cheaper than indexing numpy scalars
            f_c += along(axis, s.O_F_ext_hat_K.tolist())
            f_p += along(axis, s.O_F_ff_K.tolist())
            wall = max(wall, s.wall_ns)
            stamp = s.stamp_ns
        return Tick(seq, stamp, f_c, f_p, phase, mp_id, attempt, self._fixture, wall, self.stream)
