"""services.supervisor's attempt loop against a fake cell on the in-memory bus.

The fake cell stands for the sim and the estimator: it takes the supervisor's
set-points, moves each hand to its set-point (but not along a push, which the
cable stops), reports both arms' states every poll, and reports the
contact-state sequences a script names for each attempt, firing the reflex
armed on each. Every wait of the supervisor steps it one poll of sim time, so
a run is fast and depends on its seed alone.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.frames import quat_to_mat
from common.primitives import ARMS
from common.wire.keys import Keys
from common.wire.messages import ArmState, ContactEvent, MPCommand, MPContext
from common.wire.vocabulary import MP, Outcome
from services.core.supervisor import Ranges, ResampleRule, sample, update
from services.supervisor import DEFAULT_RANGES, RunState, Supervisor, SupervisorConfig
from services.supervisor.link import DETECTOR
from sim.scene import Scene, load_scene

SUCCESS = ((0, 1), (0, 1, 0))  # what the estimator reports of an attempt that fixes the cable
BLOCKED = ((0, 1),)  # established, never detached
MISSED: tuple[tuple[int, ...], ...] = ()  # never established
FIRE_AFTER_POLLS = 10  # the estimator's reaction to an armed event [polls]


class FakeCell:
    """The sim and the estimator as the supervisor hears them, one poll per :meth:`step`.

    Args:
        bus: the fake cell's own bus, on the supervisor's network.
        keys: the cell's keys.
        reports: per attempt id, the zeta sequences the estimator reports in it.
        dt_s: sim time per step [s].
    """

    def __init__(
        self, bus: InMemoryBus, keys: Keys, reports: dict[int, Iterable[tuple[int, ...]]], dt_s: float
    ):
        self.bus = bus
        self.keys = keys
        self.reports = {n: set(z) for n, z in reports.items()}
        self.dt_s = dt_s
        self.t_s = 0.0
        self.seq = 0
        self.world: dict[str, np.ndarray] = {a: np.array([0.0, 0.0, 0.3]) for a in ARMS}
        self.target: dict[str, MPCommand | None] = {a: None for a in ARMS}
        self.setpoint: dict[str, np.ndarray] = {}  # per arm, the set-point in its object frame [m]
        self.armed: dict[str, tuple[MPCommand, int]] = {}  # per arm: the armed set-point, polls to go
        self.in_force: list[str] = []  # the MPs in force, in order (both arms switch together)
        self.contexts: list[MPContext] = []
        self._states = {a: bus.publisher(keys.arm_state(a)) for a in ARMS}
        self._events = bus.publisher(keys.estimator_event(DETECTOR))
        for a in ARMS:
            bus.subscribe(keys.arm_command(a), self._on_command, expect=MPCommand)
        bus.subscribe(keys.supervisor_context(), self.contexts.append, expect=MPContext)

    def _on_command(self, c: MPCommand) -> None:
        if c.trigger_detector:
            zeta = tuple(int(z) for z in c.trigger_zeta)
            if zeta in self.reports.get(c.trigger_attempt, set()):
                self.armed[c.arm] = (c, FIRE_AFTER_POLLS)
            else:
                self.armed.pop(c.arm, None)
            return
        self.armed.pop(c.arm, None)  # a set-point without a trigger disarms the arm
        self._apply(c)

    def _apply(self, c: MPCommand) -> None:
        if c.arm == ARMS[-1] and (not self.in_force or self.in_force[-1] != c.mp_name):
            self.in_force.append(c.mp_name)
        old = self.target[c.arm]
        pos = np.array(c.target_pos_m, dtype=float)
        if c.stiffness_n_m[1] == 0.0 and old is not None:  # a push along y: the cable holds the hand
            pos[1] = self._object(c, self.world[c.arm])[1]
        self.target[c.arm] = c
        self.setpoint[c.arm] = pos

    @staticmethod
    def _object(c: MPCommand, world: np.ndarray) -> np.ndarray:
        return (world - c.frame_pos_m) @ quat_to_mat(c.frame_quat_wxyz)

    def _fire(self) -> None:
        ready = [a for a, (_, left) in self.armed.items() if left <= 0]
        if len(ready) < len(ARMS):
            self.armed = {a: (c, left - 1) for a, (c, left) in self.armed.items()}
            return
        c = self.armed[ARMS[0]][0]
        zeta = c.trigger_zeta
        self._events.put(
            ContactEvent(
                stamp_ns=int(self.t_s * 1e9), seq=self.seq, mp_id=c.mp_id, attempt=c.trigger_attempt,
                fixture="", detector=DETECTOR, state=int(zeta[-1]), zeta=zeta, zeta_t_s=np.zeros(len(zeta)),
                wall_ns=0,
            )
        )  # fmt: skip
        armed, self.armed = self.armed, {}
        for a in ARMS:
            self._apply(armed[a][0])

    def step(self, _wall_s: float) -> None:
        """One poll: sim time moves on, the hands follow their set-points, both arms report."""
        self.t_s += self.dt_s
        self.seq += 1
        if len(self.armed) == len(ARMS):
            self._fire()
        for a in ARMS:
            c = self.target[a]
            before = self.world[a]
            if c is not None:
                self.setpoint[a] = self.setpoint[a] + np.asarray(c.velocity_m_s) * self.dt_s
                self.world[a] = c.frame_pos_m + quat_to_mat(c.frame_quat_wxyz) @ self.setpoint[a]
            pose = np.eye(4).ravel()
            pose[12:15] = self.world[a]
            z = np.zeros
            self._states[a].put(
                ArmState(
                    stamp_ns=int(round(self.t_s * 1e9)), seq=self.seq, arm=a, q_rad=z(7), dq_rad_s=z(7),
                    tau_J_Nm=z(7), O_T_EE=pose, O_dP_EE=np.r_[(self.world[a] - before) / self.dt_s, z(3)],
                    O_F_ext_hat_K=z(6), O_F_ff_K=z(6), control_command_success_rate=1.0,
                    mp_id=0 if c is None else c.mp_id, grasping=True, wall_ns=0, epoch=1,
                )
            )  # fmt: skip


@pytest.fixture(scope="module")
def scene() -> Scene:
    return load_scene(None)


def start(
    scene: Scene, reports: dict[int, Iterable[tuple[int, ...]]], *, seed: int = 0, max_iterations: int = 8
) -> tuple[Supervisor, FakeCell]:
    """A supervisor and a fake cell on one in-memory network; the supervisor's waits step the cell."""
    network = InMemoryNetwork()
    keys = Keys("test")
    config = SupervisorConfig()
    cell = FakeCell(InMemoryBus(network), keys, reports, dt_s=config.poll_s)
    sup = Supervisor(
        InMemoryBus(network), keys, scene, seed=seed, max_iterations=max_iterations, config=config
    )
    sup.link.sleep = cell.step
    return sup, cell


def test_a_successful_attempt_runs_contact_pause_insertion_fixed_and_reads_zeta_0_1_0(scene: Scene) -> None:
    sup, cell = start(scene, {1: SUCCESS})
    a = sup.attempt(1, 0.0, 18.0)
    assert a.zeta == (0, 1, 0)
    assert a.outcome == Outcome.SUCCESS
    assert cell.in_force == [MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.PAUSE, MP.INSERTION, MP.FIXED]
    # The pause and the fixed MP went out armed, for the sim to switch by itself.
    assert [m.mp_name for m in cell.contexts] == cell.in_force
    assert (a.height_m, a.F_push_n) == (0.0, 18.0)


def test_a_contact_that_never_comes_runs_to_its_time_limit_and_is_a_missed_contact(scene: Scene) -> None:
    sup, cell = start(scene, {1: MISSED})
    a = sup.attempt(1, 0.002, 18.0)
    assert a.zeta == (0,)
    assert a.outcome == Outcome.MISSED_CONTACT
    # The armed pause never fired: forces off, then back out in front of the clip.
    assert cell.in_force == [MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.FIXED, MP.RETREAT]
    assert cell.t_s >= sup.config.contact_time_limit_s


def test_a_contact_with_no_detachment_is_an_entry_blockage_and_retreats(scene: Scene) -> None:
    sup, cell = start(scene, {1: BLOCKED})
    a = sup.attempt(1, -0.002, 16.0)
    assert a.zeta == (0, 1)
    assert a.outcome == Outcome.ENTRY_BLOCKAGE
    assert cell.in_force == [
        MP.APPROACH,
        MP.STRETCH,
        MP.CONTACT,
        MP.PAUSE,
        MP.INSERTION,
        MP.FIXED,
        MP.RETREAT,
    ]


def test_each_failure_re_samples_from_the_ranges_it_moved_until_the_fixture_is_fixed(scene: Scene) -> None:
    seed = 7
    sup, cell = start(scene, {1: MISSED, 2: BLOCKED, 3: SUCCESS}, seed=seed, max_iterations=4)
    fixture = scene.cable.start_fixture
    (res,) = sup.run([fixture])
    assert res.outcome == Outcome.SUCCESS
    assert [a.zeta for a in res.attempts] == [(0,), (0, 1), (0, 1, 0)]
    # The same seed and the core's rule give the same draws from the moved ranges.
    rng, rule = np.random.default_rng(seed), ResampleRule()
    r: Ranges = DEFAULT_RANGES
    for a in res.attempts:
        assert (a.height_m, a.F_push_n) == sample(r, rng)
        r = update(r, a, rule)
    miss, blocked = res.attempts[0], res.attempts[1]
    assert blocked.height_m <= miss.height_m - rule.step_m  # below the height that missed
    # A blockage with no room left below the miss was a stop from above: the range moves below it.
    assert res.attempts[2].height_m <= blocked.height_m - rule.step_m
    assert sup.status_message().state == RunState.DONE


def test_a_supervisor_config_refuses_a_non_positive_time_and_gives_the_bad_value() -> None:
    with pytest.raises(ValueError, match=r"poll_s.*-0\.1"):
        SupervisorConfig(poll_s=-0.1)
    with pytest.raises(ValueError, match="half_span_min_m"):
        SupervisorConfig(half_span_min_m=0.1, half_span_max_m=0.05)
    with pytest.raises(ValueError, match="vision_min_frames"):
        SupervisorConfig(vision_min_frames=0)
