"""Every zenoh key expression of ClipFix, built from one cell namespace.

Layout (``<cell>`` isolates one robot cell, so two cells can share a network)::

    clipfix/<cell>/arm/<arm>/state          ArmState, sim -> all          (1 kHz)
    clipfix/<cell>/arm/<arm>/command        MPCommand, supervisor -> sim
    clipfix/<cell>/arm/<arm>/gripper        GripperCommand, supervisor -> sim
    clipfix/<cell>/arm/<arm>/renew          SetpointRenewal, supervisor -> sim
    clipfix/<cell>/sim/truth                ClipTruth (evaluation only)
    clipfix/<cell>/sim/shape                CableShape, the true cable (vision's input)
    clipfix/<cell>/sim/status               SimStatus
    clipfix/<cell>/estimator/{indicators,status}
    clipfix/<cell>/estimator/reflex/<detector>  ContactEvent, for the robot side's reflexes alone
    clipfix/<cell>/estimator/events/<detector>  ContactEvent, one key a detector
    clipfix/<cell>/supervisor/{context,status}
    clipfix/<cell>/supervisor/query/<name>  queryables, e.g. "status", "abort"
    clipfix/<cell>/vision/shape             CableShape, noisy and late (30 Hz)
    clipfix/<cell>/clock/<role>             ClockAck, a lock-step follower -> sim
    clipfix/<cell>/alive/<role>/<name>      liveliness tokens only

No other module spells a key; build a :class:`Keys` and ask it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from common.errors import ConfigError

ROOT = "clipfix"

_SEGMENT = re.compile(r"[A-Za-z0-9_-]+")
_SEGMENT_RULE = f"must match {_SEGMENT.pattern} (one key segment, no wildcards)"


def _segment(name: str, value: str) -> str:
    if not isinstance(value, str) or not _SEGMENT.fullmatch(value):
        raise ConfigError(name, value, _SEGMENT_RULE)
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions of one cell.

    Args:
        cell: cell namespace, one key segment ``[A-Za-z0-9_-]+``.

    Raises:
        ConfigError: ``cell`` or a name passed to a method is not one key segment.
    """

    cell: str

    def __post_init__(self) -> None:
        _segment("cell", self.cell)

    @property
    def prefix(self) -> str:
        """``clipfix/<cell>``: the root of every key of this cell."""
        return f"{ROOT}/{self.cell}"

    def _key(self, *segments: str) -> str:
        return "/".join((ROOT, self.cell, *segments))

    # -- arms
    def arm_state(self, arm: str) -> str:
        """ArmState of one arm."""
        return self._key("arm", _segment("arm", arm), "state")

    def arm_state_all(self) -> str:
        """ArmState of every arm (wildcard)."""
        return self._key("arm", "*", "state")

    def arm_command(self, arm: str) -> str:
        """MPCommand set-points for one arm."""
        return self._key("arm", _segment("arm", arm), "command")

    def gripper_command(self, arm: str) -> str:
        """GripperCommand for one arm."""
        return self._key("arm", _segment("arm", arm), "gripper")

    def arm_renew(self, arm: str) -> str:
        """SetpointRenewal for one arm: its commander is still there (``sim.safety``)."""
        return self._key("arm", _segment("arm", arm), "renew")

    # -- sim
    def sim_truth(self) -> str:
        """ClipTruth ground truth (evaluation only)."""
        return self._key("sim", "truth")

    def sim_shape(self) -> str:
        """CableShape: the true cable points, the vision stub's input."""
        return self._key("sim", "shape")

    def sim_status(self) -> str:
        """SimStatus reports."""
        return self._key("sim", "status")

    # -- estimator
    def estimator_indicators(self) -> str:
        """Contact indicators, one sample per estimator tick."""
        return self._key("estimator", "indicators")

    def estimator_event(self, detector: str) -> str:
        """Contact events of one detector (never dropped).

        A key each, so a subscriber that acts on one detector (the sim's
        reflexes wait on the skill's) is sent only that one's events.
        """
        return self._key("estimator", "events", _segment("detector", detector))

    def estimator_reflex(self, detector: str) -> str:
        """The same events of one detector for the robot side's reflexes alone (never dropped).

        The estimator sends each event here first, then on :meth:`estimator_event`:
        a put costs per subscriber, in the publishing thread, so the sim's copy
        goes out before the other subscribers' (measured: docs/performance.md).
        Outside ``estimator/events/**``, so no reader of all events takes it twice.
        """
        return self._key("estimator", "reflex", _segment("detector", detector))

    def estimator_events(self) -> str:
        """Contact events of every detector (wildcard; ``**`` also matches a bare
        ``estimator/events`` key without a detector segment, as older recordings hold)."""
        return self._key("estimator", "events", "**")

    def estimator_status(self) -> str:
        """Estimator health and status."""
        return self._key("estimator", "status")

    # -- supervisor
    def supervisor_context(self) -> str:
        """The supervisor's current primitive/context, for the estimator."""
        return self._key("supervisor", "context")

    def supervisor_status(self) -> str:
        """Supervisor status."""
        return self._key("supervisor", "status")

    def supervisor_query(self, name: str) -> str:
        """A supervisor queryable, e.g. ``supervisor_query("status")``."""
        return self._key("supervisor", "query", _segment("query name", name))

    # -- vision
    def vision_shape(self) -> str:
        """Cable shape estimates from the vision stub."""
        return self._key("vision", "shape")

    # -- lock-step clock
    def clock_ack(self, role: str) -> str:
        """ClockAck of one follower of the sim's lock-step clock, e.g. ``clock_ack("supervisor")``."""
        return self._key("clock", _segment("role", role))

    # -- liveliness
    def alive(self, role: str, name: str) -> str:
        """Liveliness token of process ``name`` playing ``role`` (e.g. "sim", "sim0")."""
        return self._key("alive", _segment("role", role), _segment("name", name))

    def alive_role(self, role: str) -> str:
        """Every liveliness token of processes playing ``role`` (wildcard)."""
        return self._key("alive", _segment("role", role), "*")

    def alive_all(self) -> str:
        """Every liveliness token of this cell (wildcard)."""
        return self._key("alive", "**")

    def alive_parts(self, key: str) -> tuple[str, str]:
        """``(role, name)`` of a key made by :meth:`alive`.

        Raises:
            ConfigError: ``key`` is not a liveliness key of this cell.
        """
        parts = key.split("/")
        if len(parts) != 5 or parts[:3] != [ROOT, self.cell, "alive"]:
            raise ConfigError("key", key, f"must be {self._key('alive', '<role>', '<name>')}")
        return _segment("role", parts[3]), _segment("name", parts[4])

    # -- recorder
    def everything(self) -> str:
        """Every key of this cell (wildcard), for a recorder."""
        return self._key("**")

    # -- wildcards the router's access control grants on (common.access); never put on
    def arm_command_all(self) -> str:
        """MPCommand set-points of every arm (wildcard)."""
        return self._key("arm", "*", "command")

    def gripper_command_all(self) -> str:
        """GripperCommand of every arm (wildcard)."""
        return self._key("arm", "*", "gripper")

    def arm_renew_all(self) -> str:
        """Set-point renewals of every arm (wildcard): ``clipfix/<cell>/arm/*/renew``."""
        return self._key("arm", "*", "renew")

    def sim_all(self) -> str:
        """Every key the sim publishes under ``sim/`` (wildcard)."""
        return self._key("sim", "**")

    def estimator_all(self) -> str:
        """Every key the estimator publishes: indicators, events, reflexes, status (wildcard)."""
        return self._key("estimator", "**")

    def supervisor_query_all(self) -> str:
        """Every supervisor queryable (wildcard)."""
        return self._key("supervisor", "query", "*")
