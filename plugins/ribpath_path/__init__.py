"""Intercostal path: planning (``path.intercostal``), transfer with the acoustic-window check
(``transfer.local-rigid``) and scoring against ground truth (``evaluation.ground-truth``).

Planning follows the paper's protocol on the labelled template cloud; transfer its 20 mm sphere
method (section IV-C); every transferred waypoint is checked against the patient's cloud (both
bounding cartilages observed, probe footprint between the bones) and marked unsafe when it fails.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ribpath import DataError, Method, hookimpl
from ribpath.scene import label_names

from .evaluate import score_path, score_surface
from .params import EvaluationParams, PlanParams, TransferParams
from .plan import plan
from .transfer import transfer
from .window import Probe


def _labels(poly: Any) -> tuple[np.ndarray | None, dict[int, str]]:
    if "label" in poly.point_data and "label_names" in poly.field_data:
        return np.asarray(poly.point_data["label"]), label_names(poly)
    return None, {}


def run_plan(inputs: Mapping[str, Any], p: PlanParams) -> dict[str, Any]:
    """Plan the waypoints on P_ct; score them against the template's truth when present."""
    cloud = inputs["cartilage_points"]
    labels, names = _labels(cloud)
    if labels is None:
        raise DataError("cartilage_points carries no 'label' array: planning needs L2..R5")
    try:
        path = plan(
            np.asarray(cloud.points),
            labels,
            names,
            p.spaces,
            np.array(p.posterior),
            p.seed,
            p.waypoints,
        )
    except ValueError as exc:
        raise DataError(str(exc)) from None
    out: dict[str, Any] = {"waypoints": path}
    truth = inputs.get("gt_waypoints")
    if truth is not None:
        scored = score_path(path, truth, None, Probe())["path_error_mm"]
        out["metrics"] = {
            "planning_error_mean_mm": scored["mean"],
            "planning_error_max_mm": scored["max"],
        }
    return out


def run_transfer(inputs: Mapping[str, Any], p: TransferParams) -> dict[str, Any]:
    """Carry the template waypoints to the patient and check each one."""
    cloud = inputs["moving"]
    template = np.asarray(cloud.points, float)
    moved = np.asarray(inputs["transform"].apply(template), float)
    if moved.shape != template.shape or not np.all(np.isfinite(moved)):
        raise DataError("the transform gave no finite position for every template point")
    labels, names = _labels(cloud)
    fixed = inputs.get("fixed")
    patient = cartilage = None
    if fixed is not None:
        patient = np.asarray(fixed.points, float)
        fixed_labels, fixed_names = _labels(fixed)
        sternum = [v for v, n in fixed_names.items() if n == "sternum"]
        cartilage = patient if fixed_labels is None else patient[~np.isin(fixed_labels, sternum)]
    path = transfer(inputs["waypoints"], template, moved, labels, names, patient, cartilage, p)
    flags: dict[str, int] = {}
    for w in path.waypoints:
        for f in w.attrs["flags"]:
            flags[f] = flags.get(f, 0) + 1
    unsafe = [w.id for w in path.waypoints if w.safe is False]
    fits = [w.attrs["fit_rms_mm"] for w in path.waypoints if w.attrs["fit_rms_mm"] is not None]
    return {
        "waypoints": path,
        "metrics": {
            "unsafe": len(unsafe),
            "checked": sum(w.safe is not None for w in path.waypoints),
            "fit_rms_mean_mm": float(np.mean(fits)) if fits else float("nan"),
        },
        "diagnostics": {"flags": flags, "unsafe_ids": unsafe},
    }


def run_evaluation(inputs: Mapping[str, Any], p: EvaluationParams) -> dict[str, Any]:
    """Score the patient waypoints (and the registered cloud) against the ground truth."""
    truth = inputs.get("gt_waypoints")
    if truth is None:
        return {"table": {"note": "no ground truth in the scene"}}
    surface = inputs.get("gt_surface")
    surf = np.asarray(surface.points, float) if surface is not None else None
    try:
        table = score_path(inputs["waypoints"], truth, surf, p.probe())
    except ValueError as exc:
        raise DataError(str(exc)) from None
    moved = inputs.get("moved")
    dense = None
    if inputs.get("transform") is not None and inputs.get("template_gt_surface") is not None:
        dense = inputs["transform"].apply(np.asarray(inputs["template_gt_surface"].points, float))
    table.update(
        score_surface(np.asarray(moved.points, float) if moved is not None else None, surf, dense)
    )
    err = table["path_error_mm"]
    metrics = {"path_error_mean_mm": err["mean"], "path_error_max_mm": err["max"]}
    if "in_window_rate" in table:
        metrics["in_window_rate"] = table["in_window_rate"]
    if "surface_error_mm" in table:
        metrics["surface_error_mean_mm"] = table["surface_error_mm"]["mean"]
    return {"table": table, "metrics": metrics}


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="path.intercostal",
            stage="path_planning",
            params=PlanParams,
            run=run_plan,
            summary="k-means centroids of neighbouring cartilages -> 18 intercostal waypoints",
        ),
        Method(
            id="transfer.local-rigid",
            stage="path_transfer",
            params=TransferParams,
            run=run_transfer,
            summary="20 mm sphere local rigid fits; support and acoustic-window checks",
        ),
        Method(
            id="evaluation.ground-truth",
            stage="evaluation",
            params=EvaluationParams,
            run=run_evaluation,
            summary="path error, in-window rate and surface error against the phantom's truth",
        ),
    ]


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """Transferred waypoints with their checks; the per-waypoint errors when scored."""
    if "patient_waypoints" not in scene:
        return []
    from ribpath.render.report import ReportSection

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
            text="Each waypoint moved by the rigid fit of its 20 mm sphere of template points; "
            "'support' is the smaller share of the two bounding cartilages' moved points that "
            "P_us observes; 'shadow' the share of the 38.4 mm aperture that meets P_us bone.",
            table=rows,
        )
    ]
    if scored:
        err = table["path_error_mm"]
        text = f"Path error {err['mean']:.2f} ± {err['sd']:.2f} mm (max {err['max']:.2f})"
        if "in_window_rate" in table:
            text += (
                f"; in window {table['in_window_rate']:.0%}; truly outside "
                f"{table['outside_window']}, flagged {table['outside_flagged']}"
            )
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
