"""The CT extraction at a glance (off-screen): axial and coronal CT slices through P_ct with
the extracted bone and cartilages outlined and P_ct's points near each slice."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath.render.views import PALETTE

BONE_VALUES = (1, 2)  # bone and sternum in the extraction's labels


def overlay_slices(ct: sitk.Image, labels: sitk.Image | None, cloud: pv.PolyData) -> bytes:
    """Axial and coronal slices through P_ct's centre: CT (soft-tissue window), bone outlined
    in yellow, each cartilage branch filled in its colour, P_ct's points within 2 mm."""
    grid = labels if labels is not None else sitk.DICOMOrient(ct, "LPS")
    image = sitk.Resample(
        sitk.Cast(ct, sitk.sitkFloat32), grid, sitk.Transform(), sitk.sitkLinear, -1000.0
    )
    arr = sitk.GetArrayFromImage(image)
    lab = sitk.GetArrayFromImage(labels) if labels is not None else np.zeros(arr.shape, np.uint8)
    origin, spacing = np.array(grid.GetOrigin()), np.array(grid.GetSpacing())
    pts = np.asarray(cloud.points)
    idx = (pts - origin) / spacing  # x, y, z continuous index
    centre = np.clip(np.round(np.median(idx, axis=0)).astype(int), 0, np.array(arr.shape[::-1]) - 1)
    fig, axes = plt.subplots(1, 2, figsize=(14, 5.5))
    views = [  # (normal axis, slice of ct, slice of labels, in-plane (u, v) axes, title)
        (2, arr[centre[2]], lab[centre[2]], (0, 1), "axial"),
        (1, arr[:, centre[1], :], lab[:, centre[1], :], (0, 2), "coronal"),
    ]
    for ax, (axis, sl, ls, (u, v), title) in zip(axes, views, strict=True):
        extent = (-0.5, sl.shape[1] - 0.5, sl.shape[0] - 0.5, -0.5)
        ax.imshow(
            sl,
            cmap="gray",
            vmin=-250,
            vmax=350,
            origin="upper" if axis == 2 else "lower",
            extent=extent if axis == 2 else None,
            aspect=spacing[v] / spacing[u],
        )
        bone = np.isin(ls, BONE_VALUES)
        if bone.any():
            ax.contour(bone, [0.5], colors="yellow", linewidths=0.7)
        cart = np.where(ls > 2, ls, 0).astype(float)
        if cart.any():
            colours = np.zeros((*cart.shape, 4))
            for value in np.unique(ls[ls > 2]):
                colours[ls == value] = matplotlib.colors.to_rgba(
                    PALETTE[int(value) % len(PALETTE)], 0.45
                )
            ax.imshow(
                colours, origin="upper" if axis == 2 else "lower", aspect=spacing[v] / spacing[u]
            )
        near = np.abs(idx[:, axis] - centre[axis]) < 2.0 / spacing[axis]
        ax.scatter(idx[near, u], idx[near, v], s=3, c="red", linewidths=0)
        cols = np.flatnonzero((sl > -500).any(axis=0))
        rows = np.flatnonzero((sl > -500).any(axis=1))
        if len(cols) and len(rows):  # the body, not the air and the table around it
            ax.set_xlim(cols[0] - 5, cols[-1] + 5)
            lo, hi = rows[0] - 5, rows[-1] + 5
            ax.set_ylim((hi, lo) if axis == 2 else (lo, hi))
        ax.set_title(f"{title}: bone (yellow), cartilage (filled), P_ct (red)")
        ax.axis("off")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=70, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
