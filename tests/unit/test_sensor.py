"""The wrench estimate's error model: its bias depends on the pose, its filter lags, its latency delays."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.tools.experiment.trials import POSES, Setting, scene_of
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import SensorModel
from sim.sensor import WrenchEstimator

QUIET = SensorModel(force_noise_n=0.0, torque_noise_nm=0.0, model_error_mass_kg=0.0)


def _estimator(model: SensorModel) -> WrenchEstimator:
    return WrenchEstimator(model, 1, 0.001, np.random.default_rng(3))


def _step(est: WrenchEstimator, tau_ext: np.ndarray, jac_pinv_t: np.ndarray) -> np.ndarray:
    zeros7 = np.zeros((1, 7))
    return est.estimate(tau_ext, zeros7, zeros7, jac_pinv_t, np.zeros((1, 3)), np.zeros((1, 6)))


def test_the_same_sensor_offsets_read_as_different_wrenches_in_different_poses() -> None:
    est = _estimator(replace(QUIET, dynamic_model_error=0.0, filter_cutoff_hz=0.0, latency_ms=0.0))
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(1, 6, 7)), rng.normal(size=(1, 6, 7))
    wa, wb = _step(est, np.zeros((1, 7)), a), _step(est, np.zeros((1, 7)), b)
    assert np.allclose(wa, -(a @ est.tau_offset_nm[0])[None], atol=1e-12)
    assert np.linalg.norm(wa - wb) > 0.05


def test_the_filter_lags_a_step_by_its_time_constant_and_the_latency_delays_it() -> None:
    est = _estimator(replace(QUIET, joint_offset_std_nm=0.0, dynamic_model_error=0.0, latency_ms=2.0))
    jac = np.zeros((1, 6, 7))
    jac[0, 0, 0] = -1.0  # tau_ext[0] reads as +F_x
    _step(est, np.zeros((1, 7)), jac)
    tau = np.zeros((1, 7))
    tau[0, 0] = 1.0
    out = [_step(est, tau, jac)[0, 0] for _ in range(40)]
    assert out[0] == pytest.approx(0.0, abs=1e-12) and out[1] == pytest.approx(0.0, abs=1e-12)
    tc_ticks = 1.0 / (2 * np.pi * 50.0) / 0.001  # 3.2 ticks
    # 63 % of the step one time constant after the latency, all of it well after.
    assert out[2 + round(tc_ticks)] == pytest.approx(1 - np.exp(-round(tc_ticks + 1) / tc_ticks), abs=0.08)
    assert out[-1] == pytest.approx(1.0, abs=1e-3)


def _rest_bias(pose: str) -> np.ndarray:
    scene = scene_of(
        Setting("I", "linear", pose, "C1", "M", pose, "linear"), replace(QUIET, friction_in_estimate=True)
    )
    run = CellRunner(Cell(scene.at_fixture("T"), seed=0, robot_seed=7))
    snaps = [run.tick() for _ in range(300)]
    return np.mean([[s[a].O_F_ext_hat_K[:3] for a in sorted(s)] for s in snaps[-100:]], axis=0)


def test_one_robot_at_rest_reads_a_different_bias_at_each_pose() -> None:
    biases = {p: _rest_bias(p) for p in POSES}
    for p, q in (("P1", "P2"), ("P1", "P3"), ("P2", "P3")):
        assert np.linalg.norm(biases[p] - biases[q]) > 0.05, (p, q, biases)
    # Of the order a real Panda reads at rest (a few N at most), not tens of N.
    assert max(float(np.linalg.norm(b)) for b in biases.values()) < 15.0


def test_sensor_values_outside_their_range_are_refused_by_name() -> None:
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="filter_cutoff_hz"):
        SensorModel(filter_cutoff_hz=-1.0)
    with pytest.raises(ConfigError, match="friction_in_estimate"):
        SensorModel(friction_in_estimate=1)  # type: ignore[arg-type]
