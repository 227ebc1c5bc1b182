"""The wire's message kinds: arm states and commands, the estimator's, the clock's, shape, supervision."""

import math

import numpy as np

from common.wire.messages.fields import BoolArray, FloatArray, array, bool_array, scalar
from common.wire.messages.schema import Message, message
from common.wire.vocabulary import DETECTOR_NAMES, Detector, Profile, Role, RunState, StatusLevel, TickPhase

# The vocabulary's words as the plain strings the wire carries, so that a table, a
# report or a message quoting these tuples reads as it always has.
DETECTORS: tuple[str, ...] = DETECTOR_NAMES
STATUS_LEVELS: tuple[str, ...] = tuple(s.value for s in StatusLevel)  # SimStatus.level

# Physical plausibility of a quantity (``array(limit=...)``, ``scalar(bounds=...)``):
# orders of magnitude beyond anything a Franka or the cell produces (joints within
# +-3 rad and 2.6 rad/s, torques 87 Nm, a reach of 0.9 m, wrenches of tens of N), so
# that no real value comes near them, yet small enough that a window of a thousand
# such samples still sums to a finite float. A value beyond one has no meaning, as a
# NaN has none; operating limits are far tighter and are the receiver's.
ANGLE_LIMIT_RAD = 100.0  # a joint angle [rad]
RATE_LIMIT = 1e4  # a joint or Cartesian velocity [rad/s, m/s]
POSITION_LIMIT_M = 1e3  # a position in the cell, and the entries of a pose [m, -]
EFFORT_LIMIT = 1e6  # a force or torque, measured or commanded [N, Nm]
NS_RANGE = (0, 2**63 - 1)  # a time stamp or a sequence number: never negative
QUAT_NORM_TOL = 1e-3  # how far a frame quaternion's norm may be from 1 [-]


@message("arm_state")
class ArmState(Message):
    """One arm's state at one sim tick; names follow libfranka ``RobotState``."""

    stamp_ns: int = scalar(bounds=NS_RANGE)  # sim time of this tick [ns]
    seq: int = scalar(bounds=NS_RANGE)  # sim tick number (restarts from 0 with each epoch)
    arm: str  # arm name, e.g. "left"
    q_rad: FloatArray = array(7, limit=ANGLE_LIMIT_RAD)  # measured joint positions [rad]
    dq_rad_s: FloatArray = array(7, limit=RATE_LIMIT)  # measured joint velocities [rad/s]
    tau_J_Nm: FloatArray = array(7, limit=EFFORT_LIMIT)  # measured joint torques [Nm]
    # end-effector pose in the base/world frame, 4x4 homogeneous, COLUMN-MAJOR as in
    # libfranka: T = O_T_EE.reshape(4, 4, order="F"), position = O_T_EE[12:15] [m]
    O_T_EE: FloatArray = array(16, limit=POSITION_LIMIT_M)
    # EE twist [vx, vy, vz, wx, wy, wz], world [m/s, rad/s]
    O_dP_EE: FloatArray = array(6, limit=RATE_LIMIT)
    # estimated external wrench [fx, fy, fz, tx, ty, tz] world [N, Nm]; libfranka sign:
    # the wrench the robot exerts on the environment
    O_F_ext_hat_K: FloatArray = array(6, limit=EFFORT_LIMIT)
    # feed-forward wrench applied this tick, world [N, Nm]
    O_F_ff_K: FloatArray = array(6, limit=EFFORT_LIMIT)
    # share of recent ticks whose command was applied [0..1]
    control_command_success_rate: float = scalar(bounds=(0.0, 1.0))
    mp_id: int  # id of the MPCommand set-point in force (0 before any)
    grasping: bool  # gripper closed on an object
    wall_ns: int  # time.monotonic_ns() at publish, for latency [ns]
    # The sim process that made this sample: drawn once per sim start, never 0. A new
    # epoch (a restarted sim, whose seq starts again from 0) restarts its readers'
    # tick streams. 0: a sender that does not say (e.g. a recording made before it).
    epoch: int = scalar(bounds=NS_RANGE, default=0)


# The one the clip-fixing skill acts on (CEI establishment + CCI detachment): the
# supervisor reads it, the sim's reflexes wait on it, the estimator logs it.
SKILL_DETECTOR: str = Detector.CCI.value


@message("mp_command")
class MPCommand(Message):
    """A manipulation-primitive set-point for one arm's Cartesian impedance controller.

    Set-point, gains, velocity and force are expressed in an object frame whose
    pose in the world is carried in the message. Operating limits are checked by
    the sim; the schema only rejects values that have no meaning.
    """

    stamp_ns: int  # sender's time when the set-point was issued [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm the set-point is for
    commander: str  # id of the sending process
    mp_id: int  # id of this set-point, echoed in ArmState.mp_id
    mp_name: str  # primitive name, for logs, e.g. "approach"
    frame_pos_m: FloatArray = array(3)  # object frame origin in world [m]
    frame_quat_wxyz: FloatArray = array(4)  # object frame orientation in world (w, x, y, z)
    target_pos_m: FloatArray = array(3)  # hand position set-point in object frame [m]
    target_quat_wxyz: FloatArray = array(4)  # hand orientation set-point in object frame
    stiffness_n_m: FloatArray = array(3)  # translational stiffness per object axis [N/m]
    rot_stiffness_nm_rad: FloatArray = array(3)  # rotational stiffness per axis [Nm/rad]
    damping_ratio: float  # critical-damping ratio of the impedance [-]
    velocity_m_s: FloatArray = array(3)  # set-point velocity, object frame; target += v*dt [m/s]
    force_n: FloatArray = array(3)  # constant feed-forward force, object frame [N]
    profile: str = scalar(choices=tuple(Profile))  # time profile of the extra force along profile_axis
    profile_axis: int = scalar(bounds=(0, 2))  # object axis the profile acts on (0=x, 1=y, 2=z)
    profile_f_max_n: float  # profile force reached after profile_t_rise_s [N]
    profile_t_rise_s: float  # rise time of the profile [s]
    # A trigger arms the set-point instead of applying it: the sim switches to
    # it by itself at the first tick after the estimator's ``trigger_detector``
    # reports ``trigger_zeta`` for ``trigger_attempt`` (a reflex; see sim/reflex.py).
    trigger_detector: str = scalar(choices=("", *DETECTORS))  # "": apply at once
    trigger_attempt: int  # the clip-fixing iteration whose event fires it (-1 with no trigger)
    trigger_zeta: FloatArray = array(-1)  # the contact-state sequence that fires it, e.g. [0, 1]
    wall_ns: int  # time.monotonic_ns() at publish, for latency [ns]

    def check(self) -> None:
        if not self.trigger_detector:
            if self.trigger_zeta.size:
                raise self.invalid("trigger_zeta", "must be empty without a trigger_detector")
            return
        if not self.trigger_zeta.size or not np.isin(self.trigger_zeta, (0.0, 1.0)).all():
            raise self.invalid("trigger_zeta", "a trigger needs a sequence of 0 and 1, e.g. [0, 1]")


@message("gripper_command")
class GripperCommand(Message):
    """Open or close one arm's gripper."""

    stamp_ns: int  # sender's time [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm whose gripper to drive
    commander: str  # id of the sending process
    grasp: bool  # True: close and hold, False: open


@message("setpoint_renewal")
class SetpointRenewal(Message):
    """A commander still stands by the set-points it sent to one arm (see ``sim.safety``).

    A pushing set-point whose commander is not heard from for the sim's
    validity expires into a hold; a running commander renews while it waits.
    """

    stamp_ns: int  # the newest sim time the commander has seen [ns]
    seq: int  # per-commander sequence number
    arm: str  # arm whose set-points are renewed
    commander: str  # id of the sending process
    wall_ns: int  # time.monotonic_ns() at publish [ns]


@message("clip_truth")
class ClipTruth(Message):
    """Ground-truth contact state of the cable with every clip; evaluation only.

    The sim sends one per window of ticks (``--truth-hz``, every tick at 1000):
    a contact seen in any tick of the window counts, ``force_n`` is the
    window's largest (``resist_y_n`` too: the force the experiments' truth
    peaks on), ``in_pocket`` is the state at its last tick.
    """

    stamp_ns: int  # sim time of the window's last tick [ns]
    seq: int  # sim tick number of the window's last tick
    clips: tuple[str, ...]  # clip names; every array below has one entry per clip
    touching_opening: BoolArray = bool_array(-1)  # cable touches the clip's compliant fingers
    touching_base: BoolArray = bool_array(-1)  # cable touches the base below the opening
    in_pocket: BoolArray = bool_array(-1)  # cable is inside the clip pocket
    at_rear_wall: BoolArray = bool_array(-1)  # cable touches the pocket's rear wall
    force_n: FloatArray = array(-1, limit=EFFORT_LIMIT)  # contact force magnitude cable <-> clip [N]
    # that force on the cable along -y of the clip's frame [N]
    resist_y_n: FloatArray = array(-1, limit=EFFORT_LIMIT)

    def check(self) -> None:
        n = len(self.clips)
        for name in (
            "touching_opening",
            "touching_base",
            "in_pocket",
            "at_rear_wall",
            "force_n",
            "resist_y_n",
        ):
            length = len(getattr(self, name))
            if length != n:
                raise self.invalid(name, f"expected {n} entries (one per clip), got {length}")


@message("sim_status")
class SimStatus(Message):
    """Something the sim wants a human or the supervisor to know, e.g. a rejected command."""

    stamp_ns: int  # sim time [ns]
    seq: int  # per-sim sequence number
    level: str = scalar(choices=STATUS_LEVELS)  # severity
    code: str  # machine-readable reason, e.g. "command_rejected", "commander_lost", "holding"
    arm: str  # arm concerned ("" if none)
    field: str  # offending message field, e.g. "stiffness_n_m" ("" if none)
    message: str  # human-readable detail
    mp_id: int  # the set-point concerned, e.g. a refused or a reflex-fired one (0 if none)
    wall_ns: int  # time.monotonic_ns() when it happened, e.g. when a reflex was applied [ns]


MP_PHASES: tuple[str, ...] = tuple(p.value for p in TickPhase)  # Indicators.phase


@message("mp_context")
class MPContext(Message):
    """What the supervisor is doing, so the estimator knows how to read the forces.

    Published before the set-points of an MP are sent; keyed by ``mp_id``, which
    the sim echoes in every ``ArmState`` while that set-point is in force.
    """

    stamp_ns: int  # supervisor time [ns]
    seq: int  # per-supervisor sequence number
    commander: str  # the supervisor's id
    mp_id: int  # set-point id the arms will report while this MP runs
    mp_name: str  # "approach", "stretch", "contact", "pause", "insertion", "fixed", ...
    attempt: int  # clip-fixing iteration id; the contact-state sequence restarts when it changes
    fixture: str  # active fixture, e.g. "P2"
    frame_pos_m: FloatArray = array(3, limit=POSITION_LIMIT_M)  # active object frame origin in world [m]
    # active object frame orientation (y: insertion axis); a unit quaternion within
    # QUAT_NORM_TOL, as the estimator reads its axis without normalising it
    frame_quat_wxyz: FloatArray = array(4)
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        norm = math.sqrt(sum(x * x for x in self.frame_quat_wxyz.tolist()))
        if not abs(norm - 1.0) <= QUAT_NORM_TOL:
            raise self.invalid("frame_quat_wxyz", f"expected a unit quaternion, got norm {norm:g}")


@message("indicators")
class Indicators(Message):
    """The estimator's per-tick output: forces, indicators and every detector's state."""

    stamp_ns: int  # sim time of the tick [ns]
    seq: int  # sim tick number
    mp_id: int  # set-point in force at this tick
    attempt: int  # clip-fixing iteration
    phase: str = scalar(choices=MP_PHASES)  # how the estimator reads this tick
    f_c_raw_n: float  # both arms' O_F_ext_hat_K along the insertion axis, summed [N]
    f_c_n: float  # the same after the causal Bartlett window [N]
    f_push_n: float  # both arms' applied feed-forward along the insertion axis [N]
    rho_e: float  # CEI f_c / f_push; in the contact MP f_c counts from its first tick (0 if f_push ~0) [-]
    rho_c: float  # CCI d f_c / d f_push over the stride (0 when not valid) [-]
    rho_c_valid: bool  # d f_push over the stride was large enough to divide by
    mu: float  # cumulative mean of rho_c up to the previous valid sample [-]
    sigma: float  # cumulative standard deviation of rho_c, likewise [-]
    dfdt_n_s: float  # d f_c / dt over the stride (the rate baseline's signal) [N/s]
    state_cci: int  # contact state by CEI + CCI (ours), 0 or 1
    state_fc: int  # by the constant force threshold F_c
    state_dfdt: int  # by d f_c / dt under the z-score test
    state_cusum: int  # by two-sided CUSUM on rho_c
    source_wall_ns: int  # ArmState.wall_ns of the later arm sample of this tick [ns]
    wall_ns: int  # time.monotonic_ns() at publish [ns]


@message("contact_event")
class ContactEvent(Message):
    """A transition of one detector's contact state, with the sequence so far."""

    stamp_ns: int  # sim time of the tick where the transition was detected [ns]
    seq: int  # per-estimator event number (the tick is in stamp_ns)
    mp_id: int  # set-point in force
    attempt: int  # clip-fixing iteration
    fixture: str  # active fixture
    detector: str = scalar(choices=DETECTORS)  # which detector changed state
    state: int = scalar(bounds=(0, 1))  # the new state
    zeta: FloatArray = array(-1)  # contact-state sequence of this attempt, e.g. [0, 1, 0]
    zeta_t_s: FloatArray = array(-1)  # sim time of each entry of zeta [s]
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        if len(self.zeta) != len(self.zeta_t_s):
            raise self.invalid("zeta_t_s", f"expected {len(self.zeta)} entries, got {len(self.zeta_t_s)}")


@message("estimator_status")
class EstimatorStatus(Message):
    """Health counters of the estimator; it keeps running through all of these."""

    stamp_ns: int  # sim time of the last processed tick [ns]
    seq: int  # per-estimator sequence number
    ticks: int  # ticks processed
    gaps: int  # ticks missing from the arms' sequence numbers
    stale: int  # ticks dropped: no MP context for their mp_id in time, or too old
    bad_samples: int  # samples skipped: non-finite, malformed or of the wrong arm/kind
    unmatched: int  # ticks for which only one arm's sample arrived
    core_p99_us: float  # core cost per sample over the last status period, 99th percentile [us]
    message: str  # human-readable summary
    # tick-stream restarts: a new sim epoch, or a seq far behind or ahead of the stream's
    restarts: int = 0
    nonfinite: int = 0  # times the core met a non-finite value and reset itself
    duplicates: int = 0  # second samples of one arm and tick, skipped
    # samples held aside as not of the stream (another epoch, or a seq past the
    # stream's bounds, e.g. forged) and never taken
    outliers: int = 0


# ClockAck.role: who follows the sim's lock-step clock (``clipfix-sim --follow``). A
# commander's role is also the ``commander`` field of its commands, which the sim
# counts against the ack's ``sent``. The vision stub is waited for only at the
# ticks the sim publishes a true shape at; the others at every tick.
CLOCK_ROLES: tuple[str, ...] = tuple(r.value for r in (Role.SUPERVISOR, Role.COMMANDER, Role.VISION))
VISION_CLOCK_ROLE: str = Role.VISION.value


@message("clock_ack")
class ClockAck(Message):
    """A follower of the sim's lock-step clock is done with a tick: the sim may go on past it.

    The sim, after publishing a tick, waits until every follower's ack covers
    it and it has received the ``sent`` messages the ack counts, so whatever a
    follower sent while it held the tick takes effect at the next tick, on any
    machine (``common.clock``).
    """

    stamp_ns: int  # sim time of tick ``seq`` (vision: of the true shape ``seq``) [ns]
    # The newest tick the follower is done with: the one it took and acted on, or a later
    # one it has no use for (the sim need not wait for it there). Vision: a sim shape's seq.
    seq: int
    role: str = scalar(choices=CLOCK_ROLES)  # the follower
    # Messages this follower published so far that their reader must have before the next
    # tick: a commander's MPCommand and GripperCommand to the sim, the vision's frames.
    sent: int = scalar(bounds=(0, 2**63 - 1))
    wall_ns: int  # time.monotonic_ns() at publish [ns]


SHAPE_SOURCES = ("sim", "vision")  # CableShape.source: ground truth, or the vision stub's estimate
SUPERVISOR_STATES: tuple[str, ...] = tuple(s.value for s in RunState)  # SupervisorStatus.state
SUPERVISOR_MODES = ("estimation", "baseline")  # with the contact estimator, or the paper's prior skill


@message("cable_shape")
class CableShape(Message):
    """The cable as an ordered list of points, from its free tail to the master's end."""

    stamp_ns: int  # sim time the shape was observed at [ns]
    seq: int  # per-sender sequence number
    source: str = scalar(choices=SHAPE_SOURCES)  # "sim" (truth) or "vision" (noisy, late)
    points_m: FloatArray = array(-1, limit=POSITION_LIMIT_M)  # (N * 3,) x, y, z of each point, world [m]
    noise_m: float  # standard deviation of the noise added per coordinate [m]
    wall_ns: int  # time.monotonic_ns() at publish [ns]

    def check(self) -> None:
        if len(self.points_m) % 3 or len(self.points_m) < 6:
            n = len(self.points_m)
            raise self.invalid("points_m", f"expected x, y, z of 2 or more points, got {n} values")

    @property
    def points(self) -> FloatArray:
        """(N, 3) view of ``points_m``."""
        return self.points_m.reshape(-1, 3)


@message("supervisor_status")
class SupervisorStatus(Message):
    """Where the supervisor is on its route: published on every change, and on request."""

    stamp_ns: int  # sim time [ns]
    seq: int  # per-supervisor sequence number
    state: str = scalar(choices=SUPERVISOR_STATES)  # what it is doing
    mode: str = scalar(choices=SUPERVISOR_MODES)  # with estimation, or the baseline skill
    fixture: str  # fixture at work ("" before the first)
    fixture_index: int  # 0-based position of that fixture on the route
    fixtures_total: int  # fixtures on the route
    mp: str  # primitive in force, e.g. "insertion"
    iteration: int  # clip-fixing iteration at this fixture (1-based; 0 while tracking)
    zeta: FloatArray = array(-1)  # contact-state sequence of this iteration so far
    height_m: float  # sampled hand height x_h^z of this iteration [m]
    F_push_n: float  # sampled final insertion push of this iteration [N]
    message: str  # human-readable detail, e.g. the last fixture's outcome
    wall_ns: int  # time.monotonic_ns() at publish [ns]


# The largest payload a receiver decodes, per kind [bytes]: checked on the raw bytes
# before msgpack or numpy look at them (``common.bus``), so a 10 MB array costs a
# length test, not a conversion on a network thread. Each is a wide margin over the
# largest real message of its kind (an ArmState is 0.7 KB, a ContactEvent of a long
# attempt ~2 KB, the sim's cable shape of 33 points 1 KB, a truth window of 16 clips
# ~1 KB), and
# well under what a bug or an attacker would need to hurt.
MAX_PAYLOAD_BYTES: dict[str, int] = {
    "arm_state": 4 * 1024,
    "mp_command": 16 * 1024,
    "gripper_command": 1024,
    "setpoint_renewal": 1024,
    "clip_truth": 64 * 1024,
    "sim_status": 16 * 1024,
    "mp_context": 4 * 1024,
    "indicators": 4 * 1024,
    "contact_event": 64 * 1024,
    "estimator_status": 16 * 1024,
    "clock_ack": 1024,
    "cable_shape": 256 * 1024,
    "supervisor_status": 16 * 1024,
}
# A reader that takes any kind (``expect=None``): the largest cap of them all.
MAX_ANY_PAYLOAD_BYTES = max(MAX_PAYLOAD_BYTES.values())


def max_payload_bytes(expect: type[Message] | None = None) -> int:
    """The size cap of ``expect``'s payloads [bytes]; of any kind's with None."""
    if expect is None:
        return MAX_ANY_PAYLOAD_BYTES
    return MAX_PAYLOAD_BYTES.get(expect.KIND, MAX_ANY_PAYLOAD_BYTES)
