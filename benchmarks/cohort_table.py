"""A cohort's JSON (``ribpath benchmark ... --json cohort.json``) as the Markdown table of
docs/benchmarks.md: one row per method and mask kind, best mean first.

    python benchmarks/cohort_table.py cohort.json

"pairs > 4 mm" counts pairs whose mean is above 4 mm; "in window" is the share of transferred
waypoints truly in the window, "true waypoints in window" that of the true waypoints themselves
(what a perfect registration would reach) and "in window where the truth is" the first share
over the waypoints whose true place is in the window (a dash: JSON made before these keys);
"false alarms" counts truly-in waypoints flagged unsafe, of the "truly in" printed under the
table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ribpath_cohort.benchmark import WINDOW_RATES

MASKS = {"usseg.ground-truth": "true", "usseg.cusnet": "CUS-Net"}


def _share(rate: float | None) -> str:
    """A rate as a percentage; a dash where the JSON has none (made before the key existed)."""
    return "-" if rate is None else f"{100 * rate:.1f}%"


def rows(cohort: dict) -> list[str]:
    """The table's lines, header first, then what each row's false alarms are out of."""
    out = [
        "| method | masks | mean (mm) | SD | max | pairs > 4 mm | in window "
        "| true waypoints in window | in window where the truth is "
        "| truly outside / flagged | unknown / flagged | false alarms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    truly_in = []
    for r in sorted(cohort["methods"].values(), key=lambda r: r["mean_mm"]):
        name = "alignment only" if r["method"] == "alignment-only" else f"`{r['method']}`"
        masks = MASKS.get(r["segmentation"], r["segmentation"])
        pairs = r["pairs"]
        over = sum(p["mean_mm"] > 4 for p in pairs)
        alarms = sum(p["false_alarms"] for p in pairs)
        waypoints = sum(len(p["per_waypoint_mm"]) for p in pairs)
        inside = waypoints - r["outside_window"] - r["unknown_window"]
        truly_in.append(f"{name} ({masks}): {alarms} of {inside} truly in")
        window = " | ".join(_share(r.get(k)) for k in WINDOW_RATES)
        out.append(
            f"| {name} | {masks} | {r['mean_mm']:.2f} | {r['sd_mm']:.2f} | {r['max_mm']:.2f} "
            f"| {over} / {len(pairs)} | {window} "
            f"| {r['outside_window']} / {r['outside_flagged']} "
            f"| {r['unknown_window']} / {r['unknown_flagged']} | {alarms} |"
        )
    return [*out, "", *truly_in]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cohort", type=Path, help="the JSON of ribpath benchmark --json")
    print("\n".join(rows(json.loads(ap.parse_args().cohort.read_text()))))


if __name__ == "__main__":
    main()
