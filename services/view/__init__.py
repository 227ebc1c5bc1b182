"""The live and recorded view in rerun (``clipfix-view``).

Modules:

- ``node``: the process around ``services.core.view``.
"""
