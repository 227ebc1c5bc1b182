"""In-process trials in parallel over the CPUs: the worker pool, its progress bar, and the trials kept.

``run_trials`` runs what ``--resume`` does not find in the trial store; ``run_in_pool``
is the pool both it and the live tables hand their jobs to.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, TypeVar

from services.core.estimator import DETECTORS
from services.tools.experiment.store import TrialStore
from services.tools.experiment.trials import (
    COLUMNS,
    Protocol,
    Setting,
    group_delay_s,
    protocol_id,
    run_one,
    score,
)

R = TypeVar("R")


def progress(total: int, done: int, desc: str, unit: str = "trial") -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)


def die_with_parent() -> None:
    """Pool worker initializer: the kernel kills this worker when the run that started it dies
    (a SIGKILLed run would otherwise leave its workers waiting for work forever)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() == 1:  # the run died before the request took effect
            os._exit(1)


def run_trials(
    settings: list[Setting], args: argparse.Namespace, p: Protocol, desc: str
) -> dict[str, list[dict[str, Any]]]:
    """Every trial of ``settings`` (``args.trials`` each): loaded if kept and ``--resume``, else run."""
    store = TrialStore(Path(args.out))
    gd = group_delay_s(p)
    results: dict[str, dict[int, dict[str, Any]]] = {s.key: {} for s in settings}
    jobs = []
    for s in settings:
        for k in range(args.trials):
            kept = store.load(s.key, k) if args.resume else None
            if kept is not None and kept.get("protocol_id") == protocol_id(p, args.seed):
                results[s.key][k] = score(kept, gd)
            else:
                jobs.append((s, k, args.seed, p))
    done = sum(len(v) for v in results.values())
    ok = {
        d: sum(r["detectors"][d]["strict"]["success"] for v in results.values() for r in v.values())
        for d in DETECTORS
    }
    bar = progress(done + len(jobs), done, desc)
    try:

        def take(done_trial: tuple[dict[str, Any], Any]) -> None:
            nonlocal done
            result, cols = done_trial
            s = Setting(**result["setting"])
            store.save(s.key, result["trial"], result, cols, COLUMNS)
            results[s.key][result["trial"]] = result
            done += 1
            for d in DETECTORS:
                ok[d] += int(result["detectors"][d]["strict"]["success"])
            bar.set_postfix({d: f"{ok[d] / done:.2f}" for d in DETECTORS}, refresh=False)
            bar.update(1)

        run_in_pool(run_one, jobs, args.workers or os.cpu_count() or 1, take)
    finally:
        bar.close()
    return {key: [v[k] for k in sorted(v)] for key, v in results.items()}


def run_in_pool(
    work: Callable[..., R], jobs: Iterable[Any], workers: int, take: Callable[[R], None], *extra: Any
) -> None:
    """``work(job, *extra)`` for every job, on a pool of ``workers`` processes.

    ``take`` gets each result in this process as soon as it is done, in the order they finish.
    """
    with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent) as pool:
        pending = {pool.submit(work, j, *extra) for j in jobs}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                take(fut.result())
