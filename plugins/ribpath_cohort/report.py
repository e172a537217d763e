"""The benchmark report: method table, Table III matrices, the Fig. 7 box plot."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ribpath.hookspecs import ReportSection
from ribpath.render.views import fig_png


def box_plot(summary: dict[str, Any]) -> bytes:
    """Per-waypoint errors of every method over all pairs (the paper's Fig. 7): one group per
    method, best first, one box per segmentation."""
    entries = [summary["methods"][k] for k in summary["ranking"]]
    order = list(dict.fromkeys(e["method"] for e in entries))
    segs = summary["segmentations"]
    width = 0.8 / len(segs)
    colours = ["#4c72b0", "#dd8452", "#55a868", "#c44e52"]
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(order)), 3.8), dpi=100)
    for j, seg in enumerate(segs):
        data, where = [], []
        for i, method in enumerate(order):
            for e in entries:
                if e["method"] == method and e["segmentation"] == seg:
                    data.append(np.concatenate([p["per_waypoint_mm"] for p in e["pairs"]]))
                    where.append(i + (j - (len(segs) - 1) / 2) * width)
        parts = ax.boxplot(
            data,
            positions=where,
            widths=0.9 * width,
            patch_artist=True,
            flierprops={"markersize": 3},
        )
        for box in parts["boxes"]:
            box.set_facecolor(colours[j % len(colours)])
        ax.plot([], [], "s", color=colours[j % len(colours)], label=seg)
    # two-word names on two lines: six methods' labels side by side would run together
    names = [m.replace("registration.", "").replace("-", "-\n", 1) for m in order]
    ax.set_xticks(range(len(order)), names, fontsize=9)
    ax.set_ylabel("waypoint error (mm)")
    n = len(summary["templates"]) * len(summary["patients"])
    ax.set_title(f"{n} pairs x 18 waypoints, best first", fontsize=9)
    if len(segs) > 1:
        ax.legend(fontsize=8, title="segmentation", title_fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig_png(fig)


def _share(rate: float | None) -> str:
    """A rate as a percentage; empty where the cohort has none."""
    return "" if rate is None else f"{rate:.1%}"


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
                "in window": _share(m["in_window_rate"]),
                "true waypoints in window": _share(m.get("truth_in_window_rate")),
                "in window where the truth is": _share(m.get("in_window_where_truth_is_rate")),
                "outside / flagged": f"{m['outside_window']} / {m['outside_flagged']}",
                "unknown / flagged": f"{m.get('unknown_window', 0)} / "
                f"{m.get('unknown_flagged', 0)}",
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
    failed = [
        {k: r[k] for k in ("method", "segmentation", "template", "patient", "error")}
        for m in summary["methods"].values()
        for r in m["failed"]
    ]
    if failed:
        out.append(ReportSection("Failed pairs", "each with the failing plugin's message", failed))
    stages = [
        {"stage": st, **{k: round(v, 4) for k, v in ms.items()}}
        for st, ms in summary["stages"].items()
    ]
    if stages:
        out.append(ReportSection("Preparation metrics (means)", "", stages))
    return out
