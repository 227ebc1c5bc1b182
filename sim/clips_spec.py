"""The clips of ``sim.clips`` built with ``mujoco.MjSpec``, MuJoCo's model-editing API.

The product's one builder of the clips (``sim.clips`` stays free of mujoco: the view
imports it). Every number is rounded as the cell's MJCF text once wrote it (6
significant digits, 9 for the body quaternion, 3 for hinge ranges); tests/mjcf_text.py
keeps that text as an independent reference, and tests/unit/test_mjspec.py holds the
two compiled models equal.
"""

from __future__ import annotations

import math
from typing import Literal

import mujoco

from sim.clips import (
    CLIP_FRICTION,
    ENV_CONAFFINITY,
    ENV_CONTYPE,
    FINGER_CLOSE_RAD,
    FINGER_RANGE_RAD,
    FINGER_THICKNESS_M,
    FLARE_LENGTH_Y_M,
    FLARE_RISE_Z_M,
    LIP_DEPTH_M,
    REAR_WALL_THICKNESS_M,
    ClipSpec,
)


def _g(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}")


def _gv(values: tuple[float, ...] | list[float], digits: int = 6) -> list[float]:
    return [_g(v, digits) for v in values]


def add_env_default(spec: mujoco.MjSpec) -> mujoco.MjsDefault:
    """The ``clipfix_env`` default class shared by the board and the clips, added to ``spec``."""
    d = spec.add_default("clipfix_env", spec.default)
    d.geom.contype = ENV_CONTYPE
    d.geom.conaffinity = ENV_CONAFFINITY
    d.geom.friction = [CLIP_FRICTION, 0.005, 0.0001]
    d.geom.solref = [0.004, 1.0]
    d.geom.rgba = [0.15, 0.15, 0.17, 1.0]
    return d


def _add_finger(body: mujoco.MjsBody, fixture: str, spec: ClipSpec, side: Literal["upper", "lower"]) -> None:
    """One hinged finger, a plate from the hinge to the throat and a flare, as a child body of ``body``."""
    sign = 1.0 if side == "upper" else -1.0
    hinge_y = spec.finger_length_m
    hinge_z = sign * spec.pocket_half_height_m
    throat_z = sign * spec.throat_gap_m / 2
    dy, dz = -hinge_y, throat_z - hinge_z
    plate_len = math.hypot(dy, dz)
    plate_ang = math.atan2(dz, dy) + math.pi
    fdy, fdz = -FLARE_LENGTH_Y_M, sign * FLARE_RISE_Z_M
    flare_len = math.hypot(fdy, fdz)
    flare_ang = math.atan2(fdz, fdy) + math.pi
    t = FINGER_THICKNESS_M
    k = spec.hinge_stiffness_nm_rad
    name = f"{fixture}_{side}"
    springref = sign * (FINGER_CLOSE_RAD + spec.preload_rad) if spec.preload_rad else 0.0
    lo, hi = (
        (-FINGER_RANGE_RAD, FINGER_CLOSE_RAD) if side == "upper" else (-FINGER_CLOSE_RAD, FINGER_RANGE_RAD)
    )
    finger = body.add_body(name=name, pos=[0.0, _g(hinge_y), _g(hinge_z)])
    j = finger.add_joint(name=f"{name}_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1.0, 0.0, 0.0])
    j.stiffness[0] = _g(k)
    j.springref = _g(springref)
    j.damping[0] = _g(0.01 * k)
    j.armature = 1e-6
    j.range = _gv([lo, hi], 3)
    j.solref_limit = [0.002, 1.0]
    j.solimp_limit[:3] = [0.99, 0.999, 0.001]
    w = _g(spec.half_width_m)
    for part, length, pos, ang, mass in (
        ("plate", plate_len, (0.0, dy / 2, dz / 2 + sign * t / 2), plate_ang, 0.002),
        ("flare", flare_len, (0.0, dy + fdy / 2, dz + fdz / 2 + sign * t / 2), flare_ang, 0.001),
    ):
        _add_box(finger, f"{name}_{part}", spec, [w, _g(length / 2), _g(t / 2)], _gv(pos), mass, _g(ang))


def _add_box(
    body: mujoco.MjsBody,
    name: str,
    spec: ClipSpec,
    size: list[float],
    pos: list[float],
    mass: float | None = None,
    euler_x: float | None = None,
) -> None:
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, priority=1)
    g.friction = [_g(spec.friction), 0.005, 0.0001]
    if mass is not None:
        g.mass = mass
    if euler_x is not None:
        g.alt.type = mujoco.mjtOrientation.mjORIENTATION_EULER
        g.alt.euler = [euler_x, 0.0, 0.0]


def add_clip_body(
    parent: mujoco.MjsBody,
    env: mujoco.MjsDefault,
    fixture: str,
    spec: ClipSpec,
    pos: tuple[float, float, float],
    yaw_rad: float,
) -> mujoco.MjsBody:
    """One clip as a child body of ``parent``, its throat centre at ``pos``, turned by ``yaw_rad``.

    ``env``: :func:`add_env_default`'s class. The host spec must use radians
    (``spec.compiler.degree = False``).

    Geoms are named ``<fixture>_base``, ``_lip`` (C only), ``_rear``, ``_roof``,
    ``_upper_plate``, ``_upper_flare`` (and ``_lower_*`` for U); the clip body
    itself is named ``<fixture>`` and carries the object frame.
    """
    w = _g(spec.half_width_m)
    depth = spec.rear_wall_y_m + REAR_WALL_THICKNESS_M
    h = spec.opening_height_m
    p = spec.pocket_half_height_m
    half = yaw_rad / 2
    body = parent.add_body(
        name=fixture, pos=_gv(list(pos)), quat=[_g(math.cos(half), 9), 0.0, 0.0, _g(math.sin(half), 9)]
    )
    body.childclass = env.name
    _add_box(
        body,
        f"{fixture}_base",
        spec,
        [w, _g(depth / 2), _g((h - p) / 2)],
        [0.0, _g(depth / 2), _g(-(h + p) / 2)],
    )
    rear_y = spec.rear_wall_y_m + REAR_WALL_THICKNESS_M / 2
    _add_box(
        body,
        f"{fixture}_rear",
        spec,
        [w, _g(REAR_WALL_THICKNESS_M / 2), _g(p + FINGER_THICKNESS_M)],
        [0.0, _g(rear_y), 0.0],
    )
    roof_y = spec.finger_length_m + spec.rear_gap_m / 2
    roof = [w, _g(spec.rear_gap_m / 2), _g(FINGER_THICKNESS_M / 2)]
    _add_box(body, f"{fixture}_roof", spec, roof, [0.0, _g(roof_y), _g(p + FINGER_THICKNESS_M / 2)])
    _add_finger(body, fixture, spec, "upper")
    if spec.kind == "C":
        lip_h = h - spec.throat_gap_m / 2
        lip = [w, _g(LIP_DEPTH_M / 2), _g(lip_h / 2)]
        _add_box(
            body,
            f"{fixture}_lip",
            spec,
            lip,
            [0.0, _g(LIP_DEPTH_M / 2), _g(-(h + spec.throat_gap_m / 2) / 2)],
        )
    else:
        _add_finger(body, fixture, spec, "lower")
    return body
