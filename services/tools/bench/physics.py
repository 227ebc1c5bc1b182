"""Measurements of ``clipfix-bench physics``: see :mod:`services.tools.bench.measurements`.

Both run scripted trials in-process (``sim.trials``, ``sim.script``): no bus, no
wall clock, so their figures are exact for a given code and seed.

- ``snap-forces``: the force at which each cable snaps into each clip, under
  the script's rising insertion push (linear to ``F_push`` = 20 N over
  ``T_push`` = 3 s, ``SkillParams``' defaults), the hands at the clip's
  opening. It reproduces the protocol of ``tests/physics/test_catalogue_protocol.py``
  (the experiments' single-segment cable at pose P1, seed 0) by which the
  catalogue was fitted, and runs the M cable into the Table III board's four
  fixtures (the built-in scene, each fixture's held segment, its ``dz`` aimed
  at) for the route's clips. Per pair it gives the applied push and the
  arms' measured force at the first tick the truth has the cable in the
  pocket, and the clip's peak resistance before it (the truth): the figure the
  catalogue was fitted on (commit 1735594: "M peaks at 12-13 N"). The default
  it informs: the supervisor's ``strong_push_n``, a push strong enough for any
  clip of the catalogue; each variant says whether it lies above every push at
  the snap and above every peak resistance.
- ``pull-back``: a stiff 3 mm pull back as a check of the pocket after an
  insertion. ``sim.script`` has no pull, so the trial here runs the script's
  insertion, then removes the forces for 0.3 s (the ``fixed`` MP: y free; the
  protocol of the original trials, commit 763c35c) and then drives the hands
  itself through ``CellRunner.command``: both set-points 3 mm behind where the
  hands are, stiff along y (``K_HOLD_N_M``), held 0.3 s. The full run repeats
  each trial with the forces off until the hands rest, since the bowed cable
  still pushes them back 0.3 s after the forces went.
  Cases: (a) the cable in the pocket after the full push; (b) blocked at the
  base after the full push (the hands 6 mm below the opening); (c) blocked
  there under a push that had not loaded the cable (6 N, the contact MP's).
  The force the pull met is the arms' measured force along the insertion
  axis just before the pull less its mean over the pull's last 50 ms (the
  difference removes the sensors' offsets); the pull's spring force at the
  end, the hands' travel and the truth go with it. The skill's default is no
  such check (``services/core/supervisor.py``: a detachment is taken for the
  snap-in): the measurement says whether the pull could tell (a) from (b), (c).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.frames import along, insertion_axis
from common.primitives import K_HOLD_N_M, K_Z_N_M, FixtureFrame, SkillParams, object_coords, set_points
from common.setpoints import mp_command
from services.core.supervisor import ResampleRule
from services.tools.bench.measurements import Measurement
from services.tools.experiment.trials import INSERTION, Setting, scene_of
from sim.physics import Cell
from sim.runner import ArmSnapshot, CellRunner
from sim.scene import Scene, SensorModel
from sim.script import (
    PHASES,
    SETTLED_FOR_S,
    SETTLED_SPEED_M_S,
    Seen,
    TrialScript,
    TrialSpec,
    resolved_params,
)
from sim.trials import TrialRecord, run_trial

__all__ = ["MEASUREMENTS", "PullResult", "pull_trial", "snap_of", "snap_scene"]

CABLES = ("S", "M", "L")
CLIPS = ("C1", "C2", "C3", "U1")
ROUTE_CABLE = "M"  # the cable of the built-in scene's route
POSE = "P1"  # the catalogue protocol's pose
SEED = 0
BENCH_COMMANDER = "bench-physics"

PULL_M = 0.003  # how far behind the hands the stiff pull's set-points lie [m]
FORCES_OFF_S = 0.3  # the forces removed before the pull [s]
FORCES_OFF_MAX_S = 3.0  # the "until the hands rest" wait's cap [s]
PULL_HOLD_S = 0.3  # the pull's set-points held [s]
PULL_MEAN_S = 0.05  # the pull's force is its mean over its last PULL_MEAN_S [s]
BASE_LOW_M = -0.006  # the hands this far below the opening: the base's edge holds the cable [m]
UNLOADED_PUSH_N = 6.0  # a push that does not load the cable (the contact MP's) [N]
PULL_CLIPS = ("C1", "C3")  # the route's C clips
PULL_CASES: dict[str, tuple[float, float]] = {
    # case: (hand height relative to the opening [m], F_push [N])
    "in_pocket_full_push": (0.0, SkillParams().F_push_n),
    "blocked_at_base_full_push": (BASE_LOW_M, SkillParams().F_push_n),
    "blocked_at_base_unloaded": (BASE_LOW_M, UNLOADED_PUSH_N),
}


def _r(x: float, nd: int = 3) -> float:
    return round(float(x), nd)


# ---------------------------------------------------------------- snap forces
def snap_scene(clip: str, cable: str) -> Scene:
    """The catalogue protocol's scene: ``clip`` at pose P1, ``cable``'s held segment (12 segments)."""
    return scene_of(Setting("II", cable, clip, clip, cable, POSE, "linear"), SensorModel())


def snap_of(r: TrialRecord) -> dict[str, Any]:
    """Where a trial's cable first entered the pocket, and the forces then.

    ``push_at_snap_n``: the applied feed-forward along the insertion axis at the
    first in-pocket tick (both arms); ``f_meas_at_snap_n``: the arms' measured
    force there; ``peak_resistance_before_snap_n``: the clip's largest
    resistance (truth) up to it; ``snap_phase``: the script's phase then (S
    passes U1 under the contact push).
    """
    k = r.first(r.in_pocket)
    if k is None:
        return {"snapped": False, "peak_resistance_n": _r(r.f_true_n.max())}
    ins = np.flatnonzero(r.phase == INSERTION)
    t_ins = float(r.t_s[ins[0]]) if ins.size else float("nan")
    out: dict[str, Any] = {
        "snapped": True,
        "snap_phase": PHASES[int(r.phase[k])],
        "push_at_snap_n": _r(r.f_push_n[k]),
        "f_meas_at_snap_n": _r(r.f_meas_n[k]),
        "peak_resistance_before_snap_n": _r(r.f_true_n[: k + 1].max()),
    }
    if r.phase[k] == INSERTION:
        out["snap_s_after_insertion_start"] = _r(r.t_s[k] - t_ins)
    return out


def _span(rows: Iterable[dict[str, Any]], key: str) -> list[float] | None:
    vals = [row[key] for row in rows if key in row]
    return [min(vals), max(vals)] if vals else None


def _snap_variant(pairs: dict[str, dict[str, Any]], strong_push_n: float) -> dict[str, Any]:
    """A variant's pairs and their ranges (pairs snapped under the insertion's rising push), against
    ``strong_push_n``: by the push applied at the snap and by the clip's peak resistance."""
    rows = [p for p in pairs.values() if p["snapped"] and p["snap_phase"] == "insertion"]
    push = _span(rows, "push_at_snap_n")
    peak = _span(rows, "peak_resistance_before_snap_n")
    return {
        "pairs": pairs,
        "push_at_snap_range_n": push,
        "f_meas_at_snap_range_n": _span(rows, "f_meas_at_snap_n"),
        "peak_resistance_range_n": peak,
        "all_snapped": all(p["snapped"] for p in pairs.values()),
        "strong_push_above_every_push_at_snap": push is not None and strong_push_n >= push[1],
        "strong_push_above_every_peak_resistance": peak is not None and strong_push_n >= peak[1],
    }


def run_snap_forces(quick: bool) -> dict[str, Any]:
    """Every cable x clip of the catalogue, and the M cable into the route's fixtures (quick: M x C1)."""
    strong = ResampleRule().strong_push_n
    combos = [("M", "C1")] if quick else [(c, k) for c in CABLES for k in CLIPS]
    catalogue = {
        f"{cable}x{clip}": snap_of(run_trial(TrialSpec("T", 0.0, seed=SEED), snap_scene(clip, cable)))
        for cable, clip in combos
    }
    variants: dict[str, Any] = {"catalogue": _snap_variant(catalogue, strong)}
    if not quick:
        board = Scene()
        route = {}
        for f in board.fixtures:
            rec = run_trial(TrialSpec(f.name, 0.0, seed=SEED), board)
            route[f"{ROUTE_CABLE}x{f.name}({f.clip},dz={f.dz_m * 1e3:+.0f}mm)"] = snap_of(rec)
        variants["route"] = _snap_variant(route, strong)
    return {
        "protocol": (
            "scripted trials (sim.trials.run_trial), seed 0, the hands at the opening; insertion "
            f"{SkillParams().profile} to {SkillParams().F_push_n} N over {SkillParams().T_push_s} s; "
            "catalogue: single-segment cable at pose P1 (tests/physics/test_catalogue_protocol.py); "
            "route: the built-in Table III scene's fixtures"
        ),
        "variants": variants,
        "default": "strong_push_n",
        "strong_push_n": strong,
    }


# ---------------------------------------------------------------- pull back
@dataclass(frozen=True)
class PullResult:
    """One pull-back trial's figures (see the module docstring)."""

    forces_off_s: float  # how long the forces were off before the pull [s]
    in_pocket_before_pull: bool
    touching_base_before_pull: bool
    f_meas_before_pull_n: float
    f_meas_end_of_pull_n: float
    pull_force_met_n: float  # f_meas before the pull less at its end: the pull's resistance
    spring_force_end_n: float  # sum of K_y * (hand y - set-point y): what the pull exerted at the end
    hand_travel_mm: float  # mean of both hands, back along -y during the pull
    clip_resistance_end_n: float  # truth
    in_pocket_end: bool

    def figures(self) -> dict[str, Any]:
        return {k: (_r(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


class _Driven:
    """A fresh cell at the spec's fixture: its ticks and commands, read as ``sim.trials`` reads them."""

    def __init__(self, scene: Scene, spec: TrialSpec) -> None:
        sc = scene.at_fixture(spec.fixture)
        self.cell = Cell(sc, seed=spec.seed, robot_seed=spec.robot_seed)
        self.run = CellRunner(self.cell)
        fx = sc.fixture(spec.fixture)
        pos, quat = sc.design_frame(spec.fixture)
        self.frame = FixtureFrame(spec.fixture, pos, quat)
        self.params = resolved_params(spec, fx.dz_m, sc.cable.span_m, sc.cable.approach_m)
        self.dt = sc.control_period_s
        self.ci = self.cell.clip_names.index(spec.fixture)
        self.y_axis = insertion_axis(quat)
        self.snaps: dict[str, ArmSnapshot] = {}

    def apply(self, cmds: Iterable[Any]) -> None:
        for cmd in cmds:
            problems = self.run.command(cmd)
            if problems:
                raise RuntimeError(f"{cmd.mp_name}: refused: {problems}")

    def tick(self) -> float:
        """One tick; the arms' measured force along the insertion axis (both arms) [N]."""
        self.snaps = self.run.tick()
        return float(sum(along(self.y_axis, s.O_F_ext_hat_K.tolist()) for s in self.snaps.values()))

    def hands(self) -> dict[str, np.ndarray]:
        return {a: object_coords(self.frame, s.O_T_EE[:3, 3]) for a, s in self.snaps.items()}

    def seen(self) -> Seen:
        return Seen(
            {a: s.O_T_EE[:3, 3] for a, s in self.snaps.items()},
            max(float(np.linalg.norm(s.O_dP_EE[:3])) for s in self.snaps.values()),
            bool(self.cell.clip_truth().in_pocket[self.ci]),
        )


def pull_trial(scene: Scene, rel_height_m: float, F_push_n: float, *, until_rest: bool = False) -> PullResult:
    """The script's trial at fixture "T" of ``scene``, then forces off, then the stiff 3 mm pull.

    The forces stay off ``FORCES_OFF_S``, or with ``until_rest`` until both hands are
    slower than the script's settled speed for its settled time (at most
    ``FORCES_OFF_MAX_S``): the bowed cable pushes the hands back while it relaxes.
    """
    spec = TrialSpec("T", rel_height_m, params=SkillParams(F_push_n=F_push_n), seed=SEED)
    d = _Driven(scene, spec)
    script = TrialScript(spec, d.frame, d.params, d.dt, commander=BENCH_COMMANDER)
    orders = script.start()
    while not script.done:
        for order in orders:
            d.apply(order.set_points)
        d.tick()
        orders = script.step(d.seen())
    hold = {a: float(h[1]) for a, h in d.hands().items()}
    d.apply(
        set_points(
            "fixed", d.frame, d.params, commander=BENCH_COMMANDER, mp_id=script.mp_id + 1, hold_y_m=hold
        )
    )
    f, ticks, still = 0.0, 0, 0
    while ticks < round((FORCES_OFF_MAX_S if until_rest else FORCES_OFF_S) / d.dt):
        f = d.tick()
        ticks += 1
        still = still + 1 if d.seen().hand_speed_m_s < SETTLED_SPEED_M_S else 0
        if until_rest and still * d.dt >= SETTLED_FOR_S:
            break
    truth = d.cell.clip_truth()
    in_pocket0, base0 = bool(truth.in_pocket[d.ci]), bool(truth.touching_base[d.ci])
    start = d.hands()
    target = {a: (float(h[0]), float(h[1]) - PULL_M, float(h[2])) for a, h in start.items()}
    d.apply(
        mp_command(
            arm=a, commander=BENCH_COMMANDER, mp_id=script.mp_id + 2, mp_name="pull",
            frame_pos_m=d.frame.pos_m, frame_quat_wxyz=d.frame.quat_wxyz, target_pos_m=t,
            stiffness_n_m=(K_HOLD_N_M, K_HOLD_N_M, K_Z_N_M),
        )
        for a, t in target.items()
    )  # fmt: skip
    forces = [d.tick() for _ in range(round(PULL_HOLD_S / d.dt))]
    end = d.hands()
    f_end = float(np.mean(forces[-round(PULL_MEAN_S / d.dt) :]))
    truth = d.cell.clip_truth()
    return PullResult(
        forces_off_s=ticks * d.dt,
        in_pocket_before_pull=in_pocket0,
        touching_base_before_pull=base0,
        f_meas_before_pull_n=f,
        f_meas_end_of_pull_n=f_end,
        pull_force_met_n=f - f_end,
        spring_force_end_n=float(sum(K_HOLD_N_M * (end[a][1] - target[a][1]) for a in end)),
        hand_travel_mm=float(np.mean([start[a][1] - end[a][1] for a in end]) * 1e3),
        clip_resistance_end_n=float(truth.resist_y_n[d.ci]),
        in_pocket_end=bool(truth.in_pocket[d.ci]),
    )


def run_pull_back(quick: bool) -> dict[str, Any]:
    """The three cases on the route's C clips with the M cable, the forces off 0.3 s and until the
    hands rest (quick: C1, the two full pushes, 0.3 s)."""
    clips = PULL_CLIPS[:1] if quick else PULL_CLIPS
    cases = {k: v for k, v in PULL_CASES.items() if not quick or k != "blocked_at_base_unloaded"}
    waits = {"forces_off_0_3s": False} if quick else {"forces_off_0_3s": False, "forces_off_until_rest": True}
    variants: dict[str, Any] = {}
    for case, (rel, push) in cases.items():
        v: dict[str, Any] = {"hand_height_rel_opening_mm": _r(rel * 1e3, 1), "F_push_n": push}
        for wait, until_rest in waits.items():
            trials = {
                f"{ROUTE_CABLE}x{clip}": pull_trial(
                    snap_scene(clip, ROUTE_CABLE), rel, push, until_rest=until_rest
                ).figures()
                for clip in clips
            }
            v[wait] = {
                "trials": trials,
                "pull_force_met_range_n": _span(trials.values(), "pull_force_met_n"),
                "spring_force_end_range_n": _span(trials.values(), "spring_force_end_n"),
            }
        variants[case] = v
    separates = {}
    for wait in waits:
        pocket = variants["in_pocket_full_push"][wait]["pull_force_met_range_n"]
        others = [
            v[wait]["pull_force_met_range_n"] for k, v in variants.items() if k != "in_pocket_full_push"
        ]
        # The pull tells the pocket from the rest only if every other case met more force than any
        # pocket trial did.
        separates[wait] = all(o[0] > pocket[1] for o in others if o and pocket)
    return {
        "protocol": (
            f"scripted insertion (sim.script), seed 0, then forces off (fixed MP) {FORCES_OFF_S} s or until "
            f"the hands rest, then both set-points {PULL_M * 1e3:.0f} mm back, K_y {K_HOLD_N_M:.0f} N/m, "
            f"held {PULL_HOLD_S} s; force met: f_meas before the pull less its mean over the last "
            f"{PULL_MEAN_S * 1e3:.0f} ms"
        ),
        "variants": variants,
        "default": "no pull-back check (the supervisor takes the detachment for the snap-in)",
        "pull_separates_pocket": separates,
    }


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "snap-forces",
        "at what push does each cable snap into each clip, against the supervisor's strong push",
        "services/core/supervisor.py, ResampleRule.strong_push_n; sim/clips.py, the catalogue",
        run_snap_forces,
    ),
    Measurement(
        "pull-back",
        "does a 3 mm stiff pull back after an insertion tell a cable in the pocket from a blocked one",
        "services/core/supervisor.py (no physical check after the detachment)",
        run_pull_back,
    ),
)
