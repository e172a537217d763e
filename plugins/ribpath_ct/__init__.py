"""CT extraction: bone by threshold, costal cartilages 2-5 and the sternum found from anatomy.

``ct.threshold`` (stage ``ct_extraction``) turns a CT in Hounsfield units into the template
point cloud P_ct (cartilages L2..L5, R2..R5 and the sternum, Poisson-disk sampled), the bone
mesh and a labelmap. Non-calcified cartilage (~60-150 HU) cannot be told from muscle by a
threshold alone, so it is grown from the anatomy: voxels in a cartilage window that bridge a
rib's anterior end and the sternum; cartilages are numbered from the sternal angle.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, model_validator

from ribpath import Method, Params, hookimpl


class SurfaceParams(Params):
    """What both CT-extraction methods share: the working grid and how P_ct is sampled."""

    working_mm: float = Field(
        1.0, ge=0.5, le=3.0, description="isotropic working spacing the CT is resampled to (mm)"
    )
    point_spacing_mm: float = Field(
        1.0, ge=0.3, le=5, description="mean spacing of the Poisson-disk sampled points (mm)"
    )
    facing_deg: float = Field(
        60.0,
        gt=0,
        le=180,
        description="keep the surface whose outward normal is within this angle of anterior, "
        "the face a probe on the chest images (180: the whole surface)",
    )
    anterior: tuple[float, float, float] = Field(
        (0.0, -1.0, 0.0), description="towards the chest wall's front in the CT frame (LPS: -y)"
    )


class CtParams(SurfaceParams):
    bone_hu: float = Field(200.0, ge=100, le=1000, description="bone threshold (HU)")
    cartilage_low_hu: float = Field(
        80.0, ge=0, le=300, description="cartilage window, lower bound (HU, after smoothing)"
    )
    cartilage_high_hu: float = Field(
        190.0, ge=50, le=600, description="cartilage window, upper bound (HU, after smoothing)"
    )
    smoothing_mm: float = Field(0.8, ge=0, le=3, description="Gaussian smoothing sigma (mm)")
    neighbours: bool = Field(
        True, description="also cartilages 1 and 6 (L1, L6, R1, R6), which a sweep images too"
    )
    bone_low_hu: float | None = Field(
        None,
        ge=50,
        le=1000,
        description="bone grows from bone_hu into voxels above this (hysteresis; HU), so a thin "
        "rib's partial-volume rim stays bone; default: bone_hu less 25 HU per mm of the CT's "
        "coarsest spacing beyond 1 mm, at most 50 HU less (partial volume grows with the voxel)",
    )
    min_bone_ml: float = Field(
        0.3, ge=0, le=100, description="bone components smaller than this are noise (ml)"
    )
    max_radius_mm: float = Field(
        8.0,
        gt=0,
        le=50,
        description="cartilage is thinner than this radius: window voxels a ball this size "
        "fits into (liver, heart, spleen) are excluded (mm)",
    )
    max_depth_mm: float = Field(
        50.0, gt=0, le=300, description="cartilage lies at most this far under the skin (mm)"
    )
    lowest_rib: int = Field(
        12,
        ge=1,
        le=12,
        description="with no sternum in view, the lowest rib in view is taken as this one and "
        "the ribs above counted from it",
    )

    @model_validator(mode="after")
    def _window(self) -> CtParams:
        if self.cartilage_low_hu >= self.cartilage_high_hu:
            raise ValueError("cartilage_low_hu must be below cartilage_high_hu")
        if self.cartilage_high_hu >= self.bone_hu + 100:
            raise ValueError("cartilage_high_hu must not reach far into bone (bone_hu)")
        if self.bone_low_hu is not None and self.bone_low_hu > self.bone_hu:
            raise ValueError("bone_low_hu must not be above bone_hu")
        return self


class LabelmapParams(SurfaceParams):
    contact_mm: float = Field(
        3.0, gt=0, le=20, description="cartilage this near a rib starts that rib's branch (mm)"
    )
    reach_mm: float = Field(
        15.0,
        ge=0,
        le=100,
        description="a cartilage piece touching no rib joins the nearest rib within this (mm)",
    )
    min_branch_mm3: float = Field(
        150.0, ge=0, le=1e5, description="smaller branches are kept as cartilage_other (mm3)"
    )


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="ct.threshold",
            stage="ct_extraction",
            params=CtParams,
            run="ribpath_ct.method:run",
            summary="bone by hysteresis; cartilage found by anatomy (thin, in the chest wall, "
            "leaving a rib); numbered from the sternal angle or the ribs in view; P_ct",
        ),
        Method(
            id="ct.labelmap",
            stage="ct_extraction",
            params=LabelmapParams,
            run="ribpath_ct.method:run_labelmap",
            summary="cartilage from a label map (TotalSegmentator, Slicer), split by the rib "
            "each part joins, named by rib; P_ct",
        ),
    ]


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """CT extraction: the bone mesh with the labelled P_ct, and P_ct over CT slices."""
    if "cartilage_points" not in scene or "ct" not in scene:
        return []
    from ribpath import ReportSection

    from .figures import overlay_slices

    step = next(iter(scene.steps(stage="ct_extraction")), {})
    metrics = step.get("metrics") or {}
    diag = step.get("diagnostics") or {}
    rows = [{"measure": k, "value": v} for k, v in {**metrics, **diag}.items()]
    cloud = scene.get("cartilage_points").data
    labels = scene.get("ct_labels").data if "ct_labels" in scene else None
    return [
        ReportSection(
            title=f"CT extraction ({step.get('method', 'ct')})",
            text="Axial and coronal CT slices through P_ct with the extracted bone and "
            "cartilage (the template frame's 3-D view above shows P_ct with the bone mesh).",
            table=rows or None,
            figures=[overlay_slices(scene.get("ct").data, labels, cloud)],
        )
    ]
