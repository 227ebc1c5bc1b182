"""The sweep's scenes: the shipped board with every fixture at one unseen offset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from services.tools.bench.sweep import scene_with_dz, tally
from sim.scene import Scene, load_scene


@pytest.mark.parametrize("dz_m", [-0.01, 0.0, 0.005])
def test_every_fixture_gets_the_offset_and_nothing_else_changes(tmp_path: Path, dz_m: float) -> None:
    path = tmp_path / "s.toml"
    path.write_text(scene_with_dz(dz_m))
    scene, default = load_scene(path), Scene()
    assert [f.dz_m for f in scene.fixtures] == [pytest.approx(dz_m)] * len(default.fixtures)
    assert [(f.name, f.clip, f.xy_m, f.yaw_deg) for f in scene.fixtures] == [
        (f.name, f.clip, f.xy_m, f.yaw_deg) for f in default.fixtures
    ]
    assert scene.cable == default.cable and scene.board == default.board


def test_the_tally_counts_clips_lost_later_successes_the_physics_denies_and_vision_vetoes() -> None:
    fixtures: list[dict[str, Any]] = [
        {
            "outcome": "success",
            "truth": "in pocket",
            "attempts": [[[0, 1, 0], 0.0, 18.0, 0.0, 9.1, "in the pocket"]],
        },
        {
            "outcome": "success",
            "truth": "blocked at the base",
            "attempts": [[[0, 1, 0], 0.4, 18.6, 0.0, None, None]],
        },
        {
            "outcome": "success",
            "truth": "in pocket",
            "attempts": [
                [[0, 1, 0], 0.4, 18.6, 0.0, -4.2, "in front"],
                [[0, 1, 0], 2.4, 18.6, 0.0, 25.0, "behind"],
                [[0, 1], 2.4, 18.6, 0.0, None, None],
                [[0, 1, 0], 4.4, 18.6, 0.0, 8.8, "in the pocket"],
            ],
        },
        {
            "outcome": "failed after 8 iterations",
            "truth": "left the pocket",
            "attempts": [[[0], 1.0, 15.0, 0.0]],
        },
        {"outcome": "success", "truth": "in pocket", "truth_at_end": "out of the pocket", "attempts": []},
    ]
    assert tally(fixtures) == {"lost_later": 1, "false_successes": 1, "vetoed_by_vision": 2}
