"""The US cartilage point cloud P_us from a compounded volume (paper §IV-A-2).

The cartilage channel's iso-surface at one half (sub-voxel), where the compounded frames saw
both sides of it, is Poisson-disk sampled. Its core, where frames classed cartilage saw it
(all of it unless transition frames are compounded too), is cleaned and labelled: DBSCAN drops
outlier clusters; the cloud is split into the patient's left and right groups, and the "fake
sternum" (a rectangle joining the innermost cartilage ends of both groups) is added with label
``sternum``. Points whose cartilage level the sweep tells (``levels.py``) are named by side and
level (``L3``), as a template's branches are; the rest by side alone.

The rest of the surface comes from transition frames (cartilage with a rib or the sternum in
view), when they are compounded: where a cartilage meets its rib, the lateral end that frames
classed cartilage never show, since the rib is in view there. Each connected piece of it joins
the one labelled piece of the core it touches; a piece that touches none, or cartilages of
both sides (cartilages 6 and 7 meeting below the sternum), is left out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import pyvista as pv
from scipy import ndimage
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from ribpath import DataError
from ribpath.branches import pieces
from ribpath.geometry import pca_frame
from ribpath.scene import labelled_points

from .levels import by_piece
from .reconstruct import Volume

LEFT, RIGHT, STERNUM = 1, 2, 3
FACING_COS = 0.5  # surface normals within 60 degrees of the probe direction face the probe
NAMES = {LEFT: "left", RIGHT: "right", STERNUM: "sternum"}
LEVELLED = {LEFT: (10, "L"), RIGHT: (30, "R")}  # label of a side's level k: base + k
PIECE_MM = 3.0  # points this close belong to one connected piece of cartilage


@dataclass
class CloudReport:
    surface_points: int
    extension_points: int  # from transition frames, joined to the piece they extend
    clusters: int
    outlier_clusters: int
    outlier_points: int
    left_points: int
    right_points: int
    sternum_points: int
    levelled_points: int


def surface_points(vol: Volume, spacing_mm: float, seed: int, up: np.ndarray) -> np.ndarray:
    """The probe-facing surface of the cartilage channel: its sub-voxel iso-surface, sampled
    every ``spacing_mm``, where the outward normal is within 60 degrees of ``up`` (towards the
    probe).

    Masks follow the annotation protocol (the region from the cartilage's anterior surface to
    the pleura), so only this face is cartilage surface; points next to voxels no cartilage
    frame reached are dropped too (the surface there is the edge of the sweep)."""
    inside = vol.cartilage >= 0.5
    if not inside.any():
        raise DataError("us_masks: no voxel is cartilage after compounding (empty masks?)")
    known = (vol.cartilage_hits > 0) | vol.filled
    box = tuple(
        slice(max(0, s.start - 2), s.stop + 2)
        for s in ndimage.find_objects(inside.astype(np.uint8))[0]
    )
    values = np.where(known[box], vol.cartilage[box], 0.0).astype(np.float32)
    corner = vol.index_to_world(np.array([[s.start for s in box]]))[0]
    grid = pv.ImageData(dimensions=values.shape[::-1], spacing=(vol.spacing,) * 3, origin=corner)
    grid.point_data["c"] = values.ravel()
    surf = grid.contour([0.5], scalars="c").triangulate().clean()
    if surf.n_points < 10:
        raise DataError("us_masks: the cartilage region is too small to give a surface")
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(surf.points), o3d.utility.Vector3iVector(surf.regular_faces)
    )
    o3d.utility.random.seed(seed)
    n = max(20, int(surf.area / spacing_mm**2))
    xyz = np.asarray(mesh.sample_points_poisson_disk(n, init_factor=3).points)
    edge = ndimage.binary_dilation(~known[box], iterations=2)

    def at(grid: np.ndarray, q: np.ndarray) -> np.ndarray:
        idx = np.rint((q - corner) / vol.spacing).astype(int)[:, ::-1]
        return grid[tuple(np.clip(idx, 0, np.array(values.shape) - 1).T)]

    # outward normal = minus the gradient of the cartilage share; keep faces towards the probe
    grad = np.stack(np.gradient(values), -1)[..., ::-1]  # (z, y, x, 3) in x y z order
    g = at(grad, xyz)
    outward = -g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    facing = outward @ up >= FACING_COS
    return xyz[facing & ~at(edge, xyz)]


def in_core(vol: Volume, points: np.ndarray) -> np.ndarray:
    """Which surface points lie where a core frame saw cartilage (``vol.core``): any of the
    eight voxels around the point (the surface runs between cartilage and non-cartilage
    voxels)."""
    rel = (points - vol.origin) / vol.spacing  # x y z voxel coordinates
    out = np.zeros(len(points), bool)
    top = np.array(vol.shape[::-1]) - 1
    for corner in range(8):
        step = np.array([(corner >> k) & 1 for k in range(3)])
        idx = np.clip(np.floor(rel).astype(int) + step, 0, top)
        out |= vol.core[idx[:, 2], idx[:, 1], idx[:, 0]]
    return out


def extend(points: np.ndarray, core: np.ndarray, labels: np.ndarray, eps: float) -> np.ndarray:
    """The label each point of ``points`` takes from the labelled ``core`` (0: left out): each
    connected piece of ``points`` (``eps`` apart) takes the one cartilage level it touches
    (within ``eps``), or its side where it touches no named level; none where it touches both
    sides or two levels, or nothing."""
    out = np.zeros(len(points), int)
    if not len(points) or not len(core):
        return out
    tree = cKDTree(core)
    for piece in pieces(points, eps, 1):
        near = tree.query_ball_point(points[piece], eps)
        touched = np.unique(labels[np.concatenate([np.asarray(n, int) for n in near])])
        if not len(touched):
            continue
        side = {_side(int(v)) for v in touched}
        named = touched[touched > STERNUM]
        if len(side) == 1 and len(named) <= 1:
            out[piece] = named[0] if len(named) else side.pop()
    return out


def _side(label: int) -> int:
    """LEFT or RIGHT for a side's label or one of its levels' (``LEVELLED``)."""
    left = label == LEFT or LEVELLED[LEFT][0] < label < LEVELLED[RIGHT][0]
    return LEFT if left else RIGHT


def clean(points: np.ndarray, eps: float, min_samples: int, min_cluster: int):
    """DBSCAN (paper: eps 8 mm, 16 samples); noise and clusters under ``min_cluster`` points go.
    Returns the kept points, their cluster ids, and the counts removed."""
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    big = ids[counts >= min_cluster]
    keep = np.isin(labels, big)
    if not keep.any():
        raise DataError(
            f"compounding: DBSCAN (eps {eps} mm, {min_samples} samples) left no cluster of "
            f"{min_cluster} points or more"
        )
    removed = len(ids) - len(big) + int((labels < 0).any())
    return points[keep], labels[keep], removed, int((~keep).sum()), len(big)


def split_sides(points: np.ndarray, clusters: np.ndarray, left_dir: np.ndarray) -> np.ndarray:
    """LEFT or RIGHT per point: the first principal axis, signed towards ``left_dir``; the
    midline at the widest gap between cluster centroids along it; each cluster goes whole to
    the side of its centroid."""
    axis = pca_frame(points)[1][0]
    if np.dot(axis, left_dir) < 0:
        axis = -axis
    ids = np.unique(clusters)
    proj = np.array([points[clusters == i].mean(0) @ axis for i in ids])
    order = np.sort(proj)
    if len(order) > 1:
        gaps = np.diff(order)
        mid = float(order[np.argmax(gaps)] + gaps.max() / 2)
    else:
        mid = float(np.median(points @ axis))
    side = np.where(proj > mid, LEFT, RIGHT)
    out = side[np.searchsorted(ids, clusters)]
    if len(np.unique(out)) == 1:  # one cluster only: split its points at the median
        out = np.where(points @ axis > np.median(points @ axis), LEFT, RIGHT)
    return out


def fake_sternum(points: np.ndarray, sides: np.ndarray, spacing_mm: float, band_mm: float = 5.0):
    """Points of a rectangle joining the innermost cartilage of the two sides (paper §IV-A-2):
    at each side the band ``band_mm`` deep from its inner end gives an edge (its extent along
    the second principal axis, its mean depth); the rectangle spans the two edges."""
    centre, axes, _ = pca_frame(points)  # rows: principal axes
    local = (points - centre) @ axes.T
    left_is_pos = local[sides == LEFT, 0].mean() > local[sides == RIGHT, 0].mean()
    edges = []
    for side, inner in (
        ((LEFT, np.min), (RIGHT, np.max)) if left_is_pos else ((LEFT, np.max), (RIGHT, np.min))
    ):
        q = local[sides == side]
        x0 = inner(q[:, 0])
        band = q[np.abs(q[:, 0] - x0) <= band_mm]
        edges.append((x0, band[:, 1].min(), band[:, 1].max(), band[:, 2].mean()))
    (xa, ya0, ya1, za), (xb, yb0, yb1, zb) = edges
    nu = max(2, int(abs(xb - xa) / spacing_mm) + 1)
    nv = max(2, int(max(ya1 - ya0, yb1 - yb0) / spacing_mm) + 1)
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    x = xa + u * (xb - xa)
    y = (ya0 + u * (yb0 - ya0)) + v * ((ya1 + u * (yb1 - ya1)) - (ya0 + u * (yb0 - ya0)))
    z = za + u * (zb - za)
    rect = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    return rect @ axes + centre


def build_cloud(
    vol: Volume,
    spacing_mm: float,
    eps: float,
    min_samples: int,
    min_cluster: int,
    left_dir: np.ndarray,
    up: np.ndarray,
    seed: int,
    level_of: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[pv.PolyData, CloudReport]:
    """P_us with labels left / right / sternum (and side and level, ``L3``, where
    ``level_of`` tells a point's cartilage number), and what the cleaning removed; where the
    volume marks a core, its surface outside it extends the core's pieces."""
    surface = surface_points(vol, spacing_mm, seed, up)
    core = np.ones(len(surface), bool) if vol.core is None else in_core(vol, surface)
    raw, rest = surface[core], surface[~core]
    if len(raw) == 0:
        frames = int((vol.cartilage_hits > 0).any(axis=(1, 2)).sum())
        raise DataError(
            "compounding: no cartilage surface in the compounded masks (no frame was "
            "segmented as cartilage)"
            if frames == 0
            else "compounding: the cartilage masks compounded to no surface"
        )
    pts, clusters, removed, dropped, kept = clean(raw, eps, min_samples, min_cluster)
    sides = split_sides(pts, clusters, left_dir)
    parts, labels, names = [pts], [sides.copy()], dict(NAMES)
    if (sides == LEFT).any() and (sides == RIGHT).any():
        rect = fake_sternum(pts, sides, spacing_mm)
        parts.append(rect)
        labels.append(np.full(len(rect), STERNUM))
    level = level_of(pts) if level_of is not None else np.zeros(len(pts), int)
    for side in LEVELLED:
        mine = sides == side
        level[mine] = by_piece(pts[mine], level[mine], PIECE_MM)
    for side, (base, letter) in LEVELLED.items():
        for k in np.unique(level[(sides == side) & (level > 0)]):
            labels[0][(sides == side) & (level == k)] = base + k
            names[base + int(k)] = f"{letter}{k}"
    ext = extend(rest, pts, labels[0], PIECE_MM)
    parts.append(rest[ext > 0])
    labels.append(ext[ext > 0])
    cloud = labelled_points(np.concatenate(parts), np.concatenate(labels), names)
    report = CloudReport(
        len(raw),
        int((ext > 0).sum()),
        kept,
        removed,
        dropped,
        int((sides == LEFT).sum()),
        int((sides == RIGHT).sum()),
        sum(len(r) for r in parts[1:-1]),
        int((level > 0).sum()),
    )
    return cloud, report
