"""Scripted clip-fixing trials run in-process (no bus): the physics tests' and experiments' harness.

A trial starts the cable in front of one fixture and runs the script of
``sim.script`` (stretch, contact at a constant push until the hands come to
rest, pause, insertion rising to ``F_push``) on a fresh cell. It records per
tick what the arms measure (``O_F_ext_hat_K``, the applied feed-forward) and
what the physics did (ground truth), so indicators can be compared on the very
same trials.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.frames import along, insertion_axis
from common.primitives import FixtureFrame, object_coords
from sim.physics import Cell
from sim.runner import ArmSnapshot, CellRunner
from sim.scene import CableSetup, Fixture, Scene
from sim.script import PHASES, Seen, TrialScript, TrialSpec, resolved_params

__all__ = ["CATALOGUE_BOARD", "CATALOGUE_FIXTURES", "PHASES", "TrialRecord", "TrialSpec", "run_trial"]

# A board with one clip of each type of the catalogue, for trials of every clip
# in one scene: the clip type -> its fixture.
CATALOGUE_FIXTURES = {"C1": "Q1", "C2": "Q2", "C3": "Q3", "U1": "Q4"}
CATALOGUE_BOARD = Scene(
    name="catalogue",
    fixtures=(
        Fixture("Q1", "C1", (0.52, 0.18)),
        Fixture("Q2", "C2", (0.58, 0.06)),
        Fixture("Q3", "C3", (0.52, -0.06)),
        Fixture("Q4", "U1", (0.58, -0.18)),
    ),
    # The held segment alone (no tail to drape over a neighbouring clip of
    # this board), at 1 cm a segment. The route's 1.5 cm segments give the same
    # outcomes except C2's rear wall, which then carries 25 % more than the push.
    cable=CableSetup(length_m=0.12, segments=12, span_m=0.12, start_fixture="Q1"),
)


@dataclass
class TrialRecord:
    """Per-tick record of a trial, (T,) arrays."""

    t_s: np.ndarray
    phase: np.ndarray  # index into PHASES
    f_push_n: np.ndarray  # applied feed-forward along +y, both arms [N]
    f_meas_n: np.ndarray  # O_F_ext_hat_K along +y, both arms [N]
    f_true_n: np.ndarray  # clip resistance on the cable along -y (physics) [N]
    touching_opening: np.ndarray
    touching_base: np.ndarray
    in_pocket: np.ndarray
    at_rear_wall: np.ndarray
    hand_y_m: np.ndarray  # mean of both hands, object frame
    hand_z_m: np.ndarray
    mp_id: np.ndarray  # the set-point in force (``ArmState.mp_id``)
    states: list[dict[str, ArmSnapshot]] = field(default_factory=list, repr=False)

    def phase_mask(self, name: str) -> np.ndarray:
        return self.phase == PHASES.index(name)

    def first(self, mask: np.ndarray) -> int | None:
        idx = np.flatnonzero(mask)
        return int(idx[0]) if idx.size else None


def run_trial(
    spec: TrialSpec, scene: Scene | None = None, *, keep_states: bool = False, actual: Scene | None = None
) -> TrialRecord:
    """Run one trial in a fresh cell and return its record.

    ``scene`` is the cell as the commander knows it; ``actual``, if given, the
    cell as built (the same fixtures and cable, placed with the errors a real
    cell has: ``services.tools.experiment.variation``).
    """
    base = scene or Scene()
    sc = base.at_fixture(spec.fixture)
    built = sc if actual is None else actual.at_fixture(spec.fixture)
    cell = Cell(built, seed=spec.seed, robot_seed=spec.robot_seed)
    run = CellRunner(cell)
    fx = sc.fixture(spec.fixture)
    pos, quat = sc.design_frame(spec.fixture)
    frame = FixtureFrame(spec.fixture, pos, quat)
    script = TrialScript(
        spec, frame, resolved_params(spec, fx.dz_m, sc.cable.span_m, sc.cable.approach_m), sc.control_period_s
    )
    ci = cell.clip_names.index(spec.fixture)
    # The arms' forces are read along the insertion axis the commander knows, exactly as the
    # estimator process reads them (``services.estimator.ticks``): the same axis, the same sums, bit for
    # bit. The clip's resistance (the truth) is along the clip's own axis, as built.
    y_axis = insertion_axis(quat)
    rows: list[tuple[float, ...]] = []
    states: list[dict[str, ArmSnapshot]] = []
    orders = script.start()
    while not script.done:
        for order in orders:
            for cmd in order.set_points:
                problems = run.command(cmd)
                if problems:
                    raise RuntimeError(f"{order.mp}: refused: {problems}")
        phase = script.phase
        snaps = run.tick()
        tr = cell.clip_truth()
        hands = [object_coords(frame, s.O_T_EE[:3, 3]) for s in snaps.values()]
        rows.append(
            (
                cell.time_s,
                phase,
                sum(along(y_axis, s.O_F_ff_K.tolist()) for s in snaps.values()),
                sum(along(y_axis, s.O_F_ext_hat_K.tolist()) for s in snaps.values()),
                float(tr.resist_y_n[ci]),
                float(tr.touching_opening[ci]),
                float(tr.touching_base[ci]),
                float(tr.in_pocket[ci]),
                float(tr.at_rear_wall[ci]),
                float(np.mean([h[1] for h in hands])),
                float(np.mean([h[2] for h in hands])),
                next(iter(snaps.values())).mp_id,
            )
        )
        if keep_states:
            states.append(snaps)
        seen = Seen(
            {a: s.O_T_EE[:3, 3] for a, s in snaps.items()},
            max(float(np.linalg.norm(s.O_dP_EE[:3])) for s in snaps.values()),
            bool(tr.in_pocket[ci]),
        )
        orders = script.step(seen)
    a = np.array(rows)
    return TrialRecord(
        t_s=a[:, 0],
        phase=a[:, 1].astype(int),
        f_push_n=a[:, 2],
        f_meas_n=a[:, 3],
        f_true_n=a[:, 4],
        touching_opening=a[:, 5] > 0.5,
        touching_base=a[:, 6] > 0.5,
        in_pocket=a[:, 7] > 0.5,
        at_rear_wall=a[:, 8] > 0.5,
        hand_y_m=a[:, 9],
        hand_z_m=a[:, 10],
        mp_id=a[:, 11].astype(int),
        states=states,
    )
