"""Skeleton keypoints of cartilage branches and their pairing between template and patient.

A branch's skeleton is sampled by slab centroids every ``spacing`` mm along its principal
axis, starting at its sternal (medial) end, which every sweep over the cartilages sees; a
template branch and the patient branch matched to it are sampled along the same axis from
their own medial ends, and keypoints pair by index up to the shorter of the two.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN


def branches(points: np.ndarray, eps_mm: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of the connected pieces (DBSCAN) of one side's cartilage points."""
    if len(points) < min_points:
        return []
    labels = DBSCAN(eps=eps_mm, min_samples=4).fit_predict(points)
    return [
        np.flatnonzero(labels == k)
        for k in np.unique(labels)
        if k >= 0 and (labels == k).sum() >= min_points
    ]


def axis_of(points: np.ndarray, midline: np.ndarray) -> np.ndarray:
    """Unit principal axis of a branch, pointing away from the body's midline."""
    centre = points.mean(axis=0)
    axis = np.linalg.svd(points - centre, full_matrices=False)[2][0]
    return axis if axis @ (centre - midline) >= 0 else -axis


def skeleton(points: np.ndarray, axis: np.ndarray, spacing: float) -> np.ndarray:
    """Slab centroids every ``spacing`` mm along ``axis`` from the medial end (its first
    percentile, so one stray point does not shift it); NaN rows for slabs under 3 points."""
    s = points @ axis
    s = s - np.percentile(s, 1)
    count = max(1, int(s.max() // spacing) + 1)
    out = np.full((count, 3), np.nan)
    for k in range(count):
        inside = np.abs(s - (k + 0.5) * spacing) <= spacing / 2
        if inside.sum() >= 3:
            out[k] = points[inside].mean(axis=0)
    return out


def match(
    template: dict[str, np.ndarray], pieces: list[np.ndarray], points: np.ndarray, gate_mm: float
) -> dict[str, np.ndarray]:
    """Patient points of each aligned template branch. Each piece goes to the branch its
    points lie nearest to; a piece that partial volume or noise fused across two branches
    (a third or more of its points nearer another) is split between them by nearest branch.
    Points farther than ``gate_mm`` from every branch are left out."""
    names = list(template)
    dist = np.stack([cKDTree(template[n]).query(points)[0] for n in names], axis=1)
    nearest = dist.argmin(axis=1)
    out: dict[str, list[np.ndarray]] = {}
    for piece in pieces:
        votes = np.bincount(nearest[piece], minlength=len(names)) / len(piece)
        for b in np.flatnonzero(votes >= 0.35):
            mine = piece[(nearest[piece] == b) & (dist[piece, b] <= gate_mm)]
            if len(mine):
                out.setdefault(names[b], []).append(mine)
    return {name: np.concatenate(p) for name, p in out.items()}
