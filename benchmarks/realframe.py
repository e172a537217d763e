"""The shared real cartilage frame and the paper's own final mask for it, on the frame's grid.

The frame (``shared/reference/real-cartilage-bmode.png``) spans 35 mm over its height. The mask
is the lower-right panel of the paper's figure (``cusnet-figure.png``): the largest black panel
in the figure's lower-right quarter, thresholded and resized to the frame. Used by checks only:
never to train, select or fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"
FRAME = REFERENCE / "real-cartilage-bmode.png"
FIGURE = REFERENCE / "cusnet-figure.png"
DEPTH_MM = 35.0


def frame() -> tuple[np.ndarray, tuple[float, float]]:
    """The real frame (H, W) uint8 and its pixel spacing (x, y) in mm."""
    img = np.asarray(Image.open(FRAME).convert("L"))
    s = DEPTH_MM / img.shape[0]
    return img, (s, s)


def paper_mask(shape: tuple[int, int]) -> np.ndarray:
    """The paper's final cartilage mask, resized to ``shape`` (H, W)."""
    fig = np.asarray(Image.open(FIGURE).convert("L")).astype(float)
    h, w = fig.shape
    quarter = fig[h // 2 :, w // 2 :]
    dark = quarter < 30
    lab, n = ndimage.label(dark)
    k = int(np.argmax(ndimage.sum(dark, lab, range(1, n + 1)))) + 1
    ys, xs = np.nonzero(lab == k)
    panel = quarter[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    resized = Image.fromarray((panel > 128).astype(np.uint8) * 255).resize(
        (shape[1], shape[0]), Image.Resampling.BILINEAR
    )
    return np.asarray(resized) >= 128


def content(image: np.ndarray) -> tuple[slice, slice]:
    """The image area inside the screenshot's light border (rows and columns whose median is
    bright, and the line next to them)."""

    def span(profile: np.ndarray) -> slice:
        inside = np.flatnonzero(profile < 150)
        return slice(int(inside[0]) + 1, int(inside[-1]))

    return span(np.median(image, axis=1)), span(np.median(image, axis=0))
