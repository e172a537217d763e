"""The benchmark report: method table, Table III matrices, the Fig. 7 box plot."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ribpath.render.report import ReportSection
from ribpath.render.views import fig_png


def box_plot(summary: dict[str, Any]) -> bytes:
    """Per-waypoint errors of every method over all pairs (the paper's Fig. 7)."""
    names = summary["ranking"]
    data = [
        np.concatenate([p["per_waypoint_mm"] for p in summary["methods"][k]["pairs"]])
        for k in names
    ]
    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(names)), 3.6), dpi=100)
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), [k.replace("registration.", "") for k in names])
    ax.set_ylabel("waypoint error (mm)")
    n = len(summary["templates"]) * len(summary["patients"])
    ax.set_title(f"{n} pairs x 18 waypoints, best first", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig_png(fig)


def sections(summary: dict[str, Any]) -> list[ReportSection]:
    rows = []
    for k in summary["ranking"]:
        m = summary["methods"][k]
        rows.append(
            {
                "method": k,
                "mean (mm)": round(m["mean_mm"], 2),
                "SD": round(m["sd_mm"], 2),
                "median": round(m["median_mm"], 2),
                "max": round(m["max_mm"], 2),
                "in window": "" if m["in_window_rate"] is None else f"{m['in_window_rate']:.1%}",
                "outside / flagged": f"{m['outside_window']} / {m['outside_flagged']}",
                "seconds": round(m["seconds_mean"], 2),
            }
        )
    out = [
        ReportSection(
            "Methods, best first",
            f"Templates {summary['templates']}, patients {summary['patients']}, segmentation "
            f"{', '.join(summary['segmentations'])}. Error: Euclidean distance of each "
            "transferred waypoint to the patient's true one.",
            rows,
            [box_plot(summary)],
        )
    ]
    for k in summary["ranking"]:
        table = summary["methods"][k]["table"]
        out.append(
            ReportSection(
                f"Table III: {k}",
                "mean (SD) waypoint error in mm, per template (rows) and patient",
                [{"template": t, **cells} for t, cells in table.items()],
            )
        )
    stages = [
        {"stage": st, **{k: round(v, 4) for k, v in ms.items()}}
        for st, ms in summary["stages"].items()
    ]
    if stages:
        out.append(ReportSection("Preparation metrics (means)", "", stages))
    return out
