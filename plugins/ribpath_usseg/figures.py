"""Figures: B-mode frames with their masks, and the VAE's repairs (matplotlib, off-screen)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ribpath.render.views import fig_png
from ribpath.scene import Sweep

COLOURS = {1: (0.1, 0.9, 0.3), 2: (1.0, 0.3, 0.2), 3: (0.3, 0.5, 1.0), 4: (1.0, 0.9, 0.2)}


def overlay(image: np.ndarray, mask: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """RGB of a grey frame with mask values 1-4 tinted (cartilage green, rib red, sternum blue,
    unknown bone yellow)."""
    rgb = np.repeat(image[..., None] / 255.0, 3, axis=-1)
    for value, colour in COLOURS.items():
        sel = mask == value
        rgb[sel] = (1 - alpha) * rgb[sel] + alpha * np.array(colour)
    return rgb


def overlay_frames(sweep: Sweep, masks: Sweep, table: dict, count: int = 6) -> bytes:
    """One frame of each class the sweep has (then more cartilage frames), mask over image."""
    names = table.get("frame_class") or ["?"] * sweep.n_frames
    picks: list[int] = []
    for cls in ("cartilage", "rib", "sternum", "transition", "background"):
        idx = [i for i, n in enumerate(names) if n == cls]
        if idx:
            picks.append(idx[len(idx) // 2])
    cart = [i for i, n in enumerate(names) if n == "cartilage"]
    for q in np.linspace(0.15, 0.85, count):
        if len(picks) < count and cart:
            picks.append(cart[int(q * (len(cart) - 1))])
    picks = sorted(set(picks))[:count]
    fig, axes = plt.subplots(1, len(picks), figsize=(2.4 * len(picks), 2.3), squeeze=False)
    h, w = sweep.frames.shape[1:]
    extent = (0, w * sweep.spacing[0], h * sweep.spacing[1], 0)
    for ax, i in zip(axes[0], picks, strict=True):
        ax.imshow(overlay(sweep.frames[i], masks.frames[i]), extent=extent)
        ax.set_title(f"frame {i}: {names[i]}", fontsize=8)
        ax.axis("off")
    fig.suptitle("masks (green cartilage, red rib, blue sternum, yellow bone) and frame classes")
    return fig_png(fig)


def vae_examples(truth: np.ndarray, decayed: np.ndarray, processed: np.ndarray) -> bytes:
    """Rows: true mask, decayed mask, after the VAE snap; Dice in each title."""
    n = len(truth)
    fig, axes = plt.subplots(3, n, figsize=(2.2 * n, 5.4), squeeze=False)
    for j in range(n):
        for r, (m, label) in enumerate(
            ((truth[j], "truth"), (decayed[j], "decayed"), (processed[j], "after VAE"))
        ):
            d = 2 * (m & truth[j]).sum() / max(m.sum() + truth[j].sum(), 1)
            axes[r, j].imshow(m, cmap="gray", vmin=0, vmax=1)
            axes[r, j].set_title(f"{label}" + ("" if r == 0 else f", Dice {d:.2f}"), fontsize=8)
            axes[r, j].axis("off")
    return fig_png(fig)
