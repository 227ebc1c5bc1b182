"""The shape-control supervisor process: Algorithm 1 over a scene's route, and its CLI.

Modules, one concern each:

- ``config``: :class:`SupervisorConfig`, its timing, limits and tolerances;
- ``link``: the bus side, what it hears from the cell (:class:`Link`);
- ``clock``: its side of the sim's lock-step clock (:class:`LockstepIntake`);
- ``status``: its typed status and the ``SupervisorStatus`` it publishes;
- ``commander``: publishers, MP set-points and the one wait on the cell;
- ``vision_check``: where vision sees the cable at the active clip;
- ``skill``: clip fixing, one attempt's walk of the MP graph and the re-sampling;
- ``tracking``: shape tracking between fixtures;
- ``route``: :class:`Supervisor`, the route;
- ``report``: the result JSON, its table and ``--result-file``;
- ``cli``: ``clipfix-supervisor run|status|abort`` (:func:`main`).
"""

from services.supervisor.cli import build_parser, main
from services.supervisor.clock import LockstepIntake
from services.supervisor.config import DEFAULT_CONFIG, DEFAULT_RANGES, SupervisorConfig
from services.supervisor.link import SAFETY_CODES, Aborted, Link, SafetyStop, SimRestarted
from services.supervisor.report import FixtureResult, format_table, result_json, save_result
from services.supervisor.route import Supervisor
from services.supervisor.status import RunState, Status

SHAPES_KEPT = DEFAULT_CONFIG.shapes_kept  # vision frames a link holds by default

__all__ = [
    "DEFAULT_CONFIG",
    "DEFAULT_RANGES",
    "SAFETY_CODES",
    "SHAPES_KEPT",
    "Aborted",
    "FixtureResult",
    "Link",
    "LockstepIntake",
    "RunState",
    "SafetyStop",
    "SimRestarted",
    "Status",
    "Supervisor",
    "SupervisorConfig",
    "build_parser",
    "format_table",
    "main",
    "result_json",
    "save_result",
]
