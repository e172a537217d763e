"""Voxelise an anatomy into a CT in Hounsfield units and its labelmap.

The body is rendered undeformed on a fine grid (about 1 mm), with sub-voxel partial volume at
bone and cartilage surfaces, warped by the subject's displacement field (SimpleITK resampling),
blurred by a scanner point-spread function, averaged down to the requested spacing (thick
voxels mix tissues the way a real scan does) and given noise.
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from .anatomy import STERNUM, Anatomy

FIELD_SPACING_MM = 6.0


def _grid_axes(lo: np.ndarray, size: np.ndarray, step: np.ndarray) -> list[np.ndarray]:
    return [lo[i] + (np.arange(size[i]) + 0.5) * step[i] for i in range(3)]


def _paint_soft(anatomy: Anatomy, axes: list[np.ndarray], labels: np.ndarray) -> None:
    x, y = np.meshgrid(axes[0], axes[1], indexing="xy")  # (ny, nx)
    for k, z in enumerate(axes[2]):
        labels[k] = anatomy.soft_labels(x, y, np.full_like(x, z))


def _paint_tubes(
    anatomy: Anatomy,
    axes: list[np.ndarray],
    labels: np.ndarray,
    hu: np.ndarray,
    foci: dict[str, np.ndarray],
) -> None:
    s = anatomy.subject.hu
    shape = np.array(labels.shape)  # z, y, x
    lo = np.array([a[0] for a in axes])
    step = np.array([a[1] - a[0] for a in axes])
    h = float(np.mean(step))
    flat_labels, flat_hu = labels.reshape(-1), hu.reshape(-1)
    for tube in anatomy.paint_order():
        lower, upper = tube.chunk_boxes
        if not len(lower):
            continue
        i0 = np.clip(np.floor((lower - lo) / step).astype(int), 0, shape[::-1] - 1)[:, ::-1]
        i1 = np.clip(np.ceil((upper - lo) / step).astype(int) + 1, 0, shape[::-1])[:, ::-1]
        b0, b1 = i0.min(0), i1.max(0)  # z, y, x: the block that holds every box
        inside = np.zeros(np.maximum(b1 - b0, 0), bool)
        for a, c in zip(i0 - b0, i1 - b0, strict=True):
            inside[a[0] : c[0], a[1] : c[1], a[2] : c[2]] = True
        # the voxels of the tube's boxes, each once, in the volume's order
        kz, ky, kx = np.array(np.nonzero(inside)) + b0[:, None]
        index = np.ravel_multi_index((kz, ky, kx), labels.shape)
        pts = np.stack([axes[0][kx], axes[1][ky], axes[2][kz]], -1)
        e, _, _ = tube.locate(pts)
        near = e < h
        index, e, pts = index[near], e[near], pts[near]
        f_out = np.clip(0.5 - e / h, 0, 1)
        bone = tube.cortical_mm > 0
        f_core = np.clip(0.5 - (e + tube.cortical_mm) / h, 0, 1) if bone else f_out
        core = np.full(len(e), s["trabecular"] if bone else s["cartilage"], np.float32)
        for x, y, z, r in foci.get(tube.name, ()):
            core[np.sum((pts - (x, y, z)) ** 2, axis=1) < r * r] = s["calcified"]
        cortical = s["cortical"] * (0.75 if tube.label == STERNUM else 1.0)
        flat_hu[index] = flat_hu[index] * (1 - f_out) + cortical * (f_out - f_core) + core * f_core
        flat_labels[index[e <= 0]] = tube.label


def _inverse_field(anatomy: Anatomy, lo: np.ndarray, hi: np.ndarray) -> sitk.Transform:
    """A displacement-field transform mapping each deformed point to its undeformed origin."""
    step = FIELD_SPACING_MM
    size = np.ceil((hi - lo) / step).astype(int) + 3
    origin = lo - step
    axes = [origin[i] + np.arange(size[i]) * step for i in range(3)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pts = np.stack([xx, yy, zz], -1).reshape(-1, 3)
    disp = (anatomy.deformation.inverse(pts) - pts).reshape(*zz.shape, 3)
    img = sitk.GetImageFromArray(disp.astype(np.float64), isVector=True)
    img.SetOrigin(tuple(origin))
    img.SetSpacing((step,) * 3)
    return sitk.DisplacementFieldTransform(img)


def _image(array: np.ndarray, origin: np.ndarray, spacing: np.ndarray) -> sitk.Image:
    img = sitk.GetImageFromArray(array)
    img.SetOrigin(tuple(float(v) for v in origin))
    img.SetSpacing(tuple(float(v) for v in spacing))
    return img


def render_ct(
    anatomy: Anatomy,
    spacing: tuple[float, float, float],
    rng: np.random.Generator,
    noise: bool = True,
) -> tuple[sitk.Image, sitk.Image]:
    """CT (int16 HU) and labelmap (uint8) of ``anatomy`` in its body frame at ``spacing`` mm."""
    spacing_a = np.asarray(spacing, float)
    factor = np.maximum(1, np.round(spacing_a / 1.5)).astype(int)
    fine = spacing_a / factor
    lo, hi = anatomy.extent()
    coarse_size = np.ceil((hi - lo) / spacing_a).astype(int)
    size = coarse_size * factor
    axes = _grid_axes(lo, size, fine)
    shape = tuple(int(v) for v in size[::-1])
    labels = np.empty(shape, np.uint8)
    _paint_soft(anatomy, axes, labels)
    hu = anatomy.tissue_hu()[labels]
    _paint_tubes(anatomy, axes, labels, hu, anatomy.foci(rng))

    fine_origin = lo + fine / 2
    field = _inverse_field(anatomy, lo, hi)
    ref = _image(labels, fine_origin, fine)
    labels_img = sitk.Resample(ref, ref, field, sitk.sitkNearestNeighbor, 0)
    hu_img = sitk.Resample(_image(hu, fine_origin, fine), ref, field, sitk.sitkLinear, -1000.0)
    del hu, labels
    hu_img = sitk.SmoothingRecursiveGaussian(hu_img, [0.4 * float(v) for v in spacing_a])
    hu_arr = sitk.GetArrayViewFromImage(hu_img)
    lab_arr = sitk.GetArrayViewFromImage(labels_img)
    fz, fy, fx = factor[::-1]
    cz, cy, cx = coarse_size[::-1]
    hu_c = hu_arr.reshape(cz, fz, cy, fy, cx, fx).mean(axis=(1, 3, 5), dtype=np.float32)
    lab_c = np.ascontiguousarray(lab_arr[fz // 2 :: fz, fy // 2 :: fy, fx // 2 :: fx])
    if noise:
        hu_c += rng.normal(0, anatomy.subject.noise_hu, hu_c.shape).astype(np.float32)
    ct = np.clip(np.rint(hu_c), -1024, 3071).astype(np.int16)
    origin = lo + spacing_a / 2
    return _image(ct, origin, spacing_a), _image(lab_c, origin, spacing_a)
