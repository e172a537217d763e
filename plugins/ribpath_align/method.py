"""The code behind ribpath_align's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import open3d as o3d

from ribpath.branches import SIDES
from ribpath.geometry import check_cloud, kabsch, nearest_distances, pca_frame
from ribpath.scene import LinearTransform, label_names
from ribpath_align import AlignParams

reg = o3d.pipelines.registration


def _comparable(poly: Any, branches: tuple[int, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The points both kinds of cloud show, and the centroid of each named part.

    A CT cloud holds the whole sternum, a sweep only the stretch beside the cartilages it
    crossed; so the sternum is cut to the cartilages' cranio-caudal extent (their second
    principal axis) before it weighs on the PCA frame. Branch labels (L2..R5) also count
    towards their side (``left``/``right``), which is all a compounded cloud can name; branches
    numbered outside ``branches`` are left out, unless they are all the cloud has (a template
    of the costal margin alone).
    """
    pts = np.asarray(poly.points, float)
    if "label" not in poly.point_data or "label_names" not in poly.field_data:
        return pts, {}
    labels = np.asarray(poly.point_data["label"])
    names = label_names(poly)
    sternum = np.isin(labels, [v for v, n in names.items() if n == "sternum"])
    other = [v for v, n in names.items() if n[1:].isdigit() and int(n[1:]) not in branches]
    keep = ~np.isin(labels, other)
    if (keep & ~sternum).sum() < 10:  # a partial template (the costal margin only): use all
        keep = np.ones(len(pts), bool)
    if sternum.any() and (~sternum).sum() >= 10:
        _, axes, _ = pca_frame(pts[~sternum])
        along = pts @ axes[1]
        lo, hi = along[~sternum].min(), along[~sternum].max()
        keep &= ~sternum | ((along >= lo) & (along <= hi))
    groups: dict[str, np.ndarray] = {}
    for value, name in names.items():
        groups.setdefault(name, np.zeros(len(pts), bool))[labels == value] = True
        side = SIDES.get(name[:1]) if name[1:].isdigit() else None
        if side:
            groups.setdefault(side, np.zeros(len(pts), bool))[labels == value] = True
    centroids = {
        name: np.median(pts[mask & keep], axis=0)
        for name, mask in groups.items()
        if (mask & keep).sum() >= 10
    }
    return pts[keep], centroids


def _thin(points: np.ndarray, count: int) -> np.ndarray:
    step = max(1, len(points) // count)
    return points[::step]


def _frame_maps() -> list[np.ndarray]:
    """The proper signed permutations that keep the thinnest (third) axis third: every way
    one PCA frame can map onto another whose first two axes may have swapped."""
    maps = []
    for order in ((0, 1, 2), (1, 0, 2)):
        for signs in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).T.reshape(-1, 3):
            m = np.diag(signs.astype(float))[list(order)]
            if np.linalg.det(m) > 0:
                maps.append(m)
    return maps


def run_align(inputs: Mapping[str, Any], p: AlignParams) -> dict[str, Any]:
    """The rigid transform that lands the template cloud on the patient cloud."""
    moving_poly, fixed_poly = inputs["moving"], inputs["fixed"]
    check_cloud(np.asarray(moving_poly.points, float), "moving", 10)
    check_cloud(np.asarray(fixed_poly.points, float), "fixed", 10)
    moving, ga = _comparable(moving_poly, p.branches)
    fixed, gb = _comparable(fixed_poly, p.branches)
    a, b = _thin(moving, p.max_points), _thin(fixed, p.max_points)
    ca, axes_a, _ = pca_frame(a)
    cb, axes_b, _ = pca_frame(b)
    shared = sorted(set(ga) & set(gb))
    pa = np.array([ga[k] for k in shared]).reshape(-1, 3)
    pb = np.array([gb[k] for k in shared]).reshape(-1, 3)
    starts = []
    for frame in _frame_maps():
        r = axes_b.T @ frame @ axes_a
        start = np.eye(4)
        start[:3, :3], start[:3, 3] = r, cb - r @ ca
        starts.append(start)
    if len(shared) >= 3:  # labelled anatomy on both sides: fit the label centroids
        starts.append(kabsch(pa, pb))
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b))

    def refine(start: np.ndarray) -> tuple[float, np.ndarray]:
        """The hypothesis refined by ICP, and its score."""
        m = start
        if p.icp_iterations:  # every observed point looks for its template partner
            fit = reg.registration_icp(
                target,
                source,
                3 * p.gate_mm,
                np.linalg.inv(start),
                reg.TransformationEstimationPointToPoint(),
                reg.ICPConvergenceCriteria(max_iteration=p.icp_iterations),
            )
            m = np.linalg.inv(np.asarray(fit.transformation))
        moved = a @ m[:3, :3].T + m[:3, 3]
        score = float((nearest_distances(moved, b) < p.gate_mm).mean())
        if shared:  # labels must land on their namesakes: 10 mm apart costs 0.2
            gap = np.linalg.norm(pa @ m[:3, :3].T + m[:3, 3] - pb, axis=1).mean()
            score -= gap / 50.0
        return score, m

    fits = [refine(start) for start in starts]
    best = max(fits, key=lambda f: f[0])
    # the winning orientation, shifted in the chest's plane: a cartilage cloud repeats every
    # level, so ICP started half a level off can settle one level off
    shifted = []
    if p.shift_mm:
        origin = starts[fits.index(best)]
        for du, dv in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
            start = origin.copy()
            start[:3, 3] += p.shift_mm * (du * axes_b[0] + dv * axes_b[1])
            shifted.append(refine(start))
    runner_up = sorted(f[0] for f in fits)[-2]
    best = max([best, *shifted], key=lambda f: f[0])
    transform = LinearTransform(best[1])
    return {
        "transform": transform,
        "diagnostics": {
            "score": best[0],
            "hypotheses": len(fits),
            "shifted_starts": len(shifted),
            "runner_up_margin": float(best[0] - runner_up),
            "shared_labels": len(shared),
        },
    }
