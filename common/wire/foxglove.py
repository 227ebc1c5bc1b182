"""Foxglove's well-known 3D messages (JSON encoding) of the hands and the cable, and their schemas.

The field names are those of Foxglove's own schemas (``foxglove.FrameTransform``,
``foxglove.PoseInFrame``, ``foxglove.SceneUpdate`` with its ``SceneEntity``,
``SpherePrimitive``, ``ArrowPrimitive`` and ``LinePrimitive``): Foxglove's 3D
panel recognises a channel by its schema's name and reads these fields. The
schemas here are JSON Schemas of exactly the fields written, so that a panel's
message-path completion offers them. Plain dicts and floats in, plain dicts
out; no bus, no MCAP.

Each message is stamped with the time it is shown at on the timeline (the
record's log time), not with the sim's clock: Foxglove looks a transform up by
its stamp at the playback time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

WORLD_FRAME = "world"
FORCE_ARROW_M_PER_N = 0.01  # length of a hand's force arrow per newton of measured force [m/N]
MIN_ARROW_N = 0.05  # a smaller force draws no arrow: it has no direction worth showing [N]
HAND_DIAMETER_M = 0.03  # the sphere drawn at each hand [m]
CABLE_THICKNESS_M = 0.004  # line width of a cable [m]
# Colours (r, g, b, a): the true cable grey, vision's estimate orange, hands blue, forces red.
CABLE_COLORS = {"sim": (0.6, 0.6, 0.6, 1.0), "vision": (1.0, 0.55, 0.0, 0.8)}
HAND_COLOR = (0.2, 0.4, 1.0, 0.9)
FORCE_COLOR = (0.9, 0.1, 0.1, 1.0)
IDENTITY_POSE: dict[str, Any] = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def hand_frame(arm: str) -> str:
    """The frame id of one arm's hand (its end effector)."""
    return f"{arm}_hand"


def time_of(t_ns: int) -> dict[str, int]:
    """Foxglove's ``time`` of a time stamp [ns since the epoch]."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def quat_of_matrix(r: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix ``r`` (3, 3), row-major ``r[row][col]``.

    Shepperd's method: the largest of the four candidates' diagonals is divided
    by, so the result stays accurate for every rotation.
    """
    m00, m01, m02 = r[0][0], r[0][1], r[0][2]
    m10, m11, m12 = r[1][0], r[1][1], r[1][2]
    m20, m21, m22 = r[2][0], r[2][1], r[2][2]
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        x, y, z, w = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        x, y, z, w = 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        x, y, z, w = (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        x, y, z, w = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def pose_of_o_t_ee(o_t_ee: Sequence[float]) -> dict[str, Any]:
    """Foxglove ``Pose`` of a libfranka ``O_T_EE``: 16 floats, a 4x4 transform in COLUMN-MAJOR order.

    Element (row, col) is ``o_t_ee[4 * col + row]``: the position is entries 12-14.
    """
    if len(o_t_ee) != 16:
        raise ValueError(f"O_T_EE: expected 16 entries, got {len(o_t_ee)}")
    r = [[o_t_ee[4 * col + row] for col in range(3)] for row in range(3)]
    x, y, z, w = quat_of_matrix(r)
    return {
        "position": {"x": o_t_ee[12], "y": o_t_ee[13], "z": o_t_ee[14]},
        "orientation": {"x": x, "y": y, "z": z, "w": w},
    }


def _color(rgba: tuple[float, float, float, float]) -> dict[str, float]:
    r, g, b, a = rgba
    return {"r": r, "g": g, "b": b, "a": a}


def _point(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def frame_transform(t_ns: int, child: str, pose: dict[str, Any], parent: str = WORLD_FRAME) -> dict[str, Any]:
    """``foxglove.FrameTransform``: frame ``child`` at ``pose`` in ``parent``."""
    return {
        "timestamp": time_of(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }


def pose_in_frame(t_ns: int, pose: dict[str, Any], frame: str = WORLD_FRAME) -> dict[str, Any]:
    """``foxglove.PoseInFrame``."""
    return {"timestamp": time_of(t_ns), "frame_id": frame, "pose": pose}


def _entity(t_ns: int, entity_id: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """``foxglove.SceneEntity`` in the world frame that stays until replaced (same ``id``)."""
    entity: dict[str, Any] = {
        "timestamp": time_of(t_ns),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        entity[kind] = primitives.get(kind, [])
    return entity


def _arrow_orientation(dx: float, dy: float, dz: float) -> dict[str, float]:
    """The quaternion that turns +x (a Foxglove arrow's direction) onto the unit vector (dx, dy, dz)."""
    # half-way vector between +x and d: rotation axis x × d, angle from x · d
    w = 1.0 + dx
    if w < 1e-9:  # d = -x: half a turn about z
        return {"x": 0.0, "y": 0.0, "z": 1.0, "w": 0.0}
    x, y, z = 0.0, -dz, dy
    n = math.sqrt(w * w + y * y + z * z)
    return {"x": x / n, "y": y / n, "z": z / n, "w": w / n}


def hand_entity(t_ns: int, arm: str, pose: dict[str, Any], force_n: Sequence[float]) -> dict[str, Any]:
    """A sphere at one hand and an arrow of the force it measures (``O_F_ext_hat_K[:3]``, world [N])."""
    sphere = {
        "pose": pose,
        "size": {"x": HAND_DIAMETER_M, "y": HAND_DIAMETER_M, "z": HAND_DIAMETER_M},
        "color": _color(HAND_COLOR),
    }
    arrows = []
    fx, fy, fz = (float(f) for f in force_n[:3])
    magnitude = math.sqrt(fx * fx + fy * fy + fz * fz)
    if magnitude >= MIN_ARROW_N:
        length = magnitude * FORCE_ARROW_M_PER_N
        arrows.append(
            {
                "pose": {
                    "position": pose["position"],
                    "orientation": _arrow_orientation(fx / magnitude, fy / magnitude, fz / magnitude),
                },
                "shaft_length": 0.8 * length,
                "shaft_diameter": 0.004,
                "head_length": 0.2 * length,
                "head_diameter": 0.01,
                "color": _color(FORCE_COLOR),
            }
        )
    return _entity(t_ns, f"hand/{arm}", spheres=[sphere], arrows=arrows)


def cable_entity(t_ns: int, source: str, points_m: Sequence[float]) -> dict[str, Any]:
    """A cable as a line strip through its points (``CableShape.points_m``: x, y, z of each, world [m])."""
    points = [_point(points_m[i : i + 3]) for i in range(0, len(points_m) - 2, 3)]
    line = {
        "type": 0,  # LINE_STRIP
        "pose": IDENTITY_POSE,
        "thickness": CABLE_THICKNESS_M,
        "scale_invariant": False,
        "points": points,
        "color": _color(CABLE_COLORS.get(source, CABLE_COLORS["sim"])),
        "colors": [],
        "indices": [],
    }
    return _entity(t_ns, f"cable/{source}", lines=[line])


def scene_update(*entities: dict[str, Any]) -> dict[str, Any]:
    """``foxglove.SceneUpdate``: these entities replace those of the same ids; nothing is deleted."""
    return {"deletions": [], "entities": list(entities)}


# --------------------------------------------------------------------------- JSON Schemas


def _obj(title: str, **props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


_NUMBER = {"type": "number"}
_TIME = {"title": "time", **_obj("time", sec={"type": "integer"}, nsec={"type": "integer"})}
_VECTOR3 = _obj("foxglove.Vector3", x=_NUMBER, y=_NUMBER, z=_NUMBER)
_QUATERNION = _obj("foxglove.Quaternion", x=_NUMBER, y=_NUMBER, z=_NUMBER, w=_NUMBER)
_POSE = _obj("foxglove.Pose", position=_VECTOR3, orientation=_QUATERNION)
_COLOR = _obj("foxglove.Color", r=_NUMBER, g=_NUMBER, b=_NUMBER, a=_NUMBER)
_STRING = {"type": "string"}


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_SPHERE = _obj("foxglove.SpherePrimitive", pose=_POSE, size=_VECTOR3, color=_COLOR)
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    pose=_POSE,
    shaft_length=_NUMBER,
    shaft_diameter=_NUMBER,
    head_length=_NUMBER,
    head_diameter=_NUMBER,
    color=_COLOR,
)
_LINE = _obj(
    "foxglove.LinePrimitive",
    type={"type": "integer"},
    pose=_POSE,
    thickness=_NUMBER,
    scale_invariant={"type": "boolean"},
    points=_array(_VECTOR3),
    color=_COLOR,
    colors=_array(_COLOR),
    indices=_array({"type": "integer"}),
)
_ANY_OBJECT = {"type": "object"}
_ENTITY = _obj(
    "foxglove.SceneEntity",
    timestamp=_TIME,
    frame_id=_STRING,
    id=_STRING,
    lifetime=_obj("duration", sec={"type": "integer"}, nsec={"type": "integer"}),
    frame_locked={"type": "boolean"},
    metadata=_array(_obj("foxglove.KeyValuePair", key=_STRING, value=_STRING)),
    arrows=_array(_ARROW),
    cubes=_array(_ANY_OBJECT),
    spheres=_array(_SPHERE),
    cylinders=_array(_ANY_OBJECT),
    lines=_array(_LINE),
    triangles=_array(_ANY_OBJECT),
    texts=_array(_ANY_OBJECT),
    models=_array(_ANY_OBJECT),
)

FRAME_TRANSFORM = "foxglove.FrameTransform"
POSE_IN_FRAME = "foxglove.PoseInFrame"
SCENE_UPDATE = "foxglove.SceneUpdate"
# Schema name -> its JSON Schema.
SCHEMAS: dict[str, dict[str, Any]] = {
    FRAME_TRANSFORM: _obj(
        FRAME_TRANSFORM,
        timestamp=_TIME,
        parent_frame_id=_STRING,
        child_frame_id=_STRING,
        translation=_VECTOR3,
        rotation=_QUATERNION,
    ),
    POSE_IN_FRAME: _obj(POSE_IN_FRAME, timestamp=_TIME, frame_id=_STRING, pose=_POSE),
    SCENE_UPDATE: _obj(
        SCENE_UPDATE,
        deletions=_array(_ANY_OBJECT),
        entities=_array(_ENTITY),
    ),
}
