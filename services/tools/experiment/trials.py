"""One detection trial of Tables I and II: the cell, the estimator on its samples, the verdicts.

A trial is an overforce insertion (the push is not removed at the snap, as in
the paper's evaluation) in a fresh MuJoCo cell with the trial's variation.
Every detector of one ``ContactEstimator`` judges the very same samples; the
strict and the lenient rule (``services.core.scoring``) score each.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from common.primitives import SkillParams
from services.core.estimator import DETECTORS, ContactEstimator, EstimatorConfig, Output, Phase
from services.core.scoring import Truth, lenient, strict
from services.tools.experiment.variation import Variation
from sim.scene import CableSetup, Fixture, Scene, SensorModel
from sim.trials import PHASES, TrialRecord, TrialSpec, run_trial

INSERTION = PHASES.index("insertion")
ATTEMPT = 1  # a trial is one clip-fixing attempt
REAR_CONTACT_HOLD_S = 0.020  # how long a rear-wall contact lasts unbroken to count [s]
# The three fixture poses of Tables I (the paper's P1..P3): positions on the
# board and opening directions differ, so the arms' postures do.
POSES = {"P1": ((0.52, 0.18), -90.0), "P2": ((0.58, 0.06), -100.0), "P3": ((0.52, -0.06), -80.0)}
PROFILES = ("linear", "log", "exp")
FC_SWEEP_N = tuple(float(x) for x in range(1, 16))  # thresholds of the best-F_c sweep [N]
# Per-tick columns kept of each trial (float32), for the figures and later analysis.
COLUMNS = (
    "t_s", "phase", "f_push_n", "f_meas_n", "f_true_n", "in_pocket", "at_rear_wall",
    "f_c", "rho_e", "rho_c", "rho_c_valid", "cci_mu", "cci_sigma", "dfdt", "dfdt_mu", "dfdt_sigma",
    "state_cci", "state_fc", "state_dfdt", "state_cusum",
)  # fmt: skip


@dataclass(frozen=True)
class Setting:
    """One cell of a table: what the trials of that cell share."""

    table: str  # "I" or "II"
    row: str
    column: str
    clip: str
    cable: str
    pose: str
    profile: str

    @property
    def key(self) -> str:
        return f"{self.table}-{self.row}-{self.column}"


def table_settings(table: str, profile: str | None = None) -> list[Setting]:
    """Table I: push pattern x pose (C1, cable M); Table II: cable x clip (P1, ``profile`` or linear)."""
    if table == "I":
        return [Setting("I", p, pose, "C1", "M", pose, p) for p in PROFILES for pose in POSES]
    if table == "II":
        prof = profile or "linear"
        return [Setting("II", c, k, k, c, "P1", prof) for c in ("L", "M", "S") for k in ("C1", "C2", "U1")]
    raise ValueError(f"table must be 'I' or 'II', not {table!r}")


@dataclass(frozen=True)
class Protocol:
    """The insertion protocol and the models every trial of a run shares."""

    T_push_s: float = 3.0
    F_push_n: float = 20.0
    f_push_contact_n: float = 6.0
    sensor: SensorModel = SensorModel()
    robot_seed: int = 0
    estimator: EstimatorConfig = EstimatorConfig()
    vary: bool = True


def scene_of(s: Setting, sensor: SensorModel) -> Scene:
    xy, yaw = POSES[s.pose]
    return Scene(
        name="detect",
        fixtures=(Fixture("T", s.clip, xy, yaw_deg=yaw),),
        # The held segment alone at 1 cm a segment, as the physics tests use it.
        cable=CableSetup(variant=s.cable, length_m=0.12, segments=12, span_m=0.12, start_fixture="T"),
        sensor=sensor,
    )


def protocol_id(p: Protocol, seed: int) -> str:
    """What a kept trial must match to be reused: the seed and every model and parameter."""
    text = json.dumps({"seed": seed, **asdict(p)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def trial_seed(seed: int, s: Setting, k: int) -> int:
    """A seed of its own for trial ``k`` of setting ``s``: stable across runs and machines."""
    return zlib.crc32(f"{seed}:{s.key}:{k}".encode())


def truth_of(r: TrialRecord) -> Truth:
    """The insertion's true force peak, pocket entry and first rear-wall contact after it.

    A rear-wall contact is one the cable keeps for ``REAR_CONTACT_HOLD_S`` unbroken: a thin
    cable may graze the wall as it snaps in and bounce off, and meet it for good much later.
    """
    ins = r.phase == INSERTION
    idx = np.flatnonzero(ins & r.in_pocket)
    if not idx.size:
        return Truth(None, None, None)
    k = int(idx[0])
    start = int(np.flatnonzero(ins)[0])
    # The last peak before the entry: the clip's force at its largest on the way in.
    peak = start + int(np.argmax(r.f_true_n[start : k + 1]))
    dt = float(r.t_s[1] - r.t_s[0])
    hold = max(1, round(REAR_CONTACT_HOLD_S / dt))
    touching = (ins & r.at_rear_wall).astype(np.int64)
    # held[i]: the wall touched at every tick of [i, i + hold).
    run = np.convolve(touching, np.ones(hold, dtype=np.int64), mode="full")[hold - 1 :]
    rear = np.flatnonzero(run[k:] >= hold)
    return Truth(float(r.t_s[peak]), float(r.t_s[k]), float(r.t_s[k + rear[0]]) if rear.size else None)


def _feed(est: ContactEstimator, r: TrialRecord) -> Iterator[Output]:
    """The estimator's output at each tick of the trial, fed as the estimator process feeds it
    (``services.estimator.ticks``: the tick's sim time, its forces, its MP read as a phase, its MP id;
    the trial is one attempt)."""
    phases = [Phase.of_mp(name) for name in PHASES]
    for i in range(len(r.t_s)):
        yield est.update(
            int(round(r.t_s[i] * 1e9)),
            float(r.f_meas_n[i]),
            float(r.f_push_n[i]),
            phases[int(r.phase[i])],
            int(r.mp_id[i]),
            ATTEMPT,
        )


def estimate(r: TrialRecord, config: EstimatorConfig) -> tuple[np.ndarray, list[list[tuple[float, int]]]]:
    """Feed the trial to a fresh estimator: per-tick columns and each detector's insertion events."""
    est = ContactEstimator(config)
    n = len(r.t_s)
    out = np.zeros((n, len(COLUMNS)), dtype=np.float64)
    events: list[list[tuple[float, int]]] = [[] for _ in DETECTORS]
    for i, o in enumerate(_feed(est, r)):
        ph = int(r.phase[i])
        mu_c, sg_c = est.band("cci")
        mu_d, sg_d = est.band("dfdt")
        out[i] = (
            r.t_s[i], ph, r.f_push_n[i], r.f_meas_n[i], r.f_true_n[i], r.in_pocket[i], r.at_rear_wall[i],
            o.f_c, o.rho_e, o.rho_c, o.rho_c_valid, mu_c, sg_c, o.dfdt, mu_d, sg_d, *o.states,
        )  # fmt: skip
        if ph == INSERTION:
            for d, state in o.events:
                events[d].append((float(r.t_s[i]), state))
    return out, events


def group_delay_s(p: Protocol) -> float:
    """The measurement's delay: the Bartlett window's half, the sensor filter's time constant, its latency."""
    c = p.estimator
    bartlett = (c.samples(c.window_s) - 1) / 2 * c.dt_s
    fc = p.sensor.filter_cutoff_hz
    lowpass = 1.0 / (2 * np.pi * fc) if fc > 0 else 0.0
    return bartlett + lowpass + p.sensor.latency_ms * 1e-3


def _fc_sweep(r: TrialRecord, p: Protocol, t0: float) -> dict[str, list[list[float]]]:
    """The F_c baseline's insertion events at every threshold of the sweep (times after ``t0``)."""
    out = {}
    for fc in FC_SWEEP_N:
        ev: list[list[float]] = []
        for i, o in enumerate(_feed(ContactEstimator(replace(p.estimator, F_c_n=fc)), r)):
            if r.phase[i] == INSERTION:
                ev.extend([round(float(r.t_s[i]) - t0, 4), s] for d, s in o.events if DETECTORS[d] == "fc")
        out[f"{fc:g}"] = ev
    return out


def score(result: dict[str, Any], gd: float) -> dict[str, Any]:
    """``result`` with every verdict (both rules, every detector, the F_c sweep) worked out from
    its events and truth alone, so that kept trials are judged by the rules of the code that reads them."""
    truth = Truth(**result["truth"])

    def events(ev: list[list[float]]) -> list[tuple[float, int]]:
        return [(float(t), int(s)) for t, s in ev]

    for v in result["detectors"].values():
        v["strict"] = asdict(strict(events(v["events"]), truth, gd))
        v["lenient"] = asdict(lenient(events(v["events"]), truth))
    result["fc_sweep_strict"] = {
        fc: strict(events(ev), truth, gd).success for fc, ev in result["fc_sweep_events"].items()
    }
    return result


Job = tuple[Setting, int, int, Protocol]  # (setting, trial k, the run's seed, protocol)


@dataclass(frozen=True)
class TrialPlan:
    """Trial ``k`` of a setting, drawn: its cell as the commander knows it and as built, its script.

    Attributes:
        setting: the table cell.
        k: the trial's number in its cell.
        seed: the run's seed.
        protocol: the run's protocol.
        trial_seed: the trial's own seed (``trial_seed``).
        variation: the cell's errors, drawn from it.
        scene: the cell as the commander knows it.
        actual: the cell as built (``variation`` applied).
        spec: the scripted trial (``sim.script``).
    """

    setting: Setting
    k: int
    seed: int
    protocol: Protocol
    trial_seed: int
    variation: Variation
    scene: Scene
    actual: Scene
    spec: TrialSpec


def plan_of(job: Job) -> TrialPlan:
    """Draw trial ``k`` of a setting: the same plan on every run and machine."""
    s, k, seed, p = job
    ts = trial_seed(seed, s, k)
    var = Variation.draw(np.random.default_rng(ts)) if p.vary else Variation(noise_seed=ts)
    params = SkillParams(
        profile=s.profile, T_push_s=p.T_push_s, F_push_n=p.F_push_n, f_push_contact_n=p.f_push_contact_n
    )
    scene = scene_of(s, p.sensor)
    spec = TrialSpec("T", 0.0, params=params, seed=var.noise_seed, robot_seed=p.robot_seed)
    return TrialPlan(s, k, seed, p, ts, var, scene, var.apply(scene, "T"), spec)


def result_of(
    plan: TrialPlan,
    r: TrialRecord,
    events: list[list[tuple[float, int]]],
    zeta: list[list[int]],
    fc_sweep: dict[str, list[list[float]]],
) -> dict[str, Any]:
    """A trial's result (JSON-able, scored) from its record and its estimator's judgement.

    Args:
        plan: the trial.
        r: what the trial did (the truth, the phases, the clock).
        events: per detector (``DETECTORS`` order), its insertion events as (time [s], new state).
        zeta: per detector, its state sequence over the trial.
        fc_sweep: the F_c baseline's insertion events at each threshold of the sweep (``_fc_sweep``).
    """
    truth = truth_of(r)
    ins = r.phase == INSERTION
    t0 = float(r.t_s[np.flatnonzero(ins)[0]])
    det: dict[str, Any] = {
        name: {"events": [[round(t - t0, 4), st] for t, st in events[d]], "zeta": zeta[d]}
        for d, name in enumerate(DETECTORS)
    }
    result = {
        "setting": asdict(plan.setting),
        "trial": plan.k,
        "trial_seed": plan.trial_seed,
        "protocol_id": protocol_id(plan.protocol, plan.seed),
        "variation": asdict(plan.variation),
        "insertion_start_s": round(t0, 4),
        # Times of the insertion, from its start [s]: the events' clock.
        "truth": {f: (None if v is None else round(v - t0, 4)) for f, v in asdict(truth).items()},
        "snapped_in_contact": bool((r.in_pocket & (r.phase == 1)).any()),
        "peak_true_force_n": round(float(r.f_true_n[ins].max()), 3),
        "detectors": det,
        "fc_sweep_events": fc_sweep,
    }
    return score(result, group_delay_s(plan.protocol))


def run_in_process(job: Job) -> tuple[dict[str, Any], np.ndarray, TrialRecord]:
    """Trial ``k`` of a setting in-process: its result, its per-tick columns (T, len(COLUMNS)), its record."""
    plan = plan_of(job)
    p = plan.protocol
    r = run_trial(plan.spec, plan.scene, actual=plan.actual)
    cols, events = estimate(r, p.estimator)
    t0 = float(r.t_s[np.flatnonzero(r.phase == INSERTION)[0]])
    zeta = [[int(z) for z in _zeta(cols, d)] for d in range(len(DETECTORS))]
    return result_of(plan, r, events, zeta, _fc_sweep(r, p, t0)), cols.astype(np.float32), r


def run_one(job: Job) -> tuple[dict[str, Any], np.ndarray]:
    """Trial ``k`` of a setting: its result (JSON-able) and its per-tick columns (T, len(COLUMNS))."""
    result, cols, _ = run_in_process(job)
    return result, cols


def _zeta(cols: np.ndarray, d: int) -> list[int]:
    """The detector's state sequence over the trial (contact and insertion), from its per-tick state."""
    st = cols[:, COLUMNS.index("state_cci") + d].astype(int)
    seq = [0]
    for v in st.tolist():
        if v != seq[-1]:
            seq.append(v)
    return seq
