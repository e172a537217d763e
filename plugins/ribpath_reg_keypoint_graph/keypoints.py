"""Skeleton keypoints of a cartilage branch, paired by index between template and patient.

A branch's skeleton is sampled by slab centroids every ``spacing`` mm along its principal
axis, starting at its sternal (medial) end, which every sweep over the cartilages sees; a
template branch and the patient branch matched to it are sampled along the same axis from
their own medial ends, and keypoints pair by index up to the shorter of the two.
"""

from __future__ import annotations

import numpy as np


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
