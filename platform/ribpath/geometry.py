"""Geometry several plugins need: rigid fits, PCA frames, nearest-neighbour distances."""

from __future__ import annotations

import numpy as np


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The 4 x 4 rigid transform minimising the (weighted) squared distance source -> target.

    Rows of ``source`` and ``target`` correspond. Reflections are excluded (det R = +1).
    """
    src, dst = np.asarray(source, float), np.asarray(target, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"kabsch needs two N x 3 arrays with N >= 3, got {src.shape}, {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    cs, cd = w @ src, w @ dst
    h = (src - cs).T @ ((dst - cd) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, cd - r @ cs
    return m


def check_cloud(points: np.ndarray, name: str, minimum: int) -> None:
    """Refuse a cloud a method cannot use: too few points, or NaN/infinite coordinates."""
    if len(points) < minimum:
        raise ValueError(f"{name} cloud has {len(points)} points; needs at least {minimum}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} cloud holds NaN or infinite coordinates")


def pca_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, principal axes (rows, by decreasing variance, right-handed) and variances."""
    pts = np.asarray(points, float)
    centre = pts.mean(axis=0)
    var, vec = np.linalg.eigh(np.cov((pts - centre).T))
    order = np.argsort(var)[::-1]
    axes = vec[:, order].T
    if np.linalg.det(axes) < 0:
        axes[2] *= -1
    return centre, axes, var[order]


def nearest_distances(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` to its nearest point of ``reference`` (mm)."""
    from scipy.spatial import cKDTree  # SciPy loads on use: declarations import this module

    return cKDTree(np.asarray(reference, float)).query(np.asarray(points, float))[0]


def interpolate_poses(times: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Rigid poses (N, 4, 4) at times ``times`` sampled at ``at``: positions linearly,
    rotations by SLERP (``at`` must lie within ``times``)."""
    from scipy.spatial.transform import Rotation, Slerp

    out = np.tile(np.eye(4), (len(at), 1, 1))
    out[:, :3, :3] = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))(at).as_matrix()
    for i in range(3):
        out[:, i, 3] = np.interp(at, times, poses[:, i, 3])
    return out


def field_bounds(points: np.ndarray, margin: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the box a registration's displacement field is stored on: the cloud's robust
    extent (1st to 99th percentile, widened by a tenth of it, never past the cloud's bounding
    box) plus ``margin`` mm. A far outlier does not blow up the grid; the points themselves are
    moved exactly whatever the box."""
    pts = np.asarray(points, float)
    lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
    pad = 0.1 * (hi - lo)
    lower = np.maximum(lo - pad, pts.min(0)) - margin
    upper = np.minimum(hi + pad, pts.max(0)) + margin
    return lower, upper
