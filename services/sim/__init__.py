"""The simulator process: the robot side of the FCI split for the two arms (``clipfix-sim``).

Modules:

- ``server``: the process: its command line, its setup, ``main()``;
- ``loop``: ``SimServer``, the 1 kHz loop: commands and events in, the tick, safety;
- ``intake``: the inboxes the loop takes commands, renewals and events from;
- ``publish``: the arm states, truth windows, true shapes and status it sends;
- ``commanders``: the commanders' liveliness tokens as the loop sees them;
- ``timing``: pacing, real-time setup and tick statistics;
- ``clock``: the sim's side of the lock-step clock.
"""
