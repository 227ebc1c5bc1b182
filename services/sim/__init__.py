"""The simulator process: the robot side of the FCI split for the two arms (``clipfix-sim``).

Modules:

- ``server``: the process, its 1 kHz loop, state out and commands in;
- ``clock``: the sim's side of the lock-step clock.
"""
