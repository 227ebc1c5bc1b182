"""CPU placement: which CPU, if any, the sim keeps for itself, and the sim's flags that put it there."""

from __future__ import annotations

import os


def keep_cpu_for_the_sim() -> int | None:
    """Confine this process (and the children it starts next) to all CPUs but one; return that one.

    The sim takes the kept CPU for itself (``clipfix-sim --cpu``): its 1 kHz
    loop and its own bus threads, which take the estimator's events in. The
    estimator, the supervisor, the vision stub and this process share the
    rest. On two cores this is what holds the loop's tick. The last allowed
    CPU is kept. None (and nothing
    changed) with fewer than two CPUs or where Linux affinity is not available.
    """
    try:
        allowed = sorted(os.sched_getaffinity(0))
        if len(allowed) < 2:
            return None
        os.sched_setaffinity(0, allowed[:-1])
    except (AttributeError, OSError):
        return None
    return allowed[-1]


def sim_cpu_args(cpu: int | None) -> list[str]:
    """The sim's arguments for the CPU kept for it (none for None): it runs there alone and
    spins between ticks (``--pacing spin``), which costs no one else a cycle."""
    return [] if cpu is None else ["--cpu", str(cpu), "--pacing", "spin"]


def sim_cpu_for(share_cpus: bool, clock: str) -> int | None:
    """The CPU kept for the sim (this process then runs on the others), or None to share every CPU.

    ``--share-cpus`` shares them. So does the lock-step clock: the processes
    take each tick in turn, so a CPU kept for the sim would idle while the
    others queue on the rest.
    """
    return None if share_cpus or clock == "lockstep" else keep_cpu_for_the_sim()
