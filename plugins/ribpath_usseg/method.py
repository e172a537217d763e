"""The code behind ribpath_usseg's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ribpath import DataError
from ribpath.scene import Sweep
from ribpath_usseg import CusNetParams, GroundTruthParams, UNetParams

from .data import CARTILAGE, CLASSES, MASK_VALUES, class_indices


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
    poses, stamps = sweep.image_to_reference, sweep.timestamps
    return Sweep(masks, poses, stamps, sweep.spacing, meta, sweep.frame_fields)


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


def _spacing(sweep: Sweep) -> tuple[float, float]:
    """The sweep's pixel spacing (x, y mm): frames of any probe are resampled to the networks'
    grid and their masks mapped back (the training probe's frames are resized as they were)."""
    return float(sweep.spacing[0]), float(sweep.spacing[1])


def _face_centres(sweep: Sweep) -> np.ndarray:
    """Where each frame's top centre (the transducer face's) lies in the reference frame (mm)."""
    half = (sweep.frames.shape[2] - 1) * sweep.spacing[0] / 2
    poses = sweep.image_to_reference
    return poses[:, :3, 3] + half * poses[:, :3, 0]


def run_cusnet(inputs: Mapping[str, Any], p: CusNetParams) -> dict[str, Any]:
    """Segment and classify every frame with CUS-Net."""
    from .cusnet import CusNet

    frames = _frames(inputs)
    net = CusNet(p.weights or None)
    sweep, spacing = inputs["sweep"], _spacing(inputs["sweep"])
    seg = net.segment(frames, p.batch, p.vae, spacing=spacing)
    if p.class_memory_mm > 0:
        centres = _face_centres(sweep)
        seg = net.along_sweep(frames, seg, centres, p.class_memory_mm, p.batch, p.vae, spacing)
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
    seg = UNetBaseline(p.weights or None).segment(
        frames, p.batch, p.min_pixels, spacing=_spacing(inputs["sweep"])
    )
    return {
        "masks": _sweep_like(inputs["sweep"], seg.masks),
        "classes": classes_table(seg.classes),
        "metrics": agreement(seg.masks, seg.classes, inputs),
    }
