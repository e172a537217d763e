"""Keypoint skeleton-graph registration (Jiang et al., RAL 2023): ``registration.keypoint-graph``.

The predecessor of the dense skeleton graph. After the coarse alignment, P_us is split into
its cartilage branches and each piece is paired with the aligned template branch it lies on
(``ribpath.branches``). Each branch pair gives skeleton keypoints (slab centroids along the branch
from its sternal end) that correspond by index; a thin-plate spline through the keypoint pairs
(SciPy ``RBFInterpolator``, smoothed) is the non-rigid map. Template branches with no patient
piece have no keypoints and follow the spline's extrapolation: they are reported.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from pydantic import Field

from ribpath import Method, hookimpl
from ribpath.branches import PairingParams


class KeypointParams(PairingParams):
    spacing_mm: float = Field(5.0, gt=1, le=50, description="keypoint spacing along a branch")
    smoothing: float = Field(
        100.0, ge=0, le=1e6, description="thin-plate spline smoothing (0 interpolates exactly)"
    )
    grid_mm: float = Field(4.0, gt=0.2, le=20, description="spacing of the stored field (mm)")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="registration.keypoint-graph",
            stage="registration",
            params=KeypointParams,
            run="ribpath_reg_keypoint_graph.method:run_keypoint_graph",
            summary="skeleton keypoints per cartilage branch, thin-plate spline between them",
        )
    ]
