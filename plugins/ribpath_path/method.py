"""The code behind ribpath_path's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ribpath import DataError
from ribpath.geometry import nearest_distances
from ribpath.scene import point_labels

from .evaluate import score_path, score_surface
from .params import EvaluationParams, PlanParams, TransferParams
from .plan import plan
from .transfer import transfer
from .window import Probe


def run_plan(inputs: Mapping[str, Any], p: PlanParams) -> dict[str, Any]:
    """Plan the waypoints on P_ct; score them against the template's truth when present."""
    cloud = inputs["cartilage_points"]
    labels, names = point_labels(cloud)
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
    labels, names = point_labels(cloud)
    fixed = inputs.get("fixed")
    patient = cartilage = fixed_labels = cartilage_names = None
    fixed_names: dict[int, str] = {}
    if fixed is not None:
        patient = np.asarray(fixed.points, float)
        fixed_labels, fixed_names = point_labels(fixed)
        sternum = [v for v, n in fixed_names.items() if n == "sternum"]
        cartilage = patient if fixed_labels is None else patient[~np.isin(fixed_labels, sternum)]
        if fixed_labels is not None:
            part = fixed_labels[~np.isin(fixed_labels, sternum)]
            cartilage_names = np.array([fixed_names.get(int(v), "") for v in part], dtype=str)
    path = transfer(
        inputs["waypoints"],
        template,
        moved,
        labels,
        names,
        patient,
        cartilage,
        p,
        inputs["transform"].apply,
        cartilage_names,
    )
    flags: dict[str, int] = {}
    for w in path.waypoints:
        for f in w.attrs["flags"]:
            flags[f] = flags.get(f, 0) + 1
    unsafe = [w.id for w in path.waypoints if w.safe is False]
    fits = [w.attrs["fit_rms_mm"] for w in path.waypoints if w.attrs["fit_rms_mm"] is not None]
    shifts = [np.linalg.norm(w.attrs["shift_mm"]) for w in path.waypoints if "shift_mm" in w.attrs]
    slides = [w.attrs["slide_mm"] for w in path.waypoints if "slide_mm" in w.attrs]
    searches = [abs(w.attrs["search_mm"]) for w in path.waypoints if "search_mm" in w.attrs]
    diagnostics: dict[str, Any] = {"flags": flags, "unsafe_ids": unsafe}
    if patient is not None:
        diagnostics["residual_mm"] = _residuals(moved, patient, fixed_labels, fixed_names)
    return {
        "waypoints": path,
        "metrics": {
            "unsafe": len(unsafe),
            "checked": sum(w.safe is not None for w in path.waypoints),
            "fit_rms_mean_mm": float(np.mean(fits)) if fits else float("nan"),
            "refined": len(shifts),
            "refine_mean_mm": float(np.mean(shifts)) if shifts else 0.0,
            "slid": len(slides),
            "slide_mean_mm": float(np.mean(slides)) if slides else 0.0,
            "searched": len(searches),
            "search_mean_mm": float(np.mean(searches)) if searches else 0.0,
        },
        "diagnostics": diagnostics,
    }


def _residuals(
    moved: np.ndarray, points: np.ndarray, labels: np.ndarray | None, names: dict[int, str]
) -> dict[str, float]:
    """How well the registered template explains the patient's cloud ``points``: the median
    distance (mm) of its points to the moved template, in all and per labelled part (left,
    right, sternum), so a side the registration missed shows."""
    if not len(points):
        return {}
    dist = nearest_distances(points, moved)
    out = {"all": round(float(np.median(dist)), 4)}
    if labels is not None:
        for value, name in sorted(names.items()):
            mine = labels == value
            if mine.any():
                out[name] = round(float(np.median(dist[mine])), 4)
    return out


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
    if "truth_in_window_rate" in table:
        metrics["truth_in_window_rate"] = table["truth_in_window_rate"]
    if "surface_error_mm" in table:
        metrics["surface_error_mean_mm"] = table["surface_error_mm"]["mean"]
    return {"table": table, "metrics": metrics}
