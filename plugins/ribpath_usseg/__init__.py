"""US segmentation: cartilage masks and frame classes from every B-mode frame.

``usseg.cusnet`` is CUS-Net (coarse DeepLabV3+, Xception-style classifier with CAM, fine
DeepLabV3+ with CBAM, VAE shape post-processing), with trained ``lite`` weights shipped in the
package; ``usseg.unet`` is a plain U-Net baseline; ``usseg.ground-truth`` passes the simulator's
masks through (the paper's manual-annotation row). ``ribpath train usseg`` trains all parts.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from ribpath import DataError, Method, Params, hookimpl
from ribpath.scene import Sweep

from .data import CARTILAGE, CLASSES, MASK_VALUES, class_indices


class GroundTruthParams(Params):
    pass


class CusNetParams(Params):
    weights: str = Field("", description="weights folder ('' = the shipped lite weights)")
    vae: bool = Field(True, description="snap implausible cartilage masks with the VAE")
    batch: int = Field(32, ge=1, le=512, description="frames per forward pass")


class UNetParams(Params):
    weights: str = Field("", description="weights folder ('' = the shipped lite weights)")
    batch: int = Field(32, ge=1, le=512, description="frames per forward pass")
    min_pixels: int = Field(60, ge=1, le=10_000, description="pixels that make a bone 'shown'")


def classes_table(classes: np.ndarray, probabilities: np.ndarray | None = None) -> dict:
    """The ``us_classes`` table (same layout as the simulator's ``gt_sweep_classes``)."""
    names = [CLASSES[c] for c in classes]
    table: dict[str, Any] = {
        "classes": list(CLASSES),
        "frame_class": names,
        "counts": {c: names.count(c) for c in CLASSES},
        "mask_values": {**MASK_VALUES, "bone": 4},
    }
    if probabilities is not None:
        table["probabilities"] = np.round(probabilities, 4).tolist()
    return table


def _sweep_like(sweep: Sweep, masks: np.ndarray) -> Sweep:
    meta = {"ribpath_MaskValues": "cartilage=1 rib=2 sternum=3 bone=4"}
    return Sweep(masks, sweep.image_to_reference, sweep.timestamps, sweep.spacing, meta)


def agreement(masks: np.ndarray, classes: np.ndarray, inputs: Mapping[str, Any]) -> dict:
    """Against the simulator's masks and classes when the scene has them."""
    if "gt_masks" not in inputs or "gt_classes" not in inputs:
        return {}
    true_masks = inputs["gt_masks"].frames
    true_cls = class_indices(inputs["gt_classes"], "gt_sweep_classes")
    cart = np.flatnonzero(true_cls == CARTILAGE)
    pred = masks[cart] == 1
    truth = true_masks[cart] == 1
    inter = (pred & truth).sum((1, 2))
    total = pred.sum((1, 2)) + truth.sum((1, 2))
    dice = np.where(total > 0, 2 * inter / np.maximum(total, 1), 1.0)
    return {
        "class_accuracy": float((classes == true_cls).mean()),
        "cartilage_sensitivity": float((classes[cart] == CARTILAGE).mean()) if len(cart) else 0,
        "cartilage_dice": float(dice.mean()) if len(cart) else 0.0,
    }


def run_ground_truth(inputs: Mapping[str, Any], p: GroundTruthParams) -> dict[str, Any]:
    """The simulator's masks and classes, unchanged (an upper bound for the chain)."""
    missing = [k for k in ("gt_masks", "gt_classes") if k not in inputs]
    if missing:
        raise DataError(
            "usseg.ground-truth needs the scene's gt_sweep_masks and gt_sweep_classes "
            "(a simulated sweep has them); this scene lacks " + ", ".join(missing)
        )
    masks = inputs["gt_masks"]
    if masks.frames.shape != inputs["sweep"].frames.shape:
        raise DataError("gt_sweep_masks: frames differ in shape from the sweep's")
    classes = class_indices(inputs["gt_classes"], "gt_sweep_classes")
    return {
        "masks": _sweep_like(inputs["sweep"], masks.frames.copy()),
        "classes": classes_table(classes),
    }


def _frames(inputs: Mapping[str, Any]) -> np.ndarray:
    frames = inputs["sweep"].frames
    if frames.ndim != 3 or frames.dtype != np.uint8:
        raise DataError("sweep: frames must be (N, H, W) uint8 B-mode images")
    return frames


def run_cusnet(inputs: Mapping[str, Any], p: CusNetParams) -> dict[str, Any]:
    """Segment and classify every frame with CUS-Net."""
    from .cusnet import CusNet

    frames = _frames(inputs)
    seg = CusNet(p.weights or None).segment(frames, p.batch, p.vae)
    n = max(len(frames), 1)
    return {
        "masks": _sweep_like(inputs["sweep"], seg.masks),
        "classes": classes_table(seg.classes, seg.probabilities),
        "metrics": agreement(seg.masks, seg.classes, inputs),
        "diagnostics": {
            "ms_per_frame": {k: 1000 * v / n for k, v in seg.seconds.items()},
            "vae_snapped": int(seg.snapped.sum()),
        },
    }


def run_unet(inputs: Mapping[str, Any], p: UNetParams) -> dict[str, Any]:
    """Segment with the plain U-Net; classes from what each mask shows."""
    from .cusnet import UNetBaseline

    frames = _frames(inputs)
    seg = UNetBaseline(p.weights or None).segment(frames, p.batch, p.min_pixels)
    return {
        "masks": _sweep_like(inputs["sweep"], seg.masks),
        "classes": classes_table(seg.classes),
        "metrics": agreement(seg.masks, seg.classes, inputs),
    }


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="usseg.cusnet",
            stage="us_segmentation",
            params=CusNetParams,
            run=run_cusnet,
            summary="CUS-Net: coarse DeepLabV3+, classifier + CAM, fine DeepLabV3+ CBAM, VAE",
        ),
        Method(
            id="usseg.unet",
            stage="us_segmentation",
            params=UNetParams,
            run=run_unet,
            summary="plain U-Net baseline; frame class from the mask content",
        ),
        Method(
            id="usseg.ground-truth",
            stage="us_segmentation",
            params=GroundTruthParams,
            run=run_ground_truth,
            summary="the simulator's masks and classes (manual annotation)",
        ),
    ]


# frames of each class a fine-tuning set should hold (the classifier and the fine networks
# learn a scanner's look from a few dozen each; the cartilage network needs the most)
RECOMMENDED = {"background": 30, "cartilage": 100, "rib": 30, "sternum": 30, "transition": 20}
FINE_TUNE_LR = 1e-4


def _train(args: argparse.Namespace, registry: Any) -> int:
    import json
    from dataclasses import replace

    from rich.console import Console

    from .data import is_frames_folder, load_folder, load_frames_folder
    from .evaluate import evaluate
    from .nets import CONFIGS
    from .train import Schedule, train_all
    from .weights import SHIPPED, grid_spacing

    console = Console(stderr=True)
    out = Path(args.output)
    frames_layout = is_frames_folder(args.data)
    start = Path(args.start) if args.start else (SHIPPED if frames_layout else None)
    if frames_layout:
        grid = grid_spacing(start)
        if grid is None:
            raise DataError(f"{start}: these weights do not record their grid spacing")
        cfg = CONFIGS[args.config]
        frames = load_frames_folder(args.data, grid, (cfg.height, cfg.width))
        counts = np.bincount(frames.classes, minlength=len(CLASSES))
        for name, have in zip(CLASSES, counts, strict=True):
            need = RECOMMENDED[name]
            note = "" if have >= need else f"  (fewer than the {need} recommended)"
            console.print(f"{name:>11}: {have} frames{note}")
    else:
        frames = load_folder(args.data)
    test = load_folder(args.test) if args.test else None
    schedule = Schedule.scaled(args.epochs_scale, args.bank)
    lr = args.lr or (FINE_TUNE_LR if start else schedule.lr)
    schedule = replace(schedule, lr=lr)
    what = f"fine-tuning {start}" if start else f"training CUS-Net {args.config}"
    console.print(f"{what} on {len(frames)} frames from {args.data}, learning rate {lr:g}")

    def show(row: dict[str, Any]) -> None:
        if "epoch" in row:
            console.print(
                f"{row['part']:>15} epoch {row['epoch']:>3}  train {row['train_loss']:.4f}  "
                f"val {row['val_loss']:.4f}  lr {row['lr']:.2g}  {row['seconds']:.0f} s"
            )

    summary = train_all(
        frames, out, args.config, args.seed, schedule, show, args.resume, start=start
    )
    console.print(f"trained in {summary['seconds']:.0f} s; weights in {out}")
    if test is not None:
        metrics = evaluate(out, test, args.seed)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
        console.print(f"metrics on {args.test}: {out / 'metrics.json'}")
    return 0


@hookimpl
def ribpath_cli(commands: Any) -> None:
    from .single import add_arguments, command

    add_arguments(
        commands.add("segment", "segment and classify B-mode frames (no poses needed)", command)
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
    from ribpath.render.report import ReportSection

    from .figures import overlay_frames

    step = next((s for s in scene.meta.get("steps", []) if s.get("stage") == "us_segmentation"), {})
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
