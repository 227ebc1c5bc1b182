"""services.tools.experiment.store and Table III's kept launches: which kept results are reused."""

from __future__ import annotations

import json
from pathlib import Path


def test_a_kept_trial_is_reused_only_under_the_same_seed_and_protocol() -> None:
    from dataclasses import replace

    from services.tools.experiment.trials import Protocol, protocol_id
    from sim.scene import SensorModel

    p = Protocol()
    assert protocol_id(p, 0) == protocol_id(Protocol(), 0)
    assert protocol_id(p, 1) != protocol_id(p, 0)
    assert protocol_id(replace(p, sensor=SensorModel(latency_ms=2.0)), 0) != protocol_id(p, 0)
    assert protocol_id(replace(p, F_push_n=15.0), 0) != protocol_id(p, 0)


def test_resume_keeps_a_finished_table3_launch_and_runs_a_timed_out_one_again(tmp_path: Path) -> None:
    from services.launch.cli import EXIT_FIXTURE_FAILED, EXIT_TIMEOUT
    from services.tools.experiment.cli import kept_launch

    failed = {"mode": "with", "seed": 2, "exit_code": EXIT_FIXTURE_FAILED, "fixtures": [], "error": None}
    timed_out = {**failed, "exit_code": EXIT_TIMEOUT, "error": "timed out after 900 s"}
    (tmp_path / "failed.json").write_text(json.dumps(failed))
    (tmp_path / "timed_out.json").write_text(json.dumps(timed_out))

    assert kept_launch(tmp_path / "failed.json") == failed
    assert kept_launch(tmp_path / "timed_out.json") is None
    assert kept_launch(tmp_path / "never_run.json") is None
