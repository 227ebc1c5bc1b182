"""A scripted trial's phases as a state machine: what to command before each tick, from the last one.

A scripted trial runs the force-only MPs on fixed rules that use no contact
estimate: stretch, contact at a constant push until the hands come to rest,
pause, insertion rising to ``F_push`` (then, if asked, the forces removed at
the pocket and a lift). ``TrialScript`` holds that script and nothing else: it
is told what each tick showed (``Seen``) and answers with the MPs to apply
before the next tick. The in-process harness (``sim.trials.run_trial``) and the
bus commander (``services.tools.experiment.live``) both drive it, tick by tick, so a
trial run through the processes commands the same MPs at the same ticks.

No physics and no bus here: numpy and the primitives only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from common.errors import ConfigError
from common.primitives import FixtureFrame, SkillParams, object_coords, set_points
from common.wire.messages import MPCommand

# The phases of a trial, by index; each is named after the MP that runs in it.
PHASES = ("stretch", "contact", "pause", "insertion", "fixed", "lift")
STRETCH_S = 0.3
PAUSE_S = 0.3
# The contact MP ends when the hands have moved and then come to rest: slower
# than SETTLED_SPEED_M_S for SETTLED_FOR_S, or at CONTACT_MAX_S.
SETTLED_SPEED_M_S = 0.002
SETTLED_FOR_S = 0.1
CONTACT_MAX_S = 3.0
LIFT_SPEED_M_S = 0.05
LIFT_SETTLE_S = 0.2  # recorded after the lift ends, the hands held up there
COMMANDER = "trial"


@dataclass(frozen=True)
class TrialSpec:
    """One trial.

    Attributes:
        fixture: fixture name in the scene.
        rel_height_m: hand height relative to the clip's *actual* throat (δz
            included) [m]; 0 aims at the opening.
        params: MP parameters (its height is replaced by the resolved one).
        insertion_extra_s: how long the insertion runs past ``T_push`` [s].
        fix_on_pocket: remove the forces the tick the cable is in the pocket
            (ground truth), as an ideal estimator would.
        seed: sensor-noise seed.
        lift_after_m: after the insertion, the forces removed, raise the
            hands this far at ``LIFT_SPEED_M_S`` (0: no lift): does the clip
            hold a cable pulled up out of it?
        robot_seed: seeds the robots' fixed estimate errors (``sim.sensor``);
            None: ``seed``.
    """

    fixture: str
    rel_height_m: float = 0.0
    params: SkillParams = field(default_factory=SkillParams)
    insertion_extra_s: float = 0.3
    fix_on_pocket: bool = False
    seed: int = 0
    lift_after_m: float = 0.0
    robot_seed: int | None = None


class Seen(NamedTuple):
    """What the script reads of one tick.

    Attributes:
        hand_pos_m: per arm, the hand's position in the world (3,) [m] (``O_T_EE``'s translation).
        hand_speed_m_s: the faster hand's linear speed (``O_dP_EE[:3]``) [m/s].
        in_pocket: the cable is in the trial's clip's pocket (ground truth; read
            only with ``fix_on_pocket``).
    """

    hand_pos_m: Mapping[str, np.ndarray]
    hand_speed_m_s: float
    in_pocket: bool


class Order(NamedTuple):
    """One MP to apply before the next tick: its name, its id, both arms' set-points."""

    mp: str
    mp_id: int
    set_points: list[MPCommand]


@dataclass(frozen=True)
class _Stage:
    """A run of ticks under one phase's MP, and how many ticks at most."""

    phase: int
    ticks: int


class TrialScript:
    """The trial's script (see the module docstring), one tick at a time.

    Use: apply :meth:`start`'s orders, then for every tick taken, apply what
    :meth:`step` returns before the next one, until :attr:`done`. The phase of
    the next tick is :attr:`phase`.

    Args:
        spec: the trial.
        frame: the fixture's object frame as the commander knows it.
        params: the MPs' parameters, resolved (height, span, approach).
        control_period_s: the tick [s].
        commander: the ``commander`` field of its set-points.

    Raises:
        ConfigError: ``control_period_s`` is not positive.
    """

    def __init__(
        self,
        spec: TrialSpec,
        frame: FixtureFrame,
        params: SkillParams,
        control_period_s: float,
        *,
        commander: str = COMMANDER,
    ) -> None:
        if not control_period_s > 0.0:
            raise ConfigError("control_period_s", control_period_s, "must be > 0 s")
        dt = control_period_s
        self.spec = spec
        self.frame = frame
        self.params = params
        self.dt = dt
        self.commander = commander
        stages = [
            _Stage(PHASES.index("stretch"), round(STRETCH_S / dt)),
            _Stage(PHASES.index("contact"), round(CONTACT_MAX_S / dt)),
            _Stage(PHASES.index("pause"), round(PAUSE_S / dt)),
            _Stage(PHASES.index("insertion"), round((params.T_push_s + spec.insertion_extra_s) / dt)),
        ]
        if spec.lift_after_m > 0.0:
            # Up at LIFT_SPEED_M_S, then stopped there and held for LIFT_SETTLE_S.
            lift = PHASES.index("lift")
            stages += [
                _Stage(lift, round((spec.lift_after_m / LIFT_SPEED_M_S) / dt)),
                _Stage(lift, round(LIFT_SETTLE_S / dt)),
            ]
        self._stages = stages
        self._stage = -1
        self._left = 0  # ticks left in the stage
        self.phase = stages[0].phase
        self.done = False
        self.mp_id = 0
        self._moved = False
        self._still = 0

    # ---------------------------------------------------------------- driving
    def start(self) -> list[Order]:
        """The orders before the first tick."""
        if self._stage != -1:
            raise RuntimeError("the script has already started")
        return self._next_stage(None)

    def step(self, seen: Seen) -> list[Order]:
        """The tick just taken showed ``seen``: the orders to apply before the next one (may be none)."""
        if self._stage == -1:
            raise RuntimeError("start() the script before stepping it")
        if self.done:
            raise RuntimeError("the script is done")
        self._left -= 1
        name = PHASES[self._stages[self._stage].phase]
        orders: list[Order] = []
        if name == "contact":
            speed = seen.hand_speed_m_s
            self._moved = self._moved or speed > 5 * SETTLED_SPEED_M_S
            self._still = self._still + 1 if self._moved and speed < SETTLED_SPEED_M_S else 0
            if self._still * self.dt >= SETTLED_FOR_S:
                self._left = 0
        elif self.spec.fix_on_pocket and seen.in_pocket and self.phase == PHASES.index("insertion"):
            # The forces off the tick the cable is in, as an ideal estimator would; the insertion's
            # ticks run on.
            hold = {a: xyz[1] for a, xyz in self._hands(seen).items()}
            orders.append(self._order("fixed", hold_y_m=hold))
            self.phase = PHASES.index("fixed")
        if self._left <= 0:
            orders += self._next_stage(seen)
        return orders

    # ---------------------------------------------------------------- private
    def _order(self, mp: str, **kw: object) -> Order:
        self.mp_id += 1
        cmds = set_points(mp, self.frame, self.params, commander=self.commander, mp_id=self.mp_id, **kw)  # type: ignore[arg-type]
        return Order(mp, self.mp_id, cmds)

    def _hands(self, seen: Seen) -> dict[str, tuple[float, float, float]]:
        out = {}
        for arm, pos in seen.hand_pos_m.items():
            x, y, z = object_coords(self.frame, pos)
            out[arm] = (float(x), float(y), float(z))
        return out

    def _next_stage(self, seen: Seen | None) -> list[Order]:
        """Enter the next stage (and past any of no ticks): its MP's orders; done after the last."""
        orders: list[Order] = []
        while True:
            self._stage += 1
            if self._stage == len(self._stages):
                self.done = True
                return orders
            st = self._stages[self._stage]
            name = PHASES[st.phase]
            if name == "lift":
                if seen is None:
                    raise RuntimeError("a lift needs the hands' position")
                first = self._stages[self._stage - 1].phase != st.phase
                speed = LIFT_SPEED_M_S if first else 0.0  # the second lift stops the hands there
                orders.append(self._order("lift", from_m=self._hands(seen), speed_m_s=speed))
            else:
                orders.append(self._order(name))
            self.phase = st.phase
            self._left = st.ticks
            if st.ticks > 0:
                return orders


def resolved_params(spec: TrialSpec, fixture_dz_m: float, span_m: float, approach_m: float) -> SkillParams:
    """``spec.params`` with the hand height at ``rel_height_m`` above the clip's throat
    (``fixture_dz_m`` included) and the scene's span and approach."""
    return replace(
        spec.params, height_m=fixture_dz_m + spec.rel_height_m, half_span_m=span_m / 2, approach_m=approach_m
    )
