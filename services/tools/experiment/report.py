"""Tables I and II from the trials' results: counts, CSV, Markdown laid out like the paper's, PNG.

Everything here is computed from the per-trial JSON results alone, in a fixed
order with fixed number formats, so the same results give the same bytes.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.core.estimator import DETECTORS
from services.tools.experiment.trials import FC_SWEEP_N, Setting

LABEL = {"fc": "F_c", "dfdt": "df_c/dt", "cci": "rho_c (ours)", "cusum": "CUSUM"}
ORDER = ("fc", "dfdt", "cci", "cusum")  # the paper's column order, then ours beyond it


def _per_column(columns: tuple[str, ...], counts: dict[str, dict[str, tuple[int, ...]]]) -> dict[str, Any]:
    """``counts`` (detector -> row -> one count per column) as detector -> row -> column -> count."""
    return {
        d: {row: dict(zip(columns, n, strict=True)) for row, n in rows.items()} for d, rows in counts.items()
    }


# The paper's counts out of 10 (Chen et al., Tables I and II); CUSUM is not in the paper.
PAPER: dict[str, dict[str, dict[str, dict[str, int]]]] = {
    "I": _per_column(("P1", "P2", "P3"), {
        "fc": {"linear": (10, 10, 9), "log": (10, 10, 9), "exp": (10, 1, 4)},
        "dfdt": {"linear": (10, 10, 9), "log": (10, 10, 5), "exp": (9, 1, 2)},
        "cci": {"linear": (10, 10, 9), "log": (10, 10, 9), "exp": (10, 10, 5)},
    }),
    "II": _per_column(("C1", "C2", "U1"), {
        "fc": {"L": (10, 0, 10), "M": (10, 0, 10), "S": (4, 0, 0)},
        "dfdt": {"L": (10, 10, 10), "M": (10, 10, 10), "S": (4, 0, 0)},
        "cci": {"L": (10, 10, 10), "M": (10, 10, 10), "S": (10, 10, 0)},
    }),
}  # fmt: skip


def _text(v: float | None) -> str:
    return "-" if v is None else f"{v:g}"


def _pct(values: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 1) if values else None


def summarize(settings: list[Setting], results: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per setting and detector: strict and lenient successes, delays, false events; the F_c sweep."""
    cells = []
    sweep_total = {f"{fc:g}": 0 for fc in FC_SWEEP_N}
    for s in settings:
        rs = results[s.key]
        for r in rs:
            for fc, ok in r["fc_sweep_strict"].items():
                sweep_total[fc] += int(ok)
        for d in ORDER:
            strict_ok = [r for r in rs if r["detectors"][d]["strict"]["success"]]
            delays = [r["detectors"][d]["strict"]["delay_ms"] for r in strict_ok]
            cells.append(
                {
                    "table": s.table, "row": s.row, "column": s.column, "detector": d,
                    "trials": len(rs),
                    "strict": len(strict_ok),
                    "lenient": sum(r["detectors"][d]["lenient"]["success"] for r in rs),
                    "delay_median_ms": _pct(delays, 50),
                    "delay_p95_ms": _pct(delays, 95),
                    "false_events_per_trial": round(
                        sum(r["detectors"][d]["strict"]["false_events"] for r in rs) / max(len(rs), 1), 2
                    ),
                    "paper": PAPER.get(s.table, {}).get(d, {}).get(s.row, {}).get(s.column),
                }
            )  # fmt: skip
    best = max(sweep_total, key=lambda k: (sweep_total[k], -float(k)))
    best_cells = {s.key: sum(int(r["fc_sweep_strict"][best]) for r in results[s.key]) for s in settings}
    return {
        "cells": cells,
        "fc_sweep_total": sweep_total,
        "best_fc_n": float(best),
        "best_fc_cells": best_cells,
    }


CSV_FIELDS = (
    "table", "row", "column", "detector", "trials", "strict", "lenient",
    "delay_median_ms", "delay_p95_ms", "false_events_per_trial", "paper",
)  # fmt: skip


def to_csv(summary: dict[str, Any]) -> str:
    out = io.StringIO()
    out.write(",".join(CSV_FIELDS) + "\n")
    for c in summary["cells"]:
        out.write(",".join("" if c[f] is None else str(c[f]) for f in CSV_FIELDS) + "\n")
    return out.getvalue()


def _grid(summary: dict[str, Any], table: str, rows: list[str], cols: list[str], field: str) -> list[str]:
    """A Markdown table in the paper's layout: one row per row label, detector blocks of columns."""
    by = {(c["row"], c["column"], c["detector"]): c for c in summary["cells"] if c["table"] == table}
    head = "| | " + " | ".join(f"{LABEL[d]} {col}" for d in ORDER for col in cols) + " |"
    lines = [head, "|---" * (1 + len(ORDER) * len(cols)) + "|"]
    for row in rows:
        cells = []
        for d in ORDER:
            for col in cols:
                c = by.get((row, col, d))
                if c is None:
                    cells.append("")
                    continue
                paper = f" ({c['paper']})" if c["paper"] is not None and field == "strict" else ""
                cells.append(f"{c[field]}/{c['trials']}{paper}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines


def to_markdown(summary: dict[str, Any], table: str, rules: dict[str, str], header: dict[str, Any]) -> str:
    rows = list(dict.fromkeys(c["row"] for c in summary["cells"] if c["table"] == table))
    cols = list(dict.fromkeys(c["column"] for c in summary["cells"] if c["table"] == table))
    lines = [f"# Table {table}", ""]
    lines += [f"- {k}: {v}" for k, v in header.items()]
    lines += [f"- strict rule: {rules['strict']}", f"- lenient rule: {rules['lenient']}", ""]
    lines += ["## Successes, strict rule (the paper's count out of 10 in brackets)", ""]
    lines += _grid(summary, table, rows, cols, "strict")
    lines += ["", "## Successes, lenient rule", ""]
    lines += _grid(summary, table, rows, cols, "lenient")
    lines += ["", "## Delay of the strict successes after the true force peak, median / p95 [ms]", ""]
    by = [c for c in summary["cells"] if c["table"] == table]
    lines += ["| setting | " + " | ".join(LABEL[d] for d in ORDER) + " |", "|---" * (1 + len(ORDER)) + "|"]
    for row in rows:
        for col in cols:
            vals = []
            for d in ORDER:
                c = next(x for x in by if x["row"] == row and x["column"] == col and x["detector"] == d)
                med, p95 = (_text(c[k]) for k in ("delay_median_ms", "delay_p95_ms"))
                vals.append(f"{med} / {p95}, {c['false_events_per_trial']} false")
            lines.append(f"| {row} {col} | " + " | ".join(vals) + " |")
    totals = {d: sum(c["strict"] for c in by if c["detector"] == d) for d in ORDER}
    n = sum(c["trials"] for c in by if c["detector"] == "cci")
    lines += ["", "## Success rate, strict", ""]
    lines += ["| " + " | ".join(LABEL[d] for d in ORDER) + " |", "|---" * len(ORDER) + "|"]
    lines += ["| " + " | ".join(f"{totals[d] / max(n, 1):.2f}" for d in ORDER) + " |", ""]
    return "\n".join(lines)


def plot_table(summary: dict[str, Any], table: str, path_png: Any) -> None:
    """Strict successes per cell and detector as grouped bars, the paper's counts as black ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = [c for c in summary["cells"] if c["table"] == table]
    keys = list(dict.fromkeys((c["row"], c["column"]) for c in by))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(keys)), 3.8), dpi=110)
    width = 0.8 / len(ORDER)
    for j, d in enumerate(ORDER):
        xs, ys, ps = [], [], []
        for i, (row, col) in enumerate(keys):
            c = next(x for x in by if x["row"] == row and x["column"] == col and x["detector"] == d)
            xs.append(i + (j - (len(ORDER) - 1) / 2) * width)
            ys.append(c["strict"] / max(c["trials"], 1))
            ps.append(None if c["paper"] is None else c["paper"] / 10)
        ax.bar(xs, ys, width, label=LABEL[d])
        px = [x for x, p in zip(xs, ps, strict=True) if p is not None]
        py = [p for p in ps if p is not None]
        ax.scatter(px, py, marker="_", s=120, color="black", zorder=3, label="paper" if j == 0 else None)
    ax.set_xticks(range(len(keys)), [f"{r}\n{c}" for r, c in keys], fontsize=8)
    ax.set_ylabel("strict success rate")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"Table {table}: contact-change detection")
    ax.legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.22), frameon=False)
    fig.tight_layout()
    fig.savefig(path_png, format="png", metadata={"Software": None})
    plt.close(fig)


__all__ = ["DETECTORS", "summarize", "to_csv", "to_markdown", "plot_table"]
