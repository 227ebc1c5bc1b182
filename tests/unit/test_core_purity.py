"""Pure cores stay pure: importing them loads no bus, serialisation or physics library."""

from __future__ import annotations

import subprocess
import sys

import pytest

CORES = [
    "services.core.estimator",
    "services.core.estimator_config",
    "services.core.running_stats",
    "services.core.change_tests",
    "services.core.supervisor",
    "services.core.tracking",
    "services.core.vision",
    "services.core.scoring",
    "common.profiles",
    "common.frames",
    "sim.impedance",
]
FORBIDDEN = ["zenoh", "msgpack", "mujoco"]


@pytest.mark.parametrize("module", CORES)
def test_a_pure_core_imports_none_of_zenoh_msgpack_or_mujoco(module: str) -> None:
    code = f"import sys, {module}; print(','.join(m for m in {FORBIDDEN!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{module} pulls in {out.stdout.strip()}"
