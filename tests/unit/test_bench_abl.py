"""clipfix-bench physics' ablations (services/tools/bench/physics_ablations.py): quick runs and their facts.

The quick runs are short scripted trials (deterministic: no wall clock), so the
comparisons they show are facts of the physics: the near-hard edges stretch less
than MuJoCo's default, the thin rear wall lets the whipping cable through where
the block holds it, the open pocket loses the lifted cable. The ablations' model
edits are checked against the models the clip builder compiles.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import mujoco
import numpy as np
import pytest

import sim.clips_spec
from services.tools.bench import physics_ablations as pa
from services.tools.bench.measurements import run_measurements
from sim.physics import Cell


@functools.cache
def quick() -> dict[str, Any]:
    return run_measurements("physics", pa.MEASUREMENTS, None, quick=True)["measurements"]


def _numbers(x: Any) -> list[float]:
    if isinstance(x, bool | str):
        return []
    if isinstance(x, int | float):
        return [float(x)]
    if isinstance(x, dict):
        return [v for y in x.values() for v in _numbers(y)]
    if isinstance(x, list):
        return [v for y in x for v in _numbers(y)]
    return []


def test_every_measurement_names_its_default_and_has_finite_figures() -> None:
    out = quick()
    assert set(out) == {"edge-impedance", "rear-wall", "roof"}
    for m in out.values():
        assert m["question"] and m["default_set_by"]
        assert m["default"] in m["variants"] and len(m["variants"]) >= 2
        for figures in m["variants"].values():
            values = _numbers(figures)
            assert values and all(math.isfinite(v) for v in values)


def test_near_hard_edges_stretch_the_held_segment_less_than_mujocos_default() -> None:
    v = quick()["edge-impedance"]["variants"]
    hard, soft = v["near_hard"], v["mujoco_default"]
    assert hard["edge_solimp"] == pytest.approx([0.999, 0.9999, 0.001])
    assert soft["edge_solimp"] == pytest.approx(list(pa.MUJOCO_DEFAULT_SOLIMP[:3]))
    assert 0.0 < hard["max_stretch_under_push_pct"] < soft["max_stretch_under_push_pct"]
    for figures in (hard, soft):
        assert all(c["snapped_in"] and c["max_push_n"] > 0 for c in figures["per_cable_in_C1"].values())


def test_only_the_thin_wall_lets_the_whipping_cable_through() -> None:
    v = quick()["rear-wall"]["variants"]
    assert v["plate_4mm_default_edge_impedance"]["clips_passed_through"] == ["C1"]
    fastest = "fastest_vertex_in_clip_along_insertion_m_s"
    speed = {k: f["per_clip_S_cable"]["C1"][fastest] for k, f in v.items()}
    assert 0.0 < speed["plate_4mm"] < speed["plate_4mm_default_edge_impedance"]
    for held in ("block_12mm", "plate_4mm", "block_12mm_default_edge_impedance"):
        assert v[held]["clips_passed_through"] == []
        assert v[held]["per_clip_S_cable"]["C1"]["in_pocket_at_end"]


def test_without_the_roof_the_lifted_cable_leaves_the_pocket() -> None:
    v = quick()["roof"]["variants"]
    assert v["roof"]["clips_holding_after_lift"] == ["U1"]
    assert v["no_roof"]["clips_holding_after_lift"] == []
    for figures in v.values():
        u1 = figures["per_clip_M_cable"]["U1"]
        assert u1["in_pocket_before_lift"] and u1["hands_rose_mm"] > 0


def _cell() -> Cell:
    return Cell(pa.BOARD.at_fixture("Q1"), seed=pa.SEED)


def test_the_thin_wall_edit_is_the_wall_the_clip_builder_compiles(monkeypatch: pytest.MonkeyPatch) -> None:
    as_built, edited = _cell(), _cell()
    pa.thin_rear_wall(edited)
    monkeypatch.setattr(sim.clips_spec, "REAR_WALL_THICKNESS_M", pa.THIN_PLATE_M)
    built = _cell()
    a, b = edited.model, built.model
    for name in ("geom_size", "geom_pos", "geom_aabb", "geom_rbound"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-15, err_msg=name)
    assert not np.array_equal(a.geom_size, as_built.model.geom_size)


def test_the_roof_edit_takes_only_the_roofs_out_of_collision() -> None:
    cell, ref = _cell(), _cell()
    pa.no_roof(cell)
    m = cell.model
    r = ref.model
    changed = np.flatnonzero((m.geom_contype != r.geom_contype) | (m.geom_conaffinity != r.geom_conaffinity))
    assert (m.geom_contype[changed] == 0).all() and (m.geom_conaffinity[changed] == 0).all()
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in changed}
    assert names == {f"{f}_roof" for f in cell.clip_names}
