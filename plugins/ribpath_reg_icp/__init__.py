"""Rigid ICP (open3d), the paper's classic baseline: ``registration.icp``.

This module declares the method; its code (and open3d) loads from ``icp.py`` when it runs.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ribpath import Method, Params, hookimpl


class IcpParams(Params):
    estimation: Literal["point_to_point", "point_to_plane"] = Field(
        "point_to_point",
        description="error metric; point_to_plane estimates the moving (template) cloud's normals",
    )
    max_correspondence_mm: float = Field(
        15.0, gt=0, le=500, description="pairs farther apart than this are ignored (mm)"
    )
    max_iterations: int = Field(100, ge=1, le=10_000, description="ICP iterations at most")
    relative_rmse: float = Field(1e-7, gt=0, description="stop when the RMSE changes less")
    robust_kernel: Literal["none", "tukey", "huber", "cauchy"] = Field(
        "none", description="M-estimator down-weighting far pairs"
    )
    kernel_scale_mm: float = Field(5.0, gt=0, description="robust kernel scale (mm)")
    normal_radius_mm: float = Field(
        6.0, gt=0, description="neighbourhood for normals in point_to_plane (mm)"
    )


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="registration.icp",
            stage="registration",
            params=IcpParams,
            run="ribpath_reg_icp.icp:run_icp",
            summary="rigid ICP (open3d), point-to-point or point-to-plane with robust kernels",
        )
    ]
