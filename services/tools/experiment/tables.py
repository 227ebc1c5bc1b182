"""Tables I and II and Fig. 5 from in-process trials: run them, write their files, print the table."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from common.files import write_json, write_text
from services.core.scoring import describe
from services.tools.experiment import report
from services.tools.experiment.figure import plot_fig5
from services.tools.experiment.pool import run_trials
from services.tools.experiment.protocol import protocol_of
from services.tools.experiment.store import TrialStore
from services.tools.experiment.trials import (
    Protocol,
    Setting,
    group_delay_s,
    table_settings,
)

FIG5_SETTING = Setting("I", "exp", "P2", "C1", "M", "P2", "exp")  # the paper's Fig. 5: an exponential push


def header_of(args: argparse.Namespace, p: Protocol, table: str) -> dict[str, Any]:
    return {
        "command": "clipfix-experiment " + " ".join(sys.argv[1:])
        if sys.argv[0].endswith("experiment")
        else table,
        "trials per cell": args.trials,
        "seed": args.seed,
        "robot seed (the robots' fixed estimate errors)": p.robot_seed,
        "insertion": f"overforce, F_push {p.F_push_n:g} N over T_push {p.T_push_s:g} s",
        "F_c": f"{p.estimator.F_c_n:g} N: half the contact MP's push (the clip resists at least that push "
        "before the snap, the free cable nothing after it)",
        "sensor": json.dumps(asdict(p.sensor), sort_keys=True),
        "trial variation": "on" if p.vary else "off",
    }


def cmd_table(args: argparse.Namespace, table: str) -> dict[str, Any]:
    p = protocol_of(args)
    settings = table_settings(table, args.profile)
    results = run_trials(settings, args, p, f"table {table}")
    summary = report.summarize(settings, results)
    rules = describe(group_delay_s(p))
    name = {"I": "table1", "II": "table2"}[table]
    out = Path(args.out)
    header = header_of(args, p, name)
    header["best single F_c by sweep (strict, over this table)"] = (
        f"{summary['best_fc_n']:g} N: {sum(summary['best_fc_cells'].values())} successes"
    )
    write_text(out / f"{name}.csv", report.to_csv(summary))
    write_text(out / f"{name}.md", report.to_markdown(summary, table, rules, header))
    write_json(out / f"{name}.json", {"header": header, "rules": rules, **summary})
    report.plot_table(summary, table, out / f"{name}.png")
    print(report.to_markdown(summary, table, rules, header))
    return summary


def cmd_fig5(args: argparse.Namespace) -> None:
    p = protocol_of(args)
    s = replace(FIG5_SETTING, profile=args.profile or FIG5_SETTING.profile)
    one = argparse.Namespace(**{**vars(args), "trials": max(1, args.fig5_trial + 1)})
    results = run_trials([s], one, p, "fig 5")
    result = results[s.key][args.fig5_trial]
    cols, _names = TrialStore(Path(args.out)).columns(s.key, args.fig5_trial)
    out = Path(args.out)
    plot_fig5(result, cols, p.estimator.Z, p.estimator.F_c_n, out / "fig5.png")
    write_json(out / "fig5.json", result)
    for d in ("cci", "dfdt", "fc"):
        ev = ", ".join(
            f"{'1->0' if st == 0 else '0->1'} at {t * 1e3:.0f} ms"
            for t, st in result["detectors"][d]["events"]
        )
        print(f"{d}: {ev or 'no event'}")
    print(f"truth: {json.dumps(result['truth'])}; figure: {out / 'fig5.png'}")
