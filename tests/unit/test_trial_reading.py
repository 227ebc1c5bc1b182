"""An in-process trial reads the arms' forces exactly as the estimator process does, bit for bit."""

from __future__ import annotations

import numpy as np

from common.primitives import SkillParams
from common.wire.messages import ArmState, MPContext
from services.core.estimator import ContactEstimator, EstimatorConfig, Phase
from services.estimator.ticks import TickAssembler
from services.tools.experiment.trials import ATTEMPT, Setting, _feed, scene_of
from sim.scene import SensorModel
from sim.script import PHASES
from sim.trials import TrialRecord, TrialSpec, run_trial

# P3 opens at -80 deg: there the commander's axis from a rotation matrix and the estimator's
# from the quaternion differ in the last bit, and so would the forces read along them.
SETTING = Setting("I", "linear", "P3", "C1", "M", "P3", "linear")
SHORT = SkillParams(T_push_s=0.05)


def short_trial() -> tuple[TrialRecord, tuple[float, ...]]:
    scene = scene_of(SETTING, SensorModel())
    r = run_trial(TrialSpec("T", params=SHORT, insertion_extra_s=0.0, seed=4), scene, keep_states=True)
    _, quat = scene.design_frame("T")
    return r, quat


def arm_states(r: TrialRecord, i: int) -> list[ArmState]:
    """Tick ``i``'s samples as the sim process publishes them (what the estimator reads of them)."""
    z7 = np.zeros(7)
    return [
        ArmState.from_arrays(
            stamp_ns=int(round(r.t_s[i] * 1e9)), seq=i + 1, arm=arm, q_rad=z7, dq_rad_s=z7, tau_J_Nm=z7,
            O_T_EE=s.O_T_EE.reshape(16, order="F"), O_dP_EE=s.O_dP_EE, O_F_ext_hat_K=s.O_F_ext_hat_K,
            O_F_ff_K=s.O_F_ff_K, control_command_success_rate=1.0, mp_id=s.mp_id, grasping=False, wall_ns=0,
        )
        for arm, s in r.states[i].items()
    ]  # fmt: skip


def test_the_record_holds_the_forces_phase_and_mp_id_of_the_estimator_process_s_ticks() -> None:
    r, quat = short_trial()
    ticks = TickAssembler()
    for mp_id in sorted(set(r.mp_id.tolist())):
        ph = int(r.phase[np.flatnonzero(r.mp_id == mp_id)[0]])
        ctx = MPContext(
            stamp_ns=0, seq=mp_id, commander="trial", mp_id=mp_id, mp_name=PHASES[ph], attempt=ATTEMPT,
            fixture="T", frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array(quat), wall_ns=0,
        )  # fmt: skip
        ticks.add_context(ctx)
    got = [t for i in range(len(r.t_s)) for s in arm_states(r, i) for t in ticks.add_state(s)]
    got += ticks.flush()
    assert len(got) == len(r.t_s)
    assert [t.f_c_raw for t in got] == r.f_meas_n.tolist()  # equal doubles, not close ones
    assert [t.f_push for t in got] == r.f_push_n.tolist()
    assert [t.mp_id for t in got] == r.mp_id.tolist()
    assert [t.stamp_ns for t in got] == [int(round(t * 1e9)) for t in r.t_s]
    # The in-process feed gives the core the very inputs the process's ticks do.
    a, b = ContactEstimator(EstimatorConfig()), ContactEstimator(EstimatorConfig())
    fed = list(_feed(a, r))
    direct = [b.update(t.stamp_ns, t.f_c_raw, t.f_push, t.phase, t.mp_id, t.attempt) for t in got]
    assert fed == direct
    assert {t.phase for t in got} >= {Phase.CONTACT, Phase.PAUSE, Phase.INSERTION}
