"""P_ct scored against a reference cartilage mask (e.g. TotalSegmentator's costal_cartilages):
how much of P_ct lies on the cartilage, how much of the cartilage's front P_ct covers, and
whether any point fell into an organ (the liver)."""

from __future__ import annotations

import numpy as np
import pyvista as pv
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree


def _index(img: sitk.Image, xyz: np.ndarray) -> np.ndarray:
    """Nearest (z, y, x) voxel indices of physical points on an identity-direction grid."""
    ijk = np.rint((xyz - np.array(img.GetOrigin())) / np.array(img.GetSpacing())).astype(int)
    ijk = np.clip(ijk, 0, np.array(img.GetSize()) - 1)
    return ijk[:, ::-1]


def front_surface(mask: np.ndarray, spacing: np.ndarray, facing_deg: float) -> np.ndarray:
    """Boundary voxels of ``mask`` (z, y, x) whose outward normal lies within ``facing_deg`` of
    anterior (LPS -y): the face of the cartilage a probe on the chest images. Where the field
    of view cuts the cartilage is no surface (the erosion sees body beyond the border)."""
    edge = mask & ~ndimage.binary_erosion(mask, border_value=1)
    soft = ndimage.gaussian_filter(mask.astype(np.float32), 1.0)
    gz, gy, gx = np.gradient(soft, *spacing)
    normal = -np.stack([gx, gy, gz], axis=-1)[edge]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    keep = normal @ np.array([0.0, -1.0, 0.0]) >= np.cos(np.radians(facing_deg))
    out = np.zeros(mask.shape, bool)
    out[tuple(np.array(np.nonzero(edge))[:, keep])] = True
    return out


def score_cloud(
    cloud: pv.PolyData,
    labels: sitk.Image,
    cartilage: list[int],
    organs: list[int],
    tol_mm: float = 3.0,
    facing_deg: float = 60.0,
) -> dict[str, float]:
    """``on_cartilage``: share of points within ``tol_mm`` of the reference cartilage;
    ``front_covered``: share of the reference's front-facing surface within ``tol_mm`` of a
    point; ``in_organs``: points whose voxel is one of ``organs`` (and not cartilage)."""
    grid = sitk.DICOMOrient(labels, "LPS")  # axis-aligned, its own spacing
    lab = sitk.GetArrayFromImage(grid)
    spacing = np.array(grid.GetSpacing())[::-1]
    mask = np.isin(lab, cartilage)
    if not mask.any():
        raise ValueError("the reference label map holds no cartilage label")
    pts = np.asarray(cloud.points, float)
    dist = ndimage.distance_transform_edt(~mask, sampling=spacing)
    idx = _index(grid, pts)
    on = dist[tuple(idx.T)] <= tol_mm
    front = front_surface(mask, spacing, facing_deg)
    fz = np.array(np.nonzero(front)).T
    xyz = np.array(grid.GetOrigin()) + fz[:, ::-1] * np.array(grid.GetSpacing())
    gap, _ = cKDTree(pts).query(xyz)
    organ = np.isin(lab[tuple(idx.T)], organs)
    return {
        "points": float(len(pts)),
        "on_cartilage": float(on.mean()),
        "front_covered": float((gap <= tol_mm).mean()),
        "in_organs": float(organ.sum()),
    }
