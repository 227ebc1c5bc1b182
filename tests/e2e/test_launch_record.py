"""clipfix-launch --record: one fixture on the lock-step clock, recorded to MCAP by the launch's own
recorder, which is up before the supervisor starts: the file holds the whole route and replays
identical, and the result is the one without the recorder."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.wire.keys import Keys
from common.wire.messages import MPContext, decode
from common.wire.records import open_record
from services.tools.replay import replay
from tests.e2e.test_view_launch import CELL, ONE_FIXTURE_SCENE, launch
from tests.results import same_apart_from_wall_clock

pytestmark = pytest.mark.e2e


def test_a_fast_launch_records_its_whole_route_to_mcap_and_the_record_replays_identical(
    tmp_path: Path,
) -> None:
    scene = tmp_path / "p4.toml"
    scene.write_text(ONE_FIXTURE_SCENE)
    mcap = tmp_path / "run.mcap"

    code, recorded, err = launch("--scene", str(scene), "--record", str(mcap))
    plain_code, plain, plain_err = launch("--scene", str(scene))

    assert "mode" in recorded, f"no result: {recorded}\n{err[-5000:]}"
    assert "mode" in plain, f"no result: {plain}\n{plain_err[-5000:]}"
    assert recorded.pop("processes") == {
        "sim": 0, "estimator": 0, "vision": 0, "recorder": 0, "supervisor": 0
    }, err[-5000:]  # fmt: skip
    plain.pop("processes")
    assert same_apart_from_wall_clock(recorded, plain) == []
    assert code == plain_code == 0
    keys = Keys(CELL)
    contexts = [decode(r.payload, MPContext) for r in open_record(mcap) if r.key == keys.supervisor_context()]
    assert contexts, "no MP context recorded"
    # the supervisor numbers its set-points from 1: the record holds its first
    assert contexts[0].mp_id == 1, f"the record starts at the supervisor's set-point {contexts[0].mp_id}"
    r = replay(mcap)
    assert r.identical and r.events_equal and r.accounts_for_every_online_tick, r.to_json()
