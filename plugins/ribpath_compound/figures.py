"""Figures: middle slices of a compounded volume with P_us over them (matplotlib, off-screen)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath.render.views import fig_png
from ribpath.scene import point_labels

COLOURS = {"left": "tab:orange", "right": "tab:cyan", "sternum": "tab:pink"}


def _colour(name: str) -> str:
    """A side's colour, or one per cartilage level for points named ``L3``, ``R5``..."""
    return COLOURS.get(name) or (f"C{int(name[1:]) % 10}" if name[1:].isdigit() else "w")


def volume_slices(img: sitk.Image, cloud: pv.PolyData, band_mm: float = 1.5) -> bytes:
    """Three orthogonal slices through the cartilage centroid: intensity in grey, cartilage
    channel in green, P_us points within ``band_mm`` of the slice by label (side, or
    cartilage level where the sweep named it)."""
    arr = sitk.GetArrayViewFromImage(img)  # z y x c
    origin, sp = np.array(img.GetOrigin()), img.GetSpacing()[0]
    cart = arr[..., 1]
    centre = (
        np.argwhere(cart > 127).mean(0).astype(int)
        if (cart > 127).any()
        else (np.array(cart.shape) // 2)
    )
    pts = np.asarray(cloud.points)
    lab, names = point_labels(cloud)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, axis in zip(axes, (0, 1, 2), strict=True):
        grey = np.take(arr[..., 0], centre[axis], axis=axis) / 255.0
        green = np.take(cart, centre[axis], axis=axis) / 255.0
        dim = grey * (1 - 0.5 * green)
        rgb = np.stack([dim, np.maximum(grey, green), dim], -1)
        keep = [a for a in (0, 1, 2) if a != axis]  # array axes kept, in order
        world = [2 - a for a in keep]  # matching world axes
        extent = (
            origin[world[1]],
            origin[world[1]] + rgb.shape[1] * sp,
            origin[world[0]] + rgb.shape[0] * sp,
            origin[world[0]],
        )
        ax.imshow(rgb, extent=extent)
        level = origin[2 - axis] + centre[axis] * sp
        near = np.abs(pts[:, 2 - axis] - level) <= band_mm
        for value, name in names.items():
            sel = near & (lab == value) if lab is not None else near
            ax.scatter(pts[sel, world[1]], pts[sel, world[0]], s=2, c=_colour(name), label=name)
        ax.set_xlabel("xyz"[world[1]] + " (mm)")
        ax.set_ylabel("xyz"[world[0]] + " (mm)")
        ax.set_title(f"{'xyz'[2 - axis]} = {level:.0f} mm", fontsize=9)
    axes[0].legend(loc="upper right", fontsize=7, markerscale=4)
    return fig_png(fig)
