"""The real-arm bridge: one Panda/FR3 through libfranka as the robot side (``clipfix-arm``).

Modules:

- ``control``: MP set-points and safety on one arm's robot state, robot-independent;
- ``node``: the process on franky.
"""
