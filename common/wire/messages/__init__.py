"""The wire's messages: typed, versioned kinds and the project's only msgpack encode/decode pair.

- ``schema``: the engine: :class:`Message`, the :func:`message` registry, :func:`encode`/:func:`decode`
  (the wire format is in its docstring);
- ``fields``: how a kind declares a field (:func:`array`, :func:`bool_array`, :func:`scalar`) and
  the converters that check each one;
- ``kinds``: the cell's kinds, their physical-plausibility limits and their size caps.

The words the kinds carry (detectors, tick phases, status levels, roles) are
``common.wire.vocabulary``'s; a member passed to a kind is stored and sent as its string.
"""

# the declarations behind field_shape/field_choices, for tests that read a kind's fields
from common.profiles import PROFILES
from common.wire.messages.fields import _SPEC as _SPEC
from common.wire.messages.fields import (
    BoolArray,
    FloatArray,
    array,
    bool_array,
    scalar,
)
from common.wire.messages.fields import _ArraySpec as _ArraySpec
from common.wire.messages.fields import _ScalarSpec as _ScalarSpec
from common.wire.messages.kinds import (
    ANGLE_LIMIT_RAD,
    CLOCK_ROLES,
    DETECTORS,
    EFFORT_LIMIT,
    MAX_ANY_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    MP_PHASES,
    NS_RANGE,
    POSITION_LIMIT_M,
    QUAT_NORM_TOL,
    RATE_LIMIT,
    SHAPE_SOURCES,
    SKILL_DETECTOR,
    STATUS_LEVELS,
    SUPERVISOR_MODES,
    SUPERVISOR_STATES,
    VISION_CLOCK_ROLE,
    ArmState,
    CableShape,
    ClipTruth,
    ClockAck,
    ContactEvent,
    EstimatorStatus,
    GripperCommand,
    Indicators,
    MPCommand,
    MPContext,
    SetpointRenewal,
    SimStatus,
    SupervisorStatus,
    max_payload_bytes,
)
from common.wire.messages.schema import (
    SCHEMA_VERSION,
    Message,
    decode,
    encode,
    field_choices,
    field_shape,
    message,
    message_kinds,
)

# The kinds are public as common.wire.messages.<Kind>: their reprs and pickles name that path,
# and a reader telling the wire's own kinds from a test's goes by it.
for _kind in message_kinds().values():
    if _kind.__module__ == "common.wire.messages.kinds":
        _kind.__module__ = __name__
del _kind

__all__ = [
    "ANGLE_LIMIT_RAD",
    "CLOCK_ROLES",
    "DETECTORS",
    "EFFORT_LIMIT",
    "MAX_ANY_PAYLOAD_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MP_PHASES",
    "NS_RANGE",
    "POSITION_LIMIT_M",
    "PROFILES",
    "QUAT_NORM_TOL",
    "RATE_LIMIT",
    "SCHEMA_VERSION",
    "SHAPE_SOURCES",
    "SKILL_DETECTOR",
    "STATUS_LEVELS",
    "SUPERVISOR_MODES",
    "SUPERVISOR_STATES",
    "VISION_CLOCK_ROLE",
    "ArmState",
    "BoolArray",
    "CableShape",
    "ClipTruth",
    "ClockAck",
    "ContactEvent",
    "EstimatorStatus",
    "FloatArray",
    "GripperCommand",
    "Indicators",
    "MPCommand",
    "MPContext",
    "Message",
    "SetpointRenewal",
    "SimStatus",
    "SupervisorStatus",
    "array",
    "bool_array",
    "decode",
    "encode",
    "field_choices",
    "field_shape",
    "max_payload_bytes",
    "message",
    "message_kinds",
    "scalar",
]
