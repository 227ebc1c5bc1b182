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
import csv
import io
import json
import os
import sys
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

from common.cli import EXIT_WRITE_FAILED
from common.errors import ConfigError
from common.faults import add_fault_arguments, fault_rates
from common.files import WriteFailed, write_json, write_text
from services.core.estimator import DETECTORS, EstimatorConfig
from services.core.scoring import describe
from services.launch.cli import EXIT_TIMEOUT
from services.tools.experiment import report
from services.tools.experiment.figure import plot_fig5
from services.tools.experiment.store import TrialStore
from services.tools.experiment.trials import (
    COLUMNS,
    PROFILES,
    Protocol,
    Setting,
    group_delay_s,
    protocol_id,
    run_one,
    score,
    table_settings,
)
from sim.scene import SensorModel, load_scene

EXIT_LIVE_DIFFERS = 3
FIG5_SETTING = Setting("I", "exp", "P2", "C1", "M", "P2", "exp")  # the paper's Fig. 5: an exponential push
TABLE3_DZ_MM = (-10.0, -5.0, 0.0, 5.0, 10.0)
# A launch's wall-clock limit (its --timeout-s). On the lock-step clock its result depends on its
# seed alone, and only its duration on the machine: a long route on a loaded machine takes
# many times its idle wall time (docs/performance.md) [s].
LAUNCH_TIMEOUT_S = 3600.0
LAUNCHER_STOP_S = 60.0  # for the launcher to stop its children once its own limit passed [s]


def _sensor_overrides(base: SensorModel, items: list[str]) -> SensorModel:
    known = {f.name: f.type for f in fields(SensorModel)}
    kw: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ConfigError("--sensor", item, f"must be KEY=VALUE with KEY one of {sorted(known)}")
        if name == "friction_in_estimate":
            if value.lower() not in ("true", "false"):
                raise ConfigError("--sensor", item, "must be true or false")
            kw[name] = value.lower() == "true"
        else:
            try:
                kw[name] = float(value)
            except ValueError:
                raise ConfigError("--sensor", item, f"{value!r} must be a number") from None
    return replace(base, **kw)


def protocol_of(args: argparse.Namespace) -> Protocol:
    scene = load_scene(args.scene)
    return Protocol(
        T_push_s=args.T_push_s,
        F_push_n=args.F_push_n,
        sensor=_sensor_overrides(scene.sensor, args.sensor),
        robot_seed=args.robot_seed,
        estimator=EstimatorConfig(),
        vary=not args.no_variation,
    )


def _progress(total: int, done: int, desc: str, unit: str = "trial") -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)


def _die_with_parent() -> None:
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
    bar = _progress(done + len(jobs), done, desc)
    try:
        workers = args.workers or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=workers, initializer=_die_with_parent) as pool:
            pending = {pool.submit(run_one, j) for j in jobs}
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    result, cols = fut.result()
                    s = Setting(**result["setting"])
                    store.save(s.key, result["trial"], result, cols, COLUMNS)
                    results[s.key][result["trial"]] = result
                    done += 1
                    for d in DETECTORS:
                        ok[d] += int(result["detectors"][d]["strict"]["success"])
                    bar.set_postfix({d: f"{ok[d] / done:.2f}" for d in DETECTORS}, refresh=False)
                    bar.update(1)
    finally:
        bar.close()
    return {key: [v[k] for k in sorted(v)] for key, v in results.items()}


def _header(args: argparse.Namespace, p: Protocol, table: str) -> dict[str, Any]:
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
    header = _header(args, p, name)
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
    # fill the CPUs (docs/performance.md: two workers beat one on 2 cores).
    workers = args.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    bar = _progress(len(rows) + len(jobs), len(rows), f"table {table} live")
    try:
        with ProcessPoolExecutor(max_workers=workers, initializer=_die_with_parent) as pool:
            pending = {pool.submit(live.run_compared, j, faults) for j in jobs}
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    row = fut.result()
                    write_json(root / row["setting"] / f"{row['trial']:03d}.json", row)
                    rows[(row["setting"], row["trial"])] = row
                    bar.set_postfix(
                        {"identical": f"{sum(r['identical']['events'] for r in rows.values())}/{len(rows)}"},
                        refresh=False,
                    )
                    bar.update(1)
    finally:
        bar.close()
    ordered = [rows[(s.key, k)] for s in settings for k in range(args.trials)]
    name = {"I": "table1", "II": "table2"}[table]
    header = _header(args, p, name)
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


def _launch(argv_extra: list[str], seed: int) -> dict[str, Any]:
    from services.tools.bench.sweep import launch_json

    code, result, _log = launch_json(
        "--seed", str(seed), "--timeout-s", f"{LAUNCH_TIMEOUT_S:g}", *argv_extra,
        timeout_s=LAUNCH_TIMEOUT_S + LAUNCHER_STOP_S,
    )  # fmt: skip
    if code == EXIT_TIMEOUT:
        # The machine's, not the cell's: reported, and run again by --resume.
        result["error"] = f"{result.get('error')} (run again with --resume)"
    fixtures = [
        {k: f.get(k) for k in ("fixture", "clip", "iterations", "outcome", "truth")}
        for f in result.get("fixtures", [])
    ]
    return {"exit_code": code, "fixtures": fixtures, "error": result.get("error")}


def kept_launch(path: Path) -> dict[str, Any] | None:
    """A Table III launch that ``--resume`` keeps: its stored result, unless there is none or
    it timed out (the machine was slow: that says nothing about the cell, so it runs again)."""
    if not path.exists():
        return None
    kept: dict[str, Any] = json.loads(path.read_text())
    return None if kept.get("exit_code") == EXIT_TIMEOUT else kept


def cmd_table3(args: argparse.Namespace) -> None:
    from services.tools.bench.sweep import scene_with_dz

    out = Path(args.out) / "table3"
    runs: list[dict[str, Any]] = []
    plan: list[tuple[str, str, int, float | None]] = []
    for mode in ("with", "without"):
        plan += [(mode, f"{mode}-seed{s}", s, None) for s in range(args.table3_seeds)]
        if not args.no_sweep:
            plan += [(mode, f"{mode}-dz{dz:+.0f}mm", args.seed, dz) for dz in args.dz_mm or TABLE3_DZ_MM]
    bar = _progress(len(plan), 0, "table III", unit="launch")
    try:
        with tempfile.TemporaryDirectory(prefix="clipfix-table3-") as tmp:
            for mode, name, seed, dz in plan:
                path = out / f"{name}.json"
                kept = kept_launch(path) if args.resume else None
                if kept is None:
                    # The lock-step clock: a launch's result depends on its seed alone.
                    extra = ["--fast", *(["--no-estimation"] if mode == "without" else [])]
                    if dz is not None:
                        scene = Path(tmp) / f"dz{dz:+.0f}.toml"
                        scene.write_text(scene_with_dz(dz / 1e3))
                        extra += ["--scene", str(scene)]
                    elif args.scene:
                        extra += ["--scene", args.scene]
                    kept = {"mode": mode, "seed": seed, "dz_mm": dz, **_launch(extra, seed)}
                    write_json(path, kept)
                runs.append(kept)
                bar.update(1)
    finally:
        bar.close()
    # The csv module quotes what needs it: an outcome may hold commas ("no path: ... at [x, y, z]").
    text = io.StringIO()
    rows = csv.writer(text, lineterminator="\n")
    rows.writerow(("mode", "seed", "dz_mm", "fixture", "clip", "outcome", "iterations", "truth"))
    for r in runs:
        dz_text = "" if r["dz_mm"] is None else f"{r['dz_mm']:g}"
        for f in r["fixtures"]:
            rows.writerow(
                (
                    r["mode"],
                    r["seed"],
                    dz_text,
                    f["fixture"],
                    f["clip"],
                    f["outcome"],
                    f["iterations"],
                    f["truth"],
                )
            )
    write_text(Path(args.out) / "table3.csv", text.getvalue())
    md = _table3_markdown(runs)
    write_text(Path(args.out) / "table3.md", md)
    write_json(Path(args.out) / "table3.json", {"runs": runs})
    print(md)


PAPER_TABLE3 = {
    "with": ("success",) * 4,
    "without": ("missed contact", "entry blockage", "entry blockage", "success"),
}


def _table3_markdown(runs: list[dict[str, Any]]) -> str:
    lines = [
        "# Table III",
        "",
        "Outcome per fixture of the default board, one row per launch (paper's row first).",
        "",
    ]
    lines += [
        "| launch | P1 (U1, dz -10) | P2 (C1, dz +5) | P3 (C3, dz +5) | P4 (C3, dz 0) |",
        "|---|---|---|---|---|",
    ]
    for mode in ("with", "without"):
        lines.append(f"| paper, {mode} estimation | " + " | ".join(PAPER_TABLE3[mode]) + " |")
        for r in runs:
            if r["mode"] != mode or r["dz_mm"] is not None:
                continue
            cells = [f"{f['outcome']} ({f['iterations']} it., {f['truth']})" for f in r["fixtures"]]
            # A baseline that leaves fixtures unfixed ends with an error too; only a launch with
            # no result at all is flagged.
            err = f" error: {r['error'][:80]}" if r.get("error") and not r["fixtures"] else ""
            lines.append(f"| {mode}, seed {r['seed']}{err} | " + " | ".join(cells) + " |")
    sweep = [r for r in runs if r["dz_mm"] is not None]
    if sweep:
        lines += [
            "",
            "## Every fixture at one unseen dz: successes (physics agrees) / 4 and mean iterations",
            "",
        ]
        lines += ["| dz [mm] | with estimation | without |", "|---|---|---|"]
        for dz in sorted({r["dz_mm"] for r in sweep}):
            cells = []
            for mode in ("with", "without"):
                run = next((x for x in sweep if x["dz_mm"] == dz and x["mode"] == mode), None)
                if run is None:
                    cells.append("")
                    continue
                fx = run["fixtures"]
                ok = sum(1 for f in fx if f["outcome"] == "success" and f["truth"] == "in pocket")
                it = sum(f["iterations"] for f in fx) / len(fx) if fx else float("nan")
                cells.append(f"{ok}/4, {it:.1f}")
            lines.append(f"| {dz:+g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clipfix-experiment", description=__doc__.split("\n\n")[0])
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
