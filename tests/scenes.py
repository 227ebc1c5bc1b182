"""Scene files the e2e tests launch the cell on."""

from __future__ import annotations

# One fixture, P4 (C3 at δz 0: one iteration, ζ [0, 1, 0]): the shortest route that still
# makes every kind of message (the lock-step clock's acks, the supervisor's commands and
# status, events, both shapes).
ONE_FIXTURE_SCENE = """
name = "p4"
[[fixtures]]
name = "P4"
clip = "C3"
xy_m = [0.56, -0.165]
yaw_deg = -90.0
dz_m = 0.0

[cable]
start_fixture = "P4"
"""
