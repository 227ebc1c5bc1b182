"""Measurements of ``clipfix-bench choices``: see :mod:`services.tools.bench.measurements`."""

from __future__ import annotations

from services.tools.bench.measurements import Measurement

MEASUREMENTS: tuple[Measurement, ...] = ()
