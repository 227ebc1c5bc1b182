"""Builders for MP set-points: the one place a commander turns intent into an MPCommand."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from common.wire.messages import MPCommand

IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)
# The hand's orientation in the object frame: TCP x along the cable, z down.
HAND_DOWN_QUAT = (0.0, 1.0, 0.0, 0.0)


def mp_command(
    *,
    arm: str,
    commander: str,
    mp_id: int,
    mp_name: str,
    frame_pos_m: Sequence[float],
    frame_quat_wxyz: Sequence[float],
    target_pos_m: Sequence[float],
    stiffness_n_m: Sequence[float] = (2000.0, 2000.0, 2000.0),
    rot_stiffness_nm_rad: Sequence[float] = (100.0, 100.0, 100.0),
    damping_ratio: float = 1.0,
    velocity_m_s: Sequence[float] = (0.0, 0.0, 0.0),
    force_n: Sequence[float] = (0.0, 0.0, 0.0),
    profile: str = "constant",
    profile_axis: int = 1,
    profile_f_max_n: float = 0.0,
    profile_t_rise_s: float = 1.0,
    target_quat_wxyz: Sequence[float] = HAND_DOWN_QUAT,
    trigger_detector: str = "",
    trigger_attempt: int = -1,
    trigger_zeta: Sequence[int] = (),
    stamp_ns: int = 0,
    seq: int = 0,
) -> MPCommand:
    """An MPCommand with the cell's usual defaults (stiff hold, hand pointing down).

    With ``trigger_detector`` the set-point is armed, not applied: the sim
    switches to it when that detector reports ``trigger_zeta`` for
    ``trigger_attempt`` (see ``sim.reflex``).
    """
    f = np.asarray
    return MPCommand(
        stamp_ns=stamp_ns,
        seq=seq,
        arm=arm,
        commander=commander,
        mp_id=mp_id,
        mp_name=mp_name,
        frame_pos_m=f(frame_pos_m, dtype=float),
        frame_quat_wxyz=f(frame_quat_wxyz, dtype=float),
        target_pos_m=f(target_pos_m, dtype=float),
        target_quat_wxyz=f(target_quat_wxyz, dtype=float),
        stiffness_n_m=f(stiffness_n_m, dtype=float),
        rot_stiffness_nm_rad=f(rot_stiffness_nm_rad, dtype=float),
        damping_ratio=float(damping_ratio),
        velocity_m_s=f(velocity_m_s, dtype=float),
        force_n=f(force_n, dtype=float),
        profile=profile,
        profile_axis=int(profile_axis),
        profile_f_max_n=float(profile_f_max_n),
        profile_t_rise_s=float(profile_t_rise_s),
        trigger_detector=trigger_detector,
        trigger_attempt=int(trigger_attempt),
        trigger_zeta=f(trigger_zeta, dtype=float),
        wall_ns=time.monotonic_ns(),
    )


def armed(cmd: MPCommand, detector: str, attempt: int, zeta: Sequence[int]) -> MPCommand:
    """``cmd`` armed to fire when ``detector`` reports ``zeta`` for ``attempt`` (``sim.reflex``)."""
    return dataclasses.replace(
        cmd,
        trigger_detector=detector,
        trigger_attempt=int(attempt),
        trigger_zeta=np.asarray(zeta, dtype=float),
        wall_ns=time.monotonic_ns(),
    )
