"""The trials already done, in result files that are never half-written.

Every file is written whole (``common.files``). A trial's result is its JSON
file; its per-tick columns go to an ``.npz`` beside it, written first, so a
JSON that exists means a finished trial.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from common.files import write_atomic, write_json


class TrialStore:
    """The per-trial records under ``<out>/trials/<setting key>/<k>.json`` (+ ``.npz``)."""

    def __init__(self, out: Path) -> None:
        self.root = out / "trials"

    def _path(self, key: str, k: int) -> Path:
        return self.root / key / f"{k:03d}.json"

    def load(self, key: str, k: int) -> dict[str, Any] | None:
        """A finished trial's result, or None (missing, or unreadable: it is run again)."""
        p = self._path(key, k)
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError):
            return None

    def save(
        self, key: str, k: int, result: dict[str, Any], columns: np.ndarray, names: tuple[str, ...]
    ) -> None:
        p = self._path(key, k)
        write_atomic(
            p.with_suffix(".npz"), lambda f: np.savez_compressed(f, columns=columns, names=np.array(names))
        )
        write_json(p, result)

    def columns(self, key: str, k: int) -> tuple[np.ndarray, list[str]]:
        with np.load(self._path(key, k).with_suffix(".npz")) as z:
            return z["columns"], [str(n) for n in z["names"]]
