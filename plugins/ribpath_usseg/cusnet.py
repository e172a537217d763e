"""CUS-Net inference: coarse mask -> class + CAM -> the fine network the class picks -> VAE.

Frames the classifier calls cartilage go through the cartilage fine network and, when their
mask is anatomically implausible, the VAE snap (nearest valid shape, fused with the mask); the
others through the mixed fine network.
The classifier was trained with class-balanced cross-entropy, so its softmax answers as if
every class were equally common; the log of the training frames' class frequencies (stored with
its weights) is added to its logits before the argmax, the Bayes correction back to the class
mix a sweep has (logit adjustment, Menon et al., ICLR 2021).
Output mask values follow the simulator's: 1 cartilage, 2 rib, 3 sternum, and 4 for bone in a
frame classed background or transition (its type is not known).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .data import BONE_VALUE, CARTILAGE, CLASSES, MASK_VALUES, to_input
from .nets import Classifier, FineNet, MaskVAE, coarse_net, unet
from .shape import BAND_PX, Snapper, fuse, plausible
from .weights import SHIPPED, load_config, load_part

VALUE_OF_CLASS = np.array(
    [BONE_VALUE, MASK_VALUES["cartilage"], MASK_VALUES["rib"], MASK_VALUES["sternum"], BONE_VALUE],
    np.uint8,
)  # indexed by CLASSES


@dataclass
class Segmentation:
    """Per-frame results at frame size, and seconds spent in each module."""

    masks: np.ndarray  # (N, H, W) uint8 mask values
    classes: np.ndarray  # (N,) int into CLASSES
    probabilities: np.ndarray  # (N, 5)
    coarse: np.ndarray | None = None  # (N, H, W) bool, when kept
    fine: np.ndarray | None = None  # (N, H, W) bool before the VAE, when kept
    snapped: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    seconds: dict[str, float] = field(default_factory=dict)


def _up(logits: torch.Tensor, h: int, w: int) -> np.ndarray:
    return (F.interpolate(logits, size=(h, w), mode="bilinear")[:, 0] > 0).numpy()


class CusNet:
    """All CUS-Net parts loaded from a weights folder (the shipped ``lite`` by default)."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder else SHIPPED
        cfg = self.cfg = load_config(self.folder)
        self.coarse = coarse_net(cfg)
        load_part(self.folder, "coarse", self.coarse)
        self.classifier = Classifier(cfg)
        held = load_part(self.folder, "classifier", self.classifier)
        prior = held.get("class_prior")  # absent from weights trained before it was stored
        self.log_prior = torch.log(prior.float()) if prior is not None else torch.zeros(1)
        self.fine = {}
        for part in ("fine_mixed", "fine_cartilage"):
            self.fine[part] = FineNet(cfg, self.classifier.features)
            load_part(self.folder, part, self.fine[part])
        self.vae = MaskVAE(cfg)
        bank = load_part(self.folder, "vae", self.vae)["bank"].float().numpy()
        self.snapper = Snapper(self.vae, bank)
        for m in (self.coarse, self.classifier, self.vae, *self.fine.values()):
            m.eval()

    def segment(
        self,
        images: np.ndarray,
        batch: int = 32,
        vae: bool = True,
        keep: bool = False,
        fine_for_all: str | None = None,
    ) -> Segmentation:
        """Segment and classify frames (N, H, W) uint8.

        ``keep`` also returns the coarse and pre-VAE fine masks; ``fine_for_all`` names one fine
        network to run on every frame whatever its class (to evaluate it alone)."""
        n, h, w = images.shape
        cfg = self.cfg
        size = (cfg.height, cfg.width)
        masks = np.zeros((n, h, w), np.uint8)
        classes = np.zeros(n, np.int64)
        probs = np.zeros((n, len(CLASSES)), np.float32)
        coarse_all = np.zeros((n, h, w), bool) if keep else None
        fine_all = np.zeros((n, h, w), bool) if keep else None
        snapped = np.zeros(n, bool)
        sec: dict[str, float] = defaultdict(float)

        def tick(name: str, t0: float) -> float:
            t = time.perf_counter()
            sec[name] += t - t0
            return t

        with torch.no_grad():
            for s in range(0, n, batch):
                part = slice(s, min(n, s + batch))
                t = time.perf_counter()
                x = to_input(images[part], cfg.width, cfg.height)
                c = self.coarse(x)
                t = tick("coarse", t)
                logits, feats = self.classifier(torch.cat([x, (c > 0).float()], 1))
                logits = logits + self.log_prior
                cls = logits.argmax(1)
                t = tick("classification", t)
                cam = self.classifier.cam(feats, cls, size)
                t = tick("cam", t)
                fine = torch.zeros_like(c)
                is_cart = cls == CARTILAGE
                routes = (("fine_cartilage", is_cart), ("fine_mixed", ~is_cart))
                if fine_for_all:
                    routes = ((fine_for_all, torch.ones_like(is_cart)),)
                for name, sel in routes:
                    if sel.any():
                        fine[sel] = self.fine[name](torch.cat([x, cam], 1)[sel], feats[sel])
                t = tick("fine", t)
                binary = _up(fine, h, w)
                if keep:
                    coarse_all[part] = _up(c, h, w)
                    fine_all[part] = binary
                if vae and is_cart.any():
                    binary, snapped[part] = self._shape(fine, binary, is_cart.numpy(), h, w)
                    t = tick("vae", t)
                cls_np = cls.numpy()
                masks[part] = binary * VALUE_OF_CLASS[cls_np][:, None, None]
                classes[part] = cls_np
                probs[part] = torch.softmax(logits, 1).numpy()
        return Segmentation(masks, classes, probs, coarse_all, fine_all, snapped, dict(sec))

    def _shape(
        self, fine: torch.Tensor, binary: np.ndarray, is_cart: np.ndarray, h: int, w: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Snap implausible cartilage masks to the nearest valid shape."""
        cfg = self.cfg
        small = F.interpolate(fine, size=(cfg.vae_height, cfg.vae_width), mode="bilinear") > 0
        small_np = small[:, 0].numpy()
        bad = np.array([c and not plausible(m) for c, m in zip(is_cart, small_np, strict=True)])
        if bad.any():
            snapped = self.snapper(small[bad].float())
            up = (
                F.interpolate(
                    torch.from_numpy(snapped[:, None]).float(), size=(h, w), mode="bilinear"
                )
                >= 0.5
            )
            band = max(1, round(BAND_PX * w / 320))
            binary = binary.copy()
            for k, prior in zip(np.flatnonzero(bad), up[:, 0].numpy(), strict=True):
                binary[k] = fuse(binary[k], prior, band)
        return binary, bad


class UNetBaseline:
    """The plain U-Net: per-pixel classes; a frame's class follows from what it shows."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder else SHIPPED
        self.cfg = load_config(self.folder)
        self.net = unet(self.cfg)
        load_part(self.folder, "unet", self.net)
        self.net.eval()

    def segment(self, images: np.ndarray, batch: int = 32, min_pixels: int = 60) -> Segmentation:
        n, h, w = images.shape
        masks = np.zeros((n, h, w), np.uint8)
        with torch.no_grad():
            for s in range(0, n, batch):
                x = to_input(images[s : s + batch], self.cfg.width, self.cfg.height)
                logits = F.interpolate(self.net(x), size=(h, w), mode="bilinear")
                masks[s : s + batch] = logits.argmax(1).numpy().astype(np.uint8)
        counts = np.stack([(masks == v).sum((1, 2)) for v in (1, 2, 3)], 1) >= min_pixels
        cart, rib, stern = counts.T
        classes = np.full(n, CLASSES.index("background"))
        classes[rib] = CLASSES.index("rib")
        classes[stern & ~rib] = CLASSES.index("sternum")
        classes[cart] = CARTILAGE
        classes[cart & (rib | stern)] = CLASSES.index("transition")
        probs = np.eye(len(CLASSES), dtype=np.float32)[classes]
        return Segmentation(masks, classes, probs)
