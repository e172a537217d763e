"""Figures of the path plugin: per-waypoint errors, coloured by the safety verdict."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ribpath.render.views import fig_png


def errors_png(rows: list[dict]) -> bytes:
    """Bar per waypoint: error (mm); green safe, red flagged unsafe, grey not checked;
    hatched when the waypoint is truly outside the window."""
    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=100)
    colour = {True: "#2a9d2a", False: "#d62728", None: "#999999"}
    for i, r in enumerate(rows):
        ax.bar(
            i,
            r["error_mm"],
            color=colour[r.get("safe")],
            hatch="//" if r.get("in_window") is False else None,
            edgecolor="black",
            linewidth=0.5,
        )
    ax.set_xticks(range(len(rows)), [r["id"] for r in rows], rotation=60, fontsize=8)
    ax.set_ylabel("waypoint error (mm)")
    ax.set_title("green: safe, red: flagged unsafe, hatched: truly outside the window", fontsize=9)
    fig.tight_layout()
    return fig_png(fig)
