"""What the supervisor says it is doing: a typed status, and its ``SupervisorStatus`` message."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.wire.messages import SupervisorStatus
from common.wire.vocabulary import RunState


@dataclass(frozen=True)
class Status:
    """The supervisor's status between two reports; :meth:`message` puts it on the wire."""

    state: RunState = RunState.STARTING
    fixture: str = ""
    fixture_index: int = 0
    fixtures_total: int = 0
    mp: str = ""  # the MP in force ("" between attempts)
    iteration: int = 0
    zeta: tuple[int, ...] = (0,)
    height_m: float = 0.0
    F_push_n: float = 0.0
    message: str = ""

    def message_at(self, *, stamp_ns: int, seq: int, mode: str, wall_ns: int) -> SupervisorStatus:
        """This status as the message ``seq``, stamped with sim time ``stamp_ns``."""
        return SupervisorStatus(
            stamp_ns=stamp_ns,
            seq=seq,
            state=str(self.state),
            mode=mode,
            fixture=self.fixture,
            fixture_index=self.fixture_index,
            fixtures_total=self.fixtures_total,
            mp=str(self.mp),
            iteration=self.iteration,
            zeta=np.array(self.zeta, dtype=float),
            height_m=float(self.height_m),
            F_push_n=float(self.F_push_n),
            message=self.message,
            wall_ns=wall_ns,
        )
