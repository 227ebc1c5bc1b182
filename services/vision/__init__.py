"""The vision shape stub process (``clipfix-vision``).

Modules:

- ``node``: the process around ``services.core.vision``.
"""
