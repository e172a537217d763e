"""How much a B-mode frame looks like a real one, in numbers: the figures compared between the
simulator and real frames (``benchmarks/bench_simulator.py``, ``docs/simulator.md``).

Each figure is measured on regions of the frame: ``soft`` (the muscle layers above the pleura,
outside the cartilage), ``cartilage``, ``pleura`` (the pleural line, a few pixels thick),
``lung`` (under the pleura) and, where a bone is in view, ``shadow`` (under its surface). A real
frame's regions come from its cartilage annotation and the pleural line found in it
(:func:`regions_from_annotation`); a simulated frame's from its labels
(:func:`regions_from_labels`). Contrasts are ratios of mean grey level in dB, so they need no
knowledge of the scanner's dynamic range.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, gaussian_filter

from .anatomy import LUNG, MUSCLE, SPINE, STERNUM

LINE_MM = 0.3  # half-thickness of the pleural line band
LUNG_MM = (1.5, 8.0)  # the lung (and shadow) band: this far under the line
MARGIN_MM = 1.0  # soft tissue keeps this far from the cartilage and the line
STEEP = 1.0  # the line's slope is at most this (rows per column, in mm per mm)
SEARCH_MM = 3.0  # beside the cartilage, the line is looked for from this far above its bottom


def _mean(image: np.ndarray, mask: np.ndarray) -> float:
    return float(image[mask].mean()) if mask.any() else float("nan")


def _db(a: float, b: float) -> float:
    return float(20 * np.log10(max(a, 1e-3) / max(b, 1e-3)))


def speckle_size(image: np.ndarray, mask: np.ndarray, spacing: tuple[float, float]) -> tuple:
    """Axial and lateral full widths at half maximum (mm) of the intensity's autocovariance over
    ``mask`` (the grain of the speckle, and of the texture in it)."""
    a = np.where(mask, image - image[mask].mean(), 0.0)
    shape = (2 * a.shape[0], 2 * a.shape[1])
    power = np.abs(np.fft.rfft2(a, s=shape)) ** 2
    count = np.abs(np.fft.rfft2(mask.astype(float), s=shape)) ** 2
    ac = np.fft.irfft2(power, s=shape) / np.maximum(np.fft.irfft2(count, s=shape), 1.0)
    ac /= ac[0, 0]

    def width(v: np.ndarray) -> float:
        i = int(np.argmax(v < 0.5))
        return 2 * (i - 1 + (v[i - 1] - 0.5) / (v[i - 1] - v[i])) if i > 0 else float("nan")

    return width(ac[:, 0]) * spacing[1], width(ac[0, :]) * spacing[0]


def statistics(
    image: np.ndarray, regions: dict[str, np.ndarray], spacing: tuple[float, float]
) -> dict[str, float]:
    """The realism figures of one frame (``spacing``: x, y mm per pixel)."""
    img = image.astype(float)
    soft = regions["soft"]
    axial, lateral = speckle_size(img, soft, spacing)
    m = _mean(img, soft)
    out = {
        "speckle_axial_mm": axial,
        "speckle_lateral_mm": lateral,
        "soft_mean": m,
        "soft_sd": float(img[soft].std()),
        "soft_median": float(np.median(img[soft])),
        "cartilage_contrast_db": _db(_mean(img, regions["cartilage"]), m),
        "pleura_db": _db(_mean(img, regions["pleura"]), m),
        "lung_db": _db(_mean(img, regions["lung"]), m),
    }
    if "shadow" in regions and regions["shadow"].any():
        out["shadow_db"] = _db(_mean(img, regions["shadow"]), m)
    return out


def histogram(image: np.ndarray, mask: np.ndarray, bins: int = 32) -> np.ndarray:
    """The soft tissue's grey-level histogram (density over 0-255)."""
    h, _ = np.histogram(image[mask], bins=bins, range=(0, 256), density=True)
    return h


def _bands(line_row: np.ndarray, shape: tuple[int, int], dy: float) -> tuple:
    """Masks of the line (``line_row`` per column, -1: none) and of the band under it."""
    rows = np.arange(shape[0])[:, None]
    ok = line_row[None, :] >= 0
    d = (rows - line_row[None, :]) * dy
    line = ok & (np.abs(d) <= LINE_MM)
    under = ok & (d >= LUNG_MM[0]) & (d <= LUNG_MM[1])
    return line, under


def regions_from_labels(labels: np.ndarray, spacing: tuple[float, float]) -> dict:
    """Regions of a simulated frame from its labels (H, W) on the image grid."""
    _dx, dy = spacing
    h, w = labels.shape
    cart = (labels >= 31) & (labels <= 50)
    bone = ((labels >= 11) & (labels <= 30)) | (labels == STERNUM) | (labels == SPINE)
    lung = labels == LUNG
    pleura_row = np.where(lung.any(axis=0), np.argmax(lung, axis=0), -1)
    bone_row = np.where(bone.any(axis=0), np.argmax(bone, axis=0), -1)
    pleura_row[(bone_row >= 0) & (bone_row < pleura_row)] = -1  # in a shadow: not seen
    line, under = _bands(pleura_row, (h, w), dy)
    _, shadow = _bands(bone_row, (h, w), dy)
    near = binary_dilation(cart | line, iterations=max(1, round(MARGIN_MM / dy)))
    soft = (labels == MUSCLE) & ~near
    return {
        "soft": soft,
        "cartilage": cart,
        "pleura": line,
        "lung": under & lung,
        "shadow": shadow & ~cart,
    }


def _brightest_path(score: np.ndarray, step: int) -> np.ndarray:
    """Per column the row of the brightest left-to-right path whose row changes by at most
    ``step`` between neighbouring columns (dynamic programming): a continuous line."""
    h, w = score.shape
    total = np.where(np.isfinite(score[:, 0]), score[:, 0], -1e9)
    back = np.zeros((h, w), np.int64)
    rows = np.arange(h)
    for j in range(1, w):
        best, arg = np.full(h, -np.inf), rows.copy()
        for d in range(-step, step + 1):
            src = np.clip(rows + d, 0, h - 1)
            better = total[src] > best
            best = np.where(better, total[src], best)
            arg = np.where(better, src, arg)
        back[:, j] = arg
        total = best + np.where(np.isfinite(score[:, j]), score[:, j], -1e9)
    path = np.empty(w, np.int64)
    path[-1] = int(np.argmax(total))
    for j in range(w - 1, 0, -1):
        path[j - 1] = back[path[j], j]
    return path


def regions_from_annotation(
    image: np.ndarray, cartilage: np.ndarray, spacing: tuple[float, float]
) -> dict:
    """Regions of a real frame from its cartilage mask: the pleural line is, per column, the
    brightest continuous path below the cartilage (beside it: from 3 mm above its bottom), on the
    image smoothed over half a millimetre; soft tissue is what lies between 3 mm under the skin
    and the line, away from the cartilage."""
    dx, dy = spacing
    h, w = image.shape
    smooth = gaussian_filter(image.astype(float), (0.3 / dy, 0.5 / dx))
    rows = np.arange(h)[:, None]
    under_cart = cartilage.any(axis=0)
    bottom = h - 1 - np.argmax(cartilage[::-1], axis=0)
    lowest = int(bottom[under_cart].max()) if under_cart.any() else h // 3
    start = np.full(w, max(0, lowest - round(SEARCH_MM / dy)))
    start[under_cart] = bottom[under_cart] + 1
    cand = np.where(rows >= start[None, :], smooth, -np.inf)
    line_row = _brightest_path(cand, max(1, round(STEEP * dx / dy)))
    line, under = _bands(line_row, (h, w), dy)
    near = binary_dilation(cartilage | line, iterations=max(1, round(MARGIN_MM / dy)))
    soft = (rows * dy >= 3.0) & (rows < line_row[None, :]) & ~near
    return {"soft": soft, "cartilage": cartilage, "pleura": line, "lung": under & ~near}
