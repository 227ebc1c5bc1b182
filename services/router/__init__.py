"""A secure cell's zenoh router (``clipfix-router``).

Modules:

- ``node``: the router and the rules it enforces (``common.access``).
"""
