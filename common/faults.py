"""Fault injection on a published stream: which samples are dropped, duplicated or sent one place late.

A lossy bus, made on purpose and made the same every time: the sim passes each
tick's arm states through a :class:`FaultInjector` (``clipfix-sim
--fault-drop P --fault-dup P --fault-reorder P --fault-seed S``) and sends what
it returns. Per sample one uniform draw ``u`` of a seeded generator decides:

- ``u < drop``: the sample is not sent;
- else ``u < drop + dup``: it is sent twice, back to back;
- else ``u < drop + dup + reorder``: it is held back and sent right after the
  next sample (at the next tick if it was the tick's last): the two swap;
- else it is sent as it is.

The decisions depend on the seed and the number of samples fed alone, so a
reader that feeds an injector of the same rates the same samples (the live
experiment's commander) knows which of them come: a lock-step reader waits for
exactly those, never for a sample dropped on purpose.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from common.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class FaultRates:
    """What share of samples a :class:`FaultInjector` drops, duplicates and reorders.

    Attributes:
        drop: share of samples not sent [0, 1].
        dup: share sent twice [0, 1].
        reorder: share sent one place late [0, 1].
        seed: the generator's seed.

    Raises:
        ConfigError: a share outside [0, 1], or the three summing to more than 1.
    """

    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "dup", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise ConfigError(f"fault-{name}", value, "must be a share within [0, 1]")
        if self.drop + self.dup + self.reorder > 1.0:
            raise ConfigError(
                "fault-drop", self.drop, f"with dup {self.dup} and reorder {self.reorder}: must sum to <= 1"
            )
        if type(self.seed) is not int or self.seed < 0:
            raise ConfigError("fault-seed", self.seed, "must be an int >= 0")

    @property
    def active(self) -> bool:
        """Whether any sample may be touched."""
        return self.drop + self.dup + self.reorder > 0.0

    def argv(self) -> list[str]:
        """The ``clipfix-sim`` flags that ask for these rates (none when inactive)."""
        if not self.active:
            return []
        return [
            *("--fault-drop", f"{self.drop:g}", "--fault-dup", f"{self.dup:g}"),
            *("--fault-reorder", f"{self.reorder:g}", "--fault-seed", str(self.seed)),
        ]


class FaultInjector(Generic[T]):
    """Applies :class:`FaultRates` to a stream fed in publish order (see the module docstring).

    Args:
        rates: the shares and the seed.
    """

    def __init__(self, rates: FaultRates) -> None:
        self.rates = rates
        self._rng = np.random.default_rng(rates.seed)
        self._held: T | None = None
        self.dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def feed(self, items: Sequence[T]) -> list[T]:
        """The items of one tick, in publish order; returns what to send now, in order."""
        r = self.rates
        out: list[T] = []
        draws = self._rng.random(len(items)).tolist()
        for item, u in zip(items, draws, strict=True):
            held, self._held = self._held, None
            if u < r.drop:
                self.dropped += 1
            elif u < r.drop + r.dup:
                self.duplicated += 1
                out += [item, item]
            elif u < r.drop + r.dup + r.reorder and held is None:
                self.reordered += 1
                self._held = item  # goes out after the next one
                continue
            else:
                out.append(item)
            if held is not None:
                out.append(held)
        return out


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    """``--fault-drop``, ``--fault-dup``, ``--fault-reorder``, ``--fault-seed`` (see :func:`fault_rates`)."""
    g = p.add_argument_group("fault injection (a lossy bus on purpose, on the sim's arm states)")
    for name, what in (("drop", "not sent"), ("dup", "sent twice"), ("reorder", "sent one sample late")):
        g.add_argument(
            f"--fault-{name}",
            type=float,
            default=0.0,
            metavar="P",
            help=f"share of the arm states the sim publishes that are {what} (default 0)",
        )
    g.add_argument("--fault-seed", type=int, default=0, help="seed of the faults' draws (default 0)")


def fault_rates(args: argparse.Namespace) -> FaultRates:
    """The rates of flags added by :func:`add_fault_arguments`.

    Raises:
        ConfigError: a share out of range (see :class:`FaultRates`).
    """
    return FaultRates(args.fault_drop, args.fault_dup, args.fault_reorder, args.fault_seed)
