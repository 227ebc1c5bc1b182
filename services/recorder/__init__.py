"""The recorder process: every sample of a cell into one record file (``clipfix-recorder``).

Modules:

- ``node``: the process; the formats are ``common.wire.record`` and ``common.wire.record_mcap``.
"""
