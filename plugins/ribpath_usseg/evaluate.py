"""The paper's measurements on unseen sweeps: Table I (classes), Table II (Dice / IoU), the VAE
on decayed masks. Used by ``ribpath train usseg --test`` and ``benchmarks/eval_usseg.py``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import binary_dilation, distance_transform_edt
from sklearn.metrics import roc_auc_score

from .cusnet import CusNet, UNetBaseline
from .data import CARTILAGE, CLASSES, TRANSITION, Frames, paper_test_set
from .shape import BAND_PX, fuse, plausible


def dice_iou(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-image Dice and IoU of boolean masks (N, H, W); two empty masks agree fully."""
    inter = (pred & truth).sum((1, 2)).astype(float)
    a, b = pred.sum((1, 2)), truth.sum((1, 2))
    union = a + b - inter
    dice = np.where(a + b > 0, 2 * inter / np.maximum(a + b, 1), 1.0)
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return dice, iou


def _row(name: str, pred: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    d, i = dice_iou(pred, truth)
    return {
        "segmentation": name,
        "frames": len(d),
        "dice": float(d.mean()),
        "dice_sd": float(d.std()),
        "iou": float(i.mean()),
        "iou_sd": float(i.std()),
    }


def classification_table(true: np.ndarray, pred: np.ndarray, probs: np.ndarray) -> list[dict]:
    """Per class, one against the rest: accuracy, sensitivity, specificity, AUC."""
    rows = []
    for k, name in enumerate(CLASSES):
        t, p = true == k, pred == k
        tp, tn = (t & p).sum(), (~t & ~p).sum()
        rows.append(
            {
                "class": name,
                "frames": int(t.sum()),
                "accuracy": float((tp + tn) / len(t)),
                "sensitivity": float(tp / max(t.sum(), 1)),
                "specificity": float(tn / max((~t).sum(), 1)),
                "auc": float(roc_auc_score(t, probs[:, k]))
                if 0 < t.sum() < len(t)
                else float("nan"),
            }
        )
    return rows


def decay(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Damage a true mask as the paper's examples do: a bite out of the boundary, a hole inside,
    a stray fragment, or a missing stripe (one of them, at random)."""
    out = mask.copy()
    rows, cols = np.nonzero(mask)
    h, w = mask.shape
    rr, cc = np.mgrid[:h, :w]
    kind = rng.integers(4)
    k = rng.integers(len(rows))
    r0, c0 = rows[k], cols[k]
    size = max(4.0, 0.25 * np.sqrt(len(rows)))
    if kind == 0:  # bite: a disc at a boundary pixel
        edge = np.flatnonzero(binary_dilation(~mask)[rows, cols])
        k = rng.choice(edge) if len(edge) else k
        out[(rr - rows[k]) ** 2 + (cc - cols[k]) ** 2 < (1.5 * size) ** 2] = False
    elif kind == 1:  # a hole, at a pixel deep enough inside that the rim stays closed
        deep = np.argwhere(distance_transform_edt(mask) > 0.6 * size + 2)
        if len(deep):
            r0, c0 = deep[rng.integers(len(deep))]
        out[(rr - r0) ** 2 + (cc - c0) ** 2 < (0.6 * size) ** 2] = False
    elif kind == 2:  # fragment: a blob away from the mask
        fr, fc = rng.integers(h // 4, 3 * h // 4), rng.integers(w // 8, 7 * w // 8)
        out |= (rr - fr) ** 2 + (cc - fc) ** 2 < (0.8 * size) ** 2
    else:  # stripe: a missing band of columns
        out[:, max(0, c0 - int(size) // 2) : c0 + int(size) // 2] = False
    return out


def vae_on_decayed(net: CusNet, masks: np.ndarray, seed: int) -> dict[str, Any]:
    """Dice against the true mask before and after the VAE snap, on decayed true masks."""
    rng = np.random.default_rng(seed)
    decayed = np.stack([decay(m, rng) for m in masks])
    cfg = net.cfg
    h, w = masks.shape[1:]
    small = (
        F.interpolate(
            torch.from_numpy(decayed[:, None]).float(),
            size=(cfg.vae_height, cfg.vae_width),
            mode="area",
        )
        >= 0.5
    )
    snapped = net.snapper(small.float())
    up = F.interpolate(torch.from_numpy(snapped[:, None]).float(), size=(h, w), mode="bilinear")
    band = max(1, round(BAND_PX * w / 320))
    prior = up[:, 0].numpy() >= 0.5
    processed = np.stack([fuse(d, p, band) for d, p in zip(decayed, prior, strict=True)])
    before, _ = dice_iou(decayed, masks)
    after, _ = dice_iou(processed, masks)
    raw, _ = dice_iou(prior, masks)
    bad = np.array([not plausible(m) for m in small[:, 0].numpy()])
    return {
        "frames": len(masks),
        "dice_decayed": float(before.mean()),
        "dice_after_vae": float(after.mean()),
        "dice_snap_only": float(raw.mean()),
        "improved_share": float((after > before).mean()),
        "implausible_decayed_share": float(bad.mean()),
        "dice_decayed_implausible": float(before[bad].mean()) if bad.any() else float("nan"),
        "dice_after_vae_implausible": float(after[bad].mean()) if bad.any() else float("nan"),
        "examples": (masks[:5], decayed[:5], processed[:5]),
    }


def evaluate(weights: Path, test: Frames, seed: int = 0) -> dict[str, Any]:
    """Tables I and II and the VAE figures on the paper's test protocol (per unseen subject:
    50 background, 50 sternum, 50 rib, 50 transition, 500 cartilage frames). Table II also
    has the cartilage the mixed network names in the true transition frames, alone and in the
    chain (the cartilage's lateral ends, which those frames hold)."""
    f = test.take(paper_test_set(test.classes, test.subject, seed))
    net = CusNet(weights)
    seg = net.segment(f.images, keep=True)
    mixed = net.segment(f.images, vae=False, fine_for_all="fine_mixed").masks > 0
    cart_only = net.segment(f.images, vae=False, fine_for_all="fine_cartilage")
    base = UNetBaseline(weights).segment(f.images)
    bone = f.masks > 0
    cart = f.classes == CARTILAGE
    true_cart = f.masks == 1
    with_vae = net.segment(f.images[cart], vae=True, fine_for_all="fine_cartilage")
    trans = f.classes == TRANSITION
    as_transition = np.full(int(trans.sum()), TRANSITION)
    named = net.segment(f.images[trans], vae=False, classes=as_transition).masks == 1
    table2 = [
        _row("coarse: U-Net", base.masks > 0, bone),
        _row("coarse: DeepLabV3+", seg.coarse, bone),
        _row("fine (mixed classes)", mixed, bone),
        _row("fine cartilage", cart_only.masks[cart] > 0, true_cart[cart]),
        _row("fine cartilage + VAE", with_vae.masks > 0, true_cart[cart]),
        _row("CUS-Net chain, cartilage", seg.masks[cart] == 1, true_cart[cart]),
        _row("fine mixed, cartilage (true transition frames)", named, true_cart[trans]),
        _row(
            "CUS-Net chain, cartilage of transition frames", seg.masks[trans] == 1, true_cart[trans]
        ),
    ]
    vae = vae_on_decayed(net, true_cart[cart][:200], seed)
    vae.pop("examples")
    return {
        "frames": {CLASSES[k]: int((f.classes == k).sum()) for k in range(len(CLASSES))},
        "subjects": len(np.unique(f.subject)),
        "classification": classification_table(f.classes, seg.classes, seg.probabilities),
        "segmentation": table2,
        "vae": vae,
        "vae_snapped_in_chain": int(seg.snapped.sum()),
        "weights": str(weights),
    }
