"""P_ct over CT slices for the CT extraction's report section (off-screen)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath.render.views import PALETTE


def overlay_slices(ct: sitk.Image, cloud: pv.PolyData) -> bytes:
    """Axial, coronal and sagittal CT slices through P_ct's centre with its points nearby."""
    ct = sitk.DICOMOrient(ct, "LPS")
    arr = sitk.GetArrayFromImage(ct)
    origin, spacing = np.array(ct.GetOrigin()), np.array(ct.GetSpacing())
    pts = np.asarray(cloud.points)
    idx = (pts - origin) / spacing  # x, y, z index (LPS-oriented image)
    centre = np.round(np.median(idx, axis=0)).astype(int)
    labels = cloud.point_data["label"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    views = [
        (2, arr[centre[2]], (0, 1)),
        (1, arr[:, centre[1], :], (0, 2)),
        (0, arr[:, :, centre[0]], (1, 2)),
    ]
    for ax, (axis, sl, (u, v)) in zip(axes, views, strict=True):
        ax.imshow(
            sl,
            cmap="gray",
            vmin=-400,
            vmax=600,
            origin="upper" if axis == 2 else "lower",
            aspect=spacing[v] / spacing[u],
        )
        near = np.abs(idx[:, axis] - centre[axis]) < 2.0
        ax.scatter(
            idx[near, u],
            idx[near, v],
            c=[PALETTE[int(v_) % len(PALETTE)] for v_ in labels[near]],
            s=4,
        )
        ax.set_title(["sagittal", "coronal", "axial"][axis])
        ax.axis("off")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=70)
    plt.close(fig)
    return buf.getvalue()
