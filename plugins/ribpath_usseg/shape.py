"""Anatomical plausibility of cartilage masks and the VAE's bank of valid latent vectors.

A mask is plausible when it has no holes and no fragment much smaller than its largest region
(Painchaud et al.'s criteria as the paper adapts them). The bank holds the latents of plausible
training masks plus samples drawn from their kernel density and kept only when they decode to a
plausible mask; an implausible mask is encoded, snapped to its nearest latent in the bank
(KD-tree) and decoded, and the decoded shape is fused with the mask (``fuse``).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.ndimage import binary_dilation, binary_erosion, binary_fill_holes, label
from scipy.spatial import cKDTree
from sklearn.neighbors import KernelDensity

from .nets import MaskVAE

MIN_FRAGMENT = 0.2  # a region under this fraction of the largest one is a fragment
MAX_REGIONS = 4  # a frame crosses at most this many cartilages
BAND_PX = 8  # fuse: within this many frame pixels (of 320) of the prior's edge the mask stays
AGREEMENT = 0.5  # a snapped shape repairs a mask only if their Dice is at least this


def plausible(mask: np.ndarray, min_pixels: int = 12) -> bool:
    """One cartilage mask (h, w) bool: non-empty, no holes, no small fragments."""
    if mask.sum() < min_pixels:
        return False
    if binary_fill_holes(mask).sum() != mask.sum():
        return False
    labels, n = label(mask)
    if n > MAX_REGIONS:
        return False
    areas = np.bincount(labels.ravel())[1:]
    return bool(areas.min() >= MIN_FRAGMENT * areas.max())


def decode_masks(vae: MaskVAE, z: np.ndarray, batch: int = 512) -> np.ndarray:
    """Binary masks (N, h, w) decoded from latents (N, d)."""
    out = []
    with torch.no_grad():
        for s in range(0, len(z), batch):
            logits = vae.decode(torch.from_numpy(z[s : s + batch]).float())
            out.append((logits[:, 0] > 0).numpy())
    return np.concatenate(out) if out else np.zeros((0, 1, 1), bool)


def build_bank(
    vae: MaskVAE,
    latents: np.ndarray,
    samples: int,
    seed: int,
    bandwidth: float | None = None,
    progress=None,
) -> tuple[np.ndarray, dict]:
    """Valid latents: the plausible ones of ``latents`` plus ``samples`` new ones.

    The target density is the paper's, f_p(z) x F(dec(z)) (f_p a Gaussian KDE of the training
    latents, F = 1 for a plausible decode). Drawing proposals from f_p itself makes the
    acceptance test F alone (K = 1), so no draw is spent on the density ratio."""
    valid = latents[[plausible(m) for m in decode_masks(vae, latents)]]
    if len(valid) < 2:  # an undertrained VAE: keep the training latents, say so
        return latents.astype(np.float32), {"training_latents": len(latents), "undertrained": 1}
    bw = bandwidth or float(valid.std(0).mean() * len(valid) ** (-1 / (valid.shape[1] + 4)))
    kde = KernelDensity(bandwidth=bw).fit(valid)
    rng = np.random.RandomState(seed)
    kept, drawn = [valid], 0
    while sum(len(k) for k in kept) - len(valid) < samples:
        z = kde.sample(4096, random_state=rng).astype(np.float32)
        drawn += len(z)
        ok = np.array([plausible(m) for m in decode_masks(vae, z)])
        kept.append(z[ok])
        if progress:
            progress(min(samples, sum(len(k) for k in kept) - len(valid)))
        if drawn > 50 * samples:
            break
    bank = np.concatenate(kept)[: len(valid) + samples]
    stats = {
        "training_latents": len(latents),
        "plausible_training": len(valid),
        "drawn": drawn,
        "accepted": len(bank) - len(valid),
        "acceptance": (len(bank) - len(valid)) / max(drawn, 1),
        "bandwidth": bw,
    }
    return bank.astype(np.float32), stats


class Snapper:
    """Nearest valid latent by KD-tree, then decode: the VAE post-processing step."""

    def __init__(self, vae: MaskVAE, bank: np.ndarray) -> None:
        self.vae = vae.eval()
        self.bank = bank
        self.tree = cKDTree(bank, leafsize=64)

    def __call__(self, masks: torch.Tensor) -> np.ndarray:
        """Masks (N, 1, h, w) float at the VAE size -> snapped binary masks (N, h, w)."""
        with torch.no_grad():
            mu, _ = self.vae.encode(masks)
        # eps 0.5: a latent within 1.5x the nearest distance; 3-6x faster in 32 dimensions and,
        # for masks near the valid manifold, the same latent (docs/usseg.md)
        _, idx = self.tree.query(mu.numpy(), k=1, eps=0.5)
        return decode_masks(self.vae, self.bank[idx])


def fuse(observed: np.ndarray, prior: np.ndarray, band: int = BAND_PX) -> np.ndarray:
    """The mask where it agrees with the snapped shape ``prior`` to within ``band`` pixels,
    the prior's core elsewhere, holes filled: fragments away from the prior go, holes and bites
    deeper than the band are filled, and the observed edge (sharper than the VAE's 128 x 96
    decode) is kept where it is plausible."""
    near = binary_dilation(prior, iterations=band)
    core = binary_erosion(prior, iterations=band)
    return binary_fill_holes((observed & near) | core)


def repair(observed: np.ndarray, prior: np.ndarray, band: int = BAND_PX) -> tuple[np.ndarray, bool]:
    """The VAE's repair of an implausible mask, when the snapped shape is a repair: ``fuse``
    if the prior and the mask (its fragments dropped) agree (Dice >= ``AGREEMENT``). Otherwise
    the nearest valid shape is another shape altogether (a frame unlike the VAE's training
    masks), and the mask itself is made plausible instead: fragments dropped, holes filled.
    Returns the mask and whether the prior was used."""
    cleaned = drop_fragments(observed)
    total = cleaned.sum() + prior.sum()
    dice = 2 * (cleaned & prior).sum() / total if total else 0.0
    if dice >= AGREEMENT:
        return fuse(observed, prior, band), True
    return cleaned, False


def drop_fragments(mask: np.ndarray) -> np.ndarray:
    """``mask`` without its fragments (regions under ``MIN_FRAGMENT`` of the largest), holes
    filled."""
    labels, n = label(mask)
    if n == 0:
        return mask.copy()
    areas = np.bincount(labels.ravel())[1:]
    keep = np.flatnonzero(areas >= MIN_FRAGMENT * areas.max()) + 1
    return binary_fill_holes(np.isin(labels, keep))
