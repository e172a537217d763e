"""The code behind ribpath_ct's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ribpath import DataError
from ribpath_ct import CtParams, LabelmapParams

from .extract import extract
from .labelmap import extract_labelmap


def run_labelmap(inputs: Mapping[str, Any], p: LabelmapParams) -> dict[str, Any]:
    """P_ct from the CT's label map (node ``ct_segmentation``, e.g. TotalSegmentator's)."""
    seg = inputs.get("segmentation")
    if seg is None:
        raise DataError(
            "ct.labelmap needs the CT's label map: give it with --template-labels FILE "
            "(TotalSegmentator's NIfTI or mask folder, or a Slicer .seg.nrrd)"
        )
    return extract_labelmap(
        inputs["ct"], seg, p, inputs.get("gt_labels"), inputs.get("gt_cartilage_surface")
    )


def run(inputs: Mapping[str, Any], p: CtParams) -> dict[str, Any]:
    """Extract P_ct, the bone mesh and labels from ``inputs['ct']``; score against ground
    truth labels when the scene has them."""
    return extract(inputs["ct"], p, inputs.get("gt_labels"), inputs.get("gt_cartilage_surface"))
