"""From labelled voxels to P_ct: sub-voxel iso-surfaces, Poisson-disk points, the face a probe
on the chest sees; and a light bone mesh for reports. Both CT-extraction routes use these."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import open3d as o3d
import pyvista as pv
import SimpleITK as sitk
from scipy import ndimage

from ribpath.scene import labelled_points

BONE, STERNUM = 1, 2

# (field around one structure, its mask) -> (iso-level, value outside)
Level = Callable[[np.ndarray, np.ndarray], tuple[float, float]]


def level_half(field: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """The iso-level of a smoothed mask: one half, nothing outside."""
    return 0.5, 0.0


def level_between(field: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Iso-value half way between the structure's median HU and the tissue around it."""
    inner = ndimage.binary_erosion(mask, iterations=1)
    inside = np.median(field[inner if inner.any() else mask])
    shell = ndimage.binary_dilation(mask, iterations=4) & ~ndimage.binary_dilation(
        mask, iterations=2
    )
    around = field[shell]
    around = around[(around > -200) & (around < inside)]
    outside = np.median(around) if len(around) else 40.0
    return float((inside + outside) / 2), float(outside)


def point_cloud(
    field: np.ndarray | None,
    labels: np.ndarray,
    targets: list[tuple[str, int]],
    p: Any,
    work: sitk.Image,
    level: Level,
) -> pv.PolyData:
    """Iso-surface of each ``(name, label value)`` structure in ``field`` at ``level`` (VTK
    flying edges through PyVista, sub-voxel; with no ``field``, of the structure's own mask,
    smoothed by one voxel, at one half),
    Poisson-disk sampled (open3d) at
    ``p.point_spacing_mm``; the faces a cartilage shares with bone dropped (US never sees
    them); only the part whose outward normal lies within ``p.facing_deg`` of ``p.anterior``
    (what a probe on the chest sees, as in P_us)."""
    pts, labs, names = [], [], {}
    anterior = np.asarray(p.anterior, float) / np.linalg.norm(p.anterior)
    objects = ndimage.find_objects(labels)
    spacing, origin = np.array(work.GetSpacing()), np.array(work.GetOrigin())
    o3d.utility.random.seed(p.seed)
    for out_value, (name, value) in enumerate(targets, start=1):
        if value > len(objects) or objects[value - 1] is None:
            continue
        box = tuple(slice(max(0, q.start - 6), q.stop + 6) for q in objects[value - 1])
        lab = labels[box]
        mask = lab == value
        sm = field[box] if field is not None else ndimage.gaussian_filter(mask * 1.0, 1.0)
        iso, outside = level(sm, mask)
        zone = ndimage.binary_dilation(mask, iterations=1)
        vol = np.where(zone, sm, outside).astype(np.float32)
        corner = origin + np.array([q.start for q in box[::-1]]) * spacing
        grid = pv.ImageData(dimensions=vol.shape[::-1], spacing=tuple(spacing), origin=corner)
        grid.point_data["v"] = vol.ravel()
        surf = grid.contour([iso], scalars="v").triangulate().clean()
        if surf.n_points < 10:
            continue
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(surf.points), o3d.utility.Vector3iVector(surf.regular_faces)
        )
        n = max(20, int(surf.area / p.point_spacing_mm**2))
        xyz = np.asarray(mesh.sample_points_poisson_disk(n, init_factor=3).points)
        if name != "sternum":  # drop the faces a cartilage shares with its rib and the sternum
            bone = ndimage.binary_dilation(np.isin(lab, [BONE, STERNUM]), iterations=1)
            xyz = xyz[~lookup(bone, xyz - corner + origin, work)]
        if p.facing_deg < 180:
            outward = _outward(vol, xyz - corner, spacing)
            xyz = xyz[outward @ anterior >= np.cos(np.radians(p.facing_deg))]
        if not len(xyz):
            continue
        pts.append(xyz)
        labs.append(np.full(len(xyz), out_value))
        names[out_value] = name
    if not pts:
        raise ValueError("no cartilage or sternum surface could be extracted")
    return labelled_points(np.concatenate(pts), np.concatenate(labs), names)


def _outward(vol: np.ndarray, local: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Unit outward normals (down the intensity gradient) at points ``local`` mm from the
    corner of the (z, y, x) array ``vol``."""
    idx = (local / spacing)[:, ::-1].T  # (z, y, x) continuous indices
    grad = [ndimage.map_coordinates(g, idx, order=1, mode="nearest") for g in np.gradient(vol)]
    n = -np.stack(grad[::-1], axis=1) / spacing
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


def facing_part(surface: pv.PolyData, anterior: np.ndarray, facing_deg: float) -> np.ndarray:
    """Mask of a phantom surface's points facing ``anterior`` within ``facing_deg``: the
    outward direction is from the centre of each cross-section ring (same label, fraction)."""
    pts = np.asarray(surface.points, float)
    keys = np.stack(
        [np.asarray(surface.point_data["label"]), np.asarray(surface.point_data["fraction"])], 1
    )
    _, ring = np.unique(keys, axis=0, return_inverse=True)
    ring = ring.ravel()
    centre = np.zeros((ring.max() + 1, 3))
    np.add.at(centre, ring, pts)
    centre /= np.bincount(ring)[:, None]
    out = pts - centre[ring]
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
    a = np.asarray(anterior, float) / np.linalg.norm(anterior)
    return out @ a >= np.cos(np.radians(facing_deg))


def lookup(mask: np.ndarray, xyz: np.ndarray, img: sitk.Image) -> np.ndarray:
    """``mask`` (z, y, x) at physical points of an axis-aligned image grid (nearest voxel)."""
    idx = np.rint((xyz - np.array(img.GetOrigin())) / np.array(img.GetSpacing())).astype(int)
    idx = np.clip(idx, 0, np.array(mask.shape[::-1]) - 1)
    return mask[idx[:, 2], idx[:, 1], idx[:, 0]]


def bone_mesh(mask: np.ndarray, work: sitk.Image) -> pv.PolyData:
    """A light triangle mesh of the bone for reports (2 mm sampling, decimated)."""
    step = max(1, round(2.0 / work.GetSpacing()[0]))
    sub = mask[::step, ::step, ::step].astype(np.float32)
    sp = np.array(work.GetSpacing()) * step
    grid = pv.ImageData(dimensions=sub.shape[::-1], spacing=tuple(sp), origin=work.GetOrigin())
    grid.point_data["m"] = sub.ravel()
    surf = grid.contour([0.5], scalars="m").triangulate()
    return surf.decimate(0.7) if surf.n_faces > 2000 else surf
