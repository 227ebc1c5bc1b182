"""The 1 kHz contact estimator process (``clipfix-estimator``).

Modules:

- ``ticks``: bus messages joined into the core's ticks;
- ``node``: the process around ``services.core.estimator``.
"""
