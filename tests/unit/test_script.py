"""The trial script's state machine against the plain loop it replaced, on made-up ticks."""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import replace

import numpy as np
import pytest

from common.primitives import FixtureFrame, SkillParams, object_coords, set_points
from sim.script import (
    CONTACT_MAX_S,
    LIFT_SETTLE_S,
    LIFT_SPEED_M_S,
    PAUSE_S,
    PHASES,
    SETTLED_FOR_S,
    SETTLED_SPEED_M_S,
    STRETCH_S,
    Order,
    Seen,
    TrialScript,
    TrialSpec,
)

DT_S = 0.001
FRAME = FixtureFrame("T", (0.52, 0.18, 0.08), (0.7071067811865476, 0.0, 0.0, -0.7071067811865476))
PARAMS = SkillParams(T_push_s=0.4, half_span_m=0.06)
# (tick, phase of the ticks from there, mp, mp_id, set-points): what a run commanded and when.
Log = list[tuple[int, int, str, int, list]]
SeenAt = Callable[[int, int], Seen]


def reference(spec: TrialSpec, params: SkillParams) -> Generator[tuple[int, list[Order]], Seen, None]:
    """The script as the plain loop ``run_trial`` used to be: yields (phase, orders) before each
    tick, takes what the tick showed."""
    mp_id = 0

    def order(mp: str, **kw: object) -> Order:
        nonlocal mp_id
        mp_id += 1
        return Order(mp, mp_id, set_points(mp, FRAME, params, commander="trial", mp_id=mp_id, **kw))  # type: ignore[arg-type]

    def hands(seen: Seen) -> dict[str, tuple[float, float, float]]:
        return {a: tuple(float(v) for v in object_coords(FRAME, p)) for a, p in seen.hand_pos_m.items()}  # type: ignore[misc]

    pending = [order("stretch")]
    for _ in range(round(STRETCH_S / DT_S)):
        seen = yield 0, pending
        pending = []
    pending = [order("contact")]
    moved, still = False, 0
    for _ in range(round(CONTACT_MAX_S / DT_S)):
        seen = yield 1, pending
        pending = []
        moved = moved or seen.hand_speed_m_s > 5 * SETTLED_SPEED_M_S
        still = still + 1 if moved and seen.hand_speed_m_s < SETTLED_SPEED_M_S else 0
        if still * DT_S >= SETTLED_FOR_S:
            break
    pending = [order("pause")]
    for _ in range(round(PAUSE_S / DT_S)):
        seen = yield 2, pending
        pending = []
    pending = [order("insertion")]
    phase = 3
    for _ in range(round((params.T_push_s + spec.insertion_extra_s) / DT_S)):
        seen = yield phase, pending
        pending = []
        if phase == 3 and spec.fix_on_pocket and seen.in_pocket:
            pending.append(order("fixed", hold_y_m={a: xyz[1] for a, xyz in hands(seen).items()}))
            phase = 4
    if spec.lift_after_m > 0.0:
        pending.append(order("lift", from_m=hands(seen), speed_m_s=LIFT_SPEED_M_S))
        for _ in range(round((spec.lift_after_m / LIFT_SPEED_M_S) / DT_S)):
            seen = yield 5, pending
            pending = []
        pending.append(order("lift", from_m=hands(seen), speed_m_s=0.0))
        for _ in range(round(LIFT_SETTLE_S / DT_S)):
            seen = yield 5, pending
            pending = []


def log_of_reference(spec: TrialSpec, seen_at: SeenAt) -> Log:
    log: Log = []
    gen = reference(spec, PARAMS)
    tick = 0
    try:
        phase, orders = next(gen)
        while True:
            log += [(tick, phase, o.mp, o.mp_id, o.set_points) for o in orders]
            tick += 1
            phase, orders = gen.send(seen_at(tick, phase))
    except StopIteration:
        pass
    return log + [(tick, -1, "end", 0, [])]


def log_of_script(spec: TrialSpec, seen_at: SeenAt) -> Log:
    script = TrialScript(spec, FRAME, PARAMS, DT_S)
    log: Log = []
    tick = 0
    orders = script.start()
    while not script.done:
        log += [(tick, script.phase, o.mp, o.mp_id, o.set_points) for o in orders]
        phase = script.phase
        tick += 1
        orders = script.step(seen_at(tick, phase))
    return log + [(tick, -1, "end", 0, [])]


def made_up_ticks(seed: int, settle_at: int | None, pocket_at: int) -> SeenAt:
    """Ticks whose hands move fast, then (from tick ``settle_at`` of the contact, if given) come
    to rest; the cable is in the pocket from ``pocket_at`` ticks into the insertion on."""
    rng = np.random.default_rng(seed)
    phase_start: dict[int, int] = {}

    def seen_at(tick: int, phase: int) -> Seen:
        since = tick - phase_start.setdefault(phase, tick)
        if phase == 1:
            speed = 0.05 if settle_at is None or since < settle_at else 0.001 * rng.uniform()
        else:
            speed = float(rng.uniform(0.0, 0.05))
        hands = {a: rng.normal(0.5, 0.1, 3) for a in ("left", "right")}
        return Seen(hands, speed, phase == 3 and since >= pocket_at)

    return seen_at


def assert_same(a: Log, b: Log) -> None:
    assert [x[:4] for x in a] == [x[:4] for x in b]
    for (*_, pa), (*_, pb) in zip(a, b, strict=True):
        assert [replace(c, wall_ns=0) for c in pa] == [replace(c, wall_ns=0) for c in pb]


@pytest.mark.parametrize(
    "spec",
    [
        TrialSpec("T"),
        TrialSpec("T", fix_on_pocket=True),
        TrialSpec("T", fix_on_pocket=True, lift_after_m=0.02),
        TrialSpec("T", lift_after_m=0.01, insertion_extra_s=0.0),
    ],
    ids=["plain", "fixed", "fixed+lift", "lift"],
)
@pytest.mark.parametrize("settle_at", [150, None], ids=["settles", "never settles"])
def test_the_script_commands_what_the_plain_loop_did_at_the_same_ticks(
    spec: TrialSpec, settle_at: int | None
) -> None:
    want = log_of_reference(spec, made_up_ticks(3, settle_at, pocket_at=120))
    got = log_of_script(spec, made_up_ticks(3, settle_at, pocket_at=120))
    assert_same(got, want)


def test_a_trial_is_stretch_contact_pause_insertion_with_ids_counting_up() -> None:
    log = log_of_script(TrialSpec("T"), made_up_ticks(1, 150, pocket_at=10))
    assert [(x[2], x[3]) for x in log[:-1]] == [
        ("stretch", 1),
        ("contact", 2),
        ("pause", 3),
        ("insertion", 4),
    ]
    ticks = [x[0] for x in log]
    stretch, settle = round(STRETCH_S / DT_S), round(SETTLED_FOR_S / DT_S)
    # The hands rest from contact tick 150 on: the contact ends SETTLED_FOR_S later.
    assert ticks[:3] == [0, stretch, stretch + 150 + settle]
    assert ticks[3] - ticks[2] == round(PAUSE_S / DT_S)
    assert ticks[4] - ticks[3] == round((PARAMS.T_push_s + 0.3) / DT_S)


def test_a_contact_that_never_settles_ends_at_its_limit() -> None:
    log = log_of_script(TrialSpec("T"), made_up_ticks(1, None, pocket_at=10))
    assert log[2][0] - log[1][0] == round(CONTACT_MAX_S / DT_S)


def test_the_forces_come_off_at_the_pocket_and_the_phase_says_so() -> None:
    log = log_of_script(TrialSpec("T", fix_on_pocket=True), made_up_ticks(1, 150, pocket_at=40))
    fixed = next(x for x in log if x[2] == "fixed")
    insertion = next(x for x in log if x[2] == "insertion")
    assert fixed[0] - insertion[0] == 41 and fixed[1] == PHASES.index("fixed")


def test_stepping_a_script_that_has_not_started_or_is_done_is_an_error() -> None:
    script = TrialScript(TrialSpec("T"), FRAME, PARAMS, DT_S)
    with pytest.raises(RuntimeError):
        script.step(Seen({}, 0.0, False))
    script.start()
    with pytest.raises(RuntimeError):
        script.start()
