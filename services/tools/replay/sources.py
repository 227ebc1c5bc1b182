"""Which of the estimator's inputs or outputs a recorded sample is, and its decoding."""

from __future__ import annotations

from enum import Enum
from typing import Any

import zenoh

from common.errors import MessageError
from common.wire.keys import Keys
from common.wire.messages import (
    Message,
    decode,
)


class Kind(Enum):
    OTHER = 0
    STATE = 1
    CONTEXT = 2
    INDICATORS = 3
    EVENT = 4
    STATUS = 5


class KeyRouter:
    """Which of the estimator's inputs or outputs a recorded key is, matched as zenoh matches."""

    def __init__(self, keys: Keys) -> None:
        # The estimator subscribes to the first two and publishes the others.
        self._routes = [
            (zenoh.KeyExpr(keys.arm_state_all()), Kind.STATE),
            (zenoh.KeyExpr(keys.supervisor_context()), Kind.CONTEXT),
            (zenoh.KeyExpr(keys.estimator_indicators()), Kind.INDICATORS),
            (zenoh.KeyExpr(keys.estimator_events()), Kind.EVENT),
            (zenoh.KeyExpr(keys.estimator_status()), Kind.STATUS),
        ]
        self._known: dict[str, Kind] = {}

    def kind(self, key: str) -> Kind:
        kind = self._known.get(key)
        if kind is None:
            kind = Kind.OTHER
            try:
                expr = zenoh.KeyExpr(key)
            except zenoh.ZError:  # not a valid key expression: nothing the estimator reads
                expr = None
            if expr is not None:
                for pattern, k in self._routes:
                    if pattern.intersects(expr):
                        kind = k
                        break
            self._known[key] = kind
        return kind


def decode_or_none(payload: bytes, kind: type[Message]) -> Any:
    try:
        return decode(payload, kind)
    except MessageError:
        return None
