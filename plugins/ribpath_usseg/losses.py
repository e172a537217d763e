"""Losses: soft Dice, Kervadec et al.'s boundary loss, and the VAE's BCE + KL."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import distance_transform_edt


def dice_loss(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """1 - soft Dice per image, averaged; ``smooth`` keeps empty masks well defined."""
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    inter = (p * t).sum(1)
    return (1 - (2 * inter + smooth) / (p.sum(1) + t.sum(1) + smooth)).mean()


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Signed distance to the boundary of each mask (N, 1, h, w): negative inside, pixels;
    zero for an empty mask (no boundary to pull towards)."""
    out = np.zeros(mask.shape, np.float32)
    for i, m in enumerate(mask[:, 0].astype(bool)):
        if m.any() and not m.all():
            out[i, 0] = distance_transform_edt(~m) - (distance_transform_edt(m) - 1) * m
    return out


def boundary_loss(logits: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """Kervadec et al.: the mean of prediction x signed distance to the true boundary."""
    return (torch.sigmoid(logits) * distance).mean()


def vae_loss(logits: torch.Tensor, target: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor):
    """BCE reconstruction (summed over pixels) + KL to N(0, I), both per image."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="sum") / len(target)
    kl = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp()) / len(target)
    return bce + kl
