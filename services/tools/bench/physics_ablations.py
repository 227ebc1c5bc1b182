"""Measurements of ``clipfix-bench physics``: the cell's physics choices, each against its ablation.

Each measurement runs scripted trials (``sim.trials.run_trial``: deterministic,
no wall clock) on the catalogue board the physics tests use (one fixture per
clip, the held 12 cm segment alone at 1 cm a segment), once on the cell as
built and once on the cell with one choice taken out. The ablation edits the
compiled ``mujoco.MjModel`` of each trial's ``Cell`` right after it is built,
before the first physics step, so the product code stays as it is:

- ``edge-impedance``: the cable's edge equality back at MuJoCo's default
  ``solimp``, the held segment's largest stretch under the insertion's push;
- ``rear-wall``: each clip's rear wall a 4 mm plate (the base shortened with it,
  as ``sim.clips_spec`` builds a clip from ``REAR_WALL_THICKNESS_M``), how far the
  thin S cable gets behind the wall as it snaps in and how fast it moves; each wall
  with the cable's edges as built and at MuJoCo's default impedance, the cable
  the wall was sized against;
- ``roof``: the roof over the pocket made non-colliding, whether the 8 mm (M)
  cable pushed past the hinges is still in the pocket after a 2 cm lift.

``run_trial`` builds its cell itself: :func:`_trial` swaps ``sim.trials.Cell``
for a subclass that applies the edit after construction and probes every tick,
and puts the original back afterwards.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

import sim.trials
from common.primitives import SkillParams
from services.tools.bench.measurements import Measurement
from sim.clips import REAR_WALL_THICKNESS_M, ClipSpec
from sim.physics import Cell
from sim.scene import Scene
from sim.trials import CATALOGUE_BOARD, CATALOGUE_FIXTURES, PHASES, TrialRecord, TrialSpec

__all__ = ["MEASUREMENTS"]

# The physics tests' board, one clip a fixture (tests/physics/test_clip_outcomes.py).
CLIP_FIXTURES = CATALOGUE_FIXTURES
BOARD = CATALOGUE_BOARD
SEED = 7  # the physics tests' trial seed
THIN_PLATE_M = 0.004  # the rear wall the ablation puts back
LIFT_M = 0.02  # the hands' rise after the insertion in the roof trials
# Quick runs: the insertion's push rises over this long instead of T_push_s (a smoke test).
QUICK_T_PUSH_S = 0.5
# Points sampled along each cable edge when looking for the cable behind a rear wall.
POINTS_PER_EDGE = 10
# MuJoCo's default constraint impedance (mjs_defaultEquality's solimp).
MUJOCO_DEFAULT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)

Edit = Callable[[Cell], None]


def _no_edit(_cell: Cell) -> None:
    """The cell as built: the product's default."""


def _board(cable: str) -> Scene:
    return replace(BOARD, cable=replace(BOARD.cable, variant=cable))


@dataclass
class _Run:
    """One trial's record and what its probe collected per tick."""

    record: TrialRecord
    cell: Cell
    per_tick: list[float] = field(default_factory=list)


def _trial(spec: TrialSpec, scene: Scene, edit: Edit, probe: Callable[[Cell], float] | None) -> _Run:
    """``run_trial(spec, scene)`` on a cell edited by ``edit`` after construction.

    ``probe(cell)``, if given, is read after every tick (one value a row of the record).
    """
    made: list[Cell] = []
    values: list[float] = []

    class _Edited(Cell):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            edit(self)
            made.append(self)

        def step(self) -> None:
            super().step()
            if probe is not None:
                values.append(probe(self))

    original = sim.trials.Cell
    sim.trials.Cell = _Edited  # type: ignore[misc]
    try:
        record = sim.trials.run_trial(spec, scene)
    finally:
        sim.trials.Cell = original  # type: ignore[misc]
    (cell,) = made
    return _Run(record, cell, values)


def _params(quick: bool) -> SkillParams:
    return SkillParams(T_push_s=QUICK_T_PUSH_S) if quick else SkillParams()


def _g(x: float) -> float:
    """``x`` to 6 significant digits, as ``sim.clips_spec`` rounds every clip dimension."""
    return float(f"{x:.6g}")


def _geom(cell: Cell, name: str) -> int:
    return int(mujoco.mj_name2id(cell.model, mujoco.mjtObj.mjOBJ_GEOM, name))


# ----------------------------------------------------------------- edge impedance
def _edge_equality(cell: Cell) -> int:
    (eq,) = np.flatnonzero(cell.model.eq_type == mujoco.mjtEq.mjEQ_FLEX)
    return int(eq)


def default_edge_impedance(cell: Cell) -> None:
    """The cable's edge equality at MuJoCo's default ``solimp`` (its ``solref`` as built)."""
    cell.model.eq_solimp[_edge_equality(cell)] = MUJOCO_DEFAULT_SOLIMP


def held_segment_stretch(cell: Cell) -> float:
    """The held segment's length along the cable between the two hands' vertices over its rest length, - 1."""
    ends = sorted(cell._start_vertex(a) for a in ("left", "right"))
    pts = cell.data.xpos[cell.vert_bodies[ends[0] : ends[1] + 1]]
    rest = (ends[1] - ends[0]) * cell.scene.cable.spacing_m
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() / rest - 1.0)


def _stretch_figures(run: _Run) -> dict[str, Any]:
    s = np.array(run.per_tick) * 100.0
    push = run.record.phase_mask("insertion")
    return {
        "max_stretch_under_push_pct": round(float(s[push].max()), 2),
        "stretch_at_end_of_push_pct": round(float(s[push][-1]), 2),
        "max_push_n": round(float(run.record.f_push_n[push].max()), 2),
        "snapped_in": bool(run.record.in_pocket.any()),
    }


def run_edge_impedance(quick: bool) -> dict[str, Any]:
    """Each cable pushed into C1 at the opening: the held segment's largest stretch under the push."""
    cables = ("S",) if quick else ("S", "M", "L")
    variants: dict[str, dict[str, Any]] = {}
    for variant, edit in (("near_hard", _no_edit), ("mujoco_default", default_edge_impedance)):
        per_cable = {}
        solimp: list[float] = []
        for cable in cables:
            spec = TrialSpec(CLIP_FIXTURES["C1"], params=_params(quick), seed=SEED)
            run = _trial(spec, _board(cable), edit, held_segment_stretch)
            per_cable[cable] = _stretch_figures(run)
            solimp = [float(x) for x in run.cell.model.eq_solimp[_edge_equality(run.cell), :3]]
        variants[variant] = {
            "edge_solimp": solimp,
            "max_stretch_under_push_pct": max(c["max_stretch_under_push_pct"] for c in per_cable.values()),
            "per_cable_in_C1": per_cable,
        }
    return {
        "default": "near_hard",
        "trial": "insertion at the opening of C1, push rising to F_push_n; the 12 cm held segment",
        "variants": variants,
    }


# ----------------------------------------------------------------------- rear wall
def thin_rear_wall(cell: Cell) -> None:
    """Every clip's rear wall a ``THIN_PLATE_M`` plate, its front face where it was; the base, which
    reaches to the wall's back face, shortened with it. Size, position, bounding sphere and box of
    both geoms, as the clip's builder would compile them."""
    m = cell.model
    for name in cell.clip_names:
        spec: ClipSpec = cell.frames[name].fixture.spec
        front = spec.rear_wall_y_m
        rear, base = _geom(cell, f"{name}_rear"), _geom(cell, f"{name}_base")
        for g, half_y, y in (
            (rear, THIN_PLATE_M / 2, front + THIN_PLATE_M / 2),
            (base, (front + THIN_PLATE_M) / 2, (front + THIN_PLATE_M) / 2),
        ):
            half_y, y = _g(half_y), _g(y)
            m.geom_size[g, 1] = half_y
            m.geom_pos[g, 1] = y
            m.geom_aabb[g, 4] = half_y
            m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))


class _WallProbe:
    """Per tick, how far [m] the cable's centre line reaches past the rear wall's front face, within
    the clip's width and the wall's height (the clip's object frame; negative: in front of it); and
    the fastest the cable's vertices within the clip's width moved along the insertion axis [m/s]."""

    def __init__(self, fixture: str) -> None:
        self.fixture = fixture
        self.fastest_m_s = 0.0
        self._prev_y: np.ndarray | None = None

    def __call__(self, cell: Cell) -> float:
        fr = cell.frames[self.fixture]
        spec = fr.fixture.spec
        pts = cell.data.xpos[cell.vert_bodies]
        verts = (pts - fr.pos_m) @ fr.rot
        if self._prev_y is not None:
            within = np.abs(verts[:, 0]) < spec.half_width_m
            if within.any():
                v = (verts[within, 1] - self._prev_y[within]) / cell.scene.control_period_s
                self.fastest_m_s = max(self.fastest_m_s, float(v.max()))
        self._prev_y = verts[:, 1].copy()
        t = np.linspace(0.0, 1.0, POINTS_PER_EDGE, endpoint=False)[:, None, None]
        dense = (pts[:-1] + t * (pts[1:] - pts[:-1])).reshape(-1, 3)
        local = (dense - fr.pos_m) @ fr.rot
        wall = cell.model.geom_size[_geom(cell, f"{self.fixture}_rear")]
        inside = (np.abs(local[:, 0]) < spec.half_width_m) & (np.abs(local[:, 2]) < wall[2])
        if not inside.any():
            return -spec.rear_wall_y_m  # no cable over the clip: count it at the throat
        return float(local[inside, 1].max() - spec.rear_wall_y_m)


def _both(*edits: Edit) -> Edit:
    def edit(cell: Cell) -> None:
        for e in edits:
            e(cell)

    return edit


def run_rear_wall(quick: bool) -> dict[str, Any]:
    """The S cable pushed into each C clip: how far its centre line gets past the rear wall's front face.

    Each wall with the cable's edges as built and at MuJoCo's default impedance, under which the
    wall's thickness was chosen (the stretched cable stores the push and whips into the pocket).
    """
    clips = ("C1",) if quick else ("C1", "C2", "C3")
    variants: dict[str, dict[str, Any]] = {}
    for variant, thickness, edit in (
        ("block_12mm", REAR_WALL_THICKNESS_M, _no_edit),
        ("plate_4mm", THIN_PLATE_M, thin_rear_wall),
        ("block_12mm_default_edge_impedance", REAR_WALL_THICKNESS_M, default_edge_impedance),
        ("plate_4mm_default_edge_impedance", THIN_PLATE_M, _both(thin_rear_wall, default_edge_impedance)),
    ):
        per_clip = {}
        for clip in clips:
            fixture = CLIP_FIXTURES[clip]
            spec = TrialSpec(fixture, params=_params(quick), seed=SEED)
            probe = _WallProbe(fixture)
            run = _trial(spec, _board("S"), edit, probe)
            past_mm = max(run.per_tick) * 1000.0
            per_clip[clip] = {
                "snapped_in": bool(run.record.in_pocket.any()),
                "deepest_past_wall_front_mm": round(past_mm, 2),
                "passed_behind_wall": past_mm > thickness * 1000.0,
                "fastest_vertex_in_clip_along_insertion_m_s": round(probe.fastest_m_s, 3),
                "in_pocket_at_end": bool(run.record.in_pocket[-1]),
            }
        variants[variant] = {
            "rear_wall_thickness_mm": round(thickness * 1000.0, 1),
            "clips_passed_through": sorted(c for c, f in per_clip.items() if f["passed_behind_wall"]),
            "per_clip_S_cable": per_clip,
        }
    return {
        "default": "block_12mm",
        "trial": "the S cable pushed into each C clip at the opening, push rising to F_push_n",
        "variants": variants,
    }


# ---------------------------------------------------------------------------- roof
def no_roof(cell: Cell) -> None:
    """Every clip's roof out of collision (the pocket open above, behind the hinges)."""
    m = cell.model
    for name in cell.clip_names:
        g = _geom(cell, f"{name}_roof")
        m.geom_contype[g] = 0
        m.geom_conaffinity[g] = 0


def _lift_figures(run: _Run) -> dict[str, Any]:
    r = run.record
    lift = r.phase_mask("lift")
    before = r.first(lift)
    if before is None:
        raise RuntimeError("the trial has no lift")
    return {
        "in_pocket_before_lift": bool(r.in_pocket[before - 1]),
        "in_pocket_after_lift": bool(r.in_pocket[-1]),
        "in_pocket_all_lift": bool(r.in_pocket[lift].all()),
        "hands_rose_mm": round(float(r.hand_z_m[-1] - r.hand_z_m[before - 1]) * 1000.0, 2),
    }


def run_roof(quick: bool) -> dict[str, Any]:
    """The M cable (8 mm) pushed into each clip past the hinges, the hands lifted: still in the pocket?"""
    chosen = ("U1",) if quick else tuple(CLIP_FIXTURES)
    variants: dict[str, dict[str, Any]] = {}
    for variant, edit in (("roof", _no_edit), ("no_roof", no_roof)):
        per_clip = {}
        for clip in chosen:
            spec = TrialSpec(CLIP_FIXTURES[clip], params=_params(quick), seed=SEED, lift_after_m=LIFT_M)
            per_clip[clip] = _lift_figures(_trial(spec, _board("M"), edit, None))
        variants[variant] = {
            "clips_holding_after_lift": sorted(c for c, f in per_clip.items() if f["in_pocket_after_lift"]),
            "per_clip_M_cable": per_clip,
        }
    return {
        "default": "roof",
        "trial": (
            f"the M cable (diameter 8 mm) pushed into each clip at the opening to the end of the insertion, "
            f"forces off, hands lifted {LIFT_M * 1000:.0f} mm; in the pocket (ground truth) after"
        ),
        "phases": list(PHASES),
        "variants": variants,
    }


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "edge-impedance",
        "Do the cable's near-hard edges keep the held segment from stretching under the insertion's push?",
        "sim/model.py, _add_cable (edges.solimp)",
        run_edge_impedance,
    ),
    Measurement(
        "rear-wall",
        "Does a 4 mm rear wall hold the thin S cable snapping into a C clip, or must it be a 12 mm block?",
        "sim/clips.py, REAR_WALL_THICKNESS_M",
        run_rear_wall,
    ),
    Measurement(
        "roof",
        "Does the pocket need its roof to keep an 8 mm cable in the clip as the hands lift after inserting?",
        "sim/clips_spec.py, add_clip_body (<fixture>_roof)",
        run_roof,
    ),
)
