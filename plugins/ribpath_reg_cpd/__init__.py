"""Non-rigid Coherent Point Drift: ``registration.cpd``.

Low-rank kernel, coarse to fine: a dense fit on spread subsamples, then EM over every point;
the field moves any template point (waypoints included).

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from pydantic import Field

from ribpath import Method, Params, hookimpl


class CpdParams(Params):
    beta: float = Field(0.5, gt=0, le=20, description="kernel width, in units of the RMS radius")
    lam: float = Field(2.0, gt=0, le=1000, description="smoothness weight lambda")
    w: float = Field(0.1, ge=0, lt=1, description="outlier weight (uniform component)")
    max_iterations: int = Field(150, ge=1, le=5000, description="EM iterations at most")
    tolerance: float = Field(1e-4, gt=0, description="stop when sigma^2 changes less (relative)")
    max_points: int = Field(
        2000,
        ge=50,
        le=20_000,
        description="points per cloud of the coarse, dense level (the fine level fits all)",
    )
    rank: int = Field(150, ge=5, le=5000, description="leading eigenvectors of the kernel")
    grid_mm: float = Field(
        8.0, gt=0.2, le=20, description="spacing of the stored field (mm; it is smooth)"
    )


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="registration.cpd",
            stage="registration",
            params=CpdParams,
            run="ribpath_reg_cpd.method:run_cpd",
            summary="non-rigid Coherent Point Drift, low-rank kernel, fitted on every point",
        )
    ]
