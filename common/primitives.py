"""Manipulation primitives of the clip-fixing skill as per-arm MP set-points (pure).

Each MP is force-only along the insertion axis y (the paper's modification):
x is held stiff with the stretch force ``±f_stretch`` on top, z holds the hand
height ``x_h^z``, y carries the push. Both arms get one set-point each; the left
hand holds the cable end at object x = -half_span, the right at +half_span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from common.errors import ConfigError
from common.frames import quat_to_mat
from common.profiles import PROFILES
from common.setpoints import mp_command
from common.wire.messages import MPCommand
from common.wire.vocabulary import ARM_NAMES

ARMS: Final = ARM_NAMES  # plain str: the names callers index their per-arm tables and choices by
# Stiffness of the held axes [N/m]: x keeps the segment taut, z the height.
K_X_N_M: Final = 3000.0
K_Z_N_M: Final = 2000.0
K_HOLD_N_M: Final = 2000.0
RETREAT_SPEED_M_S: Final = 0.05


@dataclass(frozen=True)
class FixtureFrame:
    """A fixture's object frame as the commander knows it (from the design)."""

    name: str
    pos_m: tuple[float, float, float]  # throat centre on the flat board, world
    quat_wxyz: tuple[float, float, float, float]  # object frame orientation, world


@dataclass(frozen=True)
class SkillParams:
    """Parameters of one clip-fixing iteration.

    Attributes:
        height_m: hand height x_h^z relative to the fixture's design height [m].
        f_push_contact_n: constant push of the contact MP, both arms summed [N].
        F_push_n: final push of the insertion MP, both arms summed [N].
        T_push_s: rise time of the insertion push [s].
        profile: rising pattern of the insertion push.
        f_stretch_n: stretch force per arm along x [N].
        half_span_m: half the distance between the hands along x [m].
        approach_m: start distance in front of the clip along -y [m].
    """

    height_m: float = 0.0
    f_push_contact_n: float = 6.0
    F_push_n: float = 20.0
    T_push_s: float = 3.0
    profile: str = "linear"
    f_stretch_n: float = 2.0
    half_span_m: float = 0.06
    approach_m: float = 0.02

    def __post_init__(self) -> None:
        if not abs(self.height_m) <= 0.05:
            raise ConfigError("height_m", self.height_m, "must be within [-0.05, 0.05] m")
        if not 0.0 < self.f_push_contact_n <= 30.0:
            raise ConfigError("f_push_contact_n", self.f_push_contact_n, "must be within (0, 30] N")
        if not 0.0 < self.F_push_n <= 40.0:
            raise ConfigError("F_push_n", self.F_push_n, "must be within (0, 40] N")
        if not 0.05 <= self.T_push_s <= 30.0:
            raise ConfigError("T_push_s", self.T_push_s, "must be within [0.05, 30] s")
        if self.profile not in PROFILES or self.profile == "constant":
            raise ConfigError("profile", self.profile, "must be one of 'linear', 'log', 'exp'")
        if not 0.0 <= self.f_stretch_n <= 10.0:
            raise ConfigError("f_stretch_n", self.f_stretch_n, "must be within [0, 10] N")
        if not 0.02 <= self.half_span_m <= 0.4:
            raise ConfigError("half_span_m", self.half_span_m, "must be within [0.02, 0.4] m")


def _side(arm: str) -> float:
    return -1.0 if arm == "left" else 1.0


def set_points(
    mp: str,
    frame: FixtureFrame,
    p: SkillParams,
    *,
    commander: str,
    mp_id: int,
    hold_y_m: dict[str, float] | None = None,
    from_m: dict[str, tuple[float, float, float]] | None = None,
    speed_m_s: float = RETREAT_SPEED_M_S,
    preload_y_n: dict[str, float] | None = None,
) -> list[MPCommand]:
    """The two arms' set-points of primitive ``mp`` at ``frame``.

    Args:
        mp: "approach" (stiff hold in front of the clip), "stretch", "contact",
            "pause", "insertion", "fixed" (forces removed: y free, x and z held
            where the hands are), "retreat" (back out in front of the clip) or
            "lift" (straight up from where the hands are at ``speed_m_s``,
            down if it is negative; needs ``from_m``).
        frame: the fixture's object frame.
        p: the iteration's parameters.
        commander: the sending process's id.
        mp_id: id echoed back in ArmState.mp_id.
        hold_y_m: per arm, the hand's current object-frame y; required by
            "fixed" (the hold point), optional elsewhere.
        from_m: per arm, the hand's current object-frame position; with it,
            "retreat" moves the set-point from there towards the approach pose
            at ``speed_m_s`` (the sim integrates it) instead of jumping.
        speed_m_s: the retreat's and the lift's set-point speed [m/s].
        preload_y_n: per arm, the force it exerted along y before the push
            (``O_F_ext_hat_K``, object frame); "contact", "pause" and
            "insertion" add it to the arm's push, so that each hand is driven
            by its share of the push alone. Without it, the route's cable
            pulling one hand forward and the other back (+-2 N at P3) turned
            the held segment 20 degrees across the clip.
    """
    if mp == "lift" and from_m is None:
        raise ValueError("the 'lift' primitive needs from_m (the hands' current position)")
    out = []
    for arm in ARMS:
        sx = _side(arm)
        x = sx * p.half_span_m
        y = -p.approach_m
        stretch = sx * p.f_stretch_n
        bias = preload_y_n.get(arm, 0.0) if preload_y_n is not None else 0.0
        kw: dict[str, object] = {}
        if mp in ("retreat", "lift") and from_m is not None:
            sx_, sy_, sz_ = from_m[arm]
            if mp == "lift":  # straight up (or down) from where the hand is
                v = (0.0, 0.0, speed_m_s)
            else:
                # Back along -y first at the current height; the supervisor
                # then sends "approach" to change height in front of the clip.
                dy = y - sy_
                v = (0.0, math.copysign(speed_m_s, dy) if abs(dy) > 1e-4 else 0.0, 0.0)
            x, y = sx_, sy_
            kw = dict(stiffness_n_m=(K_HOLD_N_M, K_HOLD_N_M, K_Z_N_M), velocity_m_s=v)
            out.append(
                mp_command(
                    arm=arm, commander=commander, mp_id=mp_id, mp_name=mp, frame_pos_m=frame.pos_m,
                    frame_quat_wxyz=frame.quat_wxyz, target_pos_m=(x, y, sz_), **kw,  # type: ignore[arg-type]
                )
            )  # fmt: skip
            continue
        if mp in ("approach", "retreat"):
            kw = dict(stiffness_n_m=(K_HOLD_N_M, K_HOLD_N_M, K_Z_N_M))
        elif mp == "stretch":
            kw = dict(stiffness_n_m=(0.0, K_HOLD_N_M, K_Z_N_M), force_n=(stretch, 0.0, 0.0))
        elif mp in ("contact", "pause"):
            kw = dict(
                stiffness_n_m=(K_X_N_M, 0.0, K_Z_N_M),
                force_n=(stretch, p.f_push_contact_n / 2 + bias, 0.0),
            )
        elif mp == "insertion":
            kw = dict(
                stiffness_n_m=(K_X_N_M, 0.0, K_Z_N_M),
                force_n=(stretch, bias, 0.0),
                profile=p.profile,
                profile_axis=1,
                profile_f_max_n=p.F_push_n / 2,
                profile_t_rise_s=p.T_push_s,
            )
        elif mp == "fixed":
            if hold_y_m is None:
                raise ValueError("the 'fixed' primitive needs hold_y_m (the hands' current y)")
            y = hold_y_m[arm]
            # No stiffness along y: the hands give way to the cable instead of
            # holding its bow against the rear wall.
            kw = dict(stiffness_n_m=(K_X_N_M, 0.0, K_Z_N_M))
        else:
            raise ValueError(f"unknown primitive {mp!r}")
        out.append(
            mp_command(
                arm=arm,
                commander=commander,
                mp_id=mp_id,
                mp_name=mp,
                frame_pos_m=frame.pos_m,
                frame_quat_wxyz=frame.quat_wxyz,
                target_pos_m=(x, y, p.height_m),
                **kw,  # type: ignore[arg-type]
            )
        )
    return out


def object_coords(frame: FixtureFrame, point_world: np.ndarray) -> np.ndarray:
    """World points (3,) or (N, 3) in the fixture's object frame."""
    rot = quat_to_mat(frame.quat_wxyz)
    return (np.asarray(point_world, dtype=float) - np.asarray(frame.pos_m)) @ rot
