"""The launcher: the whole cell as separate processes, one route, one report (``clipfix-launch``).

Modules:

- ``processes``: child processes with their own group, prefixed logs and a clean stop;
- ``cli``: the command.
"""
