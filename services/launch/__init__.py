"""The launcher: the whole cell as separate processes, one route, one report (``clipfix-launch``).

Modules:

- ``cli``: the command, ``main()`` and ``build_parser()``;
- ``arguments``: its flags and the checks of a command line;
- ``launcher``: the cell's children, each one's argv, their start, watch and stop;
- ``console``: the stderr shared by child logs and the progress line;
- ``ending``: how a run ended, its exit codes and the report;
- ``cpus``: the CPU kept for the sim;
- ``processes``: child processes with their own group, prefixed logs and a clean stop.
"""
