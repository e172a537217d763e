"""Anatomy a CT extraction reasons with: the body and its surface, bone by hysteresis, thick
organs, the midline, and the order of the ribs on each side.

Costal cartilage cannot be told from liver, heart or contrast-filled vessels by HU alone
(portal-phase liver and cartilage both sit near 100-140 HU). What sets it apart is anatomy: it
is thin and tubular, lies within a few centimetres of the anterior and lateral body surface and
continues a rib's anterior end. These helpers compute those facts on the working grid
(arrays are (z, y, x), LPS, isotropic spacing ``h`` mm).
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk
from scipy import ndimage


def distance_mm(mask: np.ndarray, h: float) -> np.ndarray:
    """Distance (mm) of every voxel inside ``mask`` to the nearest voxel outside it (0 outside):
    ITK's Maurer distance map, linear in the voxels and multi-threaded, several times faster
    than scipy's exact transform on a whole CT."""
    img = sitk.GetImageFromArray(mask.astype(np.uint8))
    img.SetSpacing((h, h, h))
    d = sitk.SignedMaurerDistanceMap(
        img, insideIsPositive=True, squaredDistance=False, useImageSpacing=True
    )
    d = sitk.GetArrayFromImage(d) + h  # ITK measures to the boundary voxels, scipy beyond them
    return np.where(mask, d, 0.0).astype(np.float32)


def body_mask(smooth: np.ndarray) -> np.ndarray:
    """The patient's body: the largest connected region above -500 HU, its holes (lungs,
    bowel gas) filled slice by slice; the table, the arms' gaps and the air outside drop out."""
    lab, n = ndimage.label(smooth > -500)
    if n == 0:
        return np.zeros(smooth.shape, bool)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    body = lab == int(sizes.argmax())
    return np.stack([ndimage.binary_fill_holes(s) for s in body])


MAP_MM = 2.0  # depth and thickness maps need no finer grid than this (their limits are cm)


def _on_coarse_grid(fn, mask: np.ndarray, h: float) -> np.ndarray:
    """``fn(mask, h)`` computed on every ``MAP_MM`` grid point and spread back to the voxels
    (nearest): eight times fewer voxels at a 1 mm working grid."""
    step = max(1, round(MAP_MM / h))
    if step == 1:
        return fn(mask, h)
    coarse = fn(mask[::step, ::step, ::step], h * step)
    for axis, n in enumerate(mask.shape):
        coarse = np.repeat(coarse, step, axis=axis).take(np.arange(n), axis=axis)
    return coarse


def depth_mm(body: np.ndarray, h: float) -> np.ndarray:
    """Distance (mm) of every body voxel from the skin. The field of view's top and bottom
    slices are not skin, so the volume is padded there with body before the transform."""

    def depth(mask: np.ndarray, spacing: float) -> np.ndarray:
        padded = np.pad(mask, ((1, 1), (0, 0), (0, 0)), mode="edge")
        return distance_mm(padded, spacing)[1:-1]

    return _on_coarse_grid(depth, body, h)


def hysteresis(smooth: np.ndarray, high: float, low: float) -> np.ndarray:
    """Voxels above ``low`` connected to a voxel above ``high``: a thin rib whose partial-volume
    core barely reaches bone HU keeps its whole cross-section instead of breaking apart."""
    lab, n = ndimage.label(smooth > low)
    if n == 0:
        return np.zeros(smooth.shape, bool)
    seeded = np.zeros(n + 1, bool)
    seeded[np.unique(lab[smooth > high])] = True
    seeded[0] = False
    return seeded[lab]


def thick_zone(mask: np.ndarray, radius_mm: float, h: float) -> np.ndarray:
    """The parts of ``mask`` a ball of ``radius_mm`` fits into (a morphological opening, done
    with two distance transforms): liver, heart, spleen and kidneys, never a cartilage."""

    def opened(m: np.ndarray, spacing: float) -> np.ndarray:
        core = distance_mm(m, spacing) > radius_mm
        if not core.any():
            return np.zeros(m.shape, bool)
        return distance_mm(~core, spacing) <= radius_mm

    return _on_coarse_grid(opened, mask, h)


def anterior_half(body: np.ndarray) -> np.ndarray:
    """Voxels in front of each slice's coronal mid-plane (LPS: smaller y than the body's centre
    row): costal cartilage never lies behind it, the spleen, kidneys and spine mostly do."""
    rows = np.arange(body.shape[1])[None, :, None]
    counts = body.sum(axis=(1, 2))
    centre = (body * rows).sum(axis=(1, 2)) / np.maximum(counts, 1)
    return rows < centre[:, None, None]


def midline_x(body: np.ndarray) -> float:
    """The body's left-right centre (x index), from the body mask's mean column."""
    xs = np.nonzero(body.any(axis=(0, 1)))[0]
    weights = body.sum(axis=(0, 1))[xs]
    return float(np.average(xs, weights=weights)) if len(xs) else body.shape[2] / 2


def rib_order(
    lab: np.ndarray, ribs: list[int], centre: tuple[float, float], h: float
) -> dict[int, float]:
    """Each rib component's height at one common azimuth around the body's axis (mm).

    Ribs wind round the chest as near-parallel helices that fall from back to front, so a
    rib's height ``z`` is close to linear in its azimuth ``phi``. Each component's own slope is
    unreliable on a short piece, so one slope (the median over the long pieces) is shared and
    every rib's height is read at the azimuth all ribs share: sorting by it orders the ribs
    from the lowest up even when the field of view holds only pieces of them.
    """
    cy, cx = centre
    fits: dict[int, tuple[float, float]] = {}
    slopes = []
    for i in ribs:
        zz, yy, xx = np.nonzero(lab == i)
        phi = np.arctan2(yy - cy, np.abs(xx - cx))  # 0 lateral, -pi/2 anterior, +pi/2 back
        fits[i] = (float(zz.mean()), float(phi.mean()))
        if np.ptp(phi) > 0.3:
            slopes.append(np.polyfit(phi, zz, 1)[0])
    slope = float(np.median(slopes)) if slopes else 0.0
    phi0 = float(np.median([f[1] for f in fits.values()])) if fits else 0.0
    return {i: (z + slope * (phi0 - p)) * h for i, (z, p) in fits.items()}


def length_mm(mask: np.ndarray, h: float) -> float:
    """A structure's extent along its principal axis (mm)."""
    pts = np.argwhere(mask) * h
    if len(pts) < 3:
        return 0.0
    axis = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][0]
    return float(np.ptp(pts @ axis))
