"""Spatial transforms between frames: a small protocol and the two kinds the scene can store.

Both act on world points in millimetres, LPS (ITK's convention), as ``apply(points[N,3])``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from ribpath.errors import DataError
from ribpath.geometry import kabsch

MAX_FIELD_NODES = 2_000_000  # a sampled field holds at most this many grid nodes (~50 MB)
INVERSE_STEPS, INVERSE_TOL_MM = 100, 1e-3  # the inverse map of a field file: steps, residual


@runtime_checkable
class Transform(Protocol):
    """Maps points of one frame into another."""

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Return the mapped copy of ``points`` (N x 3, mm)."""
        ...


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DataError(f"points must be an N x 3 array, got shape {pts.shape}")
    return pts


class LinearTransform:
    """A 4 x 4 homogeneous (rigid or affine) transform."""

    def __init__(self, matrix: np.ndarray) -> None:
        m = np.asarray(matrix, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise DataError(f"transform matrix must be a finite 4 x 4 array, got shape {m.shape}")
        if not np.allclose(m[3], [0, 0, 0, 1]):
            raise DataError("transform matrix: last row must be 0 0 0 1")
        if abs(np.linalg.det(m[:3, :3])) < 1e-12:
            raise DataError("transform matrix is singular")
        self.matrix = m

    @classmethod
    def identity(cls) -> LinearTransform:
        return cls(np.eye(4))

    def apply(self, points: np.ndarray) -> np.ndarray:
        pts = _as_points(points)
        return pts @ self.matrix[:3, :3].T + self.matrix[:3, 3]

    def inverse(self) -> LinearTransform:
        return LinearTransform(np.linalg.inv(self.matrix))

    def to_sitk(self) -> sitk.AffineTransform:
        t = sitk.AffineTransform(3)
        t.SetMatrix(self.matrix[:3, :3].ravel().tolist())
        t.SetTranslation(self.matrix[:3, 3].tolist())
        return t

    @classmethod
    def from_sitk(cls, t: sitk.Transform) -> LinearTransform:
        """Any ITK matrix-offset transform (Euler, Versor, Affine, ...) as a 4 x 4 matrix."""
        tx = t.Downcast() if hasattr(t, "Downcast") else t
        if not hasattr(tx, "GetMatrix"):
            raise DataError(f"ITK transform {t.GetName()} is not linear")
        m = np.eye(4)
        m[:3, :3] = np.array(tx.GetMatrix()).reshape(3, 3)
        center = np.array(tx.GetCenter()) if hasattr(tx, "GetCenter") else np.zeros(3)
        m[:3, 3] = np.array(tx.GetTranslation()) + center - m[:3, :3] @ center
        return cls(m)


def nearest_rigid(transform: Transform, points: np.ndarray) -> LinearTransform:
    """``transform`` itself where it is linear; otherwise the rigid motion that lands
    ``points`` closest to where ``transform`` maps them (a rigid method's start from a
    non-rigid one)."""
    if isinstance(transform, LinearTransform):
        return transform
    pts = _as_points(points)
    return LinearTransform(kabsch(pts, np.asarray(transform.apply(pts), float)))


class DisplacementFieldTransform:
    """A dense displacement field on a regular grid, plus the method's native parameters.

    ``field`` is a SimpleITK vector image (3 components, mm, LPS). Points are moved by the
    trilinearly interpolated displacement; outside the grid the nearest edge value is used.
    ``native`` keeps whatever the producing method needs to reproduce itself exactly.
    """

    def __init__(self, field: sitk.Image, native: dict[str, np.ndarray] | None = None) -> None:
        if field.GetDimension() != 3 or field.GetNumberOfComponentsPerPixel() != 3:
            raise DataError("displacement field must be a 3-D image with 3 components per voxel")
        self.field = sitk.Cast(field, sitk.sitkVectorFloat64)
        arr = sitk.GetArrayViewFromImage(self.field)
        if not np.all(np.isfinite(arr)):
            raise DataError("displacement field holds NaN or infinite values")
        self.native = dict(native or {})

    @classmethod
    def from_function(
        cls,
        fn: object,
        lower: np.ndarray,
        upper: np.ndarray,
        spacing: float,
        native: dict[str, np.ndarray] | None = None,
    ) -> DisplacementFieldTransform:
        """Sample ``fn(points) -> moved points`` on a grid spanning ``lower``..``upper`` (mm),
        at ``spacing`` or, where that would pass ``MAX_FIELD_NODES``, the coarser spacing that
        does not (memory stays bounded whatever the box)."""
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        if not (np.isfinite(lower).all() and np.isfinite(upper).all() and spacing > 0):
            raise DataError("displacement field: the box and spacing must be finite")

        def grid_size(step: float) -> np.ndarray:
            return np.maximum(np.ceil((upper - lower) / step).astype(int) + 1, 2)

        size = grid_size(spacing)
        while np.prod(size.astype(float)) > MAX_FIELD_NODES:
            spacing *= 1.05
            size = grid_size(spacing)
        zz, yy, xx = np.meshgrid(*(np.arange(s) for s in size[::-1]), indexing="ij")
        grid = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3) * spacing + lower
        disp = np.asarray(fn(grid), float) - grid  # type: ignore[operator]
        img = sitk.GetImageFromArray(disp.reshape(*size[::-1], 3), isVector=True)
        img.SetOrigin(lower.tolist())
        img.SetSpacing([float(spacing)] * 3)
        return cls(img, native)

    def displacement(self, points: np.ndarray) -> np.ndarray:
        pts = _as_points(points)
        origin = np.array(self.field.GetOrigin())
        spacing = np.array(self.field.GetSpacing())
        direction = np.array(self.field.GetDirection()).reshape(3, 3)
        index = ((pts - origin) @ direction) / spacing  # continuous (x, y, z) index
        arr = sitk.GetArrayViewFromImage(self.field)  # (z, y, x, 3)
        coords = index[:, ::-1].T
        return np.stack(
            [
                ndimage.map_coordinates(arr[..., c], coords, order=1, mode="nearest")
                for c in range(3)
            ],
            axis=1,
        )

    def apply(self, points: np.ndarray) -> np.ndarray:
        pts = _as_points(points)
        return pts + self.displacement(pts)

    def resampling_field(self, max_voxels: int = 300_000) -> sitk.Image:
        """The inverse map as a displacement field on a grid over the mapped region: at each
        point y of the moved (fixed) space, the displacement to the point x that this
        transform moves onto y. That is ITK's and Slicer's reading of a displacement field
        file (the resampling direction, fixed -> moving).

        x is found by a fixed-point iteration preconditioned with the map's best affine fit,
        x <- x - A^-1 (f(x) - y), which converges in a few steps for the near-affine maps a
        registration gives, each point until it is within ``INVERSE_TOL_MM``; each keeps the
        x that came nearest. A grid point the box does not map onto (the box's image is not a
        box) has no such x: there the iteration drifts off (outside the box the field holds its
        edge value, which a large rotation turns into a growing step) and is stopped, and the
        point keeps the nearest x it had, the affine fit's inverse where it drifted from the
        start, so that the file holds a bounded field everywhere."""
        spacing = np.array(self.field.GetSpacing())
        size = np.array(self.field.GetSize())
        origin = np.array(self.field.GetOrigin())
        direction = np.array(self.field.GetDirection()).reshape(3, 3)
        zz, yy, xx = np.meshgrid(*(np.arange(n) for n in size[::-1]), indexing="ij")
        idx = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3).astype(float)
        src = origin + (idx * spacing) @ direction.T
        dst = self.apply(src)
        design = np.column_stack([src, np.ones(len(src))])
        coef = np.linalg.lstsq(design, dst, rcond=None)[0]  # dst ~ src @ A.T + b
        a_inv, b = np.linalg.inv(coef[:3].T), coef[3]
        lo, hi = dst.min(axis=0), dst.max(axis=0)
        step = float(spacing.min())
        while np.prod(np.ceil((hi - lo) / step) + 1) > max_voxels:
            step *= 1.25
        n_out = (np.ceil((hi - lo) / step) + 1).astype(int)
        zz, yy, xx = np.meshgrid(*(np.arange(n) for n in n_out[::-1]), indexing="ij")
        y = lo + np.stack([xx, yy, zz], axis=-1).reshape(-1, 3) * step
        x = (y - b) @ a_inv.T
        best = x.copy()
        err = np.full(len(y), np.inf)
        active = np.arange(len(y))
        for _ in range(INVERSE_STEPS):
            r = self.apply(x[active]) - y[active]
            e = np.abs(r).max(axis=1)
            nearer = e < err[active]
            best[active[nearer]], err[active[nearer]] = x[active[nearer]], e[nearer]
            go = (e >= INVERSE_TOL_MM) & (e < 10 * err[active])  # neither there nor drifting off
            active, r = active[go], r[go]
            if not len(active):
                break
            x[active] -= r @ a_inv.T
        img = sitk.GetImageFromArray((best - y).reshape(*n_out[::-1], 3), isVector=True)
        img.SetOrigin(lo.tolist())
        img.SetSpacing([step] * 3)
        return img
