"""clipfix-bench choices' microbenchmarks: their figures' shape, and the stand-ins' faithfulness."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from common.errors import MessageError
from common.wire.messages import SKILL_DETECTOR, ArmState, ContactEvent, MPCommand, encode
from services.core.estimator import DETECTORS
from services.estimator.node import contact_event_of
from services.supervisor.config import DEFAULT_CONFIG
from services.tools.bench import choices_micro as micro
from services.tools.bench.cli import main
from services.tools.bench.measurements import run_measurements
from sim.reflex import fires

NAMES = ["reflex-match", "arm-state-finite", "reflex-prepare", "event-build", "arm-state-decode"]


@pytest.fixture(scope="module")
def quick() -> dict[str, Any]:
    """Every measurement of the module, quick, once for the tests that read its figures."""
    out: dict[str, Any] = run_measurements("choices", micro.MEASUREMENTS, None, quick=True)["measurements"]
    return out


def numbers(tree: Any, path: str = "") -> Iterator[tuple[str, float]]:
    """Every number in a JSON tree (booleans are not figures), with where it is."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from numbers(v, f"{path}.{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from numbers(v, f"{path}[{i}]")
    elif isinstance(tree, int | float) and not isinstance(tree, bool):
        yield path, float(tree)


def test_the_registry_names_the_five_measurements_in_order() -> None:
    assert [m.name for m in micro.MEASUREMENTS] == NAMES
    assert all(m.question and m.default_set_by for m in micro.MEASUREMENTS)


def test_each_variant_produced_finite_positive_figures_and_the_default_is_one_of_them(
    quick: dict[str, Any],
) -> None:
    assert list(quick) == NAMES
    for name, result in quick.items():
        variants = result["variants"]
        assert len(variants) >= 2, name
        assert result["default"] in variants, name
        for variant, figures in variants.items():
            found = list(numbers(figures))
            assert found, (name, variant)
            for where, value in found:
                assert math.isfinite(value) and value > 0, (name, variant, where, value)
        for key, value in result.items():
            if key.startswith("ratio"):
                assert math.isfinite(value) and value > 0, (name, key)
    json.dumps(quick)  # JSON-able as it stands


def test_the_compared_variants_give_the_same_answers(quick: dict[str, Any]) -> None:
    assert quick["reflex-match"]["both_fire"] is True
    assert quick["arm-state-finite"]["same_wire_bytes"] is True
    assert quick["event-build"]["same_wire_bytes"] is True
    assert quick["event-build"]["zeta"] == list(micro.TRIGGER_ZETA)
    assert quick["reflex-prepare"]["arms_switched_per_event"] == 2.0  # both arms, every event


def test_the_decode_rates_are_the_supervisors(quick: dict[str, Any]) -> None:
    result = quick["arm-state-decode"]
    assert result["variants"]["callbacks"]["messages_per_s"] == 3000.0
    assert result["variants"]["pulled"]["decoded_per_s"]["arm_state"] == pytest.approx(
        2 / DEFAULT_CONFIG.poll_s
    )
    assert result["lockstep_callbacks"]["messages_per_s"] == 3000.0
    assert set(result["decode_us"]) == {"arm_state", "clip_truth", "indicators"}


def test_the_array_equal_stand_in_fires_exactly_when_fires_does() -> None:
    cmd = dataclasses.replace(
        micro._hold_command(micro._runner(ticks=0), "left", 7),
        trigger_detector=SKILL_DETECTOR,
        trigger_attempt=micro.TRIGGER_ATTEMPT,
        trigger_zeta=np.array(micro.TRIGGER_ZETA, dtype=float),
    )
    for zeta in [(0, 1), (0, 1, 0), (0,), (1, 1)]:
        event = micro._skill_event(zeta)
        assert micro.fires_array_equal(cmd, event) == fires(cmd, event), zeta
    other = dataclasses.replace(micro._skill_event(), attempt=micro.TRIGGER_ATTEMPT + 1)
    assert not micro.fires_array_equal(cmd, other)
    unarmed: MPCommand = dataclasses.replace(cmd, trigger_detector="", trigger_zeta=np.zeros(0))
    assert not micro.fires_array_equal(unarmed, micro._skill_event())


def test_the_numpy_sum_stand_in_builds_what_from_arrays_does_and_refuses_a_nan_by_name() -> None:
    fields = micro._arm_state_fields(micro._runner(ticks=2))
    ours = micro.from_arrays_numpy_sum(ArmState, **fields)
    assert ours == ArmState.from_arrays(**fields)
    assert encode(ours) == encode(ArmState.from_arrays(**fields))
    bad = fields["dq_rad_s"].copy()
    bad[3] = math.nan
    with pytest.raises(MessageError) as err:
        micro.from_arrays_numpy_sum(ArmState, **{**fields, "dq_rad_s": bad})
    assert err.value.field == "dq_rad_s"


def test_the_from_arrays_event_is_the_estimators_event() -> None:
    t = micro._tick()
    core = micro._core_after_contact(t)
    d = DETECTORS.index(SKILL_DETECTOR)
    ours = contact_event_of(core, t, d, 1, 4, 99, build=ContactEvent.from_arrays)
    theirs = contact_event_of(core, t, d, 1, 4, 99)
    assert isinstance(ours, ContactEvent) and ours == theirs


def test_the_cli_runs_one_by_name_and_refuses_an_unknown_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["choices", "--only", "reflex-match", "--quick", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["measurements"]) == ["reflex-match"] and out["quick"] is True
    assert main(["choices", "--only", "no-such-thing", "--quick"]) == 2
    assert "no-such-thing" in capsys.readouterr().err
