"""``clipfix-bench choices``' bus measurements (``services.tools.bench.choices_bus``): their shape.

The quick runs start real processes (a sim, the estimator, subscribers) and
check that every variant produced figures, not what they are.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.bus import InMemoryBus
from common.wire.keys import Keys
from common.wire.messages import ArmState
from services.tools.bench import choices_bus
from services.tools.bench.measurements import run_measurements

ROOT = Path(__file__).resolve().parents[2]


def _state(arm: str, seq: int) -> ArmState:
    z7 = np.zeros(7)
    return ArmState(
        stamp_ns=seq * 1_000_000, seq=seq, arm=arm, q_rad=z7, dq_rad_s=z7, tau_J_Nm=z7,
        O_T_EE=np.eye(4).reshape(16, order="F"), O_dP_EE=np.zeros(6), O_F_ext_hat_K=np.zeros(6),
        O_F_ff_K=np.zeros(6), control_command_success_rate=1.0, mp_id=0, grasping=False, wall_ns=seq,
    )  # fmt: skip


def _figures(variant: dict[str, Any]) -> list[float]:
    return [v for v in variant.values() if isinstance(v, (int, float)) and not isinstance(v, bool)]


def test_the_registry_names_each_measurement_once_and_code_that_exists() -> None:
    names = [m.name for m in choices_bus.MEASUREMENTS]
    assert names == ["subscriber-decode", "state-batching"]
    for m in choices_bus.MEASUREMENTS:
        path, _, name = m.default_set_by.partition(", ")
        assert name in (ROOT / path).read_text(), m.default_set_by


def test_the_timed_bus_declares_the_sims_streams_express_and_sums_their_puts_per_tick() -> None:
    keys = Keys("t")
    with InMemoryBus() as real:
        bus = choices_bus._PublishingBus(real, keys, express=True)
        seen: list[ArmState] = []
        real.subscribe(keys.arm_state_all(), seen.append, expect=ArmState)
        left, right = bus.publisher(keys.arm_state("left")), bus.publisher(keys.arm_state("right"))
        for seq in (1, 2):
            left.put(_state("left", seq))
            right.put(_state("right", seq))
        status = bus.publisher(keys.sim_status())
    assert [m.seq for m in seen] == [1, 1, 2, 2]
    assert sorted(bus.cpu_ns) == sorted(bus.wall_ns) == [1, 2]  # one entry a tick, both arms in it
    assert all(v > 0 for v in bus.wall_ns.values())
    assert not isinstance(status, choices_bus._TimedPublisher)  # other keys untouched


def test_a_subscriber_child_refuses_an_unknown_mode_with_exit_2() -> None:
    with pytest.raises(SystemExit) as e:
        choices_bus.main(["take", "--take", "nope", "--seconds", "1", "--cell", "c"])
    assert e.value.code == 2


def test_both_measurements_run_quick_with_real_processes() -> None:
    out = run_measurements("choices", choices_bus.MEASUREMENTS, None, quick=True)
    decode = out["measurements"]["subscriber-decode"]
    assert decode["default"] == "link"
    assert set(decode["variants"]) == set(choices_bus.TAKE_MODES)
    for name, v in decode["variants"].items():
        assert v["messages_per_s"] > 0 and v["cpu_share_of_a_core_pct"] > 0, name
        assert all(math.isfinite(x) for x in _figures(v)), name
    assert decode["variants"]["callback-count"]["decoded_per_s"] == 0  # counting decodes nothing
    assert decode["variants"]["callback-decode"]["decoded_per_s"] > 0

    batching = out["measurements"]["state-batching"]
    assert batching["default"] == "batched"
    assert set(batching["variants"]) == {"batched", "express"}
    for name, v in batching["variants"].items():
        figures = _figures(v)
        assert figures and all(math.isfinite(x) and x > 0 for x in figures), (name, v)
        assert len(v["states_received_per_subscriber"]) == choices_bus.SUBSCRIBERS
        assert all(n > 0 for n in v["states_received_per_subscriber"]), name
