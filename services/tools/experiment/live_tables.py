"""``table1|table2 --live``: each trial in-process and through a sim and an estimator process, compared.

The rows are kept per trial under ``--out``/live/trials (``--resume`` reuses those of the
same protocol and faults); the summary counts the identical verdicts and, with faults on
the bus, the detection successes of each run.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.faults import fault_rates
from common.files import write_json, write_text
from services.tools.experiment.pool import progress, run_in_pool
from services.tools.experiment.protocol import protocol_of
from services.tools.experiment.tables import header_of
from services.tools.experiment.trials import (
    Setting,
    protocol_id,
    table_settings,
)


def chosen_settings(table: str, profile: str | None, cells: list[str] | None) -> list[Setting]:
    """The table's settings, or those of them ``cells`` names (setting keys, e.g. ``I-linear-P1``).

    Raises:
        ConfigError: a name is not a setting of the table.
    """
    settings = table_settings(table, profile)
    if not cells:
        return settings
    keys = [s.key for s in settings]
    for c in cells:
        if c not in keys:
            raise ConfigError("--cells", c, f"must be a cell of table {table}: {', '.join(keys)}")
    return [s for s in settings if s.key in cells]


def cmd_live(args: argparse.Namespace, table: str) -> bool:
    """Every trial of the chosen cells in-process and live; True when every one is identical."""
    from services.tools.experiment import compare, live

    p = protocol_of(args)
    live.check_protocol(p)
    faults = fault_rates(args)
    settings = chosen_settings(table, args.profile, args.cells)
    out = Path(args.out)
    root = out / "live" / "trials"
    pid = protocol_id(p, args.seed)
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    jobs = []
    for s in settings:
        for k in range(args.trials):
            kept = _load_json(root / s.key / f"{k:03d}.json") if args.resume else None
            same_faults = kept is not None and kept.get("faults") == live.faults_of(faults)
            if kept is not None and kept.get("protocol_id") == pid and same_faults:
                rows[(s.key, k)] = kept
            else:
                jobs.append((s, k, args.seed, p))
    # A live trial's sim, estimator and commander take turns on the clock, so trials side by side
    # fill the CPUs.
    workers = args.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    bar = progress(len(rows) + len(jobs), len(rows), f"table {table} live")
    try:

        def take(row: dict[str, Any]) -> None:
            write_json(root / row["setting"] / f"{row['trial']:03d}.json", row)
            rows[(row["setting"], row["trial"])] = row
            bar.set_postfix(
                {"identical": f"{sum(r['identical']['events'] for r in rows.values())}/{len(rows)}"},
                refresh=False,
            )
            bar.update(1)

        run_in_pool(live.run_compared, jobs, workers, take, faults)
    finally:
        bar.close()
    ordered = [rows[(s.key, k)] for s in settings for k in range(args.trials)]
    name = {"I": "table1", "II": "table2"}[table]
    header = header_of(args, p, name)
    header["processes"] = (
        "per trial one clipfix-sim (--clock lockstep --follow commander --truth-hz 1000) and one "
        "clipfix-estimator, on loopback zenoh; the commander in this process"
    )
    header["workers"] = workers
    if faults.active:
        header["faults on the sim's arm states"] = (
            f"drop {faults.drop:g}, dup {faults.dup:g}, reorder {faults.reorder:g}, seed {faults.seed}"
        )
    header["wall time of this run"] = f"{time.perf_counter() - t0:.0f} s for {len(jobs)} trials run"
    md = compare.to_markdown(ordered, header)
    write_text(out / f"{name}_live.md", md)
    summary = {
        "trials": len(ordered),
        **{f"identical_{k}": sum(r["identical"][k] for r in ordered) for k in compare.VERDICTS},
        "successes": successes(ordered),
    }
    write_json(out / f"{name}_live.json", {"header": header, "summary": summary, "trials": ordered})
    print(md)
    print(json.dumps({"successes": summary["successes"]}))
    ok = all("error" not in r for r in ordered)
    # With faults the live run differs on purpose: it is measured (``successes``), not compared.
    return ok and (faults.active or summary["identical_events"] == len(ordered))


def successes(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, int]]]:
    """Per run (in-process, live), detector and rule: how many trials detected with success.

    A live trial that failed counts as no success.
    """
    out: dict[str, dict[str, dict[str, int]]] = {}
    for run in ("in_process", "live"):
        count: dict[str, dict[str, int]] = {}
        for r in rows:
            for d, rules in (r["verdicts"][run] or {}).items():
                for rule, ok in rules.items():
                    count.setdefault(d, {}).setdefault(rule, 0)
                    count[d][rule] += int(ok)
        out[run] = count
    return out


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
