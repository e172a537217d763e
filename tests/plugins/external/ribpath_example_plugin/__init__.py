"""A third-party plugin: bone points from a CT by a plain HU threshold."""

from __future__ import annotations

import numpy as np
import pyvista as pv
import SimpleITK as sitk
from pydantic import Field

from ribpath import Method, Params, hookimpl


class BoneParams(Params):
    threshold_hu: float = Field(250.0, ge=-1000, le=3000, description="bone threshold (HU)")


def bone_points(inputs, params: BoneParams):
    ct = inputs["ct"]
    mask = sitk.GetArrayViewFromImage(ct) > params.threshold_hu
    index = np.argwhere(mask)[:, ::-1].astype(float)
    origin, spacing = np.array(ct.GetOrigin()), np.array(ct.GetSpacing())
    direction = np.array(ct.GetDirection()).reshape(3, 3)
    points = origin + (index * spacing) @ direction.T
    return {"cartilage_points": pv.PolyData(points), "metrics": {"points": float(len(points))}}


@hookimpl
def ribpath_methods():
    return [
        Method(
            "example.bone-threshold",
            "ct_extraction",
            BoneParams,
            bone_points,
            "bone points by HU threshold (example plugin)",
        )
    ]
