"""Scoring a transferred path against the patient's ground truth.

Waypoints are matched by id. The error is the Euclidean distance to the true waypoint; the
window is checked again, now against the true cartilage and sternum surface: each waypoint is
truly in the window, outside it, or unknown (a clear beam with no bone on one side in reach,
as when a registration lands far off the patient). ``in_window_rate`` counts only the first;
the flags are scored on whether they caught every waypoint that is not truly in the window.
``truth_in_window_rate`` checks the true waypoints themselves, each with its own beam and
aperture: the share a perfect registration would reach, since the planning rule does not put
every true waypoint of every anatomy in its window; ``in_window_where_truth_is_rate`` is the
share in the window of the waypoints whose true place is.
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
            status = win.status
            row.update(
                window=status,
                in_window={"in": True, "outside": False}.get(status),
                shadow=win.shadow,
                clearance_mm=clear,
            )
        rows.append(row)
    errors = np.array([r["error_mm"] for r in rows])
    out: dict[str, Any] = {
        "path_error_mm": {**_stats(errors), "per_waypoint": errors.round(4).tolist()},
        "waypoints": rows,
        "unmatched": sorted({w.id for w in path.waypoints} - set(true)),
        "missing": sorted(set(true) - {w.id for w in path.waypoints}),
    }
    judged = [r for r in rows if "window" in r]
    if judged:
        status = [r["window"] for r in judged]
        out["in_window_rate"] = status.count("in") / len(judged)
        out["outside_window"] = status.count("outside")
        out["unknown_window"] = status.count("unknown")
        off = [r for r in judged if r["window"] != "in"]  # what a flag must catch
        out["outside_flagged"] = sum(r["safe"] is False for r in off if r["window"] == "outside")
        out["unknown_flagged"] = sum(r["safe"] is False for r in off if r["window"] == "unknown")
        out["false_alarms"] = sum(r["safe"] is False for r in judged if r["window"] == "in")
        own = [true[r["id"]] for r in judged]
        if all(w.direction is not None and "aperture" in w.attrs for w in own):
            for r, w in zip(judged, own, strict=True):
                aperture = np.asarray(w.attrs["aperture"])
                r["truth_window"] = check(tree, w.position, w.direction, aperture, probe).status
            truly = [r for r in judged if r["truth_window"] == "in"]
            out["truth_in_window_rate"] = len(truly) / len(judged)
            out["in_window_where_truth_is_rate"] = (
                sum(r["window"] == "in" for r in truly) / len(truly) if truly else None
            )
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
