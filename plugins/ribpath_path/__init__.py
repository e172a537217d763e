"""Intercostal path: planning (``path.intercostal``), transfer with the acoustic-window check
(``transfer.local-rigid``) and scoring against ground truth (``evaluation.ground-truth``).

Planning follows the paper's protocol on the labelled template cloud; transfer its 20 mm sphere
method (section IV-C), each waypoint then centred across its space on the patient's cloud; every
transferred waypoint is checked against that cloud (both bounding cartilages observed, probe
footprint between the bones) and marked unsafe when it fails.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

import math
from typing import Any

from ribpath import Method, hookimpl

from .params import EvaluationParams, PlanParams, TransferParams


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="path.intercostal",
            stage="path_planning",
            params=PlanParams,
            run="ribpath_path.method:run_plan",
            summary="k-means centroids of neighbouring cartilages -> 18 intercostal waypoints",
        ),
        Method(
            id="transfer.local-rigid",
            stage="path_transfer",
            params=TransferParams,
            run="ribpath_path.method:run_transfer",
            summary="20 mm sphere local rigid fits, refined on P_us; support and window checks",
        ),
        Method(
            id="evaluation.ground-truth",
            stage="evaluation",
            params=EvaluationParams,
            run="ribpath_path.method:run_evaluation",
            summary="path error, in-window rate and surface error against the phantom's truth",
        ),
    ]


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """Transferred waypoints with their checks; the per-waypoint errors when scored."""
    if "patient_waypoints" not in scene:
        return []
    from ribpath import ReportSection

    from .figures import errors_png

    path = scene.get("patient_waypoints").data
    table = scene.get("evaluation").data if "evaluation" in scene else {}
    scored = {r["id"]: r for r in table.get("waypoints", [])}
    rows = []
    for w in path.waypoints:
        a, s = w.attrs, scored.get(w.id, {})
        rows.append(
            {
                "waypoint": w.id,
                "safe": {True: "yes", False: "NO", None: "not checked"}[w.safe],
                "flags": ", ".join(a.get("flags", [])) or "-",
                "points": a.get("points", ""),
                "fit RMS (mm)": a.get("fit_rms_mm", ""),
                "refined (mm)": round(math.hypot(*a["shift_mm"]), 2) if "shift_mm" in a else "-",
                "support": a.get("support", ""),
                "shadow": a.get("shadow", ""),
                "error (mm)": round(s["error_mm"], 2) if "error_mm" in s else "",
                "truly in window": {"in": "yes", "outside": "no", "unknown": "unknown"}.get(
                    s.get("window"), ""
                ),
            }
        )
    sections = [
        ReportSection(
            title="Path transfer (transfer.local-rigid)",
            text="Each waypoint moved by the rigid fit of its 20 mm sphere of template points, "
            "then 'refined' that far across its space to where P_us shows its two cartilages; "
            "'support' is the smaller share of the two bounding cartilages' moved points that "
            "P_us observes; 'shadow' the share of the 38.4 mm aperture that meets P_us bone.",
            table=rows,
        )
    ]
    if scored:
        err = table["path_error_mm"]
        text = f"Path error {err['mean']:.2f} ± {err['sd']:.2f} mm (max {err['max']:.2f})"
        if "in_window_rate" in table:
            text += f"; in window {table['in_window_rate']:.0%}"
            if "truth_in_window_rate" in table:
                text += f" (the true waypoints themselves {table['truth_in_window_rate']:.0%})"
            text += f"; truly outside {table['outside_window']}, flagged {table['outside_flagged']}"
            if table.get("unknown_window"):
                text += (
                    f"; unknown (no bone in reach) {table['unknown_window']}, "
                    f"flagged {table['unknown_flagged']}"
                )
        if "surface_error_mm" in table:
            text += f"; dense surface error {table['surface_error_mm']['mean']:.2f} mm"
        sections.append(
            ReportSection(
                title="Evaluation against ground truth (evaluation.ground-truth)",
                text=text + ".",
                figures=[errors_png(list(scored.values()))],
            )
        )
    return sections
