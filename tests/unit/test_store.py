"""services.experiment.store: which kept trials are reused."""

from __future__ import annotations


def test_a_kept_trial_is_reused_only_under_the_same_seed_and_protocol() -> None:
    from dataclasses import replace

    from services.experiment.trials import Protocol, protocol_id
    from sim.scene import SensorModel

    p = Protocol()
    assert protocol_id(p, 0) == protocol_id(Protocol(), 0)
    assert protocol_id(p, 1) != protocol_id(p, 0)
    assert protocol_id(replace(p, sensor=SensorModel(latency_ms=2.0)), 0) != protocol_id(p, 0)
    assert protocol_id(replace(p, F_push_n=15.0), 0) != protocol_id(p, 0)
