"""The code behind ``example.bone-threshold`` (imported when it runs)."""

from __future__ import annotations

import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath_example_plugin import BoneParams


def bone_points(inputs, params: BoneParams):
    ct = inputs["ct"]
    mask = sitk.GetArrayViewFromImage(ct) > params.threshold_hu
    index = np.argwhere(mask)[:, ::-1].astype(float)
    origin, spacing = np.array(ct.GetOrigin()), np.array(ct.GetSpacing())
    direction = np.array(ct.GetDirection()).reshape(3, 3)
    points = origin + (index * spacing) @ direction.T
    return {"cartilage_points": pv.PolyData(points), "metrics": {"points": float(len(points))}}
