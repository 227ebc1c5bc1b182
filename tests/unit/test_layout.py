"""The layout the README draws: every console script resolves, every process runs as ``python -m``."""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS: dict[str, str] = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
PROCESSES = ["sim", "estimator", "vision", "supervisor", "recorder", "launch", "router", "view", "arm"]


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_every_console_script_names_a_callable_main(script: str) -> None:
    module, _, attr = SCRIPTS[script].partition(":")
    assert callable(getattr(importlib.import_module(module), attr)), SCRIPTS[script]


@pytest.mark.parametrize("process", PROCESSES)
def test_every_process_is_a_package_that_python_dash_m_runs(process: str) -> None:
    package = ROOT / "services" / process
    assert (package / "__init__.py").is_file() and (package / "__main__.py").is_file()
    assert f"services.{process}" in " ".join(SCRIPTS.values()), f"no console script runs services.{process}"


# A module that grows past this has taken on a second concern: split it along its seam
# (or name here the one concern that justifies its length).
MAX_MODULE_LINES = 500
LONG_MODULES: dict[str, str] = {}  # path -> the one concern that justifies its length


def test_no_module_of_the_product_is_over_500_lines() -> None:
    long = {
        str(path.relative_to(ROOT)): n
        for top in ("services", "common", "sim")
        for path in (ROOT / top).rglob("*.py")
        if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert set(long) <= set(LONG_MODULES), f"modules over {MAX_MODULE_LINES} lines: {long}"
