"""The clip catalogue fits the paper's protocol: the contact push never snaps a cable into a C clip,
the insertion push snaps every cable into every clip, and S passes U1 almost without force.

Scripted trials (``sim.trials``) at each clip's opening with the experiments' single-segment
cable, linear push; the truth decides.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from services.tools.experiment.trials import INSERTION, Setting, scene_of
from sim.scene import SensorModel
from sim.trials import TrialRecord, TrialSpec, run_trial

CONTACT = 1
F_CONTACT_N = 6.0  # the contact MP's push (SkillParams' default)
# The paper's U1 x S: "the contact force is too low to be detected by any indicator".
TINY_FORCE_N = 1.0
C_CLIPS = ("C1", "C2", "C3")


@functools.cache
def trial(clip: str, cable: str) -> TrialRecord:
    scene = scene_of(Setting("II", cable, clip, clip, cable, "P1", "linear"), SensorModel())
    return run_trial(TrialSpec("T", 0.0, seed=0), scene)


def _peak_before_pocket(r: TrialRecord) -> float:
    k = r.first(r.in_pocket)
    assert k is not None, "the cable never entered the pocket"
    return float(r.f_true_n[: k + 1].max())


@pytest.mark.parametrize("cable", ["L", "M", "S"])
@pytest.mark.parametrize("clip", C_CLIPS)
def test_the_contact_push_alone_never_snaps_a_cable_into_a_c_clip(clip: str, cable: str) -> None:
    r = trial(clip, cable)
    assert not r.in_pocket[r.phase == CONTACT].any()
    # The clip resisted more than the contact push before the cable went in (f_push < max f_c).
    assert _peak_before_pocket(r) > F_CONTACT_N + 0.2


# Every pair but U1 x S, which the next test takes.
SNAPPING = [(k, c) for k in (*C_CLIPS, "U1") for c in ("L", "M", "S") if (k, c) != ("U1", "S")]


@pytest.mark.parametrize(("clip", "cable"), SNAPPING)
def test_the_insertion_push_snaps_every_cable_into_every_clip(clip: str, cable: str) -> None:
    r = trial(clip, cable)
    ins = r.phase == INSERTION
    assert (r.in_pocket & ins).any()
    # ... while the push still rose: the 20 N at 3 s has margin above every snap force.
    first = int(np.flatnonzero(r.in_pocket & ins)[0])
    assert r.t_s[first] - r.t_s[np.flatnonzero(ins)[0]] < 2.9


def test_the_s_cable_passes_u1_with_almost_no_force() -> None:
    r = trial("U1", "S")
    k = r.first(r.in_pocket)
    assert k is not None
    assert float(r.f_true_n[: k + 1].max()) < TINY_FORCE_N
