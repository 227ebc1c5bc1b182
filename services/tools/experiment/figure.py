"""Fig. 5 as the paper draws it: one insertion's contact force, rho_c and df_c/dt with their bands."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from services.tools.experiment.trials import COLUMNS, INSERTION

RHO_C_LIMIT = 8.0  # the rho_c panel's y range, +- [-]
TRUE_EVENTS = (("force_peak_s", "true peak", "tab:red"), ("pocket_s", "pocket entry", "tab:purple"),
               ("rear_wall_s", "rear wall", "tab:brown"))  # fmt: skip


def plot_fig5(result: dict[str, Any], columns: np.ndarray, z: float, f_c_n: float, path: Path) -> None:
    """Write the figure of one trial (its result and its per-tick columns) as PNG to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = {n: columns[:, i].astype(float) for i, n in enumerate(COLUMNS)}
    ins = col["phase"] == INSERTION
    t0 = result["insertion_start_s"]
    truth = result["truth"]
    end = (truth.get("rear_wall_s") or truth.get("pocket_s") or 0.8) + 0.4
    m = ins & (col["t_s"] - t0 <= end)
    t_ms = (col["t_s"][m] - t0) * 1e3
    f_push, f_c = col["f_push_n"][m], col["f_c"][m]
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), dpi=110, sharex="col")
    (a1, b1), (a2, b2) = ax

    def f_push_at(ms: float) -> float:
        return float(np.interp(ms, t_ms, f_push))

    a1.plot(f_push, f_c, color="tab:purple", label="f_c (measured, smoothed)")
    a1.plot(f_push, col["f_true_n"][m], color="0.6", lw=0.8, label="f_c (true)")
    a1.set_ylabel("f_c [N]")
    b1.plot(t_ms, f_c, color="tab:purple", label="f_c (measured, smoothed)")
    b1.plot(t_ms, f_push, color="tab:green", label="f_push")
    b1.axhline(f_c_n, color="0.3", ls=":", label=f"F_c = {f_c_n:g} N")
    b1.set_ylabel("force [N]")
    valid = col["rho_c_valid"][m] > 0.5
    rho = np.where(valid, col["rho_c"][m], np.nan)
    mu, sg = col["cci_mu"][m], col["cci_sigma"][m]
    a2.plot(f_push, rho, color="tab:blue", lw=0.8, label="rho_c")
    a2.fill_between(f_push, mu - z * sg, mu + z * sg, color="tab:blue", alpha=0.15, label="mu +- Z sigma")
    a2.set_ylabel("rho_c")
    a2.set_xlabel("f_push [N]")
    # The band's scale, not the drop's: at the snap rho_c falls to tens below zero.
    a2.set_ylim(max(-RHO_C_LIMIT, np.nanmin(np.r_[mu - z * sg, -1.0]) - 1.0), RHO_C_LIMIT)
    dmu, dsg = col["dfdt_mu"][m], col["dfdt_sigma"][m]
    b2.plot(t_ms, col["dfdt"][m], color="tab:orange", lw=0.8, label="df_c/dt")
    b2.fill_between(t_ms, dmu - z * dsg, dmu + z * dsg, color="tab:orange", alpha=0.15, label="mu +- Z sigma")
    b2.set_ylabel("df_c/dt [N/s]")
    b2.set_xlabel("t after insertion start [ms]")
    dets = result["detectors"]
    for name, axes, to_x in (("cci", (a1, a2), f_push_at), ("dfdt", (b1, b2), lambda ms: ms)):
        for t_s, state in dets[name]["events"]:
            for a in axes:
                a.axvline(to_x(t_s * 1e3), color="k", ls="--" if state == 0 else "-.", lw=1.0)
    for key, label, color in TRUE_EVENTS:
        t = truth.get(key)
        if t is None:
            continue
        for a, to_x in ((a1, f_push_at), (a2, f_push_at), (b1, lambda ms: ms), (b2, lambda ms: ms)):
            a.axvline(to_x(t * 1e3), color=color, lw=0.8, alpha=0.7, label=label if a in (a1, b1) else None)
    for a in (a1, b1, a2, b2):
        a.legend(fontsize=6, loc="best")
    s = result["setting"]
    fig.suptitle(
        f"Fig. 5: {s['profile']} push, pose {s['pose']}, clip {s['clip']}, cable {s['cable']} (trial "
        f"{result['trial']}); dashed: detachment, dash-dotted: re-establishment",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
