"""The cell's shared words, each defined once, as the bytes on the wire spell them.

Every name a process sends or matches -- an arm, a primitive, a detector, a
diagnosis, a truth label, a status code, a role -- is a member of one
``StrEnum`` here. A member *is* its string (``Arm.LEFT == "left"``, and msgpack
packs it as that string), so messages and records keep their bytes, and mypy
catches a misspelt name where a bare string would fail only in a run.
"""

from __future__ import annotations

from enum import StrEnum


class Arm(StrEnum):
    """The cell's two arms; ``LEFT`` is the master (it holds the cable end all along)."""

    LEFT = "left"
    RIGHT = "right"


ARMS: tuple[Arm, ...] = tuple(Arm)
# The same names as plain str, for tables, reports and command lines that show a repr.
ARM_NAMES: tuple[str, ...] = tuple(a.value for a in Arm)


class Role(StrEnum):
    """What a process is to the others: the role segment of its liveliness token
    (``clipfix/<cell>/alive/<role>/<name>``, ``common.wire.keys.Keys.alive``)."""

    SIM = "sim"  # the robot side: the MuJoCo cell, or a bridged real arm
    ESTIMATOR = "estimator"
    VISION = "vision"
    SUPERVISOR = "supervisor"
    RECORDER = "recorder"
    VIEW = "view"
    COMMANDER = "commander"  # any process whose set-points the arms follow
    CLOCK = "clock"  # a follower of the sim's lock-step clock


class MP(StrEnum):
    """Manipulation primitives, as ``MPCommand.mp_name`` and ``MPContext.mp_name`` spell them."""

    APPROACH = "approach"
    STRETCH = "stretch"
    CONTACT = "contact"
    PAUSE = "pause"
    INSERTION = "insertion"
    FIXED = "fixed"
    RETREAT = "retreat"
    DONE = "done"
    TRACK = "track"  # shape tracking between fixtures
    LIFT = "lift"  # the in-process trial script's last move (sim.script)


class TickPhase(StrEnum):
    """How the estimator reads a tick (``Indicators.phase``): only these MPs decide anything."""

    OTHER = "other"
    CONTACT = "contact"
    PAUSE = "pause"
    INSERTION = "insertion"


class Profile(StrEnum):
    """The insertion MP's feed-forward force profiles f(t) (``MPCommand.profile``, ``common.profiles``)."""

    CONSTANT = "constant"
    LINEAR = "linear"
    LOG = "log"
    EXP = "exp"


class Detector(StrEnum):
    """The contact-change detectors, compared on the same ticks."""

    CCI = "cci"  # ours: CEI for establishment, CCI for the change (the paper's method)
    FC = "fc"  # the paper's baseline: a constant force threshold F_c
    DFDT = "dfdt"  # the paper's baseline: d f_c / dt under the same z-test
    CUSUM = "cusum"  # two-sided CUSUM on rho_c


DETECTORS: tuple[Detector, ...] = tuple(Detector)
DETECTOR_NAMES: tuple[str, ...] = tuple(d.value for d in Detector)  # as plain str, like ARM_NAMES


class Outcome(StrEnum):
    """The diagnosis of one clip-fixing attempt (the paper's anomaly table)."""

    SUCCESS = "success"
    MISSED_CONTACT = "missed contact"
    ENTRY_BLOCKAGE = "entry blockage"
    OVERFORCE = "overforce"
    FALSE_DETACHMENT = "false detachment"  # zeta* but vision sees the cable in front of the clip
    UNEXPECTED = "unexpected"


class Seen(StrEnum):
    """Where vision sees the cable at a clip's mid-plane."""

    FRONT = "in front"  # not past the throat: the clip did not take it
    POCKET = "in the pocket"
    BEHIND = "behind"  # at or past the rear wall: it went over the clip


class TruthLabel(StrEnum):
    """What the physics did at a clip (``sim/truth``), for evaluation only."""

    IN_POCKET = "in pocket"
    BLOCKED_AT_BASE = "blocked at the base"
    NEVER_TOUCHED = "never touched"
    OUT_OF_POCKET = "out of the pocket"  # in at its fixing, pulled out later in the route
    LEFT_POCKET = "left the pocket"  # in the pocket at some sample, out of it at the last
    BLOCKED_AT_OPENING = "blocked at the opening"  # touched, but neither the base nor the pocket
    NO_TRUTH = "no truth"  # no truth sample of the clip came in


class RunState(StrEnum):
    """``SupervisorStatus.state``: where the supervisor's route stands."""

    STARTING = "starting"
    TRACKING = "tracking"  # moving the hands between fixtures
    FIXING = "fixing"  # clip fixing at a fixture
    DONE = "done"  # every fixture fixed
    FAILED = "failed"
    ABORTED = "aborted"


class StatusLevel(StrEnum):
    """Severity of a ``SimStatus``."""

    INFO = "info"
    WARN = "warn"
    ERROR = "error"


class StatusCode(StrEnum):
    """``SimStatus.code``: why the robot side reports (a hold's code names the rule that fired it)."""

    STARTED = "started"
    STATS = "stats"
    GRIPPER = "gripper"
    GRIPPER_UNSUPPORTED = "gripper_unsupported"
    REFLEX = "reflex"  # an armed set-point fired on an estimator event
    COMMAND_REJECTED = "command_rejected"
    GRASP_FAILED = "grasp_failed"
    GRIPPER_ERROR = "gripper_error"
    COMMANDER_LOST = "commander_lost"
    COMMANDER_NOT_ALIVE = "commander_not_alive"
    HOLDING = "holding"
    FORCE_LIMIT = "force_limit"
    SPRING_LIMIT = "spring_limit"
    TARGET_JUMP = "target_jump"
    SETPOINT_EXPIRED = "setpoint_expired"
    ESTIMATOR_LOST = "estimator_lost"
    ROBOT_ERROR = "robot_error"
