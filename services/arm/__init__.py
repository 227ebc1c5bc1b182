"""The real-arm bridge: one Panda/FR3 through libfranka as the robot side (``clipfix-arm``).

Modules:

- ``control``: MP set-points and safety on one arm's robot state, robot-independent;
- ``gripper``: the gripper's blocking calls on a thread of their own;
- ``bridge``: the bus side of the arm and franky's impedance motion;
- ``node``: the process on franky.
"""
