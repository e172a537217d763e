"""Scoring a transferred path against the patient's ground truth.

Waypoints are matched by id. The error is the Euclidean distance to the true waypoint; the
window is checked again, now against the true cartilage and sternum surface, which gives
``in_window_rate`` and whether the transfer's own safety flags caught every waypoint that is
truly off the window.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ribpath.geometry import nearest_distances
from ribpath.scene import Path

from .window import Probe, check


def _stats(values: np.ndarray) -> dict[str, float]:
    return {
        "mean": float(values.mean()),
        "sd": float(values.std()),
        "max": float(values.max()),
    }


def score_path(path: Path, truth: Path, surface: np.ndarray | None, probe: Probe) -> dict:
    """Per-waypoint errors, in-window truth and flag agreement."""
    true = truth.by_id()
    matched = [w for w in path.waypoints if w.id in true]
    if not matched:
        raise ValueError(
            f"no waypoint id of the path ({', '.join(w.id for w in path.waypoints[:4])}...) is "
            "in gt_waypoints"
        )
    tree = cKDTree(surface) if surface is not None else None
    rows = []
    for w in matched:
        row: dict[str, Any] = {
            "id": w.id,
            "error_mm": float(np.linalg.norm(w.position - true[w.id].position)),
            "safe": w.safe,
        }
        if tree is not None and w.direction is not None and "aperture" in w.attrs:
            win = check(tree, w.position, w.direction, np.asarray(w.attrs["aperture"]), probe)
            clear = win.clearance_mm if np.isfinite(win.clearance_mm) else None
            row.update(in_window=win.in_window, shadow=win.shadow, clearance_mm=clear)
        rows.append(row)
    errors = np.array([r["error_mm"] for r in rows])
    out: dict[str, Any] = {
        "path_error_mm": {**_stats(errors), "per_waypoint": errors.round(4).tolist()},
        "waypoints": rows,
        "unmatched": sorted({w.id for w in path.waypoints} - set(true)),
        "missing": sorted(set(true) - {w.id for w in path.waypoints}),
    }
    judged = [r for r in rows if "in_window" in r]
    if judged:
        out["in_window_rate"] = float(np.mean([r["in_window"] for r in judged]))
        outside = [r for r in judged if not r["in_window"]]
        out["outside_window"] = len(outside)
        out["outside_flagged"] = sum(r["safe"] is False for r in outside)
        out["false_alarms"] = sum(r["safe"] is False for r in judged if r["in_window"])
    return out


def score_surface(
    moved: np.ndarray | None,
    surface: np.ndarray | None,
    dense_moved: np.ndarray | None,
) -> dict:
    """Chamfer/Hausdorff of the registered cloud to the true surface, and the error over the
    phantom's dense correspondences (row i of both true surfaces is one anatomical point)."""
    out: dict[str, Any] = {}
    if moved is not None and surface is not None:
        to_truth = nearest_distances(moved, surface)
        out["to_surface_mm"] = {
            "mean": float(to_truth.mean()),
            "p95": float(np.percentile(to_truth, 95)),
            "hausdorff": float(max(to_truth.max(), nearest_distances(surface, moved).max())),
        }
    if dense_moved is not None and surface is not None and len(dense_moved) == len(surface):
        out["surface_error_mm"] = _stats(np.linalg.norm(dense_moved - surface, axis=1))
    return out
