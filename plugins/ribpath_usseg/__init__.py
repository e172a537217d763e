"""US segmentation: cartilage masks and frame classes from every B-mode frame.

``usseg.cusnet`` is CUS-Net (coarse DeepLabV3+, Xception-style classifier with CAM, fine
DeepLabV3+ with CBAM, VAE shape post-processing), with trained ``lite`` weights shipped in the
package; ``usseg.unet`` is a plain U-Net baseline; ``usseg.ground-truth`` passes the simulator's
masks through (the paper's manual-annotation row). ``ribpath train usseg`` trains all parts.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

import argparse
from typing import Any

from pydantic import Field

from ribpath import Method, Params, hookimpl


class GroundTruthParams(Params):
    pass


class CusNetParams(Params):
    weights: str = Field("", description="weights folder ('' = the shipped lite weights)")
    vae: bool = Field(True, description="snap implausible cartilage masks with the VAE")
    batch: int = Field(32, ge=1, le=512, description="frames per forward pass")
    class_memory_mm: float = Field(
        0.3,
        ge=0,
        le=100,
        description="probe travel (mm) over which a frame's class evidence carries to its "
        "neighbours along the tracked sweep (0: each frame classed alone)",
    )


class UNetParams(Params):
    weights: str = Field("", description="weights folder ('' = the shipped lite weights)")
    batch: int = Field(32, ge=1, le=512, description="frames per forward pass")
    min_pixels: int = Field(60, ge=1, le=10_000, description="pixels that make a bone 'shown'")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="usseg.cusnet",
            stage="us_segmentation",
            params=CusNetParams,
            run="ribpath_usseg.method:run_cusnet",
            summary="CUS-Net: coarse DeepLabV3+, classifier + CAM, fine DeepLabV3+ CBAM, VAE",
        ),
        Method(
            id="usseg.unet",
            stage="us_segmentation",
            params=UNetParams,
            run="ribpath_usseg.method:run_unet",
            summary="plain U-Net baseline; frame class from the mask content",
        ),
        Method(
            id="usseg.ground-truth",
            stage="us_segmentation",
            params=GroundTruthParams,
            run="ribpath_usseg.method:run_ground_truth",
            summary="the simulator's masks and classes (manual annotation)",
        ),
    ]


FINE_TUNE_LR = 1e-4


def _train(args: argparse.Namespace, registry: Any) -> int:
    from .train import command  # torch loads when the command runs

    return command(args, registry)


def _segment(args: argparse.Namespace, registry: Any) -> int:
    from .single import command

    return command(args, registry)


@hookimpl
def ribpath_cli(commands: Any) -> None:
    from .single import add_arguments

    add_arguments(
        commands.add("segment", "segment and classify B-mode frames (no poses needed)", _segment)
    )
    p = commands.add("usseg", "train every CUS-Net part (and the U-Net)", _train, parent="train")
    p.add_argument(
        "--data",
        required=True,
        help="annotated sweep scenes, or annotated frames (images/, masks/, classes.csv)",
    )
    p.add_argument(
        "--start",
        help="weights to fine-tune from (default: the shipped ones for annotated frames)",
    )
    p.add_argument("--lr", type=float, help=f"learning rate (fine-tuning: {FINE_TUNE_LR:g})")
    p.add_argument("-o", "--output", required=True, help="weights folder to write")
    p.add_argument("--config", choices=["lite", "paper"], default="lite")
    p.add_argument("--test", help="folder of unseen scenes: evaluate and write metrics.json")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs-scale", type=float, default=1.0, help="scale every epoch count")
    p.add_argument("--bank", type=int, default=110_000, help="VAE latents to sample")
    p.add_argument(
        "--resume", action="store_true", help="load the parts already in OUTPUT, train the rest"
    )


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """US segmentation: frames with their masks, and the class counts."""
    if "us_masks" not in scene or "sweep" not in scene:
        return []
    from ribpath import ReportSection

    from .figures import overlay_frames

    step = next(iter(scene.steps(stage="us_segmentation")), {})
    table = scene.get("us_classes").data if "us_classes" in scene else {}
    rows = [{"class": k, "frames": v} for k, v in table.get("counts", {}).items()]
    metrics = step.get("metrics") or {}
    text = f"{step.get('method', 'segmentation')}: " + ", ".join(
        f"{k} {v:.3f}" for k, v in metrics.items()
    )
    return [
        ReportSection(
            title="US segmentation",
            text=text,
            table=rows or None,
            figures=[overlay_frames(scene.get("sweep").data, scene.get("us_masks").data, table)],
        )
    ]
