"""``clipfix-experiment {table1,table2,table3,fig5,all}``: the paper's experiments from the simulated cell.

Tables I and II and Fig. 5 run scripted overforce insertions in-process, in
parallel over the CPUs, and judge every detector on the same samples. Table III
runs the real processes (``clipfix-launch --fast``: the lock-step clock, the
same result on any machine) with and without estimation over several seeds,
and a δz sweep for both. Everything lands under ``--out``:
per-trial records, a CSV, a Markdown table beside the paper's numbers and a
PNG per table. Finished trials are kept: ``--resume`` runs only the missing
ones. ``table1|table2 --live`` runs each trial (``--cells`` picks table cells)
in-process and again through a sim and an estimator process on zenoh
(``services.tools.experiment.live``), and reports whether the estimator process
judged it identically; with ``--fault-drop/--fault-dup/--fault-reorder`` the
sim's arm states go over a lossy bus on purpose (``common.faults``), and the
live run's detection successes are measured against the in-process ones
(``summary.successes``) instead. Exit codes: 0 done (with ``--live``: every
trial identical, or with faults every trial run), 2 bad arguments, 3 a live
trial differed or failed, 4 a result could not be written.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from typing import Any

from common.cli import EXIT_WRITE_FAILED, parser_from_doc
from common.errors import ConfigError
from common.faults import add_fault_arguments
from common.files import WriteFailed
from services.core.estimator import DETECTORS
from services.core.scoring import describe
from services.tools.experiment import report
from services.tools.experiment.live_tables import cmd_live
from services.tools.experiment.pool import run_trials
from services.tools.experiment.protocol import protocol_of
from services.tools.experiment.table3 import cmd_table3, kept_launch
from services.tools.experiment.tables import cmd_fig5, cmd_table
from services.tools.experiment.trials import PROFILES, group_delay_s, table_settings

__all__ = ["EXIT_LIVE_DIFFERS", "build_parser", "detect", "kept_launch", "main"]

EXIT_LIVE_DIFFERS = 3


def detect(trials: int, workers: int | None = None) -> dict[str, Any]:
    """``clipfix-bench detect``: Tables I and II at ``trials`` a cell, as one JSON document."""
    out: dict[str, Any] = {"benchmark": "detect", "trials_per_setting": trials}
    with tempfile.TemporaryDirectory(prefix="clipfix-detect-") as tmp:
        args = build_parser().parse_args(["all", "--trials", str(trials), "--out", tmp])
        args.workers = workers
        p = protocol_of(args)
        out["rules"] = describe(group_delay_s(p))
        for table in ("I", "II"):
            settings = table_settings(table)
            summary = report.summarize(settings, run_trials(settings, args, p, f"table {table}"))
            cells = summary["cells"]
            n = sum(c["trials"] for c in cells if c["detector"] == "cci")
            out[f"table_{table}"] = {
                "successes": {
                    rule: {
                        f"{c['row']} {c['column']}": {d["detector"]: d[rule] for d in cells if
                                                       (d["row"], d["column"]) == (c["row"], c["column"])}
                        for c in cells if c["detector"] == "cci"
                    }
                    for rule in ("strict", "lenient")
                },
                "success_rate": {
                    rule: {
                        d: round(sum(c[rule] for c in cells if c["detector"] == d) / n, 3) for d in DETECTORS
                    }
                    for rule in ("strict", "lenient")
                },
                "best_fc_n": summary["best_fc_n"],
            }  # fmt: skip
    return out


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-experiment", __doc__)
    p.add_argument("what", choices=("table1", "table2", "table3", "fig5", "all"))
    p.add_argument(
        "--trials", type=int, default=10, help="trials per table cell (default 10, as in the paper)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the trials' variation and noise (default 0)")
    p.add_argument(
        "--robot-seed", type=int, default=0, help="seed of the robots' fixed estimate errors (default 0)"
    )
    p.add_argument("--out", default="runs/experiment", help="output folder (default runs/experiment)")
    p.add_argument("--workers", type=int, default=None, help="parallel trials (default: the CPU count)")
    p.add_argument("--resume", action="store_true", help="keep the finished trials found under --out")
    p.add_argument(
        "--scene", default=None, help="scene TOML: its [sensor] for Tables I/II, the board for III"
    )
    p.add_argument("--T-push-s", dest="T_push_s", type=float, default=3.0, help="insertion rise time [s] (3)")
    p.add_argument(
        "--F-push-n", dest="F_push_n", type=float, default=20.0, help="insertion final push [N] (20)"
    )
    p.add_argument("--profile", choices=PROFILES, default=None, help="push pattern of Table II and Fig. 5")
    p.add_argument("--sensor", action="append", default=[], metavar="KEY=VALUE", help="sensor model override")
    p.add_argument("--no-variation", action="store_true", help="no trial-to-trial errors of the cell")
    p.add_argument("--fig5-trial", type=int, default=0, help="which trial Fig. 5 draws (default 0)")
    p.add_argument("--table3-seeds", type=int, default=5, help="launches per mode for Table III (default 5)")
    p.add_argument(
        "--dz-mm", type=float, action="append", default=None, help="Table III sweep dz, repeatable"
    )
    p.add_argument("--no-sweep", action="store_true", help="Table III without the dz sweep")
    p.add_argument(
        "--live",
        action="store_true",
        help="table1/table2: run each trial also through a sim and an estimator process on zenoh "
        "(lock-step clock) and report whether the process judged it identically",
    )
    p.add_argument(
        "--cells",
        action="append",
        default=None,
        metavar="KEY",
        help="with --live: only this table cell, e.g. I-linear-P1 (repeatable; default: every cell)",
    )
    add_fault_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.trials < 1 or (args.workers is not None and args.workers < 1) or args.table3_seeds < 1:
        print(
            "clipfix-experiment: --trials, --workers and --table3-seeds must be at least 1", file=sys.stderr
        )
        return 2
    if (args.live or args.cells) and args.what not in ("table1", "table2"):
        print("clipfix-experiment: --live and --cells run table1 or table2", file=sys.stderr)
        return 2
    if args.cells and not args.live:
        print("clipfix-experiment: --cells picks the cells of a --live run", file=sys.stderr)
        return 2
    if not args.live and (args.fault_drop or args.fault_dup or args.fault_reorder):
        print("clipfix-experiment: --fault-* act on the sim process of a --live run", file=sys.stderr)
        return 2
    try:
        if args.live:
            identical = cmd_live(args, {"table1": "I", "table2": "II"}[args.what])
            return 0 if identical else EXIT_LIVE_DIFFERS
        if args.what in ("table1", "all"):
            cmd_table(args, "I")
        if args.what in ("table2", "all"):
            cmd_table(args, "II")
        if args.what in ("fig5", "all"):
            cmd_fig5(args)
        if args.what in ("table3", "all"):
            cmd_table3(args)
    except ConfigError as exc:
        print(f"clipfix-experiment: {exc}", file=sys.stderr)
        return 2
    except WriteFailed as exc:
        print(f"clipfix-experiment: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except KeyboardInterrupt:
        print("clipfix-experiment: interrupted; finished trials are kept (--resume)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
