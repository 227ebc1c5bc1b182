"""The launcher's CPU split: one CPU kept for the sim, the rest for everything else."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.bus import Shutdown
from services.launch import cli as launch

# Run in a child: the split changes the calling process's affinity for good.
SPLIT = (
    "import json, os; from services.launch.cpus import keep_cpu_for_the_sim; "
    "kept = keep_cpu_for_the_sim(); print(json.dumps([kept, sorted(os.sched_getaffinity(0))]))"
)


def split_in_child(cpus: set[int]) -> tuple[int | None, list[int]]:
    run = subprocess.run(
        [sys.executable, "-c", f"import os; os.sched_setaffinity(0, {sorted(cpus)!r}); {SPLIT}"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    kept, rest = json.loads(run.stdout)
    return kept, rest


needs_two = pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs"
)


@needs_two
def test_the_last_cpu_is_kept_for_the_sim_and_the_process_runs_on_the_others() -> None:
    cpus = set(sorted(os.sched_getaffinity(0))[:2])
    kept, rest = split_in_child(cpus)
    assert kept == max(cpus)
    assert rest == [min(cpus)]


@needs_two
def test_with_one_cpu_nothing_is_kept_and_nothing_changes() -> None:
    one = min(os.sched_getaffinity(0))
    assert split_in_child({one}) == (None, [one])


@pytest.mark.parametrize(("sim_cpu", "extra"), [(1, ["--cpu", "1", "--pacing", "spin"]), (None, [])])
def test_the_launcher_gives_the_sim_its_cpu_and_spins_it_only_there(
    sim_cpu: int | None, extra: list[str]
) -> None:
    args = launch.build_parser().parse_args([])
    args.sim_cpu = sim_cpu
    with Shutdown() as shutdown:
        launcher = launch.Launcher(
            args, "tcp/127.0.0.1:1", launch.Console(io.StringIO()), shutdown, Path("r.json")
        )
        sim = launcher.background_argv()["sim"]
    assert ("--pacing" in sim) == (sim_cpu is not None)
    if extra:
        i = sim.index("--cpu")
        assert sim[i : i + 4] == extra
