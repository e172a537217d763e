"""The code behind ribpath_reg_keypoint_graph's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.interpolate import RBFInterpolator

from ribpath import DataError
from ribpath.branches import observed_branches
from ribpath.geometry import check_cloud, field_bounds
from ribpath.scene import DisplacementFieldTransform, LinearTransform, point_labels
from ribpath_reg_keypoint_graph import KeypointParams

from .keypoints import axis_of, skeleton


def run_keypoint_graph(inputs: Mapping[str, Any], p: KeypointParams) -> dict[str, Any]:
    """Pair skeleton keypoints branch by branch and warp the template through them."""
    moving_poly, fixed_poly = inputs["moving"], inputs["fixed"]
    moving = np.asarray(moving_poly.points, float)
    fixed = np.asarray(fixed_poly.points, float)
    check_cloud(moving, "moving", 20)
    check_cloud(fixed, "fixed", 20)
    (m_labels, m_names), (f_labels, f_names) = point_labels(moving_poly), point_labels(fixed_poly)
    for name, labels in (("moving", m_labels), ("fixed", f_labels)):
        if labels is None:
            raise DataError(f"{name}: the keypoint graph needs a labelled cloud")
    initial = inputs.get("initial") or LinearTransform.identity()
    aligned = initial.apply(moving)
    midline = aligned.mean(axis=0)
    template = {
        n: aligned[m_labels == v]
        for v, n in m_names.items()
        if n[1:].isdigit() and (m_labels == v).sum() >= 10
    }
    paired = observed_branches(template, fixed, f_labels, f_names, p)
    src, dst, used, missed = [], [], {}, []
    for name, pts in template.items():
        if name not in paired:
            missed.append(name)
            continue
        axis = axis_of(pts, midline)
        a = skeleton(pts, axis, p.spacing_mm)
        b = skeleton(fixed[paired[name]], axis, p.spacing_mm)
        k = min(len(a), len(b))
        both = ~np.isnan(a[:k]).any(axis=1) & ~np.isnan(b[:k]).any(axis=1)
        if not both.any():
            missed.append(name)
            continue
        src.append(a[:k][both])
        dst.append(b[:k][both])
        used[name] = int(both.sum())
    if sum(used.values()) < 4:
        raise DataError(
            f"fixed: only {sum(used.values())} keypoint pairs (branches matched: "
            f"{', '.join(used) or 'none'}); the alignment may have failed"
        )
    src_k, dst_k = np.concatenate(src), np.concatenate(dst)
    spline = RBFInterpolator(
        src_k, dst_k - src_k, kernel="thin_plate_spline", smoothing=p.smoothing, degree=1
    )

    def warp(q: np.ndarray) -> np.ndarray:
        a = initial.apply(np.asarray(q, float))
        return a + spline(a)

    moved = warp(moving)
    transform = DisplacementFieldTransform.from_function(
        warp,
        *field_bounds(moving),
        p.grid_mm,
        native={"source_keypoints": src_k, "target_keypoints": dst_k},
    )
    out_poly = moving_poly.copy()
    out_poly.points = moved
    fit = np.linalg.norm(src_k + spline(src_k) - dst_k, axis=1)
    return {
        "transform": transform,
        "moved": out_poly,
        "diagnostics": {
            "keypoints": len(src_k),
            "branches": used,
            "unsupported_branches": sorted(missed),
            "keypoint_residual_mm": float(fit.mean()),
        },
    }
