"""Compounding: tracked frames and their masks -> a 3-D volume and the cartilage cloud P_us.

``compounding.pnn`` reconstructs the sweep into an axis-aligned grid in the reference (robot)
frame, as PLUS's VolumeReconstructor does (nearest-neighbour or trilinear splatting; MEAN,
MAXIMUM or LATEST compounding; Gaussian hole filling), the B-mode intensity and the cartilage
masks of the frames classed cartilage together, then extracts P_us from the cartilage channel
(iso-surface, DBSCAN cleaning, left/right split, the fake sternum).

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from ribpath import Method, Params, hookimpl


class CompoundParams(Params):
    voxel_mm: float = Field(0.5, ge=0.1, le=5, description="output grid spacing (mm)")
    interpolation: Literal["nearest", "linear"] = Field(
        "nearest", description="pixel splatting: nearest voxel (PNN) or trilinear"
    )
    compounding: Literal["mean", "maximum", "latest"] = Field(
        "mean", description="how pixels meeting in a voxel combine"
    )
    fill_mm: float = Field(1.0, ge=0, le=5, description="hole-filling Gaussian sigma (0: off)")
    temporal_offset_ms: float = Field(
        0.0, ge=-500, le=500, description="shift the poses in time by this (tracking lag)"
    )
    point_spacing_mm: float = Field(1.0, ge=0.3, le=5, description="P_us point spacing (mm)")
    dbscan_eps_mm: float = Field(8.0, gt=0, le=50, description="DBSCAN radius (paper: 8 mm)")
    dbscan_min_samples: int = Field(16, ge=1, le=1000, description="DBSCAN core size (paper: 16)")
    min_cluster_points: int = Field(
        40, ge=1, le=100_000, description="clusters with fewer points are outliers"
    )
    patient_left: tuple[float, float, float] = Field(
        (0.0, -1.0, 0.0),
        description="direction towards the patient's left in the reference frame (set-up)",
    )
    coverage_mm: float = Field(2.0, gt=0, le=10, description="truth within this of P_us counts")
    transition_ends: bool = Field(
        True,
        description="add the cartilage ends that frames classed transition show (cartilage "
        "with a rib or the sternum in view) to P_us: the cartilage their masks name (value 1; "
        "the shipped CUS-Net names it), so P_us reaches each cartilage's lateral end",
    )


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="compounding.pnn",
            stage="compounding",
            params=CompoundParams,
            run="ribpath_compound.method:run_compound",
            summary="PLUS-style volume (PNN/trilinear, mean/max/latest, hole filling) -> P_us",
        )
    ]


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """Compounding: slices of the volume with the cartilage channel, and what DBSCAN removed."""
    if "us_volume" not in scene or "us_points" not in scene:
        return []
    from ribpath import ReportSection

    from .figures import volume_slices

    step = next(iter(scene.steps(stage="compounding")), {})
    rows = [
        {"measure": k, "value": v}
        for k, v in {**(step.get("metrics") or {}), **(step.get("diagnostics") or {})}.items()
    ]
    return [
        ReportSection(
            title="Compounding (compounding.pnn)",
            text="Middle slices of the compounded volume, cartilage channel in green, "
            "and P_us near each slice (left, right, fake sternum).",
            table=rows or None,
            figures=[volume_slices(scene.get("us_volume").data, scene.get("us_points").data)],
        )
    ]


def _compound(args: Any, registry: Any) -> int:
    from .plus_volume import command  # SimpleITK and torch load when the command runs

    return command(args, registry)


@hookimpl
def ribpath_cli(commands: Any) -> None:
    p = commands.add(
        "compound",
        "compound the B-mode frames of a tracked recording into a volume, as PLUS does",
        _compound,
    )
    p.add_argument("sweep", help="PLUS recording (.igs.mha/.seq.mha, .mhd, .seq.nrrd)")
    p.add_argument("--config", help="PLUS configuration XML (calibration, VolumeReconstruction)")
    p.add_argument("--reference", default="Reference", help="reference frame (PLUS: Reference)")
    p.add_argument("-o", "--output", required=True, help="output volume (.mha)")
