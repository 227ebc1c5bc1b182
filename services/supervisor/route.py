"""Algorithm 1 over a scene's route: shape tracking to each fixture, then clip fixing there.

For each fixture of the route: shape tracking brings the hands there
(``services.supervisor.tracking``), then clip fixing runs in iterations
(``services.supervisor.skill``). Both modes label each fixture's outcome from
the sim's ground truth as well (``truth``): for evaluation only, never to steer.

Every wait on the cell is one primitive (``Commander._until``), and world time
passes only there (``Link.advance``): in real time it sleeps a poll; on the
lock-step clock (``--lockstep``, ``services.supervisor.clock``) it acks the
tick in hand and takes the next, so a run depends on its seed alone.
"""

from __future__ import annotations

import logging

from common.primitives import ARMS
from common.wire.vocabulary import Outcome, TruthLabel
from services.core.tracking import PlanError
from services.supervisor.link import Aborted, SafetyStop, SimRestarted
from services.supervisor.report import FixtureResult
from services.supervisor.skill import ClipFixing
from services.supervisor.status import RunState
from services.supervisor.tracking import ShapeTracking

logger = logging.getLogger("clipfix.supervisor")


class Supervisor(ClipFixing, ShapeTracking):
    """Algorithm 1 against a running cell: the route, clip fixing, shape tracking.

    Constructed as :class:`~services.supervisor.commander.Commander` (the bus,
    keys, scene and options); :meth:`run` walks a route.
    """

    def run(self, route: list[str]) -> list[FixtureResult]:
        """Algorithm 1 over ``route`` (starting where the cable starts)."""
        results: list[FixtureResult] = []
        attempt_id = 1
        if self.link.clock is not None:  # lock-step: nothing goes out before the first tick is in
            try:
                self._until(lambda: len(self.link.states) == len(ARMS), self.config.start_timeout_s)
            except Aborted:
                self._set(state=RunState.ABORTED, message="aborted on request")
                return results
        self._set(fixtures_total=len(route))
        prev: str | None = None
        for i, name in enumerate(route):
            self._set(fixture_index=i, fixture=name, mp="", iteration=0, zeta=(0,), message="")
            try:
                if prev is not None:
                    self.track(prev, name)
                res = self._fix_through_restarts(name, attempt_id)
                attempt_id += res.faults
            except SimRestarted:  # while tracking: the new sim starts at the fixture, as below
                res = self._fix_through_restarts(name, attempt_id, faults=1)
                attempt_id += res.faults
            except PlanError as exc:
                logger.error("%s: %s", name, exc)
                res = FixtureResult(
                    name, self.scene.fixture(name).clip, [], f"no path: {exc}", "", no_path=True
                )
            except Aborted:
                self._fixed(self.base, attempt_id)
                results.append(FixtureResult(name, self.scene.fixture(name).clip, [], "aborted", ""))
                self._set(state=RunState.ABORTED, message="aborted on request")
                return results
            except SafetyStop as exc:
                logger.error("%s: %s; the route stops", name, exc)
                clip = self.scene.fixture(name).clip
                results.append(FixtureResult(name, clip, [], f"fault: {exc.code}", ""))
                self._set(state=RunState.FAILED, message=f"{name}: {exc}")
                return results
            results.append(res)
            attempt_id += max(1, len(res.attempts))
            self._set(message=f"{name}: {res.outcome}")
            logger.info("%s (%s): %s (%d iteration(s)); truth: %s",
                        name, res.clip, res.outcome, len(res.attempts), res.truth)  # fmt: skip
            if res.no_path:
                break
            prev = name
        ok = all(r.outcome == Outcome.SUCCESS for r in results) and len(results) == len(route)
        self._set(state=RunState.DONE if ok else RunState.FAILED)
        self._truth_at_end(results)
        return results

    def _fix_through_restarts(self, name: str, first_attempt: int, faults: int = 0) -> FixtureResult:
        """:meth:`fix`, started over (a fault, not a failed attempt) each time the sim restarts.

        A sim restarted mid-route is expected to start with the cable in front of the
        fixture in work (``clipfix-sim --start-fixture``), as a real cell's cable stays
        where it was when its robot side restarts.
        """
        while True:
            if faults:
                logger.warning("%s: the sim restarted; fixing %s again (%d fault(s))", name, name, faults)
                self._until(lambda: len(self.link.states) == len(ARMS), self.config.start_timeout_s)
            try:
                res = self.fix(name, first_attempt + faults)
            except SimRestarted:
                faults += 1
                if faults > self.config.max_restarts:
                    return FixtureResult(
                        name, self.scene.fixture(name).clip, [], "fault: sim restarted", "", faults=faults
                    )
                continue
            res.faults = faults
            return res

    def _truth_at_end(self, results: list[FixtureResult]) -> None:
        """Label each fixture with the physics at the route's end (evaluation only, never to steer)."""
        self.link.pull()
        with self.link.lock:
            now = dict(self.link.in_pocket_now)
        for r in results:
            if r.fixture in now:
                r.truth_at_end = TruthLabel.IN_POCKET if now[r.fixture] else TruthLabel.OUT_OF_POCKET
        lost = [
            r.fixture
            for r in results
            if r.truth == TruthLabel.IN_POCKET and r.truth_at_end == TruthLabel.OUT_OF_POCKET
        ]
        if lost:
            logger.warning("truth: at the route's end the cable is out of %s, fixed earlier", ", ".join(lost))
