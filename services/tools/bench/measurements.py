"""Named measurements behind the code's defaults, each the default against its alternative.

A :class:`Measurement` runs one comparison and returns its figures as a JSON
object; ``clipfix-bench choices`` and ``clipfix-bench physics`` run a registry
of them (all, or those named with ``--only``). Each names the code whose default
it measures, so that ``docs/performance.md`` can give the command behind every
number it quotes.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["RESULT_TAG", "Measurement", "figures_of", "print_figures", "run_measurements"]

# The prefix of the one line of JSON in which a measurement's child process gives its figures.
RESULT_TAG = "MEASUREMENT-RESULT "


@dataclass(frozen=True)
class Measurement:
    """One comparison.

    ``name``: its ``--only`` name; ``question``: what it decides, one line;
    ``default_set_by``: the code that sets the default it measures
    (``path``, ``NAME``); ``run(quick)``: its figures (``quick``: short runs,
    a smoke test of the measurement rather than a measurement).
    """

    name: str
    question: str
    default_set_by: str
    run: Callable[[bool], dict[str, Any]]


def run_measurements(
    benchmark: str, registry: Sequence[Measurement], only: Sequence[str] | None, *, quick: bool
) -> dict[str, Any]:
    """Run the named measurements of ``registry`` (all if ``only`` is empty), in registry order.

    Raises ``ValueError`` for a name the registry lacks, before anything runs.
    """
    names = [m.name for m in registry]
    unknown = sorted(set(only or ()) - set(names))
    if unknown:
        raise ValueError(f"unknown measurement(s) {', '.join(unknown)}: choose from {', '.join(names)}")
    chosen = [m for m in registry if not only or m.name in only]
    return {
        "benchmark": benchmark,
        "quick": quick,
        "measurements": {
            m.name: {"question": m.question, "default_set_by": m.default_set_by, **m.run(quick)}
            for m in chosen
        },
    }


def print_figures(figures: dict[str, Any]) -> None:
    """In a measurement's child process: give its figures to the parent, one tagged line of JSON."""
    print(RESULT_TAG + json.dumps(figures), flush=True)


def figures_of(lines: Sequence[str], who: str) -> dict[str, Any]:
    """The figures a child process gave (its last :func:`print_figures` line), or ``RuntimeError``."""
    for line in reversed(lines):
        if line.startswith(RESULT_TAG):
            figures: dict[str, Any] = json.loads(line[len(RESULT_TAG) :])
            return figures
    tail = "\n".join(lines[-20:])
    raise RuntimeError(f"the {who} process gave no figures; its last output:\n{tail}")
