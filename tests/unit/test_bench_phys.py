"""``clipfix-bench physics``' snap-forces and pull-back: the quick runs' figures and the facts they rest on.

The trials are deterministic (no wall clock), so their facts are exact: the M
cable snaps into C1 while the script's push still rises and below the
supervisor's strong push; the pull-back's cases end where they are meant to
(in the pocket, blocked at the base).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pytest

from common.primitives import SkillParams
from services.tools.bench import physics
from services.tools.bench.cli import main
from services.tools.bench.measurements import run_measurements
from sim.trials import TrialRecord


@functools.cache
def quick() -> dict[str, Any]:
    out = run_measurements("physics", physics.MEASUREMENTS, None, quick=True)
    return dict(out["measurements"])


def _finite_numbers(d: dict[str, Any]) -> list[float]:
    return [float(v) for v in d.values() if isinstance(v, (int, float)) and not isinstance(v, bool)]


def test_the_registry_names_both_measurements_with_their_defaults() -> None:
    assert [m.name for m in physics.MEASUREMENTS] == ["snap-forces", "pull-back"]
    assert all("services/core/supervisor.py" in m.default_set_by for m in physics.MEASUREMENTS)


def test_an_unknown_name_is_refused_with_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["physics", "--only", "no-such", "--quick", "--json"]) == 2
    assert "snap-forces" in capsys.readouterr().err


def test_quick_snap_forces_runs_one_pair_that_snaps_while_the_push_rises() -> None:
    m = quick()["snap-forces"]
    assert set(m["variants"]) == {"catalogue"} and m["default"] == "strong_push_n"
    pairs = m["variants"]["catalogue"]["pairs"]
    assert list(pairs) == ["MxC1"]
    p = pairs["MxC1"]
    assert p["snapped"] and p["snap_phase"] == "insertion"
    params = SkillParams()
    # Within the script's insertion push range, and before the push reaches F_push.
    assert 0.0 < p["push_at_snap_n"] < params.F_push_n
    assert 0.0 < p["snap_s_after_insertion_start"] < params.T_push_s
    assert all(math.isfinite(v) and v > 0.0 for v in _finite_numbers(p))
    # The contact MP's push does not open a C clip: the clip resisted more before the snap.
    assert p["peak_resistance_before_snap_n"] > params.f_push_contact_n
    catalogue = m["variants"]["catalogue"]
    assert catalogue["push_at_snap_range_n"] == [p["push_at_snap_n"]] * 2
    # M x C1 snaps below the supervisor's strong push, by the push and by the clip's resistance.
    assert p["push_at_snap_n"] < m["strong_push_n"]
    assert catalogue["strong_push_above_every_push_at_snap"] is True
    assert catalogue["strong_push_above_every_peak_resistance"] is True


def test_quick_pull_back_ends_each_case_where_it_is_meant_to() -> None:
    m = quick()["pull-back"]
    assert set(m["variants"]) == {"in_pocket_full_push", "blocked_at_base_full_push"}
    pocket = m["variants"]["in_pocket_full_push"]["forces_off_0_3s"]["trials"]["MxC1"]
    blocked = m["variants"]["blocked_at_base_full_push"]["forces_off_0_3s"]["trials"]["MxC1"]
    assert pocket["in_pocket_before_pull"] and pocket["in_pocket_end"]
    assert blocked["touching_base_before_pull"] and not blocked["in_pocket_end"]
    for t in (pocket, blocked):
        assert all(math.isfinite(v) for v in _finite_numbers(t))
        # The stiff pull moved the hands back by about its 3 mm or more (the cable springs back).
        assert t["hand_travel_mm"] > 0.5 * physics.PULL_M * 1e3
        assert t["pull_force_met_n"] == pytest.approx(
            t["f_meas_before_pull_n"] - t["f_meas_end_of_pull_n"], abs=2e-3
        )
        assert t["forces_off_s"] == pytest.approx(physics.FORCES_OFF_S)
    assert set(m["pull_separates_pocket"]) == {"forces_off_0_3s"}


def _record(in_pocket: list[bool], phase: list[int]) -> TrialRecord:
    n = len(in_pocket)
    z = np.zeros(n)
    return TrialRecord(
        t_s=np.arange(n) * 0.001,
        phase=np.array(phase),
        f_push_n=np.arange(n, dtype=float),
        f_meas_n=np.arange(n, dtype=float) / 2,
        f_true_n=np.array([1.0, 5.0, 3.0, 9.0][:n]),
        touching_opening=z > 0,
        touching_base=z > 0,
        in_pocket=np.array(in_pocket),
        at_rear_wall=z > 0,
        hand_y_m=z,
        hand_z_m=z,
        mp_id=z.astype(int),
    )


def test_the_snap_is_the_first_in_pocket_tick_and_its_peak_is_taken_up_to_it() -> None:
    s = physics.snap_of(_record([False, False, True, True], [3, 3, 3, 3]))
    assert s["push_at_snap_n"] == 2.0 and s["f_meas_at_snap_n"] == 1.0
    assert s["peak_resistance_before_snap_n"] == 5.0
    assert physics.snap_of(_record([False, False], [3, 3]))["snapped"] is False
