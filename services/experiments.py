"""Contact-change detection on the same simulated trials: the paper's Tables I and II, every detector.

``clipfix-bench detect --json`` runs overforce insertions (the push is not
removed at snap-in, as in the paper's evaluation) in the MuJoCo cell and feeds
every trial's measured forces to one ``ContactEstimator``, so CEI + CCI (ours),
the constant threshold F_c, d f_c / dt and CUSUM all judge the very same
samples. A detector succeeds on a trial when its first detachment comes after
the true clip force's last peak before the cable enters the pocket (the change
has begun: the cable is sliding past the fingers' apex) and no later than
``LATE_S`` after the pocket entry (physics ground truth). The pocket flag
itself (the cable's centre half a radius past the throat) comes 10-70 ms after
the force has begun to fall, later for thicker cables.

- Table I: clip C1, cable M at three poses P1..P3 (different positions and
  opening directions), linear / log / exp push.
- Table II: cables L / M / S x clips C1 / C2 / U1, linear push.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from common.primitives import SkillParams
from services.core.estimator import DETECTORS, ContactEstimator, EstimatorConfig, Phase
from sim.scene import CableSetup, Fixture, Scene
from sim.trials import TrialRecord, TrialSpec, run_trial

LATE_S = 0.050  # the latest useful detection after the pocket entry [s]
PEAK_SEARCH_S = 0.3  # how far before the pocket entry the force peak is sought [s]
_PHASE = {0: Phase.OTHER, 1: Phase.CONTACT, 2: Phase.PAUSE, 3: Phase.INSERTION, 4: Phase.OTHER}
POSES = {"P1": ((0.52, 0.18), -90.0), "P2": ((0.58, 0.06), -100.0), "P3": ((0.52, -0.06), -80.0)}


@dataclass(frozen=True)
class Setting:
    table: str
    row: str
    column: str
    clip: str
    cable: str
    pose: str
    profile: str


def _scene(s: Setting) -> Scene:
    xy, yaw = POSES[s.pose]
    return Scene(
        name="detect",
        fixtures=(Fixture("T", s.clip, xy, yaw_deg=yaw),),
        # The held segment alone at 1 cm a segment, as the physics tests use it.
        cable=CableSetup(variant=s.cable, length_m=0.12, segments=12, span_m=0.12, start_fixture="T"),
    )


def judge(r: TrialRecord, config: EstimatorConfig | None = None) -> dict[str, Any]:
    """Feed one trial to a fresh estimator; per detector: success and delay."""
    est = ContactEstimator(config)
    firsts: dict[str, float] = {}
    for i in range(len(r.t_s)):
        out = est.update(
            int(round(r.t_s[i] * 1e9)), float(r.f_meas_n[i]), float(r.f_push_n[i]),
            _PHASE[int(r.phase[i])], int(r.phase[i]), 1,
        )  # fmt: skip
        for d, state in out.events:
            if state == 0 and DETECTORS[d] not in firsts:
                firsts[DETECTORS[d]] = float(r.t_s[i])
    k = r.first(r.in_pocket)
    snap = None if k is None else float(r.t_s[k])
    peak = None
    if k is not None:
        lo = max(0, k - round(PEAK_SEARCH_S / float(r.t_s[1] - r.t_s[0])))
        peak = float(r.t_s[lo + int(r.f_true_n[lo : k + 1].argmax())])
    result: dict[str, Any] = {"snap_s": snap, "force_peak_s": peak}
    for name in DETECTORS:
        t = firsts.get(name)
        ok = snap is not None and peak is not None and t is not None and peak <= t <= snap + LATE_S
        result[name] = {"success": ok, "delay_ms": None if t is None or snap is None else (t - snap) * 1e3}
        result[name]["zeta"] = list(est.zeta(name))
    return result


def _run(job: tuple[Setting, int]) -> tuple[Setting, int, dict[str, Any]]:
    s, seed = job
    spec = TrialSpec("T", 0.0, params=SkillParams(profile=s.profile), seed=seed)
    return s, seed, judge(run_trial(spec, _scene(s)))


def settings() -> list[Setting]:
    out = [
        Setting("I", profile, pose, "C1", "M", pose, profile)
        for profile in ("linear", "log", "exp")
        for pose in ("P1", "P2", "P3")
    ]
    out += [
        Setting("II", cable, clip, clip, cable, "P1", "linear")
        for cable in ("L", "M", "S")
        for clip in ("C1", "C2", "U1")
    ]
    return out


def run(trials: int, workers: int | None = None) -> dict[str, Any]:
    jobs = [(s, seed) for s in settings() for seed in range(trials)]
    counts: dict[tuple[str, str, str], dict[str, int]] = {}
    delays: dict[str, list[float]] = {d: [] for d in DETECTORS}
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        for s, _seed, res in pool.map(_run, jobs):
            cell = counts.setdefault((s.table, s.row, s.column), {d: 0 for d in DETECTORS})
            for d in DETECTORS:
                if res[d]["success"]:
                    cell[d] += 1
                    delays[d].append(res[d]["delay_ms"])
    tables: dict[str, Any] = {}
    for (table, row, column), cell in counts.items():
        tables.setdefault(table, {}).setdefault(row, {})[column] = cell
    overall = {
        table: {d: round(sum(c[d] for r in rows.values() for c in r.values())
                         / (trials * sum(len(r) for r in rows.values())), 3) for d in DETECTORS}
        for table, rows in tables.items()
    }  # fmt: skip
    return {
        "benchmark": "detect",
        "trials_per_setting": trials,
        "success_window": f"after the true force peak, at most {LATE_S * 1e3:.0f} ms after pocket entry",
        "table_I_successes": tables.get("I", {}),
        "table_II_successes": tables.get("II", {}),
        "success_rate": overall,
        "mean_delay_ms_of_successes": {
            d: round(sum(v) / len(v), 2) if v else None for d, v in delays.items()
        },
        "detectors": {
            "cci": "CEI + CCI (ours, the paper's)",
            "fc": "constant F_c",
            "dfdt": "d f_c / dt",
            "cusum": "two-sided CUSUM on rho_c",
        },  # fmt: skip
    }
